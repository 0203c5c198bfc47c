"""Detail-preserving synthesis of a restyled face (DESIGN §1, issue "Live restyle").

The restyled face is the *input* face warped to the restyled shape, plus the texture change the
model predicts (Δg), never a PCA reconstruction: identity detail, skin texture and noise survive.

The warp runs over an extended mesh: the appearance mesh plus a ring of anchor points around the
face that do not move. Inside the ring the input is warped piecewise-affinely, so a jaw that
closes pulls the skin below it up instead of leaving the old chin visible; at the ring the warp
is the identity, so the feathered composite has no seam. The soft mask is defined once in the
reference frame and warped with the face each frame. Where the restyled mouth opens wider than
the input's, the input's mouth interior is stretched to the new opening and moved, in proportion
to how much it was stretched, towards the person's own interior of a mouth of that shape in the
target style (a bank from the training takes, :mod:`espace_live.learn.mouth`), or towards a dark
cavity colour for a model without one.

All of it runs as one pass over the destination mesh (:func:`~espace_live.face.warp.warp_blend`):
each pixel reads the input once, the reference frame once (Δg and the soft mask share it) and
is written once. On the pipeline benchmark's 1280×720 clip (77k face pixels) the pixel work
fell from ≈ 3.7 ms a frame as four passes (warp, texture render, mask warp, composite;
profiled) to 1.8 ms (``bench warp`` compares the two at 640×480).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from espace_live.face import mesh
from espace_live.face.warp import (
    TextureSampler,
    build_sampler,
    convex_row_spans,
    mesh_bbox,
    reference_soft_mask,
    scatter_texture,
    warp_blend,
)
from espace_live.learn.mouth import MouthBank, MouthPicker

#: Ring anchors: this many points around the face, at this fraction of the face size outside.
RING_POINTS = 24
RING_MARGIN = 0.06
#: Nothing changes farther than the ring's own margin plus this many pixels from the hull of the
#: input face's points, whatever the restyled shape: a predicted chin that overshoots folds the
#: mesh past the ring, and the background must stay the input's (DESIGN §3.5: 25 px).
CLIP_PX = 5.0
FEATHER = 0.06  # of the face size, in the reference frame
#: A model that carries posture moves the whole head: the ring then moves with the face and a
#: second, fixed ring this far outside it (a share of the face size) takes the displacement
#: back to zero across the hair, ears and neck, so the background beyond it stays the input's.
HEAD_MARGIN = 0.35
HEAD_RING_POINTS = 32
#: What a mouth opened wider than the input's is darkened towards (RGB).
CAVITY_RGB = (40.0, 18.0, 20.0)
#: How far the stretched interior moves towards the cavity colour per unit of stretch
#: (1 − input opening / new opening).
DARKEN = 0.75
#: The same towards the person's own interior (:mod:`espace_live.learn.mouth`), capped at 1:
#: a real interior replaces the stretched line fully once the mouth opens half again as wide.
INTERIOR_GAIN = 3.0


@dataclass(frozen=True, eq=False)
class SynthesisMesh:
    """The extended mesh of the synthesis warp, in the appearance model's reference frame.

    Attributes
    ----------
    ref_points : (n + R, 2) float32 ndarray
        The mean shape (n points, SUBSET order) followed by R ring anchors, x, y.
    triangles : (M, 3) int32 ndarray
        Over the extended points; the mouth interior is covered (so it can be stretched).
    mouth_triangles : (Mm, 3) int32 ndarray
        The triangles inside the inner lip contour.
    mask_sampler : TextureSampler
        Raster of the extended mesh in its own reference image (for the soft mask).
    soft_mask : (h, w) float32 ndarray
        1 over the face, feathered to 0 at the ring.
    n_face : int
        n, the number of appearance-mesh points.
    n_moving : int
        Points that move with the head (the face and, with a head ring, the first ring).
    margin : float
        How far outside the face (a share of its size) the mesh reaches.
    origin : (2,) int ndarray
        Pixel (0, 0) of the mask sampler's frame in the appearance reference frame, x, y: the
        two frames share their pixel grid.
    """

    ref_points: np.ndarray
    triangles: np.ndarray
    mouth_triangles: np.ndarray
    mask_sampler: TextureSampler
    soft_mask: np.ndarray
    n_face: int
    origin: np.ndarray
    n_moving: int = 0
    margin: float = RING_MARGIN


def _ring(centre: np.ndarray, oval: np.ndarray, count: int, offset: float) -> np.ndarray:
    """``count`` points following the face oval outwards by ``offset`` reference pixels."""
    angles = np.linspace(0, 2 * np.pi, count, endpoint=False)
    radial = oval - centre
    theta = np.arctan2(radial[:, 1], radial[:, 0])
    radius = np.hypot(radial[:, 0], radial[:, 1])
    order = np.argsort(theta)
    r_at = np.interp(angles, theta[order], radius[order], period=2 * np.pi)
    return centre + np.stack([np.cos(angles), np.sin(angles)], axis=1) * (r_at + offset)[:, None]


def build_synthesis_mesh(ref_shape: np.ndarray, *, head: bool = False) -> SynthesisMesh:
    """Build the extended mesh around a reference-frame mean shape.

    Parameters
    ----------
    ref_shape : (n, 2) ndarray
        The appearance model's mean shape, x, y, in SUBSET order.
    head : bool
        Add the fixed head ring (:data:`HEAD_MARGIN`) so the face and the first ring can move
        as a whole head.
    """
    ref = np.asarray(ref_shape, np.float64)
    n = len(ref)
    oval = ref[mesh.REGION_POSITIONS["face_oval"]]
    centre = oval.mean(axis=0)
    size = float(np.ptp(oval, axis=0).max())
    # The ring follows the face oval outwards, so it stays close to the face everywhere.
    ring = _ring(centre, oval, RING_POINTS, RING_MARGIN * size)
    rings = [ring]
    margin = RING_MARGIN
    if head:
        margin = RING_MARGIN + HEAD_MARGIN
        rings.append(_ring(centre, oval, HEAD_RING_POINTS, margin * size))
    pts = np.vstack([ref, *rings])
    from scipy.spatial import Delaunay  # only when building (espace_live.prepared keeps it)

    tri = Delaunay(pts).simplices.astype(np.int32)
    inner = mesh.REGION_POSITIONS["inner_lips"]
    inner_set = set(inner.tolist())
    is_mouth = np.array([all(int(v) in inner_set for v in t) for t in tri])
    # Delaunay over the whole set may bridge the lips differently from the appearance mesh; what
    # matters here is only that the extended mesh covers the face once, mouth included.
    mouth = tri[is_mouth]
    # A whole-pixel shift keeps the appearance texels on this frame's grid (Δg is laid out here).
    shift = np.floor(pts.min(axis=0)) - 2.0
    local = (pts - shift).astype(np.float32)
    w, h = (np.ceil(local.max(axis=0)) + 3).astype(int)
    sampler = build_sampler(local, tri, size=(int(w), int(h)))
    soft = reference_soft_mask(sampler, feather_px=FEATHER * size)
    return SynthesisMesh(
        ref_points=pts.astype(np.float32),
        triangles=tri,
        mouth_triangles=mouth,
        mask_sampler=sampler,
        soft_mask=soft,
        n_face=n,
        origin=shift.astype(np.int64),
        n_moving=n + (RING_POINTS if head else 0),
        margin=margin,
    )


class Synthesizer:
    """Renders restyled faces into frames; holds the per-frame buffers (one per stream).

    Parameters
    ----------
    synthesis_mesh : SynthesisMesh
    texture_sampler : TextureSampler
        The appearance model's sampler (Δg lives in its reference frame).
    frame_shape : (H, W, 3)
    mouth : MouthBank, optional
        The person's mouth interiors (the model's, :attr:`~espace_live.model.Model.mouth_bank`).
    """

    def __init__(self, synthesis_mesh: SynthesisMesh, texture_sampler: TextureSampler,
                 frame_shape: tuple[int, int, int], *, mouth: MouthBank | None = None) -> None:
        self.mesh = synthesis_mesh
        #: Picks the person's own mouth interior where the mouth opens wider (None: darken).
        self.mouth = MouthPicker(mouth) if mouth is not None and len(mouth) else None
        self._interior: np.ndarray | None = None
        self.sampler = texture_sampler
        h, w = frame_shape[:2]
        rw, rh = synthesis_mesh.mask_sampler.size
        # The extended mesh's reference frame carries Δg (channels 0–2, laid out each frame) and
        # the soft mask (channel 3, fixed), so one bilinear read gives both.
        self._ref = np.zeros((rh, rw, 4), np.float32)
        self._ref[:, :, 3] = synthesis_mesh.soft_mask
        self._texel = _texel_index(texture_sampler, synthesis_mesh.origin, (rh, rw))
        self._has_delta = False
        self._cavity = np.zeros((h, w), np.uint8)
        self._spans = np.zeros((h, 2), np.int32)
        self._dst = np.zeros((len(synthesis_mesh.ref_points), 2), np.float32)
        self._src = np.zeros_like(self._dst)
        self._scratch: np.ndarray | None = None  # the box's input, when written in place
        self.shape = (h, w, 3)
        #: Seconds the last :meth:`render` spent in its one pass over the pixels (warp, Δg,
        #: soft mask and feathered blend together); the rest of it is per-frame set-up.
        self.last_composite_s = 0.0

    def extended_points(self, face_points: np.ndarray, pose: np.ndarray,
                        out: np.ndarray, head: np.ndarray | None = None) -> np.ndarray:
        """Face points followed by the ring anchors mapped to the image by ``pose``; ``head``
        (a (2, 3) image similarity) moves the rings that move with the head."""
        n = self.mesh.n_face
        out[:n] = face_points
        ring = self.mesh.ref_points[n:]
        out[n:] = ring @ pose[:, :2].T.astype(np.float32) + pose[:, 2].astype(np.float32)
        if head is not None and self.mesh.n_moving > n:
            moving = out[n : self.mesh.n_moving]
            moving[...] = moving @ head[:, :2].T.astype(np.float32) + head[:, 2].astype(
                np.float32)
        return out

    def render(
        self,
        image: np.ndarray,
        src_points: np.ndarray,
        dst_points: np.ndarray,
        pose: np.ndarray,
        delta_texture: np.ndarray | None,
        *,
        opacity: float = 1.0,
        out: np.ndarray | None = None,
        head: np.ndarray | None = None,
        target: np.ndarray | None = None,
    ) -> tuple[np.ndarray, tuple[int, int, int, int]]:
        """Warp the input face from ``src_points`` to ``dst_points``, add Δg, composite.

        Parameters
        ----------
        image : (H, W, 3) uint8 ndarray
            The input frame (not modified, unless it is also ``out``).
        src_points, dst_points : (n, 2) ndarray
            The fitted and the restyled face points, x, y image pixels.
        pose : (2, 3) ndarray
            The similarity reference frame → image (places the ring).
        delta_texture : (P, 3) ndarray or None
            The texture change in the appearance reference frame.
        opacity : float
            Scales the soft mask (the fade-in after a re-acquired track).
        out : (H, W, 3) uint8 ndarray, optional
            Receives the result (default: a copy of ``image``); ``image`` itself writes the
            face into the input frame, copying only the face's box.
        head : (2, 3) ndarray, optional
            An image similarity that moves the head: ``dst_points`` already carry it; with a
            head ring (:func:`build_synthesis_mesh`) the first ring follows it too.
        target : (S,) ndarray, optional
            The output's style weights: with a mouth bank, which style's interior to show.

        Returns
        -------
        out : (H, W, 3) uint8 ndarray
        bbox : (x0, y0, x1, y1)
            The only region that may differ from ``image``.
        """
        src = self.extended_points(np.asarray(src_points, np.float32), pose, self._src)
        dst = self.extended_points(np.asarray(dst_points, np.float32), pose, self._dst, head)
        box = mesh_bbox(np.vstack([src, dst]), shape=image.shape, margin=2)
        if out is None:
            out = image.copy()
        elif out is image:
            # Written in place: the warp reads a copy of the box alone (every source position
            # of the mesh, and its bilinear neighbours, lies inside it), not of the frame.
            if self._scratch is None:
                self._scratch = np.empty_like(image)
            x0, y0, x1, y1 = box
            self._scratch[y0:y1, x0:x1] = image[y0:y1, x0:x1]
            image = self._scratch
        else:
            np.copyto(out, image)
        spans = self._clip_spans(src[: self.mesh.n_face], box)
        stretch = self._mouth_cavity(src, dst, box)
        darken = DARKEN * stretch
        interior = None
        if stretch > 0 and self.mouth is not None and target is not None:
            # The person's own mouth interior, shaped like the new mouth, under the lips.
            if self._interior is None:
                self._interior = np.zeros_like(out)
            n = self.mesh.n_face
            self.mouth.render(self.mouth.pick(dst[:n], target), dst[:n], self._interior, box)
            interior = self._interior
            darken = min(1.0, INTERIOR_GAIN * stretch)
        if delta_texture is not None:
            scatter_texture(delta_texture, self._texel, out=self._ref)
            self._has_delta = True
        elif self._has_delta:
            self._ref[:, :, :3] = 0.0
            self._has_delta = False
        t0 = time.perf_counter()
        warp_blend(image, src, dst, self.mesh.mask_sampler, self._ref, out=out, bbox=box,
                   spans=spans, opacity=max(float(opacity), 0.0),
                   cavity=self._cavity if darken > 0 else None, cavity_strength=darken,
                   cavity_rgb=CAVITY_RGB, cavity_image=interior)
        self.last_composite_s = time.perf_counter() - t0
        return out, box

    def _clip_spans(self, face: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
        """Per row of ``box``, the columns within the mesh's margin + :data:`CLIP_PX` of the
        input face's hull: nothing beyond them may change.

        The hull's vertices move outwards from its centre by that distance: every point of the
        grown polygon is within it of the hull (distance to a convex set is convex).
        """
        hull = cv2.convexHull(face).reshape(-1, 2)
        radial = hull - hull.mean(axis=0)
        length = np.maximum(np.hypot(radial[:, 0], radial[:, 1]), 1e-3)[:, None]
        size = float(np.ptp(hull, axis=0).max())
        grown = hull + radial / length * np.float32(self.mesh.margin * size + CLIP_PX)
        y0, y1 = box[1], box[3]
        return convex_row_spans(grown, y0=y0, y1=y1, out=self._spans[: y1 - y0])

    def _mouth_cavity(self, src: np.ndarray, dst: np.ndarray, box: tuple[int, ...]) -> float:
        """Where the new mouth opens wider than the input's, mark the stretched interior in the
        cavity buffer; return the stretch, ``1 − input opening / new opening`` (0: none)."""
        up, lo = mesh.REGION_POSITIONS["inner_lips"][[5, 15]]  # points 13 and 14
        before = float(np.hypot(*(src[lo] - src[up])))
        after = float(np.hypot(*(dst[lo] - dst[up])))
        if after <= before + 1.0 or len(self.mesh.mouth_triangles) == 0:
            return 0.0
        stretch = 1.0 - before / after  # 0: unchanged … 1: opened from shut
        inner = dst[mesh.REGION_POSITIONS["inner_lips"]]
        x0, y0, x1, y1 = box
        region = self._cavity[y0:y1, x0:x1]
        region.fill(0)
        poly = np.round((inner - (x0, y0)) * 16).astype(np.int32)
        cv2.fillPoly(region, [poly], 1, cv2.LINE_AA, 4)
        return stretch


def _texel_index(sampler: TextureSampler, origin: np.ndarray,
                 shape: tuple[int, int]) -> np.ndarray:
    """For each pixel of the extended mesh's reference frame, the appearance texel there (−1:
    none); ``origin`` is that frame's pixel (0, 0) in the appearance frame."""
    w, h = sampler.size
    index = np.full((h, w), -1, np.int32)
    index[sampler.rows, sampler.cols] = np.arange(sampler.n_pixels, dtype=np.int32)
    rows = np.arange(shape[0])[:, None] + int(origin[1])
    cols = np.arange(shape[1])[None, :] + int(origin[0])
    valid = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    out = np.where(valid, index[np.clip(rows, 0, h - 1), np.clip(cols, 0, w - 1)], -1)
    return np.ascontiguousarray(out, np.int32)
