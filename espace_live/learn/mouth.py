"""The mouth's interior from the person's own takes (DESIGN §1, "The mouth interior").

A smile or a wider opening shows teeth and tongue the input frame does not have: stretched,
the input's own shut mouth is a dark line. The trainer keeps a small bank of the person's
mouth interiors: from each take, frames at a spread of openings, each cut out in the *lip
frame* (origin between the inner mouth corners, x along them, the inner width as unit) so a
patch lands on any mouth of the same shape. At run time the synthesis picks the patch of the
target style whose lips are shaped most like the restyled ones and draws it under the lips
where the mouth opens wider than the input's; the choice holds until another patch fits
clearly better, so the teeth do not flicker.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from espace_live.face.mesh import subset_positions

#: Patch size (w, h) in pixels, and the span it covers in units of the inner mouth width.
PATCH_SIZE = (64, 48)
PATCH_SPAN = (1.3, 0.975)
#: The inner-lip openings (pairs of 468 indices) that describe a mouth's shape: a third of the
#: way from either corner and at the middle.
OPENINGS_468 = ((81, 178), (13, 14), (311, 402))
#: The inner corners: the lip frame's axis.
CORNERS_468 = (78, 308)
#: Frames per style kept in the bank, spread over the take's openings.
PER_STYLE = 12
#: A frame whose middle opening is under this share of the inner width shows no interior.
OPEN_MIN = 0.08
#: A new patch replaces the one in use only when its shape distance is under this share of
#: the current one's (hysteresis: no flicker between two near-equal patches).
SWITCH = 0.7


_CORNERS = subset_positions(CORNERS_468)
_OPENINGS = [subset_positions(p) for p in OPENINGS_468]


@dataclass(frozen=True)
class MouthBank:
    """Mouth interiors of one person, in the lip frame.

    Attributes
    ----------
    patches : (N, h, w, 3) uint8 ndarray
        RGB, :data:`PATCH_SIZE`.
    shapes : (N, 3) float32 ndarray
        Each patch's :func:`mouth_shape`.
    styles : (N,) int16 ndarray
        The style (position in the model's styles) of the take each comes from.
    """

    patches: np.ndarray
    shapes: np.ndarray
    styles: np.ndarray

    def __len__(self) -> int:
        return int(self.patches.shape[0])


def mouth_shape(points: np.ndarray) -> np.ndarray:
    """(..., 3) the inner lips' openings (:data:`OPENINGS_468`) over the inner mouth width.

    Parameters
    ----------
    points : (..., n, 2) ndarray
        Subset-order landmarks (:data:`~espace_live.face.mesh.SUBSET`), x, y.
    """
    p = np.asarray(points, np.float64)
    width = np.linalg.norm(p[..., _CORNERS[1], :] - p[..., _CORNERS[0], :], axis=-1)
    opens = [np.linalg.norm(p[..., b, :] - p[..., a, :], axis=-1) for a, b in _OPENINGS]
    return np.stack(opens, axis=-1) / np.maximum(width, 1e-6)[..., None]


def lip_frame(points: np.ndarray) -> np.ndarray:
    """(2, 3) the affine map from patch pixels to image pixels of a mouth.

    Parameters
    ----------
    points : (n, 2) ndarray
        Subset-order landmarks, x, y image pixels.
    """
    p = np.asarray(points, np.float64)
    a, b = p[_CORNERS[0]], p[_CORNERS[1]]
    centre = 0.5 * (a + b)
    ex = b - a
    ey = np.array([-ex[1], ex[0]])
    pw, ph = PATCH_SIZE
    sx, sy = PATCH_SPAN[0] / pw, PATCH_SPAN[1] / ph  # widths per patch pixel
    # patch (u, v) → image: centre + ex·(u − pw/2)·sx + ey·(v − ph/2)·sy (ex, ey are a width long)
    m = np.column_stack([ex * sx, ey * sy])
    t = centre - m @ np.array([pw / 2, ph / 2])
    return np.column_stack([m, t])


def build_mouth_bank(takes: Sequence[tuple[int, np.ndarray, Iterable[np.ndarray]]]
                     ) -> MouthBank | None:
    """A bank from the training takes.

    Parameters
    ----------
    takes : sequence of (style index, points, frames)
        Per take: its style, its (T, n, 2) subset-order points (NaN rows without a face) and
        its frames (RGB uint8, in order; only the chosen ones are kept).

    Returns
    -------
    MouthBank or None
        None when no take ever opens its mouth (then the synthesis keeps its dark cavity).
    """
    patches, shapes, styles = [], [], []
    pw, ph = PATCH_SIZE
    for style, points, frames in takes:
        shape = mouth_shape(points)
        middle = shape[:, 1]
        ok = np.flatnonzero(np.isfinite(middle) & (middle >= OPEN_MIN))
        if ok.size == 0:
            continue
        order = ok[np.argsort(middle[ok], kind="stable")]
        pick = set(order[np.unique(np.linspace(0, len(order) - 1, PER_STYLE).round().astype(int))]
                   .tolist())
        for i, image in enumerate(frames):
            if i not in pick:
                continue
            to_image = np.vstack([lip_frame(points[i]), [0, 0, 1]])
            patch = cv2.warpAffine(image, np.linalg.inv(to_image)[:2], (pw, ph),
                                   flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            patches.append(patch)
            shapes.append(shape[i])
            styles.append(style)
    if not patches:
        return None
    return MouthBank(np.stack(patches).astype(np.uint8), np.asarray(shapes, np.float32),
                     np.asarray(styles, np.int16))


class MouthPicker:
    """Chooses the bank's patch for each restyled frame, with hysteresis (one per stream)."""

    def __init__(self, bank: MouthBank) -> None:
        self.bank = bank
        self.current: int | None = None
        self.switches = 0

    def pick(self, points: np.ndarray, target: np.ndarray) -> int:
        """The patch for a mouth at ``points`` (subset order) in target style weights
        ``target`` (S,): among the patches of the target's strongest style (all patches when it
        has none), the one shaped most like it, unless the current one is nearly as good."""
        b = self.bank
        want = mouth_shape(points)
        ok = b.styles == int(np.argmax(target))
        if not ok.any():
            ok = np.ones(len(b), bool)
        dist = np.where(ok, np.linalg.norm(b.shapes - want, axis=1), np.inf)
        best = int(np.argmin(dist))
        cur = self.current
        if cur is None or not np.isfinite(dist[cur]) or dist[best] < SWITCH * dist[cur]:
            if cur is not None and best != cur:
                self.switches += 1
            cur = self.current = best
        return cur

    def render(self, index: int, points: np.ndarray, out: np.ndarray,
               box: tuple[int, int, int, int]) -> None:
        """Draw patch ``index`` onto the mouth at ``points`` into ``out`` (H, W, 3) uint8,
        within ``box`` (x0, y0, x1, y1) only."""
        x0, y0, x1, y1 = box
        to_image = lip_frame(points).copy()
        to_image[:, 2] -= (x0, y0)
        region = out[y0:y1, x0:x1]
        cv2.warpAffine(self.bank.patches[index], to_image, (x1 - x0, y1 - y0), dst=region,
                       flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
