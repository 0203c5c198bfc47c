"""Frame rendering for the synthetic actor: warp, mouth interior, texture, drift and noise.

One frame is made in two steps. In the *canvas* (the photo padded by ``rig.pad`` pixels with a
blurred border, photo pixels otherwise) the face region is re-rendered: the photo, with the
style's texture layers applied, is warped piecewise-affinely from its landmarks onto the deformed
shape, and the mouth interior (dark cavity, upper teeth fixed to the skull, lower teeth moving
with the jaw, a hint of tongue) fills the inner-lip polygon whenever the lips part, so the
photo's own teeth never show. The canvas then goes through the camera similarity into the
output frame (one affine resampling, as a camera would), and a brightness gain and sensor noise
are applied. Noise comes from a bank of Gaussian fields drawn once from the clip's seed and
picked per frame index with an offset, so every ``--as`` rendering shares the realisation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from espace_live.face import mesh
from espace_live.face.warp import warp_piecewise_affine
from espace_live.kernels import kernel

from .actors import get_actor
from .rig import CONTROLS, JAW_DROP, Rig, deform, photo, pose_head

__all__ = ["TEXTURES", "Renderer", "texture_layers"]

#: Texture layers, each a per-pixel log-gain map in the photo scaled per frame.
TEXTURES: tuple[str, ...] = (
    "blush",  # warm cheeks, lit cheek apples (happy)
    "redness",  # the whole face flushed (angry)
    "pallor",  # paler, cooler skin and darker under-eyes (sad)
    "furrows",  # vertical lines between the brows (angry)
    "nasolabial",  # deeper folds from the nose wings to the mouth corners (smile)
    "forehead",  # horizontal forehead lines (raised brows)
)

_UPPER_INNER = (78, 191, 80, 81, 82, 13, 312, 311, 310, 415, 308)
_LINE_DARK = np.array([0.35, 0.45, 0.45], np.float32)  # a reddish-brown shadow
_NOISE_BANK = 6
_NOISE_MARGIN = 32


def _clean_mouth(img: np.ndarray, rig: Rig) -> np.ndarray:
    """The photo with its open mouth (teeth, dark corners) inpainted from the lips around it.

    The warp never samples inside the inner-lip contour, but the pixels just outside it hold
    the photo's dark mouth corners and teeth edges, which would show as a gap on closed lips.
    """
    mask = np.zeros(img.shape[:2], np.uint8)
    poly = rig.photo_rest[mesh.REGIONS["inner_lips"]]
    cv2.fillPoly(mask, [np.round(poly * 4).astype(np.int32)], 255, cv2.LINE_8, 2)
    grown = cv2.dilate(mask, np.ones((5, 5), np.uint8))
    out = cv2.inpaint(img, grown, 4, cv2.INPAINT_TELEA)
    # The lips a little redder, so thin stretched lips still read as lips.
    lips = np.zeros(img.shape[:2], np.float32)
    cv2.fillPoly(
        lips,
        [np.round(rig.photo_rest[mesh.REGIONS["outer_lips"]] * 4).astype(np.int32)],
        1.0,
        cv2.LINE_8,
        2,
    )
    soft = cv2.GaussianBlur(lips, (0, 0), 1.2)[..., None]
    tint = 1.0 - soft * np.array([0.0, 0.16, 0.12], np.float32)
    return np.clip(out * tint + 0.5, 0, 255).astype(np.uint8)


def _padded_photo(pad: int, rig: Rig) -> np.ndarray:
    img = _clean_mouth(photo(rig.actor), rig)
    # The border is a blurred mirror, or the photo's edge smeared outwards where a small
    # framing would show the mirror's second face (Actor.canvas).
    smear = get_actor(rig.actor).canvas == "smear"
    big = cv2.copyMakeBorder(img, pad, pad, pad, pad,
                             cv2.BORDER_REPLICATE if smear else cv2.BORDER_REFLECT_101)
    blur = cv2.GaussianBlur(big, (0, 0), 18)
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0 : h + 2 * pad, 0 : w + 2 * pad]
    d = np.maximum(
        np.maximum(pad - xx, xx - (w + pad - 1)), np.maximum(pad - yy, yy - (h + pad - 1))
    )
    a = np.clip(d / 12.0, 0.0, 1.0)[..., None]
    return np.ascontiguousarray((big * (1 - a) + blur * a).round().astype(np.uint8))


def texture_layers(rig: Rig, box: tuple[int, int, int, int]) -> np.ndarray:
    """The texture layers over a photo box.

    Parameters
    ----------
    rig : Rig
    box : (x0, y0, x1, y1)
        Photo pixels, half-open.

    Returns
    -------
    (L, h, w, 3) float32 ndarray
        Log-gain per RGB channel for each of :data:`TEXTURES`.
    """
    x0, y0, x1, y1 = box
    h, w = y1 - y0, x1 - x0
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float64)
    loc = rig.to_local(np.stack([xx, yy], -1))
    lx, ly = loc[..., 0], loc[..., 1]
    lm = rig.photo_rest.astype(np.float64)
    ll = rig.to_local(lm)
    oval = lm[mesh.REGIONS["face_oval"]] - [x0, y0]
    face = np.zeros((h, w), np.float32)
    cv2.fillPoly(face, [np.round(oval).astype(np.int32)], 1.0)
    face = np.asarray(cv2.GaussianBlur(face, (0, 0), 0.12 * rig.iod), np.float32)
    for region in ("right_eye", "left_eye"):
        # Keep the eyes themselves out of tone changes.
        eye = np.zeros((h, w), np.float32)
        cv2.fillPoly(eye, [np.round(lm[mesh.REGIONS[region]] - [x0, y0]).astype(np.int32)], 1.0)
        face *= 1 - cv2.GaussianBlur(eye, (0, 0), 1.0)
    s = rig.iod

    def blob(cx: float, cy: float, sig: float) -> np.ndarray:
        return np.exp(-0.5 * ((np.abs(lx) - cx) ** 2 + (ly - cy) ** 2) / sig**2)

    def lines(segments: list[np.ndarray], width: float, blur: float) -> np.ndarray:
        m = np.zeros((h, w), np.float32)
        for seg in segments:
            px = rig.to_photo(seg) - [x0, y0]
            cv2.polylines(m, [np.round(px * 4).astype(np.int32)], False, 1.0, 1, cv2.LINE_AA, 2)
        if width > 1:
            m = np.asarray(cv2.dilate(m, np.ones((2, 2), np.uint8)), np.float32)
        return cv2.GaussianBlur(m, (0, 0), blur) * (
            1.0 / max(cv2.GaussianBlur(m, (0, 0), blur).max(), 1e-6)
        )

    out = np.zeros((len(TEXTURES), h, w, 3), np.float32)
    cheeks = blob(0.6, -0.5, 0.2)
    apples = blob(0.5, -0.52, 0.09)
    out[0] = (cheeks[..., None] * [0.11, -0.02, -0.04] + apples[..., None] * 0.06) * face[..., None]
    out[1] = face[..., None] * np.array([0.04, -0.03, -0.03])
    under = blob(0.47, -0.78, 0.08)
    out[2] = face[..., None] * np.array([-0.02, 0.02, 0.05]) - (under[..., None] * 0.10)
    # Furrows: short vertical creases between the inner brows.
    bi = ll[[107, 336]]
    top = float(bi[:, 1].mean())
    segs = [np.array([[sx * 0.07, top - 0.04], [sx * 0.055, top + 0.2]]) for sx in (-1, 1)]
    segs.append(np.array([[-0.13, top + 0.05], [-0.1, top + 0.16]]))
    segs.append(np.array([[0.13, top + 0.05], [0.1, top + 0.16]]))
    out[3] = -0.16 * lines(segs, 1, 1.3)[..., None]
    # Nasolabial folds: nose wing to just outside the mouth corner.
    segs = []
    for wing, corner in ((98, 61), (327, 291)):
        a, b = ll[wing], ll[corner]
        sx = np.sign(a[0])
        mid = 0.5 * (a + b) + np.array([sx * 0.13, 0.0])
        end = b + np.array([sx * 0.12, 0.08])
        segs.append(np.stack([a + np.array([sx * 0.1, 0.0]), mid, end]))
    out[4] = -0.14 * lines(segs, 2, 2.2)[..., None]
    brow_top = float(ll[mesh.REGIONS["right_brow"], 1].min())
    segs = []
    for k in range(3):
        yy0 = brow_top - 0.13 - 0.11 * k
        xs = np.linspace(-0.55, 0.55, 9)
        segs.append(np.stack([xs, yy0 + 0.06 * xs**2], 1))
    out[5] = -0.3 * lines(segs, 1, 0.8)[..., None] * face[..., None]
    del s
    return out.astype(np.float32)


@kernel()
def _apply_texture(base, layers, weights, out):  # pragma: no cover - numba
    nl, h, w, _ = layers.shape
    for y in range(h):
        for x in range(w):
            for c in range(3):
                g = 0.0
                for k in range(nl):
                    g += weights[k] * layers[k, y, x, c]
                v = base[y, x, c] * (1.0 + g + 0.5 * g * g)
                if v < 0.0:
                    v = 0.0
                elif v > 255.0:
                    v = 255.0
                out[y, x, c] = np.uint8(v + 0.5)


@kernel()
def _gain_noise(img, gain_q8, noise, oy, ox):  # pragma: no cover - numba
    # Fixed point: gain in 1/256, noise in 1/256 grey levels; rows are contiguous runs.
    h, w, _ = img.shape
    flat = img.reshape(h, w * 3)
    for y in range(h):
        row = flat[y]
        nrow = noise[y + oy, 3 * ox : 3 * ox + 3 * w]
        for j in range(3 * w):
            v = (np.int32(row[j]) * gain_q8 + np.int32(nrow[j]) + 128) >> 8
            row[j] = np.uint8(min(max(v, 0), 255))


@dataclass(frozen=True)
class _Mouth:
    upper_x: np.ndarray
    upper_y: np.ndarray
    half_width: float


class Renderer:
    """Renders frames of the actor into a fixed output size.

    Parameters
    ----------
    rig : Rig
    size : (W, H)
        Output frame size in pixels.
    noise_sigma : float
        Sensor noise standard deviation in grey levels.
    seed : int
        Seed of the noise bank.
    """

    def __init__(
        self, rig: Rig, *, size: tuple[int, int], noise_sigma: float = 2.0, seed: int = 0
    ) -> None:
        self.rig = rig
        self.size = (int(size[0]), int(size[1]))
        pad = rig.pad
        self._base = _padded_photo(pad, rig)
        self._src = self._base.copy()
        self._canvas = self._base.copy()
        ring = rig.src + pad
        # The deformable region: every point that moves (landmarks and the inner anchor ring).
        x0, y0 = np.floor(ring[:, 0].min()), np.floor(ring[:, 1].min())
        moving = np.abs(rig.bases).reshape(len(CONTROLS), -1, 2).max(axis=(0, 2)) > 1e-3
        moving[:468] = True
        if get_actor(rig.actor).posture and rig.posture_weight is not None:
            moving |= rig.posture_weight > 0  # the head moves as a whole
        mv = ring[moving]
        x0, y0 = int(np.floor(mv[:, 0].min())) - 4, int(np.floor(mv[:, 1].min())) - 4
        x1, y1 = int(np.ceil(mv[:, 0].max())) + 5, int(np.ceil(mv[:, 1].max())) + 5
        self._box = (x0, y0, x1, y1)
        self._layers = texture_layers(rig, (x0 - pad, y0 - pad, x1 - pad, y1 - pad))
        self._src_points = np.ascontiguousarray(ring, np.float32)
        self._dst = np.empty_like(self._src_points)
        loc = rig.to_local(rig.rest[:468].astype(np.float64))
        ux = loc[[78, 191, 80, 81, 82, 13, 312, 311, 310, 415, 308]]
        order = np.argsort(ux[:, 0])
        self._mouth = _Mouth(
            ux[order, 0], ux[order, 1], 0.5 * float(ux[order][-1, 0] - ux[order][0, 0])
        )
        self._inner = mesh.REGIONS["inner_lips"]
        w, h = self.size
        rng = np.random.default_rng([int(seed), 0x5EED])
        m = _NOISE_MARGIN
        noise = rng.standard_normal((_NOISE_BANK, h + m, (w + m) * 3), dtype=np.float32)
        self._noise = np.round(noise * (256.0 * noise_sigma)).astype(np.int32)
        self._seed = int(seed)
        self._frame = np.empty((h, w, 3), np.uint8)
        self._grey = get_actor(rig.actor).grey

    # -- pieces ------------------------------------------------------------------------------
    def shape(self, controls: np.ndarray) -> np.ndarray:
        """Deformed points (N, 2) in photo pixels for a control vector."""
        return deform(self.rig, controls)

    def landmarks(self, controls: np.ndarray, camera: np.ndarray,
                  posture: np.ndarray | None = None) -> np.ndarray:
        """(468, 2) float32 output pixels of the deformed landmarks under ``camera``."""
        cam = np.asarray(camera, np.float64)
        shape = deform(self.rig, controls)
        if posture is not None:
            pose_head(self.rig, shape, posture)
        pts = shape[:468].astype(np.float64)
        return (pts @ cam[:, :2].T + cam[:, 2]).astype(np.float32)

    def _texture(self, weights: np.ndarray) -> None:
        x0, y0, x1, y1 = self._box
        w = np.ascontiguousarray(weights, np.float32)
        if not np.any(w):
            self._src[y0:y1, x0:x1] = self._base[y0:y1, x0:x1]
            return
        base = self._base[y0:y1, x0:x1]
        out = self._src[y0:y1, x0:x1]
        tmp = np.empty_like(base)
        _apply_texture(base, self._layers, w, tmp)
        out[...] = tmp

    def _lip_line(self, pts: np.ndarray, x0: int, y0: int, h: int, w: int, strength: float) -> None:
        """The dark line where closed lips meet (real lips shade their junction)."""
        line = pts[list(_UPPER_INNER)]
        m = np.zeros((h + 2, w + 2), np.uint8)
        cv2.polylines(
            m,
            [np.round((line - [x0 - 1, y0 - 1]) * 8).astype(np.int32)],
            False,
            255,
            1,
            cv2.LINE_AA,
            3,
        )
        a = cv2.GaussianBlur(m, (0, 0), 0.45)[1:-1, 1:-1].astype(np.float32) * (strength / 255.0)
        region = self._canvas[y0 : y0 + h, x0 : x0 + w]
        dark = 1.0 - a[..., None] * _LINE_DARK
        region[...] = (region * dark + 0.5).astype(np.uint8)

    def _mouth_interior(self, pts: np.ndarray, jaw_drop: float) -> None:
        """Fill the inner-lip polygon (canvas pixels) with cavity, teeth and tongue."""
        poly = pts[self._inner]
        x0, y0 = np.floor(poly.min(axis=0)).astype(int) - 1
        x1, y1 = np.ceil(poly.max(axis=0)).astype(int) + 2
        if y1 - y0 < 3 or x1 - x0 < 3:
            return
        h, w = y1 - y0, x1 - x0
        mask = np.zeros((h, w), np.uint8)
        cv2.fillPoly(mask, [np.round((poly - [x0, y0]) * 8).astype(np.int32)], 255, cv2.LINE_AA, 3)
        if not mask.any():
            return
        opening = float(np.hypot(*(pts[14] - pts[13])))
        if opening < 2.0:
            self._lip_line(pts, x0, y0, h, w, 1.0 - opening / 2.0)
        # A polygon of (nearly) no area still rasterises its outline: fade it in with the opening.
        if opening < 0.3:
            return
        alpha = mask.astype(np.float32) * (min(1.0, (opening - 0.3) / 1.2) / 255.0)
        yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float64)
        rig = self.rig
        loc = rig.to_local(np.stack([xx - rig.pad, yy - rig.pad], -1))
        lx, ly = loc[..., 0], loc[..., 1]
        m = self._mouth
        line = np.interp(np.clip(lx, m.upper_x[0], m.upper_x[-1]), m.upper_x, m.upper_y)
        rel = ly - line  # below the rest mouth line, IOD
        ax = np.clip(np.abs(lx) / m.half_width, 0, 1.5)
        lower_lip = rig.to_local(pts[14] - rig.pad)[1]
        depth = np.clip(rel / max(lower_lip - 0, 0.02), 0, 1)
        cav = np.array([62.0, 20.0, 24.0]) * (0.55 + 0.45 * np.abs(depth - 0.5)[..., None] * 2)
        cav = cav * (1 - 0.35 * np.clip(ax, 0, 1)[..., None])
        col = cav
        # Tongue: a darker red mound rising from behind the lower teeth.
        t = ((lx / (0.62 * m.half_width)) ** 2 + ((ly - lower_lip - 0.02) / 0.11) ** 2) < 1.0
        tongue = np.array([150.0, 62.0, 70.0]) * (0.75 + 0.25 * (1 - np.clip(ax, 0, 1)))[..., None]
        col = np.where(t[..., None], tongue, col)
        shade = (1 - 0.45 * np.clip(ax, 0, 1) ** 2)[..., None]
        gaps = 0.9 + 0.1 * np.clip(np.abs(np.sin(np.pi * lx / 0.11)) * 3, 0, 1)
        tooth = np.array([236.0, 231.0, 216.0]) * shade * gaps[..., None]
        # Incisal edges: the upper just below the rest mouth line, the lower riding on the jaw
        # a little above the lower lip, which hides most of them.
        upper_teeth = (rel < 0.022 + 0.008 * (1 - ax)) & (ax < 0.85)
        lt = 0.75 * jaw_drop + 0.03
        lower_teeth = (rel > lt) & (rel < lt + 0.06) & (ax < 0.7)
        col = np.where(lower_teeth[..., None], tooth * 0.9, col)
        col = np.where(upper_teeth[..., None], tooth, col)
        # The lips shade the top of the opening.
        col = (
            col
            * (1 - 0.35 * np.exp(-np.maximum(ly - rig.to_local(pts[13] - rig.pad)[1], 0) / 0.015))[
                ..., None
            ]
        )
        region = self._canvas[y0:y1, x0:x1]
        a = alpha[..., None]
        region[...] = np.clip(region * (1 - a) + col * a + 0.5, 0, 255).astype(np.uint8)

    # -- the frame ---------------------------------------------------------------------------
    def render(
        self,
        controls: np.ndarray,
        textures: np.ndarray,
        camera: np.ndarray,
        *,
        gain: float,
        index: int,
        jaw_drop: float | None = None,
        overlay: Callable[[np.ndarray], None] | None = None,
        posture: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Render one frame.

        Parameters
        ----------
        controls : (K,) ndarray
            Shape controls in :data:`~espace_live.synth.rig.CONTROLS` order.
        textures : (L,) ndarray
            Texture weights in :data:`TEXTURES` order.
        camera : (2, 3) ndarray
            Similarity from photo pixels to output pixels.
        gain : float
            Brightness gain.
        index : int
            Frame index (picks the noise realisation).
        jaw_drop : float, optional
            Lower-teeth drop in IOD (default from the controls).
        overlay : callable, optional
            ``overlay(frame)`` edits the frame in place before gain and noise (scenarios).
        posture : (4,) ndarray, optional
            The head's posture change (:func:`~espace_live.synth.rig.pose_head`).

        Returns
        -------
        frame : (H, W, 3) uint8 ndarray
            A view of an internal buffer, valid until the next call.
        landmarks : (468, 2) float32 ndarray
            Output pixels, x, y.
        """
        rig = self.rig
        pad = rig.pad
        shape = deform(rig, controls)
        if posture is not None:
            pose_head(rig, shape, posture)
        np.add(shape, np.float32(pad), out=self._dst)
        self._texture(textures)
        x0, y0, x1, y1 = self._box
        self._canvas[y0:y1, x0:x1] = self._src[y0:y1, x0:x1]
        warp_piecewise_affine(
            self._src, self._src_points, self._dst, rig.triangles, out=self._canvas, bbox=self._box
        )
        if jaw_drop is None:
            c = np.asarray(controls)
            jaw_drop = float(c[0] - c[1]) * JAW_DROP
        self._mouth_interior(self._dst, jaw_drop)
        cam = np.asarray(camera, np.float64)
        m = cam.copy()
        m[:, 2] = cam[:, 2] - cam[:, :2] @ np.array([pad, pad], np.float64)
        w, h = self.size
        cv2.warpAffine(
            self._canvas,
            m,
            (w, h),
            dst=self._frame,
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        if overlay is not None:
            overlay(self._frame)
        k = (index * 2654435761 + self._seed * 40503) & 0xFFFFFFFF
        _gain_noise(
            self._frame,
            np.int32(round(gain * 256)),
            self._noise[k % _NOISE_BANK],
            (k >> 8) % _NOISE_MARGIN,
            (k >> 16) % _NOISE_MARGIN,
        )
        if self._grey:  # a grey camera: the lip tint and mouth interior are drawn in colour
            grey = cv2.cvtColor(self._frame, cv2.COLOR_RGB2GRAY)
            cv2.cvtColor(grey, cv2.COLOR_GRAY2RGB, dst=self._frame)
        lm = shape[:468].astype(np.float64) @ cam[:, :2].T + cam[:, 2]
        return self._frame, lm.astype(np.float32)
