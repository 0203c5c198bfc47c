"""The person-specific appearance model: shape and per-channel texture PCA (paper §3.1, eq. 1–3).

The contract shared with the model folder and the eigen-tracker (``docs/model-format.md``):

- points are ``(n, 2)`` float32 x, y pixels (x = column) of the mesh subset
  :data:`espace_live.face.mesh.SUBSET`, triangulated by :func:`espace_live.face.mesh.triangles`;
- the **reference frame** is an image of ``ref_size = (w, h)`` pixels holding the mean shape
  ``ref_shape`` (generalised-Procrustes mean, eyes level, inter-ocular distance ``iod_px``); its
  texture sampler is ``warp.build_sampler(ref_shape, triangles, size=ref_size)`` and the P texture
  pixels in row-major order are the rows of a texture;
- a face's **pose** is the similarity ``S`` (reference → image) such that ``S⁻¹`` is the
  least-squares similarity of its image points onto ``ref_shape``; the normalised shape is
  ``x = S⁻¹(pts)`` flattened x0, y0, x1, y1, … (2n,);
- shape: ``x ≈ x0 + Ps·bs`` with ``x0 = ref_shape.ravel()``; the columns of ``Ps`` are orthonormal
  and orthogonal to the four similarity directions at ``x0`` (so pose and shape never trade);
- texture: ``g[:, c] ≈ g0[:, c] + Pg[c]·bg[c]`` per RGB channel, intensities 0..255, sampled at the
  *image* points;
- ``y = [ws·bs; wg·bg[0]; wg·bg[1]; wg·bg[2]]`` (K = Ks + 3·Kg), with ``ws``, ``wg`` such that
  each block carries unit total mean square over the training frames.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from functools import cached_property
from typing import NamedTuple

import numpy as np

from espace_live.errors import InputError, UsageError
from espace_live.face import mesh
from espace_live.face.geometry import generalized_procrustes, invert_similarity
from espace_live.face.warp import TextureSampler, build_sampler, sample_texture
from espace_live.prepared import memoised

__all__ = [
    "AppearanceFit",
    "AppearanceModel",
    "TextureSource",
    "decode",
    "delta_to_shape_texture",
    "encode",
    "encode_normalised",
    "fit_appearance",
    "fit_appearance_codes",
    "normalise",
    "reference_frame",
    "similarities_to",
    "texture_gain",
    "texture_residual",
]

#: Positions in SUBSET of the outer eye corners (subject's right, left).
_RIGHT_EYE = int(mesh.REGION_POSITIONS["right_eye"][0])
_LEFT_EYE = int(mesh.REGION_POSITIONS["left_eye"][0])

#: A texture source: (F, P, 3) array, a function of the frame index returning the image, or an
#: iterable of the F images in frame order.
TextureSource = np.ndarray | Callable[[int], np.ndarray] | Iterable[np.ndarray]


@dataclass(frozen=True, eq=False)
class AppearanceModel:
    """Shape and texture PCA of one person in a fixed reference frame (see the module notes).

    Attributes
    ----------
    subset : (n,) int64 ndarray
        The model's points as indices into MediaPipe's 468.
    triangles : (T, 3) int32 ndarray
        Positions in ``subset``.
    ref_shape : (n, 2) float32 ndarray
        Mean shape in reference-frame pixels, x, y.
    ref_size : (int, int)
        Reference frame ``(w, h)``.
    x0 : (2n,) float32 ndarray
        ``ref_shape.ravel()``.
    Ps : (2n, Ks) float32 ndarray
        Orthonormal shape modes.
    shape_var : (Ks,) float32 ndarray
        Mean square of each shape parameter over the training frames (its variance).
    g0 : (P, 3) float32 ndarray
        Mean texture, RGB 0..255.
    Pg : (3, P, Kg) float32 ndarray
        Orthonormal texture modes per channel.
    tex_var : (3, Kg) float32 ndarray
        Variance of each texture parameter per channel.
    ws, wg : float
        Block weights: ``ws² · Σ shape_var = 1`` and ``wg² · Σ tex_var = 1``.
    shape_explained : float
        Share of the training shapes' (similarity-free) variance the Ks modes explain.
    texture_explained : (float, float, float)
        Share of each channel's texture variance the Kg modes explain.
    n_frames : int
        Training frames used (frames with a face).
    pose_points : tuple of int
        The points whose similarity is the pose (indices into the 468; ``mesh.pose_weights``).
    shape_pose : (Ks, 4) float32 ndarray or None
        The similarity the pose fit takes from each shape parameter (x, y shift in reference
        pixels, log scale, rotation; :mod:`espace_live.learn.shape_pose`), learnt from the
        takes; None: none is restored (models trained before it).
    """

    subset: np.ndarray
    triangles: np.ndarray
    ref_shape: np.ndarray
    ref_size: tuple[int, int]
    x0: np.ndarray
    Ps: np.ndarray
    shape_var: np.ndarray
    g0: np.ndarray
    Pg: np.ndarray
    tex_var: np.ndarray
    ws: float
    wg: float
    shape_explained: float
    texture_explained: tuple[float, float, float]
    n_frames: int
    pose_points: tuple[int, ...] = mesh.RIGID_468
    shape_pose: np.ndarray | None = None

    @property
    def n_points(self) -> int:
        """n, the number of mesh points."""
        return int(self.ref_shape.shape[0])

    @property
    def n_pixels(self) -> int:
        """P, the number of texture pixels."""
        return int(self.g0.shape[0])

    @property
    def Ks(self) -> int:
        return int(self.Ps.shape[1])

    @property
    def Kg(self) -> int:
        return int(self.Pg.shape[2])

    @property
    def K(self) -> int:
        """Length of y: Ks + 3·Kg."""
        return self.Ks + 3 * self.Kg

    @cached_property
    def delta_shape(self) -> np.ndarray:
        """(2n, Ks) float32 reference-frame displacement per unit shape parameter, with the
        pose change the expression brings (:func:`~espace_live.learn.shape_pose.delta_basis`).
        """
        from espace_live.learn.shape_pose import delta_basis

        d = delta_basis(self.Ps, self.shape_pose, self.ref_shape, self.pose_weights)
        d.setflags(write=False)
        return d

    @cached_property
    def pose_weights(self) -> np.ndarray:
        """(n,) the pose fit's point weights (``mesh.pose_weights`` of ``pose_points``)."""
        w = _pose_weights(self.n_points, self.pose_points)
        w.setflags(write=False)
        return w

    @cached_property
    def pose_generators(self) -> np.ndarray:
        """(2n, 4) float32 reference-frame displacement per unit of x shift, y shift
        (reference pixels), log scale and rotation about the pose points' centre
        (:func:`~espace_live.learn.shape_pose.generators`, flattened like ``Ps``'s rows)."""
        from espace_live.learn.shape_pose import generators

        e, _ = generators(self.ref_shape, self.pose_weights)
        g = np.ascontiguousarray(e.reshape(4, -1).T, np.float32)
        g.setflags(write=False)
        return g

    @cached_property
    def sampler(self) -> TextureSampler:
        """The reference frame's texture sampler (built once, on first use)."""
        s = memoised(build_sampler, self.ref_shape, self.triangles, size=self.ref_size)
        if s.n_pixels != self.n_pixels:
            raise InputError(
                f"the reference mesh covers {s.n_pixels} pixels but the model has {self.n_pixels}"
            )
        return s


class AppearanceFit(NamedTuple):
    """What :func:`fit_appearance_codes` returns beside the model.

    Attributes
    ----------
    model : AppearanceModel
    codes : (F, K) float32 ndarray
        y of every input frame; rows of frames without a face are NaN.
    poses : (F, 2, 3) float64 ndarray
        Each frame's pose (reference → image similarity); NaN without a face.
    texture_rms : (F,) float32 ndarray
        RMS texture residual of each frame after projection on the texture modes, in 0..255
        units (:func:`texture_residual`); NaN without a face.
    """

    model: AppearanceModel
    codes: np.ndarray
    poses: np.ndarray
    texture_rms: np.ndarray


# --------------------------------------------------------------------------------------------
# Shapes and the reference frame


def _as_shapes(shapes: np.ndarray) -> np.ndarray:
    """(F, n, 2) float64 subset shapes from (F, n, 2) or (F, 468, 2) input."""
    x = np.asarray(shapes, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 2:
        raise InputError(f"shapes must be an (F, n, 2) array of x, y points, got {x.shape}")
    if x.shape[1] == 468 and len(mesh.SUBSET) != 468:
        x = x[:, mesh.SUBSET]
    if x.shape[1] != len(mesh.SUBSET):
        raise InputError(
            f"shapes must hold the {len(mesh.SUBSET)} subset points (or all 468), got {x.shape[1]}"
        )
    return x


def _valid(shapes: np.ndarray) -> np.ndarray:
    return np.all(np.isfinite(shapes), axis=(1, 2))


def similarities_to(
    points: np.ndarray, ref: np.ndarray, *, weights: np.ndarray | None = None
) -> np.ndarray:
    """Weighted least-squares similarities (no reflection) of many point sets onto one.

    Unweighted, the same estimate as :func:`espace_live.face.geometry.umeyama` per set.

    Parameters
    ----------
    points : (F, n, 2) ndarray of x, y
    ref : (n, 2) ndarray of x, y
    weights : (n,) ndarray, optional
        Per-point weights (default equal).

    Returns
    -------
    (F, 2, 3) float64 ndarray
        ``M[f]`` with ``ref ≈ points[f] @ M[f, :, :2].T + M[f, :, 2]``.
    """
    p = np.asarray(points, dtype=np.float64)
    q = np.asarray(ref, dtype=np.float64)
    w = np.ones(q.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    mp = np.einsum("n,fnd->fd", w, p)[:, None, :]
    mq = w @ q
    pc, qc = p - mp, q - mq
    # Complex form: q ≈ z·p with z = s·e^{iθ} ∝ Σ w·conj(p)·q.
    wq = qc * w[:, None]
    a = np.einsum("fn,n->f", pc[..., 0], wq[:, 0]) + np.einsum("fn,n->f", pc[..., 1], wq[:, 1])
    b = np.einsum("fn,n->f", pc[..., 0], wq[:, 1]) - np.einsum("fn,n->f", pc[..., 1], wq[:, 0])
    var = np.einsum("n,fnd->f", w, pc * pc)
    if np.any(var <= 1e-24):
        raise InputError("a shape has all its points coincident: its similarity is undefined")
    sa, sb = a / var, b / var  # s·cos θ, s·sin θ
    m = np.empty((len(p), 2, 3))
    m[:, 0, 0], m[:, 0, 1] = sa, -sb
    m[:, 1, 0], m[:, 1, 1] = sb, sa
    m[:, :, 2] = mq - np.einsum("fij,fj->fi", m[:, :, :2], mp[:, 0])
    return m


def _pose_weights(n: int, points: tuple[int, ...] = mesh.RIGID_468) -> np.ndarray:
    """The pose-fit weights of the mesh subset (equal weights for other point sets)."""
    return mesh.pose_weights(points) if n == len(mesh.SUBSET) else np.ones(n)


def _apply(m: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...nj->...ni", m[..., :2], pts) + m[..., None, :, 2]


def reference_frame(
    shapes: np.ndarray, *, iod_px: float = 60.0, margin: int = 4
) -> tuple[np.ndarray, tuple[int, int]]:
    """The reference frame of a set of faces: their Procrustes mean, levelled and placed.

    The generalised-Procrustes mean of the shapes with a face is rotated so that the outer eye
    corners lie level (the subject's right eye on the image's left), scaled to an inter-ocular
    distance of ``iod_px`` and moved so that its bounding box starts ``margin`` pixels from the
    top-left corner; the frame ends ``margin`` pixels past its far side.

    Parameters
    ----------
    shapes : (F, n, 2) ndarray
        Subset shapes (or all 468 points) in image pixels, x, y; frames holding NaN (no face)
        are ignored.
    iod_px : float
        Inter-ocular distance (outer eye corners) of the mean shape, in reference pixels.
    margin : int
        Empty pixels round the mean shape's box.

    Returns
    -------
    ref_shape : (n, 2) float32 ndarray
        The mean shape in reference-frame pixels, x, y.
    ref_size : (int, int)
        ``(w, h)`` of the reference frame.
    """
    x = _as_shapes(shapes)
    x = x[_valid(x)]
    if len(x) == 0:
        raise InputError("no frame holds a face: the reference frame is undefined")
    if iod_px <= 0 or margin < 0:
        raise UsageError(f"iod_px must be positive and margin ≥ 0, got {iod_px}, {margin}")
    _, mean, _ = generalized_procrustes(x)
    eye = mean[_LEFT_EYE] - mean[_RIGHT_EYE]
    iod = float(np.hypot(*eye))
    if iod <= 1e-12:
        raise InputError("the mean shape's eye corners coincide")
    angle = math.atan2(eye[1], eye[0])
    c, s = math.cos(-angle), math.sin(-angle)
    rot = np.array([[c, -s], [s, c]]) * (float(iod_px) / iod)
    ref = mean @ rot.T
    ref = ref - ref.min(axis=0) + float(margin)
    far = np.ceil(ref.max(axis=0)).astype(int) + int(margin) + 1
    return ref.astype(np.float32), (int(far[0]), int(far[1]))


# --------------------------------------------------------------------------------------------
# PCA


def _fix_signs(modes: np.ndarray) -> np.ndarray:
    # Each mode's largest-magnitude entry positive: a deterministic sign for every fit.
    idx = np.argmax(np.abs(modes), axis=0)
    signs = np.sign(modes[idx, np.arange(modes.shape[1])])
    signs[signs == 0] = 1.0
    return modes * signs


def _top_eigh(m: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    # Only the top k eigenpairs: 4× faster than a full eigh of a 1500 × 1500 Gram matrix.
    from scipy.linalg import eigh

    n = m.shape[0]
    lam, v = eigh(m, subset_by_index=[n - k, n - 1])
    return lam, v


def _pca(d: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Top-k principal directions of the rows of ``d`` (F, D), uncentred (d is already centred).

    Returns (D, k) float64 orthonormal modes, their (k,) mean squares, and the total mean square.
    The smaller of the Gram (F × F) and scatter (D × D) matrices is eigen-decomposed.
    """
    f, dim = d.shape
    total = float(np.einsum("ij,ij->", d, d, dtype=np.float64)) / f
    if f <= dim:
        gram = (d @ d.T).astype(np.float64)
        lam, v = _top_eigh(gram, k)
        order = np.argsort(lam)[::-1]
        lam, v = np.clip(lam[order], 0.0, None), v[:, order]
        raw = (d.T @ v.astype(d.dtype)).astype(np.float64)
        raw /= np.sqrt(np.maximum(lam, lam[0] * 1e-12 + 1e-300))
        # Nearest orthonormal set (polar factor): removes the float32 Gram's rounding.
        u, _, vt = np.linalg.svd(raw, full_matrices=False)
        modes = u @ vt
    else:
        scatter = (d.T @ d).astype(np.float64)
        lam, v = _top_eigh(scatter, k)
        order = np.argsort(lam)[::-1]
        modes = v[:, order]
    modes = _fix_signs(modes)
    # In d's precision: no float64 copy of a (frames × pixels) block.
    coef = (d @ modes.astype(d.dtype)).astype(np.float64)
    var = np.mean(coef * coef, axis=0)
    return modes, var, total


# --------------------------------------------------------------------------------------------
# Textures


def _sample_all(
    sampler: TextureSampler, source: TextureSource, shapes: np.ndarray, valid: np.ndarray
) -> np.ndarray:
    """(Fv, P, 3) float32 textures of the frames with a face, sampled into one buffer."""
    fv = int(valid.sum())
    p = sampler.n_pixels
    if isinstance(source, np.ndarray):
        t = source
        if t.ndim != 3 or t.shape[2] != 3 or t.shape[0] not in (len(shapes), fv):
            raise InputError(
                f"textures must be (F, P, 3) for F={len(shapes)} frames, got {t.shape}"
            )
        if t.shape[1] != p:
            raise InputError(f"textures have {t.shape[1]} pixels, the reference frame {p}")
        rows = t[valid] if t.shape[0] == len(shapes) and fv != len(shapes) else t
        return np.ascontiguousarray(rows, dtype=np.float32)
    buf = np.empty((fv, p, 3), dtype=np.float32)
    pts = shapes.astype(np.float32)
    frames = np.flatnonzero(valid)
    if callable(source):
        for row, frame in enumerate(frames.tolist()):
            sample_texture(sampler, source(frame), pts[frame], out=buf[row])
        return buf
    row = 0
    count = 0
    for i, image in enumerate(source):
        count += 1
        if i >= len(shapes):
            break
        if valid[i]:
            sample_texture(sampler, image, pts[i], out=buf[row])
            row += 1
    if count < len(shapes):
        raise InputError(f"the texture source gave {count} images for {len(shapes)} shapes")
    return buf


# --------------------------------------------------------------------------------------------
# Fitting


def fit_appearance_codes(
    shapes: np.ndarray,
    textures: TextureSource,
    *,
    shape_modes: int = 32,
    texture_modes: int = 16,
    ref_shape: np.ndarray | None = None,
    ref_size: tuple[int, int] | None = None,
    iod_px: float = 60.0,
    margin: int = 4,
    pose_points: tuple[int, ...] = mesh.RIGID_468,
) -> AppearanceFit:
    """Fit the appearance model and return it with the codes y of the training frames.

    Parameters
    ----------
    shapes : (F, n, 2) ndarray
        Image points (x, y) of every frame of every take: the subset, or all 468 points. Frames
        without a face hold NaN and are left out of the fit.
    textures : (F, P, 3) ndarray, callable or iterable
        The frames' textures already sampled in the reference frame (of ``ref_shape`` /
        ``ref_size`` if given, else of :func:`reference_frame` of ``shapes``, whose result is
        deterministic), or the images themselves: a function ``image_at(i) -> (H, W, 3)`` uint8
        RGB called for each frame i with a face, or an iterable of the F images in order (frames
        without a face are skipped). Images are sampled with :func:`warp.sample_texture` into
        one preallocated buffer.
    shape_modes, texture_modes : int
        Ks and Kg (Kg per channel).
    ref_shape, ref_size : optional
        A reference frame to use instead of computing one.
    iod_px, margin : float, int
        As :func:`reference_frame`.
    pose_points : tuple of int
        The points whose similarity is each frame's pose (indices into the 468; used when
        ``shapes`` is the mesh subset, equal weights otherwise).

    Returns
    -------
    AppearanceFit
        The model, y of every frame (NaN rows without a face), the poses and the texture
        residuals.

    Raises
    ------
    UsageError
        Fewer frames with a face than modes + 1, or a non-positive mode count.
    """
    x = _as_shapes(shapes)
    valid = _valid(x)
    fv = int(valid.sum())
    ks, kg = int(shape_modes), int(texture_modes)
    if ks < 1 or kg < 1:
        raise UsageError(f"mode counts must be at least 1, got {ks} shape and {kg} texture")
    if fv < max(ks, kg) + 1:
        raise UsageError(
            f"{ks} shape and {kg} texture modes need at least {max(ks, kg) + 1} frames with "
            f"a face, got {fv}"
        )
    if (ref_shape is None) != (ref_size is None):
        raise UsageError("give both ref_shape and ref_size, or neither")
    if ref_shape is None or ref_size is None:
        ref, size = reference_frame(x, iod_px=iod_px, margin=margin)
    else:
        ref = np.ascontiguousarray(ref_shape, dtype=np.float32)
        size = (int(ref_size[0]), int(ref_size[1]))
        if ref.shape != (x.shape[1], 2):
            raise InputError(f"ref_shape must be ({x.shape[1]}, 2), got {ref.shape}")
    tris = np.ascontiguousarray(mesh.triangles(), dtype=np.int32)
    sampler = build_sampler(ref, tris, size=size)
    n = x.shape[1]
    if ks > 2 * n - 4:
        raise UsageError(f"at most {2 * n - 4} shape modes exist, got {ks}")
    if kg > sampler.n_pixels:
        raise UsageError(f"at most {sampler.n_pixels} texture modes exist, got {kg}")

    # Shapes: normalise onto the reference by the similarity of the points expressions barely
    # move (mesh.pose_weights), so a raised brow stays a brow shape and does not leak into
    # the pose; what the similarity of all points would absorb is kept in the shape modes.
    xv = x[valid]
    sims = similarities_to(xv, ref, weights=_pose_weights(n, pose_points))
    x0 = ref.astype(np.float64).ravel()
    resid = _apply(sims, xv).reshape(fv, 2 * n) - x0
    ps, shape_var, shape_total = _pca(resid, ks)
    bs = resid @ ps

    # Textures: gain-normalised (each face scaled to the training set's mean level, so exposure
    # and brightness drift are not mistaken for expression), then per-channel PCA.
    g = _sample_all(sampler, textures, x, valid)
    levels = g.reshape(fv, -1).mean(axis=1, dtype=np.float64)
    if np.any(levels <= 0):
        raise InputError("a training face is completely black: its texture cannot be normalised")
    g *= (levels.mean() / levels).astype(np.float32)[:, None, None]
    p = sampler.n_pixels
    g0 = g.mean(axis=0, dtype=np.float64)
    pg = np.empty((3, p, kg))
    tex_var = np.empty((3, kg))
    explained = [0.0, 0.0, 0.0]
    bg = np.empty((fv, 3, kg))
    resid_sq = np.zeros(fv)
    chan = np.empty((fv, p), dtype=np.float32)
    for c in range(3):
        np.subtract(g[:, :, c], g0[None, :, c].astype(np.float32), out=chan)
        pg[c], tex_var[c], total = _pca(chan, kg)
        bg[:, c] = chan @ pg[c].astype(np.float32)
        explained[c] = float(tex_var[c].sum() / total) if total > 0 else 1.0
        resid_sq += np.einsum("ij,ij->i", chan, chan, dtype=np.float64)
        resid_sq -= np.einsum("ij,ij->i", bg[:, c], bg[:, c])
    del g, chan

    ssum, gsum = float(shape_var.sum()), float(tex_var.sum())
    if ssum <= 0 or gsum <= 0:
        raise UsageError("the training frames do not vary in shape or texture: nothing to model")
    ws, wg = 1.0 / math.sqrt(ssum), 1.0 / math.sqrt(gsum)
    model = AppearanceModel(
        subset=np.array(mesh.SUBSET, dtype=np.int64),
        triangles=tris,
        ref_shape=ref,
        ref_size=size,
        x0=x0.astype(np.float32),
        Ps=ps.astype(np.float32),
        shape_var=shape_var.astype(np.float32),
        g0=g0.astype(np.float32),
        Pg=pg.astype(np.float32),
        tex_var=tex_var.astype(np.float32),
        ws=ws,
        wg=wg,
        shape_explained=float(shape_var.sum() / shape_total) if shape_total > 0 else 1.0,
        texture_explained=(explained[0], explained[1], explained[2]),
        n_frames=fv,
        pose_points=pose_points,
    )
    codes = np.full((len(x), model.K), np.nan, dtype=np.float32)
    codes[valid, :ks] = ws * bs
    codes[valid, ks:] = (wg * bg).reshape(fv, 3 * kg)
    poses = np.full((len(x), 2, 3), np.nan)
    poses[valid] = np.stack([invert_similarity(m) for m in sims])
    rms = np.full(len(x), np.nan, dtype=np.float32)
    rms[valid] = np.sqrt(np.maximum(resid_sq, 0.0) / (3 * p))
    return AppearanceFit(model=model, codes=codes, poses=poses, texture_rms=rms)


def fit_appearance(
    shapes: np.ndarray,
    textures: TextureSource,
    *,
    shape_modes: int = 32,
    texture_modes: int = 16,
    ref_shape: np.ndarray | None = None,
    ref_size: tuple[int, int] | None = None,
    iod_px: float = 60.0,
    margin: int = 4,
    pose_points: tuple[int, ...] = mesh.RIGID_468,
) -> AppearanceModel:
    """Fit the appearance model; :func:`fit_appearance_codes` without the per-frame results."""
    return fit_appearance_codes(
        shapes,
        textures,
        shape_modes=shape_modes,
        texture_modes=texture_modes,
        ref_shape=ref_shape,
        ref_size=ref_size,
        iod_px=iod_px,
        margin=margin,
        pose_points=pose_points,
    ).model


# --------------------------------------------------------------------------------------------
# Using a model


def _points(model: AppearanceModel, pts: np.ndarray) -> np.ndarray:
    p = np.asarray(pts, dtype=np.float64)
    if p.shape[-2:] == (468, 2) and model.n_points != 468:
        p = p[..., model.subset, :]
    if p.ndim not in (2, 3) or p.shape[-2:] != (model.n_points, 2):
        raise InputError(f"points must be ({model.n_points}, 2) x, y, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError("points hold non-finite coordinates")
    return p


def normalise(model: AppearanceModel, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map image points into the reference frame by their least-squares similarity.

    Parameters
    ----------
    model : AppearanceModel
    pts : (n, 2) or (F, n, 2) ndarray
        Image points, x, y (all 468 points are accepted and subset).

    Returns
    -------
    x : (2n,) or (F, 2n) float32 ndarray
        The normalised shape, x0, y0, x1, y1, …
    pose : (2, 3) or (F, 2, 3) float64 ndarray
        The similarity reference → image: ``pts ≈ apply_similarity(pose, x.reshape(n, 2))``.
    """
    p = _points(model, pts)
    batch = p[None] if p.ndim == 2 else p
    sims = similarities_to(batch, model.ref_shape, weights=model.pose_weights)
    x = _apply(sims, batch).reshape(len(batch), -1).astype(np.float32)
    det = sims[:, 0, 0] ** 2 + sims[:, 1, 0] ** 2
    pose = np.empty_like(sims)
    # Inverse of [[a, −b], [b, a]] is [[a, b], [−b, a]] / (a² + b²).
    pose[:, 0, 0] = sims[:, 0, 0] / det
    pose[:, 0, 1] = sims[:, 1, 0] / det
    pose[:, 1, 0] = -sims[:, 1, 0] / det
    pose[:, 1, 1] = sims[:, 0, 0] / det
    pose[:, :, 2] = -np.einsum("fij,fj->fi", pose[:, :, :2], sims[:, :, 2])
    return (x[0], pose[0]) if p.ndim == 2 else (x, pose)


def _texture(model: AppearanceModel, texture: np.ndarray, batch: bool) -> np.ndarray:
    """The texture(s) checked and gain-normalised (see :func:`texture_gain`)."""
    t = np.asarray(texture, dtype=np.float32)
    want = (model.n_pixels, 3)
    if t.shape[-2:] != want or t.ndim != (3 if batch else 2):
        raise InputError(f"texture must be {want} RGB 0..255 per face, got {t.shape}")
    gain = np.asarray(texture_gain(model, t), dtype=np.float32)
    return t * (gain[..., None, None] if batch else gain)


def texture_gain(model: AppearanceModel, texture: np.ndarray) -> np.ndarray | float:
    """The gain that brings a face's texture to the model's mean level.

    Textures are compared after scaling each face so that its mean (over pixels and channels)
    equals the mean texture's: exposure changes and brightness drift are not expression. A
    texture change Δg of the model is in these units; divide it by the face's gain before
    adding it to the face.

    Parameters
    ----------
    model : AppearanceModel
    texture : (P, 3) or (F, P, 3) ndarray

    Returns
    -------
    float or (F,) ndarray
    """
    t = np.asarray(texture, dtype=np.float32)
    level = t.reshape(*t.shape[:-2], -1).mean(axis=-1, dtype=np.float64)
    target = float(model.g0.mean(dtype=np.float64))
    gain = target / np.maximum(level, 1e-3)
    return float(gain) if t.ndim == 2 else gain


def encode_normalised(model: AppearanceModel, x: np.ndarray, texture: np.ndarray) -> np.ndarray:
    """y of a normalised shape ``x`` ((2n,) or (F, 2n)) and its texture ((P, 3) or (F, P, 3))."""
    xs = np.asarray(x, dtype=np.float32)
    batch = xs.ndim == 2
    t = _texture(model, texture, batch)
    xs2 = xs.reshape(-1, 2 * model.n_points)
    t3 = t.reshape(-1, model.n_pixels, 3)
    ks, kg = model.Ks, model.Kg
    y = np.empty((len(xs2), model.K), dtype=np.float32)
    y[:, :ks] = (model.ws * ((xs2 - model.x0) @ model.Ps)).astype(np.float32)
    d = t3 - model.g0
    for c in range(3):
        y[:, ks + c * kg : ks + (c + 1) * kg] = model.wg * (d[:, :, c] @ model.Pg[c])
    return y if batch else y[0]


def encode(model: AppearanceModel, pts: np.ndarray, texture: np.ndarray) -> np.ndarray:
    """The code y of a face from its image points and its sampled texture.

    Parameters
    ----------
    model : AppearanceModel
    pts : (n, 2) or (F, n, 2) ndarray
        Image points, x, y.
    texture : (P, 3) or (F, P, 3) ndarray
        ``sample_texture(model.sampler, frame, pts)``: RGB 0..255.

    Returns
    -------
    (K,) or (F, K) float32 ndarray
    """
    x, _ = normalise(model, pts)
    return encode_normalised(model, x, texture)


def _split(model: AppearanceModel, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    v = np.asarray(y, dtype=np.float32)
    if v.shape[-1] != model.K or v.ndim not in (1, 2):
        raise InputError(f"y must be ({model.K},) or (F, {model.K}), got {v.shape}")
    v2 = v.reshape(-1, model.K)
    bs = v2[:, : model.Ks] / np.float32(model.ws)
    bg = v2[:, model.Ks :].reshape(-1, 3, model.Kg) / np.float32(model.wg)
    return bs, bg, v.ndim == 2


def delta_to_shape_texture(model: AppearanceModel, dy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The shape and texture change of a code change Δy (linear: no mean added).

    Parameters
    ----------
    model : AppearanceModel
    dy : (K,) or (F, K) ndarray

    Returns
    -------
    dx_ref : (n, 2) or (F, n, 2) float32 ndarray
        Point displacements in the reference frame (map to the image by the pose's linear part),
        with the pose change the shape change brings (:attr:`AppearanceModel.delta_shape`).
    dg : (P, 3) or (F, P, 3) float32 ndarray
        Texture change in gain-normalised units: divide by the face's :func:`texture_gain`,
        then add it to the face's own texture.
    """
    bs, bg, batch = _split(model, dy)
    dx = (bs @ model.delta_shape.T).reshape(-1, model.n_points, 2)
    dg = _texture_change(model, bg)
    return (dx, dg) if batch else (dx[0], dg[0])


def _texture_change(model: AppearanceModel, bg: np.ndarray) -> np.ndarray:
    """(F, P, 3) texture change of (F, 3, Kg) texture parameters."""
    dg = np.empty((len(bg), model.n_pixels, 3), dtype=np.float32)
    for c in range(3):
        dg[:, :, c] = bg[:, c] @ model.Pg[c].T
    return dg


def decode(model: AppearanceModel, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shape (reference frame) and texture of a code y.

    Parameters
    ----------
    model : AppearanceModel
    y : (K,) or (F, K) ndarray

    Returns
    -------
    shape_ref : (n, 2) or (F, n, 2) float32 ndarray
        x, y in reference-frame pixels (map to the image by a pose).
    texture : (P, 3) or (F, P, 3) float32 ndarray
        RGB 0..255 (not clipped).

    The shape is the normalised one (``x0 + Ps b``, what :func:`encode` reads): the pose
    change a shape change brings is in :func:`delta_to_shape_texture` only.
    """
    bs, bg, batch = _split(model, y)
    dx = (bs @ model.Ps.T).reshape(-1, model.n_points, 2) + model.ref_shape
    dg = _texture_change(model, bg) + model.g0
    return (dx, dg) if batch else (dx[0], dg[0])


def texture_residual(model: AppearanceModel, texture: np.ndarray) -> np.ndarray | float:
    """RMS texture error after projection on the texture modes, in 0..255 units.

    ``sqrt(mean over P×3 of ((g − g0) − Pg·Pgᵀ·(g − g0))²)``: the "is this the person" figure
    whose training distribution sets the model's ``residual_threshold``.

    Parameters
    ----------
    model : AppearanceModel
    texture : (P, 3) or (F, P, 3) ndarray

    Returns
    -------
    float or (F,) ndarray
    """
    t = np.asarray(texture, dtype=np.float32)
    batch = t.ndim == 3
    t3 = _texture(model, t, batch).reshape(-1, model.n_pixels, 3)
    d = (t3 - model.g0).astype(np.float64)
    sq = np.einsum("fpc,fpc->f", d, d)
    for c in range(3):
        b = d[:, :, c] @ model.Pg[c].astype(np.float64)
        sq -= np.einsum("fk,fk->f", b, b)
    rms = np.sqrt(np.maximum(sq, 0.0) / (3 * model.n_pixels))
    return rms if batch else float(rms[0])


def truncate_appearance(model: AppearanceModel, *, shape_modes: int,
                        texture_modes: int) -> AppearanceModel:
    """The model with its first ``shape_modes`` and ``texture_modes`` (per channel) modes.

    PCA modes are nested, so this is the model a fit with fewer modes would give on the same
    frames; the block weights are recomputed from the kept variances.
    """
    ks, kg = int(shape_modes), int(texture_modes)
    if not (1 <= ks <= model.Ks and 1 <= kg <= model.Kg):
        raise UsageError(f"cannot keep {ks} of {model.Ks} shape and {kg} of {model.Kg} "
                         "texture modes")
    sv = model.shape_var[:ks]
    tv = model.tex_var[:, :kg]
    keep_s = float(sv.sum() / max(float(model.shape_var.sum()), 1e-30))
    keep_t = tv.sum(axis=1) / np.maximum(model.tex_var.sum(axis=1), 1e-30)
    return replace(
        model,
        shape_pose=None,  # learnt for the full set of modes: learn it again for these
        Ps=np.ascontiguousarray(model.Ps[:, :ks]),
        shape_var=np.ascontiguousarray(sv),
        Pg=np.ascontiguousarray(model.Pg[:, :, :kg]),
        tex_var=np.ascontiguousarray(tv),
        ws=1.0 / math.sqrt(float(sv.sum())),
        wg=1.0 / math.sqrt(float(tv.sum())),
        shape_explained=float(model.shape_explained * keep_s),
        texture_explained=tuple(float(e * k) for e, k in zip(model.texture_explained, keep_t,
                                                              strict=True)),  # type: ignore[arg-type]
    )


def recode(full: AppearanceModel, kept: AppearanceModel, y: np.ndarray) -> np.ndarray:
    """Codes of ``full`` (..., K_full) as codes of its truncation ``kept`` (..., K_kept)."""
    y = np.asarray(y)
    lead = y.shape[:-1]
    bs = y[..., : full.Ks] / full.ws
    bg = (y[..., full.Ks :] / full.wg).reshape(*lead, 3, full.Kg)
    out = np.concatenate(
        [kept.ws * bs[..., : kept.Ks],
         (kept.wg * bg[..., : kept.Kg]).reshape(*lead, 3 * kept.Kg)], axis=-1)
    return out.astype(y.dtype, copy=False)
