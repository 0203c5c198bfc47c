"""Piecewise-affine warps, texture sampling in a reference frame, soft masks and compositing.

The pixel machinery shared by the appearance model (texture sampled in the mean shape), the
synthetic actor (a photo warped by a rig) and the live restyler (the input face warped to a
restyled shape, a texture change added, then composited).

Conventions
-----------
- Points are ``(N, 2)`` float32 x, y: x = column, y = row, pixel centres at integer coordinates.
- Triangles are ``(M, 3)`` int32 indices into the points, of either orientation.
- A pixel belongs to a triangle when its centre is inside it; centres exactly on an edge go to one
  side only, by a top-left rule evaluated on edge functions that adjacent triangles compute
  bit-for-bit negated, so a mesh covers every pixel at most once and leaves no cracks.
- Images are ``(H, W, C)`` uint8 or float32; sampling is bilinear, clamped at the borders.
  Writes into uint8 round half up and clip to 0..255.
- A ``bbox`` is ``(x0, y0, x1, y1)`` integer pixel bounds, half-open (``x0 <= x < x1``).

Each numba kernel sits behind a plain function that checks shapes and types. The per-frame
functions take preallocated outputs; the only allocations left are scratch no larger than the
reference frame (per-triangle affines; in :func:`render_texture` the texture laid out densely).
Timings: ``espace-live bench warp``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from espace_live.errors import InputError
from espace_live.face._warp_kernels import (
    _composite_kernel,
    _convex_spans,
    _densify,
    _raster_reference,
    _sample_kernel,
    _scatter_texture,
    _warp_blend_kernel,
    _warp_kernel,
)

__all__ = [
    "BBox",
    "TextureSampler",
    "build_sampler",
    "composite",
    "convex_row_spans",
    "feather_mask",
    "fit_reference_frame",
    "mesh_bbox",
    "reference_soft_mask",
    "render_texture",
    "sample_texture",
    "scatter_texture",
    "soft_mask_texture",
    "texture_to_image",
    "warp_blend",
    "warp_piecewise_affine",
    "warp_soft_mask",
]

BBox = tuple[int, int, int, int]

# --------------------------------------------------------------------------------------------
# Reference frame
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class TextureSampler:
    """The reference-frame raster of a mesh: which triangle covers each texture pixel, and where.

    Attributes
    ----------
    ref_points : (N, 2) float32 ndarray
        The mesh in the reference frame (the mean shape), x, y pixels.
    triangles : (M, 3) int32 ndarray
    size : (int, int)
        Reference frame ``(w, h)``.
    mask : (h, w) bool ndarray
        The texture pixels (inside the mesh, and inside the mask given to :func:`build_sampler`).
    rows, cols : (P,) int32 ndarray
        Row (y) and column (x) of each texture pixel, in row-major order.
    tri_index : (P,) int32 ndarray
        The triangle covering each texture pixel.
    bary : (P, 3) float32 ndarray
        Its barycentric weights on the triangle's three corners.
    tri_inv : (M, 3, 3) float64 ndarray
        Per triangle, the barycentric weights as affine functions of the reference pixel:
        ``bary[k] = tri_inv[t, k] @ (x, y, 1)`` (zero for a degenerate triangle).
    fill : (h, w) int32 ndarray
        For every reference pixel, the texture pixel nearest to it (itself when inside): lets
        bilinear reads at the mesh border stay on texture values.
    """

    ref_points: np.ndarray
    triangles: np.ndarray
    size: tuple[int, int]
    mask: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    tri_index: np.ndarray
    bary: np.ndarray
    tri_inv: np.ndarray
    fill: np.ndarray

    @property
    def n_pixels(self) -> int:
        """P, the number of texture pixels."""
        return int(self.rows.shape[0])


def _check_points(points: np.ndarray, name: str, n: int | None = None) -> np.ndarray:
    arr = np.ascontiguousarray(points, dtype=np.float32)
    if arr.ndim != 2 or arr.shape[1] != 2 or (n is not None and arr.shape[0] != n):
        want = f"({n}, 2)" if n is not None else "(N, 2)"
        raise InputError(f"{name} must be a {want} array of x, y points, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} holds non-finite coordinates")
    return arr


def _check_triangles(triangles: np.ndarray, n_points: int) -> np.ndarray:
    tris = np.ascontiguousarray(triangles, dtype=np.int32)
    if tris.ndim != 2 or tris.shape[1] != 3:
        raise InputError(f"triangles must be an (M, 3) index array, got shape {tris.shape}")
    if tris.size and (int(tris.min()) < 0 or int(tris.max()) >= n_points):
        raise InputError(f"triangle indices must lie in 0..{n_points - 1}")
    return tris


def _check_image(image: np.ndarray, name: str) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.ndim != 3:
        raise InputError(f"{name} must be an (H, W, C) ndarray")
    if image.dtype not in (np.uint8, np.float32):
        raise InputError(f"{name} must be uint8 or float32, got {image.dtype}")
    if image.shape[0] < 2 or image.shape[1] < 2:
        raise InputError(f"{name} must be at least 2×2 pixels, got {image.shape[:2]}")
    return image


def _clip_bbox(bbox: BBox | None, shape: tuple[int, ...]) -> BBox:
    h, w = int(shape[0]), int(shape[1])
    if bbox is None:
        return 0, 0, w, h
    x0, y0, x1, y1 = (int(v) for v in bbox)
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, w), min(y1, h)
    return x0, y0, max(x1, x0), max(y1, y0)


def mesh_bbox(points: np.ndarray, *, shape: tuple[int, ...], margin: int = 1) -> BBox:
    """The integer box ``(x0, y0, x1, y1)`` (half-open) around x, y points, grown and clipped.

    Parameters
    ----------
    points : (N, 2) ndarray of x, y
    shape : tuple
        The image shape ``(H, W, ...)`` to clip to.
    margin : int
        Pixels added on every side.
    """
    pts = np.asarray(points, dtype=np.float64)
    lo = np.floor(pts.min(axis=0)) - margin
    hi = np.ceil(pts.max(axis=0)) + margin + 1
    return _clip_bbox((int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])), shape)


def fit_reference_frame(
    shape_points: np.ndarray, *, size_px: int = 200, margin_px: float = 2.0
) -> tuple[np.ndarray, tuple[int, int]]:
    """Scale and shift a (mean) shape into a reference frame whose longer side is ``size_px``.

    Parameters
    ----------
    shape_points : (N, 2) ndarray of x, y
    size_px : int
        The longer side of the frame, in pixels.
    margin_px : float
        Empty border kept around the shape.

    Returns
    -------
    ref_points : (N, 2) float32 ndarray
        The shape in the frame (uniform scale, no rotation).
    size : (w, h)
    """
    pts = _check_points(shape_points, "shape_points").astype(np.float64)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    extent = float((hi - lo).max())
    if extent <= 0 or size_px <= 2 * margin_px + 1:
        raise InputError("the shape is degenerate or the frame too small for its margin")
    scale = (size_px - 1 - 2 * margin_px) / extent
    ref = (pts - lo) * scale + margin_px
    w, h = (int(np.ceil(v + margin_px)) + 1 for v in ref.max(axis=0))
    return ref.astype(np.float32), (w, h)


def build_sampler(
    ref_points: np.ndarray,
    triangles: np.ndarray,
    *,
    size: tuple[int, int] | None = None,
    mask: np.ndarray | None = None,
) -> TextureSampler:
    """Rasterise the reference mesh once: each texture pixel's triangle and barycentric weights.

    Parameters
    ----------
    ref_points : (N, 2) ndarray
        The mesh in the reference frame (mean shape), x, y pixels.
    triangles : (M, 3) int ndarray
    size : (w, h), optional
        The reference frame size; required unless ``mask`` is given.
    mask : (h, w) bool ndarray, optional
        Restricts the texture to these pixels (intersected with the mesh); its shape sets the size.

    Returns
    -------
    TextureSampler
    """
    pts = _check_points(ref_points, "ref_points").copy()
    tris = _check_triangles(triangles, len(pts)).copy()
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.ndim != 2:
            raise InputError(f"mask must be an (h, w) array, got shape {mask.shape}")
        h, w = mask.shape
        if size is not None and tuple(size) != (w, h):
            raise InputError(f"size {tuple(size)} disagrees with the mask's (w, h) = {(w, h)}")
    elif size is not None:
        w, h = int(size[0]), int(size[1])
    else:
        raise InputError("build_sampler needs size=(w, h) or a mask")
    if w < 2 or h < 2:
        raise InputError(f"the reference frame must be at least 2×2 pixels, got {(w, h)}")
    tri_map = np.full((h, w), -1, dtype=np.int32)
    bary_map = np.zeros((h, w, 3), dtype=np.float32)
    tri_inv = np.zeros((len(tris), 3, 3))
    _raster_reference(pts, tris, tri_map, bary_map, tri_inv)
    inside = tri_map >= 0
    if mask is not None:
        inside &= mask
    if not inside.any():
        raise InputError("the reference mesh covers no pixel of the reference frame")
    rows, cols = np.nonzero(inside)
    index = np.full((h, w), -1, dtype=np.int32)
    index[rows, cols] = np.arange(len(rows), dtype=np.int32)
    from scipy import ndimage  # only when building (espace_live.prepared keeps the result)

    _, (ir, ic) = ndimage.distance_transform_edt(~inside, return_indices=True)
    fill = np.ascontiguousarray(index[ir, ic], dtype=np.int32)
    # (Arrays stay writeable: numba compiles read-only arrays as a separate type.)
    return TextureSampler(
        ref_points=pts,
        triangles=tris,
        size=(w, h),
        mask=inside,
        rows=rows.astype(np.int32),
        cols=cols.astype(np.int32),
        tri_index=np.ascontiguousarray(tri_map[rows, cols]),
        bary=np.ascontiguousarray(bary_map[rows, cols]),
        tri_inv=tri_inv,
        fill=fill,
    )


def sample_texture(
    sampler: TextureSampler,
    image: np.ndarray,
    points: np.ndarray,
    *,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Sample an image at the texture pixels mapped through the mesh at ``points``.

    The piecewise-affine warp takes each reference triangle onto the same triangle of
    ``points``; each texture pixel reads the image there (bilinear, clamped at the borders).

    Parameters
    ----------
    sampler : TextureSampler
    image : (H, W, C) uint8 or float32 ndarray
    points : (N, 2) ndarray
        The mesh in the image, x, y pixels.
    out : (P, C) float32 ndarray, optional
        Filled in place and returned.

    Returns
    -------
    (P, C) float32 ndarray
        Intensities in the image's units (0..255 for uint8), texture pixels in row-major order.
    """
    img = _check_image(image, "image")
    pts = _check_points(points, "points", len(sampler.ref_points))
    shape = (sampler.n_pixels, img.shape[2])
    if out is None:
        out = np.empty(shape, dtype=np.float32)
    elif out.shape != shape or out.dtype != np.float32:
        raise InputError(f"out must be a {shape} float32 array, got {out.shape} {out.dtype}")
    _sample_kernel(
        img,
        pts,
        sampler.triangles,
        sampler.tri_inv,
        sampler.tri_index,
        sampler.rows,
        sampler.cols,
        out,
    )
    return out


def texture_to_image(sampler: TextureSampler, tex: np.ndarray, *, fill: float = 0.0) -> np.ndarray:
    """Lay a texture vector out in the reference frame (for looking at it).

    Parameters
    ----------
    sampler : TextureSampler
    tex : (P, C) or (P,) ndarray
    fill : float
        Value of pixels outside the texture.

    Returns
    -------
    (h, w, C) or (h, w) float32 ndarray
    """
    tex = np.asarray(tex)
    if tex.shape[0] != sampler.n_pixels:
        raise InputError(f"tex has {tex.shape[0]} pixels, the sampler {sampler.n_pixels}")
    w, h = sampler.size
    img = np.full((h, w, *tex.shape[1:]), fill, dtype=np.float32)
    img[sampler.rows, sampler.cols] = tex
    return img


# --------------------------------------------------------------------------------------------
# Frame rendering
# --------------------------------------------------------------------------------------------

_NO_ALPHA = np.zeros((1, 1), dtype=np.float32)


def _check_out(out: np.ndarray, name: str, channels: int) -> np.ndarray:
    if not isinstance(out, np.ndarray) or out.ndim != 3 or out.shape[2] != channels:
        raise InputError(f"{name} must be an (H, W, {channels}) ndarray")
    if out.dtype not in (np.uint8, np.float32):
        raise InputError(f"{name} must be uint8 or float32, got {out.dtype}")
    return out


def _check_alpha(alpha_out: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray:
    if alpha_out is None:
        return _NO_ALPHA
    if alpha_out.shape != tuple(shape[:2]) or alpha_out.dtype != np.float32:
        raise InputError(f"alpha_out must be an {tuple(shape[:2])} float32 array")
    return alpha_out


def warp_piecewise_affine(
    src_image: np.ndarray,
    src_points: np.ndarray,
    dst_points: np.ndarray,
    triangles: np.ndarray,
    *,
    out: np.ndarray | None = None,
    alpha_out: np.ndarray | None = None,
    bbox: BBox | None = None,
) -> np.ndarray:
    """Render each triangle of ``src_image`` at ``src_points`` into its place at ``dst_points``.

    Every destination pixel whose centre is inside a destination triangle reads the source
    through that triangle's affine map (backward mapping, bilinear, clamped). Pixels outside
    the destination mesh, or outside ``bbox``, are not written.

    Parameters
    ----------
    src_image : (H, W, C) uint8 or float32 ndarray
    src_points, dst_points : (N, 2) ndarray
        The mesh in the source and in the destination, x, y pixels.
    triangles : (M, 3) int ndarray
    out : (H2, W2, C) uint8 or float32 ndarray, optional
        The destination, written in place; by default a zeroed array like ``src_image``.
        Must not be ``src_image`` itself.
    alpha_out : (H2, W2) float32 ndarray, optional
        Set to 1.0 at every pixel written (others untouched).
    bbox : (x0, y0, x1, y1), optional
        Restrict the work to this destination box.

    Returns
    -------
    ndarray
        ``out``.
    """
    src = _check_image(src_image, "src_image")
    sp = _check_points(src_points, "src_points")
    dp = _check_points(dst_points, "dst_points", len(sp))
    tris = _check_triangles(triangles, len(sp))
    if out is None:
        out = np.zeros_like(src)
    _check_out(out, "out", src.shape[2])
    if np.shares_memory(out, src):
        raise InputError("out must not share memory with src_image")
    alpha = _check_alpha(alpha_out, out.shape)
    x0, y0, x1, y1 = _clip_bbox(bbox, out.shape)
    to_u8 = out.dtype == np.uint8
    _warp_kernel(
        src,
        sp,
        dp,
        tris,
        out,
        alpha,
        alpha_out is not None,
        x0,
        y0,
        x1,
        y1,
        to_u8 and src.dtype == np.uint8,
        to_u8,
        False,
    )
    return out


def render_texture(
    sampler: TextureSampler,
    tex: np.ndarray,
    dst_points: np.ndarray,
    triangles: np.ndarray | None = None,
    *,
    out: np.ndarray,
    mode: Literal["replace", "add"] = "replace",
    alpha_out: np.ndarray | None = None,
    bbox: BBox | None = None,
) -> np.ndarray:
    """Render a reference-frame texture into an image at the shape ``dst_points``.

    The inverse of :func:`sample_texture`: each destination pixel inside the destination mesh
    reads the texture (bilinear in the reference frame) through its triangle's affine map.
    With ``mode="add"`` the texture is added to ``out`` (a texture change Δg on a warped face).

    Parameters
    ----------
    sampler : TextureSampler
    tex : (P, C) or (P,) ndarray
        Texture in image units; converted to float32 (no copy if it is float32 already).
    dst_points : (N, 2) ndarray
        The mesh in the destination, x, y pixels.
    triangles : (M, 3) int ndarray, optional
        A subset of the sampler's triangles (default all of them).
    out : (H, W, C) or, for a (P,) texture, (H, W) uint8 or float32 ndarray
        Written in place, only inside the destination mesh and ``bbox``.
    mode : {"replace", "add"}
    alpha_out : (H, W) float32 ndarray, optional
        Set to 1.0 at every pixel written.
    bbox : (x0, y0, x1, y1), optional

    Returns
    -------
    ndarray
        ``out``.
    """
    if mode not in ("replace", "add"):
        raise InputError(f"mode must be 'replace' or 'add', got {mode!r}")
    t = np.ascontiguousarray(tex, dtype=np.float32)
    if t.shape[0] != sampler.n_pixels or t.ndim not in (1, 2):
        raise InputError(f"tex must be ({sampler.n_pixels}, C) or ({sampler.n_pixels},)")
    t2 = t.reshape(t.shape[0], -1)
    out3 = out[:, :, None] if (t.ndim == 1 and out.ndim == 2) else out
    _check_out(out3, "out", t2.shape[1])
    dp = _check_points(dst_points, "dst_points", len(sampler.ref_points))
    tris = sampler.triangles if triangles is None else _check_triangles(triangles, len(dp))
    alpha = _check_alpha(alpha_out, out3.shape)
    x0, y0, x1, y1 = _clip_bbox(bbox, out3.shape)
    w, h = sampler.size
    # Laid out densely first (cheap: the reference frame is small) so the raster reads it
    # like any image, and bilinear reads past the mesh border see the nearest texel.
    dense = np.empty((h, w, t2.shape[1]), dtype=np.float32)
    _densify(t2, sampler.fill, dense)
    _warp_kernel(
        dense,
        sampler.ref_points,
        dp,
        tris,
        out3,
        alpha,
        alpha_out is not None,
        x0,
        y0,
        x1,
        y1,
        False,
        out3.dtype == np.uint8,
        mode == "add",
    )
    return out


# --------------------------------------------------------------------------------------------
# Masks and compositing
# --------------------------------------------------------------------------------------------


def _ramp(dist: np.ndarray, feather_px: float) -> np.ndarray:
    """Smoothstep of the distance inside a region: 0 outside, 1 from ``feather_px`` inwards."""
    if feather_px <= 0:
        return (dist > 0).astype(np.float32)
    # An inside pixel next to the border has distance 1; the region's edge lies half a pixel out.
    t = np.clip((dist - 0.5) / float(feather_px), 0.0, 1.0)
    return (t * t * (3.0 - 2.0 * t)).astype(np.float32)


def reference_soft_mask(sampler: TextureSampler, *, feather_px: float) -> np.ndarray:
    """A feathered mask of the texture region, defined once in the reference frame.

    Parameters
    ----------
    sampler : TextureSampler
    feather_px : float
        Width of the ramp inside the region's border, in reference pixels (0: a hard mask).

    Returns
    -------
    (h, w) float32 ndarray
        0 outside the texture, rising monotonically (smoothstep of the distance to the border)
        to 1 at ``feather_px`` and beyond.
    """
    from scipy import ndimage

    padded = np.pad(sampler.mask, 1)  # the frame's border counts as outside
    dist = ndimage.distance_transform_edt(padded)[1:-1, 1:-1]
    return _ramp(dist, feather_px)


def soft_mask_texture(sampler: TextureSampler, soft_mask: np.ndarray) -> np.ndarray:
    """The ``(P,)`` float32 texture of a reference-frame mask, ready for :func:`render_texture`."""
    return np.ascontiguousarray(soft_mask[sampler.rows, sampler.cols], dtype=np.float32)


def _grow_bbox(points: np.ndarray, shape: tuple[int, ...], bbox: BBox | None) -> BBox:
    box = mesh_bbox(points, shape=shape, margin=1)
    if bbox is None:
        return box
    b = _clip_bbox(bbox, shape)
    return _clip_bbox(
        (max(box[0], b[0]), max(box[1], b[1]), min(box[2], b[2]), min(box[3], b[3])), shape
    )


def _check_soft_mask(sampler: TextureSampler, soft_mask: np.ndarray) -> np.ndarray:
    w, h = sampler.size
    if soft_mask.shape != (h, w) or soft_mask.dtype != np.float32:
        raise InputError(f"soft_mask must be the ({h}, {w}) float32 reference mask")
    return soft_mask[:, :, None]


def warp_soft_mask(
    sampler: TextureSampler,
    soft_mask: np.ndarray,
    dst_points: np.ndarray,
    *,
    out: np.ndarray,
    bbox: BBox | None = None,
) -> BBox:
    """Warp the reference soft mask onto the face at ``dst_points``.

    ``out`` is zeroed inside the mesh's box (within ``bbox``) and the mask drawn there, inside
    the destination mesh; pixels outside that box are untouched.

    Parameters
    ----------
    sampler : TextureSampler
    soft_mask : (h, w) float32 ndarray
        The reference-frame mask, e.g. from :func:`reference_soft_mask`.
    dst_points : (N, 2) ndarray of x, y
    out : (H, W) float32 ndarray
    bbox : (x0, y0, x1, y1), optional

    Returns
    -------
    (x0, y0, x1, y1)
        The box that was written: pass it on to :func:`composite`.
    """
    if not isinstance(out, np.ndarray) or out.ndim != 2 or out.dtype != np.float32:
        raise InputError("out must be an (H, W) float32 array")
    mask3 = _check_soft_mask(sampler, soft_mask)
    dp = _check_points(dst_points, "dst_points", len(sampler.ref_points))
    box = _grow_bbox(dp, out.shape, bbox)
    out[box[1] : box[3], box[0] : box[2]] = 0.0
    _warp_kernel(
        mask3,
        sampler.ref_points,
        dp,
        sampler.triangles,
        out[:, :, None],
        _NO_ALPHA,
        False,
        *box,
        False,
        False,
        False,
    )
    return box


def feather_mask(
    points: np.ndarray,
    triangles: np.ndarray | None = None,
    *,
    shape: tuple[int, ...],
    feather_px: float,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """A feathered mask of a face region drawn directly in the image.

    Parameters
    ----------
    points : (N, 2) ndarray of x, y
    triangles : (M, 3) int ndarray, optional
        The region is the union of these triangles; by default the convex hull of the points.
    shape : tuple
        Image shape ``(H, W, ...)``.
    feather_px : float
        Width of the ramp inside the region's border (0: a hard mask).
    out : (H, W) float32 ndarray, optional
        Written only inside the points' box (grown by 2 px); by default a zeroed array.

    Returns
    -------
    (H, W) float32 ndarray
        0 outside the region, rising monotonically to 1 at ``feather_px`` inside.
    """
    import cv2

    pts = _check_points(points, "points")
    h, w = int(shape[0]), int(shape[1])
    if out is None:
        out = np.zeros((h, w), dtype=np.float32)
    elif out.shape != (h, w) or out.dtype != np.float32:
        raise InputError(f"out must be an {(h, w)} float32 array")
    x0, y0, x1, y1 = mesh_bbox(pts, shape=(h, w), margin=2)
    if x1 <= x0 or y1 <= y0:
        return out
    # Draw in a crop with a 1-px empty border so the distance sees the region's edge.
    crop = np.zeros((y1 - y0 + 2, x1 - x0 + 2), dtype=np.uint8)
    shift = 4  # sub-pixel vertices for cv2's fill
    fixed = np.round((pts - np.array([x0 - 1, y0 - 1], np.float32)) * (1 << shift)).astype(np.int32)
    if triangles is None:
        cv2.fillConvexPoly(crop, cv2.convexHull(fixed), 1, cv2.LINE_8, shift)
    else:
        tris = _check_triangles(triangles, len(pts))
        for tri in tris:
            cv2.fillConvexPoly(crop, fixed[tri], 1, cv2.LINE_8, shift)
    dist = cv2.distanceTransform(crop, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    out[y0:y1, x0:x1] = _ramp(dist[1:-1, 1:-1], feather_px)
    return out


def composite(
    dst: np.ndarray,
    src: np.ndarray,
    alpha: np.ndarray,
    *,
    bbox: BBox | None = None,
) -> np.ndarray:
    """Blend ``src`` over ``dst`` in place: ``dst = round(dst + alpha·(src − dst))``.

    Parameters
    ----------
    dst : (H, W, C) uint8 ndarray
        Modified in place; pixels with alpha ≤ 0, or outside ``bbox``, stay bit-identical.
    src : (H, W, C) uint8 or float32 ndarray
        float32 values are clipped to 0..255; where alpha is 1 the result is ``round(src)``.
    alpha : (H, W) float32 ndarray
        Coverage in 0..1 (values above 1 count as 1).
    bbox : (x0, y0, x1, y1), optional
        Only this box is read and written.

    Returns
    -------
    ndarray
        ``dst``.
    """
    if not isinstance(dst, np.ndarray) or dst.dtype != np.uint8 or dst.ndim != 3:
        raise InputError("dst must be an (H, W, C) uint8 array")
    if src.shape != dst.shape or src.dtype not in (np.uint8, np.float32):
        raise InputError(f"src must be a {dst.shape} uint8 or float32 array")
    if alpha.shape != dst.shape[:2] or alpha.dtype != np.float32:
        raise InputError(f"alpha must be an {dst.shape[:2]} float32 array")
    x0, y0, x1, y1 = _clip_bbox(bbox, dst.shape)
    _composite_kernel(dst, src, alpha, x0, y0, x1, y1, src.dtype != np.uint8)
    return dst


def convex_row_spans(polygon: np.ndarray, *, y0: int, y1: int,
                     out: np.ndarray | None = None) -> np.ndarray:
    """Per image row, the run of pixel centres inside a convex polygon.

    Parameters
    ----------
    polygon : (K, 2) ndarray
        A convex polygon's vertices in order (either orientation), x, y pixels.
    y0, y1 : int
        The rows, half-open.
    out : (y1 - y0, 2) int32 ndarray, optional

    Returns
    -------
    (y1 - y0, 2) int32 ndarray
        Row ``y0 + i`` is inside for ``out[i, 0] <= x < out[i, 1]`` (an empty row: 0, 0).
    """
    poly = _check_points(polygon, "polygon")
    if len(poly) < 3:
        raise InputError(f"polygon needs at least 3 vertices, got {len(poly)}")
    rows = max(int(y1) - int(y0), 0)
    if out is None:
        out = np.empty((rows, 2), np.int32)
    elif out.shape != (rows, 2) or out.dtype != np.int32:
        raise InputError(f"out must be a ({rows}, 2) int32 array")
    _convex_spans(poly, int(y0), out)
    return out


def warp_blend(
    image: np.ndarray,
    src_points: np.ndarray,
    dst_points: np.ndarray,
    sampler: TextureSampler,
    ref_texture: np.ndarray,
    *,
    out: np.ndarray,
    bbox: BBox,
    spans: np.ndarray | None = None,
    opacity: float = 1.0,
    cavity: np.ndarray | None = None,
    cavity_strength: float = 0.0,
    cavity_rgb: tuple[float, float, float] = (0.0, 0.0, 0.0),
    cavity_image: np.ndarray | None = None,
) -> np.ndarray:
    """Warp, add a texture change and blend with a soft mask, in one pass over the mesh.

    For each pixel centre inside the destination mesh (and ``bbox``, and ``spans``): the
    reference position ``r`` and the source position ``s`` through its triangle's affine maps;
    ``alpha = opacity · ref_texture[r, 3]``; where alpha > 0,
    ``value = image(s)`` (bilinear), moved towards ``cavity_rgb`` (or ``cavity_image``) by
    ``cavity_strength`` where ``cavity`` is set, plus ``ref_texture[r, :3]``, clipped to
    0..255; then ``out = round(image + alpha · (value − image))``. One pass instead of a warp,
    a texture render, a mask warp and a composite: each pixel is read and written once.

    Parameters
    ----------
    image : (H, W, 3) uint8 ndarray
        The input frame (read only).
    src_points, dst_points : (N, 2) ndarray
        The mesh in the input and at its new shape, x, y pixels.
    sampler : TextureSampler
        The mesh in the reference frame (its points and triangles).
    ref_texture : (h, w, 4) float32 ndarray
        In the sampler's reference frame: the texture change (channels 0–2) and the soft mask
        (channel 3, 0..1).
    out : (H, W, 3) uint8 ndarray
        Holds a copy of ``image``; written only where alpha > 0.
    bbox : (x0, y0, x1, y1)
    spans : (y1 − y0, 2) int32 ndarray, optional
        Per row of ``bbox``, the columns ``[lo, hi)`` that may change (e.g. from
        :func:`convex_row_spans`).
    opacity : float
    cavity : (H, W) uint8 ndarray, optional
        Non-zero where the value is darkened towards ``cavity_rgb``.
    cavity_strength : float
        0..1, the share of ``cavity_rgb`` (0: no darkening).
    cavity_rgb : (3,) floats
    cavity_image : (H, W, 3) uint8 ndarray, optional
        A colour per pixel to move the cavity towards instead of ``cavity_rgb`` (the mouth's
        interior from the person's own takes).

    Returns
    -------
    ndarray
        ``out``.
    """
    img = _check_image(image, "image")
    if img.dtype != np.uint8 or img.shape[2] != 3:
        raise InputError("image must be an (H, W, 3) uint8 array")
    if not isinstance(out, np.ndarray) or out.shape != img.shape or out.dtype != np.uint8:
        raise InputError(f"out must be a {img.shape} uint8 array")
    w, h = sampler.size
    if ref_texture.shape != (h, w, 4) or ref_texture.dtype != np.float32:
        raise InputError(f"ref_texture must be an ({h}, {w}, 4) float32 array")
    n = len(sampler.ref_points)
    sp = _check_points(src_points, "src_points", n)
    dp = _check_points(dst_points, "dst_points", n)
    x0, y0, x1, y1 = _clip_bbox(bbox, img.shape)
    if spans is None:
        spans = np.tile(np.array([x0, x1], np.int32), (max(y1 - y0, 0), 1))
    elif spans.shape != (max(y1 - y0, 0), 2) or spans.dtype != np.int32:
        raise InputError(f"spans must be a ({y1 - y0}, 2) int32 array")
    strength = float(np.clip(cavity_strength, 0.0, 1.0)) if cavity is not None else 0.0
    if cavity is None:
        cavity = _NO_CAVITY
    elif cavity.shape != img.shape[:2] or cavity.dtype != np.uint8:
        raise InputError(f"cavity must be an {img.shape[:2]} uint8 array")
    if cavity_image is not None and (cavity_image.shape != img.shape
                                     or cavity_image.dtype != np.uint8):
        raise InputError(f"cavity_image must be an {img.shape} uint8 array")
    _warp_blend_kernel(img, sp, dp, sampler.ref_points, sampler.triangles, ref_texture, out,
                       spans, x0, y0, x1, y1, float(opacity), cavity, strength,
                       np.asarray(cavity_rgb, np.float32),
                       _NO_IMAGE if cavity_image is None else cavity_image,
                       cavity_image is not None)
    return out


_NO_CAVITY = np.zeros((1, 1), dtype=np.uint8)
_NO_IMAGE = np.zeros((1, 1, 3), dtype=np.uint8)


def scatter_texture(tex: np.ndarray, index: np.ndarray, *, out: np.ndarray) -> np.ndarray:
    """Lay a texture out on a pixel grid: ``out[r, c, :C] = tex[index[r, c]]``, 0 where −1.

    Parameters
    ----------
    tex : (P, C) ndarray
        Converted to float32 (no copy if it is float32 already).
    index : (h, w) int32 ndarray
        The texture pixel at each grid pixel, −1 for none.
    out : (h, w, C2) float32 ndarray, C2 ≥ C
        Channels ``C`` and up are left as they are.

    Returns
    -------
    ndarray
        ``out``.
    """
    t = np.ascontiguousarray(tex, dtype=np.float32)
    if t.ndim != 2 or index.ndim != 2 or index.dtype != np.int32:
        raise InputError("tex must be (P, C) and index an (h, w) int32 array")
    if out.dtype != np.float32 or out.shape[:2] != index.shape or out.shape[2] < t.shape[1]:
        raise InputError(f"out must be an {(*index.shape, t.shape[1])} or wider float32 array")
    if index.size and int(index.max()) >= len(t):
        raise InputError(f"index refers past the texture's {len(t)} pixels")
    _scatter_texture(t, index, out, t.shape[1])
    return out
