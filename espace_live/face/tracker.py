"""The eigen-tracker: a person-specific appearance model fitted to each frame.

Project-out inverse-compositional (POIC) Gauss–Newton fitting (Matthews & Baker, "Active
Appearance Models Revisited", IJCV 2004) of the shape model ``x = x0 + Ps·bs`` under a global
similarity N, warm-started from the previous frame.

- The template is the grey level of the mean texture g0; the grey images of the colour texture
  modes (and, with ``lighting=True``, a constant and the template itself: bias and gain) span
  the appearance subspace that is *projected out* of the steepest-descent images, so the shape
  update ignores appearance variation and the Hessian is constant.
- The warp Jacobian is taken at the mean shape for the 4 similarity vectors S* (x0, x0 rotated
  by 90°, the two translations; orthonormalised) and the Ps columns.
- Each frame runs a few iterations of a coarse level (every 2nd texture row and column; template,
  modes and image blurred by ``coarse_sigma`` reference px, the image at half resolution: a
  basin of ≈ 20 px for a 200-px face), then of the same grid unblurred (4× cheaper than all
  pixels), then of the fine level (every texture pixel), stopping when no vertex moves more
  than ``tol`` px. The grey frame is made (cv2, Rec. 601 luma) only in the box around the mesh.
- The residual projects out the model's modes, a bias and a gain limited to ``gain_range``: a
  flat patch (e.g. the clamped border when the mesh leaves the frame) is not a good fit.
- Two update rules: ``"compositional"`` (M&B's vertex composition: the inverted increment
  is mapped through the current piecewise-affine warp, the new mesh projected onto the model),
  and ``"additive"`` (menpofit's ``p − Δp`` on the similarity and shape parameters).

The model is plain arrays (a :class:`TrackerModel` built by :func:`build_tracker_model`); this
module knows nothing of learning. Points are (n, 2) float32 x, y image pixels in
:data:`espace_live.face.mesh.SUBSET` order; images (H, W, 3) uint8 RGB.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import cv2
import numpy as np

from espace_live.errors import InputError, ModelError, UsageError
from espace_live.face import _tracker_kernels as K
from espace_live.face import geometry
from espace_live.face.mesh import SUBSET
from espace_live.face.warp import TextureSampler, build_sampler, sample_texture

__all__ = ["EigenTracker", "Fit", "TrackerModel", "build_tracker_model"]

UpdateRule = Literal["compositional", "additive"]

#: Rec. 601 luma: the grey level the fit works on.
GREY_WEIGHTS = (0.299, 0.587, 0.114)


@dataclass(frozen=True, eq=False)
class PixelSet:
    """The pixels one fitting level works on, with their precomputed update matrix.

    Attributes
    ----------
    tri_idx : (Q,) int32 ndarray
        Triangle of each pixel.
    cols, rows : (Q,) float32 ndarray
        Reference-frame x, y of each pixel.
    template : (Q,) float32 ndarray
        The grey template at the pixels.
    update : (Kp, Q) float32 ndarray
        ``H⁻¹ · SDqᵀ``: the parameter increment is ``update @ (grey(W(x)) − template)``.
    prior : (Kp, Ks) float64 ndarray
        ``(H + Λ)⁻¹ Λ`` restricted to the shape columns: the increment's pull of bs to 0.
    hessian : (Kp, Kp) float64 ndarray
        The projected-out Gauss–Newton Hessian ``SDqᵀ SDq``.
    sigma : float
        Gaussian blur (reference pixels) of the template, the modes and (scaled by the pose)
        the image at this level; 0: none.
    """

    tri_idx: np.ndarray
    cols: np.ndarray
    rows: np.ndarray
    template: np.ndarray
    update: np.ndarray
    prior: np.ndarray
    hessian: np.ndarray
    sigma: float

    @property
    def n_pixels(self) -> int:
        """Q, the number of pixels."""
        return int(self.tri_idx.shape[0])


@dataclass(frozen=True, eq=False)
class TrackerModel:
    """A person-specific appearance model prepared for POIC fitting.

    Attributes
    ----------
    ref_shape : (n, 2) float32 ndarray
        Mean shape x0 in the reference frame, x, y pixels.
    ref_size : (int, int)
        Reference frame (w, h).
    triangles : (M, 3) int32 ndarray
    shape_modes : (2n, Ks) float64 ndarray
        Ps, orthonormal columns, similarity-free, coordinates ordered x0, y0, x1, y1, ….
    shape_var : (Ks,) float64 ndarray
    tex_mean : (P, 3) float32 ndarray
        g0, RGB in 0..255.
    tex_modes_t : (3, Kg, P) float32 ndarray
        Pg per channel, transposed so each mode is a contiguous row.
    ws, wg : float
        Block weights of y (see the appearance-model contract).
    sampler : TextureSampler
        The reference raster (P pixels, row-major).
    sim_basis : (2n, 4) float64 ndarray
        S*, orthonormal basis of the similarities' tangent at x0.
    sim_coef : (4, 4) float64 ndarray
        Maps coordinates q in S* to ``(a, b, tx, ty)``: ``N(x) = [[1+a, −b], [b, 1+a]] x + t``.
    basis : (2n, 4 + Ks) float64 ndarray
        ``[S*, Ps]``: the vertex displacement of each fitted parameter.
    shape_limit : (Ks,) float64 ndarray
        Clamp of |bs| (``clamp_sd`` standard deviations).
    app_t : (Ka, P) float32 ndarray
        Orthonormal grey appearance basis (rows), projected out of the fit.
    res_t : (Kr [+ 1], P) float32 ndarray
        The residual's orthonormal basis (the modes and a bias), then, with lighting, the
        template's component orthogonal to it (the gain direction).
    gain_range : (float, float)
        Grey gain the residual may explain ((1, 1) without lighting).
    template_norm2 : float
        Squared norm of the gain direction (0 without lighting).
    levels : tuple of PixelSet
        Coarse to fine: the blurred coarse level (every ``coarse_stride``-th row and column,
        away from the border), the same grid unblurred, every texture pixel.
    vt_ptr, vt_idx : int64 ndarrays
        The triangles around each vertex (CSR), for vertex composition.
    grey_weights : (3,) float32 ndarray
    """

    ref_shape: np.ndarray
    ref_size: tuple[int, int]
    triangles: np.ndarray
    shape_modes: np.ndarray
    shape_var: np.ndarray
    tex_mean: np.ndarray
    tex_modes_t: np.ndarray
    ws: float
    wg: float
    sampler: TextureSampler
    sim_basis: np.ndarray
    sim_coef: np.ndarray
    basis: np.ndarray
    shape_limit: np.ndarray
    app_t: np.ndarray
    res_t: np.ndarray
    gain_range: tuple[float, float]
    template_norm2: float
    levels: tuple[PixelSet, ...]
    vt_ptr: np.ndarray
    vt_idx: np.ndarray
    grey_weights: np.ndarray

    @property
    def n_points(self) -> int:
        """n, the number of mesh points."""
        return int(self.ref_shape.shape[0])

    @property
    def coarse(self) -> PixelSet:
        """The first (blurred, subsampled) level."""
        return self.levels[0]

    @property
    def fine(self) -> PixelSet:
        """The last level: every texture pixel."""
        return self.levels[-1]

    @property
    def n_shape(self) -> int:
        """Ks."""
        return int(self.shape_modes.shape[1])

    @property
    def n_texture(self) -> int:
        """Kg, texture modes per channel."""
        return int(self.tex_modes_t.shape[1])

    @property
    def n_y(self) -> int:
        """K = Ks + 3·Kg, the length of y."""
        return self.n_shape + 3 * self.n_texture


def _orthonormal_columns(a: np.ndarray, rtol: float = 1e-6) -> np.ndarray:
    """An orthonormal basis of the column span of ``a`` (rank-revealing SVD)."""
    if a.shape[1] == 0:
        return a.copy()
    u, s, _ = np.linalg.svd(a, full_matrices=False)
    keep = s > rtol * max(float(s[0]), 1e-300)
    return np.ascontiguousarray(u[:, keep])


def _vertex_triangles(tris: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(tris.ravel(), kind="stable")
    idx = (order // 3).astype(np.int64)
    counts = np.bincount(tris.ravel(), minlength=n)
    ptr = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=ptr[1:])
    return ptr, idx


def _smooth(values: np.ndarray, sampler: TextureSampler, sigma: float) -> np.ndarray:
    """Gaussian-smooth texture vectors (P,) or (P, k) on the dense reference image whose
    outside pixels copy the nearest texel (so the mesh border shows no fake edge)."""
    if sigma <= 0:
        return values
    from scipy import ndimage

    dense = values[sampler.fill]
    sig = (sigma, sigma) + (0.0,) * (dense.ndim - 2)
    return ndimage.gaussian_filter(dense, sig, mode="nearest")[sampler.rows, sampler.cols]


def _steepest_descent(template: np.ndarray, sampler: TextureSampler, jac: np.ndarray) -> np.ndarray:
    """SD images (P, Kp): the template gradient times the warp Jacobian at each pixel."""
    gy, gx = np.gradient(template[sampler.fill])
    gx = gx[sampler.rows, sampler.cols]
    gy = gy[sampler.rows, sampler.cols]
    return gx[:, None] * jac[:, 0] + gy[:, None] * jac[:, 1]


def _pixel_set(
    sel: np.ndarray,
    sampler: TextureSampler,
    template: np.ndarray,
    sd: np.ndarray,
    app: np.ndarray,
    sigma: float,
    lam: np.ndarray,
    active: np.ndarray,
) -> PixelSet:
    """Project the appearance span out of the steepest-descent images on ``sel`` pixels.

    ``lam`` (Kp,) is the prior's diagonal (0 for the similarity): the MAP step
    ``(H + Λ)⁻¹ (SDqᵀ e + Λ p)`` of menpofit's ``solve_shape_map``. Only the ``active``
    parameters (indices) are fitted at this level.
    """
    a = _orthonormal_columns(app[sel])
    s = sd[sel][:, active]
    sdq = s - a @ (a.T @ s)
    h = sdq.T @ sdq
    # A parameter the texture cannot see (no gradient under its mode) would make H singular.
    ridge = 1e-9 * float(np.trace(h)) / len(h)
    hl = h + np.diag(lam[active]) + ridge * np.eye(len(h))
    # Parameters left out of this level get no increment (rows of zeros).
    kp = sd.shape[1]
    upd = np.zeros((kp, len(sel)))
    upd[active] = np.linalg.solve(hl, sdq.T)
    prior = np.zeros((kp, kp - 4))
    prior[active] = np.linalg.solve(hl, np.diag(lam)[active][:, 4:])
    h_full = np.zeros((kp, kp))
    h_full[np.ix_(active, active)] = h
    return PixelSet(
        tri_idx=np.ascontiguousarray(sampler.tri_index[sel], dtype=np.int32),
        cols=np.ascontiguousarray(sampler.cols[sel], dtype=np.float32),
        rows=np.ascontiguousarray(sampler.rows[sel], dtype=np.float32),
        template=np.ascontiguousarray(template[sel], dtype=np.float32),
        update=np.ascontiguousarray(upd, dtype=np.float32),
        prior=np.ascontiguousarray(prior),
        hessian=h_full,
        sigma=float(sigma),
    )


def build_tracker_model(
    *,
    ref_shape: np.ndarray,
    ref_size: tuple[int, int],
    triangles: np.ndarray,
    shape_modes: np.ndarray,
    shape_var: np.ndarray,
    tex_mean: np.ndarray,
    tex_modes: np.ndarray,
    ws: float,
    wg: float,
    lighting: bool = True,
    coarse_stride: int = 2,
    clamp_sd: float = 3.0,
    gradient_sigma: float = 0.0,
    coarse_sigma: float = 2.5,
    gain_range: tuple[float, float] = (0.6, 1.6),
    prior_noise: float = 0.0,
    coarse_modes: int | None = 8,
) -> TrackerModel:
    """Prepare an appearance model (the contract's arrays) for fitting.

    Parameters
    ----------
    ref_shape : (n, 2) ndarray
        Mean shape x0, x, y pixels of the reference frame.
    ref_size : (w, h)
    triangles : (M, 3) int ndarray
        Positions in the n points.
    shape_modes : (2n, Ks) ndarray
        Ps, orthonormal, similarity-free columns.
    shape_var : (Ks,) ndarray
    tex_mean : (P, 3) ndarray
        g0 (RGB, 0..255), P the sampler's pixel count.
    tex_modes : (3, P, Kg) ndarray
        Pg per channel, orthonormal columns.
    ws, wg : float
    lighting : bool
        Also project out a constant and the template (grey bias and gain), so exposure changes
        the training did not see do not pull the shape.
    coarse_stride : int
        The coarse level keeps every ``coarse_stride``-th row and column of the texture.
    clamp_sd : float
        |bs| is clamped to this many standard deviations.
    gradient_sigma, coarse_sigma : float
        Gaussian blur (reference pixels) of the fine and the coarse level: the template, its
        modes and the image (by the same amount scaled to the image) are blurred, 0: none. A
        blurred coarse level widens the basin (from ≈ 10 to ≈ 20 px jumps of a 200-px face
        between frames); the fine level then refines on the raw pixels.
    coarse_modes : int or None
        The blurred coarse level fits the similarity and only this many largest-variance
        shape modes (None: all).
    prior_noise : float
        Grey-level noise sd σ of the MAP shape prior: the fit minimises
        ``Σ e² + σ² Σ bs²/shape_var`` (0: maximum likelihood, no prior).
    gain_range : (float, float)
        With ``lighting``, the range of grey gain the residual may explain away.

    Returns
    -------
    TrackerModel
    """
    x0 = np.ascontiguousarray(ref_shape, dtype=np.float64)
    n = len(x0)
    if x0.ndim != 2 or x0.shape[1] != 2:
        raise ModelError(f"ref_shape must be (n, 2), got {x0.shape}")
    ps = np.ascontiguousarray(shape_modes, dtype=np.float64)
    if ps.ndim != 2 or ps.shape[0] != 2 * n:
        raise ModelError(f"shape_modes must be ({2 * n}, Ks), got {ps.shape}")
    var = np.asarray(shape_var, dtype=np.float64).reshape(-1)
    if var.shape != (ps.shape[1],) or not np.all(np.isfinite(var)) or np.any(var < 0):
        raise ModelError(f"shape_var must be ({ps.shape[1]},) finite and non-negative")
    sampler = build_sampler(x0.astype(np.float32), triangles, size=ref_size)
    p_count = sampler.n_pixels
    g0 = np.ascontiguousarray(tex_mean, dtype=np.float32)
    pg = np.asarray(tex_modes, dtype=np.float32)
    if g0.shape != (p_count, 3):
        raise ModelError(f"tex_mean must be ({p_count}, 3) for this mesh, got {g0.shape}")
    if pg.ndim != 3 or pg.shape[:2] != (3, p_count):
        raise ModelError(f"tex_modes must be (3, {p_count}, Kg), got {pg.shape}")
    if coarse_stride < 1:
        raise UsageError("coarse_stride must be ≥ 1")
    gw = np.asarray(GREY_WEIGHTS, dtype=np.float64)
    template = (g0.astype(np.float64) @ gw).astype(np.float64)

    sim, sim_coef = geometry.similarity_basis(x0)
    # The fit needs shape modes apart from the similarities. An appearance model whose pose comes
    # from a subset of points (the trainer's rigid points) has modes that carry a little
    # similarity; removing it changes no reachable shape, since the similarities are fitted too.
    ps = ps - sim @ (sim.T @ ps)
    q, r = np.linalg.qr(ps)
    ps = np.ascontiguousarray(q * np.where(np.diag(r) < 0, -1.0, 1.0))
    basis = np.ascontiguousarray(np.hstack([sim, ps]))
    kp = basis.shape[1]
    # Warp Jacobian at each pixel: barycentric mix of its triangle's corner displacements.
    corners = sampler.triangles[sampler.tri_index]  # (P, 3)
    b3 = basis.reshape(n, 2, kp)
    jac = np.zeros((p_count, 2, kp))
    for j in range(3):
        jac += sampler.bary[:, j, None, None].astype(np.float64) * b3[corners[:, j]]

    grey_modes = np.hstack([gw[c] * pg[c].astype(np.float64) for c in range(3)])
    bias = [np.ones((p_count, 1))] if lighting else []
    all_px = np.arange(p_count)
    grid = (sampler.rows % coarse_stride == 0) & (sampler.cols % coarse_stride == 0)
    medium = np.nonzero(grid)[0]
    if coarse_sigma > 0:
        # Away from the mesh border by 2σ: there the blurred image mixes in the background
        # while the blurred template extends its border texels, which biases the coarse fit.
        from scipy import ndimage

        inside = ndimage.distance_transform_edt(np.pad(sampler.mask, 1))[1:-1, 1:-1]
        grid &= inside[sampler.rows, sampler.cols] > 2 * coarse_sigma
    sub = np.nonzero(grid)[0]
    # A mode of zero variance is clamped to 0 (and, with a prior, pinned there).
    lam = np.concatenate([np.zeros(4), prior_noise**2 / np.maximum(var, 1e-12)])
    levels, apps = [], []
    # The blurred level fits the similarity and the coarse_modes largest-variance modes only:
    # blur cannot resolve the small ones, which would otherwise wander.
    n_coarse = ps.shape[1] if coarse_modes is None else min(int(coarse_modes), ps.shape[1])
    top = 4 + np.sort(np.argsort(-var, kind="stable")[:n_coarse])
    every = np.arange(4 + ps.shape[1])
    for sel, sigma, active in (
        (sub, coarse_sigma, np.concatenate([np.arange(4), top])),
        (medium, gradient_sigma, every),
        (all_px, gradient_sigma, every),
    ):
        # A blurred level fits the blurred image to the blurred model: a wider basin.
        tmpl = _smooth(template, sampler, sigma)
        modes = _smooth(grey_modes, sampler, sigma)
        gain = [tmpl[:, None]] if lighting else []
        app = _orthonormal_columns(np.hstack([modes, *bias, *gain]))
        sd = _steepest_descent(tmpl, sampler, jac)
        levels.append(_pixel_set(sel, sampler, tmpl, sd, app, sigma, lam, active))
        apps.append(app)
    app = apps[-1]

    # The residual's projection: the model's modes and a bias; the gain only within
    # gain_range, or a flat patch (gain 0, e.g. samples clamped outside the frame) would
    # look like a perfect fit.
    res = _orthonormal_columns(np.hstack([grey_modes, *bias]))
    t_res = template - res @ (res.T @ template)
    res_t = np.vstack([res.T, t_res[None]]) if lighting else res.T
    vt_ptr, vt_idx = _vertex_triangles(sampler.triangles, n)
    return TrackerModel(
        ref_shape=sampler.ref_points,
        ref_size=sampler.size,
        triangles=sampler.triangles,
        shape_modes=ps,
        shape_var=var,
        tex_mean=g0,
        tex_modes_t=np.ascontiguousarray(pg.transpose(0, 2, 1)),
        ws=float(ws),
        wg=float(wg),
        sampler=sampler,
        sim_basis=sim,
        sim_coef=sim_coef,
        basis=basis,
        shape_limit=clamp_sd * np.sqrt(var),
        app_t=np.ascontiguousarray(app.T, dtype=np.float32),
        res_t=np.ascontiguousarray(res_t, dtype=np.float32),
        gain_range=(float(gain_range[0]), float(gain_range[1])) if lighting else (1.0, 1.0),
        template_norm2=float(t_res @ t_res) if lighting else 0.0,
        levels=tuple(levels),
        vt_ptr=vt_ptr,
        vt_idx=vt_idx,
        grey_weights=gw.astype(np.float32),
    )


#: The Restyler's per-frame fit from the landmarker's points, and the trainer's calibration of
#: the residual threshold with it: two iterations at full resolution (the landmarker's points
#: are within ≈ 1 px; more iterations moved the points no closer to the truth on the synthetic
#: actor, and the residual separates a hidden mouth from a clear face as well).
JUDGE_ITERATIONS: tuple[int, int, int] = (0, 0, 2)


#: The most a fit may change the mesh's size from where it started (ratio of RMS spreads):
#: beyond it the fit has collapsed or exploded and is reported unfit (residual inf).
MAX_SCALE_CHANGE = 1.25


def _spread(points: np.ndarray) -> float:
    c = points - points.mean(axis=0)
    return float(np.sqrt((c * c).sum() / len(points)))


@dataclass(frozen=True)
class Fit:
    """One frame's fit.

    Attributes
    ----------
    points : (n, 2) float32 ndarray
        The fitted mesh, x, y image pixels (SUBSET order).
    pose : (2, 3) float64 ndarray
        The similarity reference → image (inverse of the least-squares similarity of
        ``points`` onto the mean shape, as the contract normalises).
    bs : (Ks,) float64 ndarray
        Shape parameters of the normalised shape.
    y : (K,) float32 ndarray
        ``[ws·bs ; wg·bg[0] ; wg·bg[1] ; wg·bg[2]]``, bg the RGB texture sampled at ``points``
        projected onto Pg.
    residual : float
        RMS grey-level error of the texture at ``points`` with the model's texture modes, a
        grey bias and a gain within the model's ``gain_range`` projected out, over all
        texture pixels (grey levels, 0..255 scale).
    iterations : int
    converged : bool
        The last iteration (of the fine level) moved no vertex by more than the tolerance.
    history : tuple of float
        RMS grey error (not projected) before each iteration, coarse then fine: a diagnostic.
    """

    points: np.ndarray
    pose: np.ndarray
    bs: np.ndarray
    y: np.ndarray
    residual: float
    iterations: int
    converged: bool
    history: tuple[float, ...] = field(default=(), repr=False)
    #: (P, 3) float32 RGB texture sampled at ``points``: the tracker's buffer, valid until its
    #: next call (copy it to keep it).
    texture: np.ndarray | None = field(default=None, repr=False, compare=False)


class EigenTracker:
    """Fit a :class:`TrackerModel` to frames, each warm-started from the previous fit.

    Parameters
    ----------
    model : TrackerModel
    iterations : tuple of int
        Iterations per level and tracked frame, at most (each level stops early): blurred
        coarse grid, unblurred coarse grid, every pixel. A (coarse, fine) pair skips the
        middle level.
    start_iterations : tuple of int
        The same for :meth:`start`, whose initial points are rougher.
    update : {"compositional", "additive"}
        The additive rule applies a reference-frame increment to the image-frame similarity
        as is, so its steps are off by the pose's scale and rotation: measured, it converges
        (2–3× more slowly) for faces 0.5–3× the reference size rolled up to 30°, and fails
        from ≈ 60° of roll. The compositional rule converged at every scale and roll tried.
    tol : float
        A fine iteration that moves no vertex more than ``tol`` px ends the fit (converged).
    coarse_tol : float
        The blurred level hands over to the next once no vertex moves more than this (px);
        the unblurred ones use ``tol``.
    roi_margin : float
        The grey frame is made only in the mesh's box grown by this share of its size (at
        least 8 px); it is redone if the mesh leaves it during the fit.

    Not thread-safe: one tracker per stream.
    """

    def __init__(
        self,
        model: TrackerModel,
        *,
        iterations: tuple[int, ...] = (4, 4, 2),
        start_iterations: tuple[int, ...] = (15, 10, 5),
        update: UpdateRule = "compositional",
        tol: float = 0.1,
        coarse_tol: float = 0.5,
        roi_margin: float = 0.08,
    ) -> None:
        if update not in ("compositional", "additive"):
            raise UsageError(f"update must be 'compositional' or 'additive', got {update!r}")
        self.model = model
        self.iterations = self._schedule(iterations)
        self.start_iterations = self._schedule(start_iterations)
        self.update = update
        self.tol = float(tol)
        self.coarse_tol = float(coarse_tol)
        self.roi_margin = float(roi_margin)
        m = model
        n, kp = m.n_points, m.basis.shape[1]
        self._x0 = np.ascontiguousarray(m.ref_shape, dtype=np.float64)
        self._pts = np.zeros((n, 2))
        self._tmp = np.zeros((n, 2))
        self._bs = np.zeros(m.n_shape)
        self._aff = np.zeros((len(m.triangles), 2, 3))
        self._aff32 = np.zeros((len(m.triangles), 6), np.float32)
        self._delta = np.zeros(kp, np.float32)
        self._err = [np.zeros(level.n_pixels, np.float32) for level in m.levels]
        self._tex = np.zeros((m.sampler.n_pixels, 3), np.float32)
        self._proj = np.zeros(m.res_t.shape[0], np.float32)
        self._bg = np.zeros((3, m.n_texture), np.float32)
        self._diff = np.zeros(m.sampler.n_pixels, np.float32)
        self._w = tuple(np.float32(v) for v in m.grey_weights)
        self._grey: np.ndarray | None = None
        self._half: np.ndarray | None = None
        c0 = self._x0 - self._x0.mean(axis=0)
        self._x0_spread = float(np.sum(c0 * c0))
        self._roi = (0, 0, 2, 2)
        # The residual per step of one fit, for the longer of the two schedules.
        self._history = np.zeros(max(sum(self.iterations), sum(self.start_iterations)))
        self._last: Fit | None = None

    def _schedule(self, iterations: tuple[int, ...]) -> tuple[int, ...]:
        """Iterations per level; a (coarse, fine) pair skips the unblurred coarse grid."""
        its = tuple(int(v) for v in iterations)
        if len(its) == 2 and len(self.model.levels) == 3:
            its = (its[0], 0, its[1])
        if len(its) != len(self.model.levels) or min(its) < 0 or sum(its) < 1:
            raise UsageError(
                f"iterations must be {len(self.model.levels)} non-negative counts per level"
                " (or a coarse, fine pair), at least one in all"
            )
        return its

    @property
    def last(self) -> Fit | None:
        """The previous fit, or None before :meth:`start` / after :meth:`reset`."""
        return self._last

    def reset(self) -> None:
        """Forget the previous fit (the next frame needs :meth:`start`)."""
        self._last = None

    def resume(self, fit: Fit) -> None:
        """Continue from ``fit`` (another tracker's of the same model, on the previous frame)
        as from this tracker's own: the next :meth:`track` starts at its points."""
        if fit.points.shape != (self.model.n_points, 2):
            raise UsageError(f"fit must have ({self.model.n_points}, 2) points")
        self._last = fit

    @property
    def started(self) -> bool:
        """Whether there is a previous fit for :meth:`track` to start from."""
        return self._last is not None

    def start(self, image: np.ndarray, points: np.ndarray) -> Fit:
        """Fit from initial points, e.g. the generic landmarker's.

        Parameters
        ----------
        image : (H, W, 3) uint8 ndarray, RGB
        points : (468, 2) or (n, 2) ndarray
            x, y image pixels: all 468 face-mesh landmarks, or the n-point subset.
        """
        pts = self._check_points(points)
        img = self._check_image(image)
        self._pts[:] = pts
        K.fit_model(
            self._pts, self._x0, self.model.shape_modes, self.model.shape_limit, self._bs, self._pts
        )
        return self._fit(img, self.start_iterations)

    def measure(self, image: np.ndarray, points: np.ndarray) -> Fit:
        """y and the residual at given points, without fitting (the tracker's state is kept).

        What a trainer can use to set the "not this person" residual threshold on its own
        frames with exactly the tracker's definition.

        Parameters
        ----------
        image : (H, W, 3) uint8 ndarray, RGB
        points : (468, 2) or (n, 2) ndarray of x, y
        """
        pts = self._check_points(points)
        img = self._check_image(image)
        saved = self._pts.copy()
        self._pts[:] = pts
        try:
            return self._finish(img, 0, False, ())
        finally:
            self._pts[:] = saved

    def track(self, image: np.ndarray) -> Fit:
        """Fit the next frame, starting from the previous fit.

        Raises
        ------
        UsageError
            Before :meth:`start` (or after :meth:`reset`).
        """
        if self._last is None:
            raise UsageError("the tracker has no previous fit: call start() first")
        img = self._check_image(image)
        self._pts[:] = self._last.points
        return self._fit(img, self.iterations)

    def _check_points(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim == 2 and pts.shape == (468, 2) and self.model.n_points != 468:
            pts = pts[SUBSET]
        if pts.shape != (self.model.n_points, 2) or not np.all(np.isfinite(pts)):
            raise InputError(f"points must be (468, 2) or ({self.model.n_points}, 2) finite x, y")
        return pts

    @staticmethod
    def _check_image(image: np.ndarray) -> np.ndarray:
        if (
            not isinstance(image, np.ndarray)
            or image.dtype != np.uint8
            or image.ndim != 3
            or image.shape[2] != 3
            or image.shape[0] < 2
            or image.shape[1] < 2
        ):
            raise InputError("image must be an (H, W, 3) uint8 RGB array")
        return image if image.flags.c_contiguous else np.ascontiguousarray(image)

    # ------------------------------------------------------------------------------------

    def _fit(self, img: np.ndarray, iterations: tuple[int, ...]) -> Fit:
        q = self._q_from_points() if self.update == "additive" else None
        roi = self._grey_roi(img)
        spread0 = _spread(self._pts)
        if q is not None:
            it, converged, history = self._fit_additive(img, roi, iterations, q)
        else:
            it, converged, history = self._fit_compositional(img, roi, iterations)
        fit = self._finish(img, it, converged, history)
        change = _spread(self._pts) / max(spread0, 1e-9)
        if not 1 / MAX_SCALE_CHANGE <= change <= MAX_SCALE_CHANGE:
            # A face does not grow or shrink this much within one fit: the fit collapsed (a
            # mesh shrunk onto a flat patch can fit a dim, textured face's template better than
            # the face itself). Unfit, so every caller falls back as for a lost face.
            fit = replace(fit, residual=float("inf"), converged=False)
        self._last = fit
        return fit

    def _fit_compositional(
        self, img: np.ndarray, roi: tuple[int, int, int, int], iterations: tuple[int, ...]
    ) -> tuple[int, bool, tuple[float, ...]]:
        """The levels' steps, each level's run in one kernel call (:func:`K.fit_level`): called
        step by step from Python, the arguments' checks cost more than a step's pixel work."""
        m = self.model
        h, w = img.shape[:2]
        if self._history.size < sum(iterations):
            # The kernel writes a step's residual unchecked: a schedule set after __init__ must
            # not run past the buffer.
            self._history = np.zeros(sum(iterations))
        history = self._history
        it = 0
        converged = False
        last = len(m.levels) - 1
        for li, (level, n_it) in enumerate(zip(m.levels, iterations, strict=True)):
            tol = self.coarse_tol if level.sigma > 0 else self.tol
            src = self._level_grey(level, roi)
            left = n_it
            while left > 0:
                steps, done, moved_out = K.fit_level(
                    *src, roi, w, h, self._pts, m.triangles, m.sampler.tri_inv, self._aff,
                    self._aff32, level.tri_idx, level.cols, level.rows, level.template,
                    level.update, level.prior, m.basis, m.vt_ptr, m.vt_idx, self._x0,
                    m.shape_modes, m.shape_limit, self._bs, self._err[li], self._delta,
                    self._tmp, left, tol, history, it,
                )
                it += steps
                left -= steps
                if moved_out:
                    roi = self._grey_roi(img)
                    src = self._level_grey(level, roi)
                if done:
                    converged = li == last
                    break
        return it, converged, tuple(history[:it].tolist())

    def _fit_additive(
        self, img: np.ndarray, roi: tuple[int, int, int, int], iterations: tuple[int, ...],
        q: np.ndarray,
    ) -> tuple[int, bool, tuple[float, ...]]:
        """menpofit's additive rule, step by step (a baseline for the compositional one)."""
        m = self.model
        it = 0
        converged = False
        history = []
        last = len(m.levels) - 1
        for li, (level, n_it) in enumerate(zip(m.levels, iterations, strict=True)):
            src = self._level_grey(level, roi)
            for _ in range(n_it):
                sse = K.iterate(
                    *src, self._pts, m.triangles, m.sampler.tri_inv, self._aff, self._aff32,
                    level.tri_idx, level.cols, level.rows, level.template, level.update,
                    level.prior, self._bs, self._err[li], self._delta,
                )
                history.append(float(np.sqrt(sse / level.n_pixels)))
                move = self._update_additive(q)
                it += 1
                if not self._inside(roi, img.shape):
                    roi = self._grey_roi(img)
                    src = self._level_grey(level, roi)
                if move < (self.coarse_tol if level.sigma > 0 else self.tol):
                    converged = li == last
                    break
        return it, converged, tuple(history)

    def _grey_roi(self, img: np.ndarray) -> tuple[int, int, int, int]:
        """Convert the box around the current mesh (plus a margin for the fit's moves) to grey.

        Only this box of the preallocated grey frame is written and read.
        """
        h, w = img.shape[:2]
        if self._grey is None or self._grey.shape != (h, w):
            self._grey = np.zeros((h, w), np.uint8)
        lo = self._pts.min(axis=0)
        hi = self._pts.max(axis=0)
        margin = max(8.0, self.roi_margin * float(np.max(hi - lo)))
        x0 = int(min(max(np.floor(lo[0] - margin), 0), w - 2))
        y0 = int(min(max(np.floor(lo[1] - margin), 0), h - 2))
        x1 = int(max(min(np.ceil(hi[0] + margin) + 1, w), x0 + 2))
        y1 = int(max(min(np.ceil(hi[1] + margin) + 1, h), y0 + 2))
        # cv2's fixed-point Rec. 601 luma (the template's weights), rounded to uint8: ≈ 5×
        # faster than a numba loop over interleaved RGB, and the rounding (sd 0.3 grey
        # levels) is far below camera noise. It writes straight into the view.
        cv2.cvtColor(img[y0:y1, x0:x1], cv2.COLOR_RGB2GRAY, dst=self._grey[y0:y1, x0:x1])
        self._roi = (x0, y0, x1, y1)
        return self._roi

    def _level_grey(
        self, level: PixelSet, roi: tuple[int, int, int, int]
    ) -> tuple[np.ndarray, tuple[int, int, int, int], float, float, float]:
        """What a level samples: the grey frame, or for a blurred level the grey box halved
        (cv2.pyrDown, σ = 1 full-resolution px) and then blurred to the level's sigma at the
        pose's scale.

        Returns ``(buffer, valid box, ox, oy, sc)``: image point x is read at ``(x − ox)·sc``.
        Blurring at half resolution costs a quarter of a full-resolution Gaussian of σ ≈ 3 px
        (≈ 0.3 ms with one thread here).
        """
        assert self._grey is not None  # made by _grey_roi first
        if level.sigma <= 0:
            return self._grey, roi, 0.0, 0.0, 1.0
        x0, y0, x1, y1 = roi
        h, w = (y1 - y0 + 1) // 2, (x1 - x0 + 1) // 2
        if h < 2 or w < 2:
            return self._grey, roi, 0.0, 0.0, 1.0
        if self._half is None or self._half.shape[1] < h or self._half.shape[2] < w:
            # Room to grow, so a face coming closer does not reallocate every frame.
            self._half = np.zeros((2, 2 * h, 2 * w), np.uint8)
        half = cv2.pyrDown(self._grey[y0:y1, x0:x1], dst=self._half[0, :h, :w])
        c = self._pts - self._pts.mean(axis=0)
        target = level.sigma * float(np.sqrt(np.sum(c * c) / self._x0_spread))
        sigma = np.sqrt(max(target * target - 1.0, 0.0)) / 2  # in half-resolution pixels
        if sigma > 0.3:
            k = 2 * int(np.ceil(2.0 * sigma)) + 1  # ±2σ: cv2's default ±3σ costs 1.5× more
            half = cv2.GaussianBlur(
                half, (k, k), sigma, dst=self._half[1, :h, :w], borderType=cv2.BORDER_REPLICATE
            )
        return half, (0, 0, w, h), float(x0), float(y0), 0.5

    def _inside(self, roi: tuple[int, int, int, int], shape: tuple[int, ...]) -> bool:
        """Whether the mesh still lies in the grey box (or the box reaches the image edge)."""
        return bool(K.inside_box(self._pts, roi, shape[1], shape[0]))

    def _q_from_points(self) -> np.ndarray:
        """Similarity coordinates q in S* of the current points (after model projection)."""
        m = self.model
        K.fit_model(self._pts, self._x0, m.shape_modes, m.shape_limit, self._bs, self._pts)
        n_img = geometry.umeyama(self._x0, self._pts)
        return m.sim_basis.T @ (geometry.apply_similarity(n_img, self._x0) - self._x0).ravel()

    def _update_additive(self, q: np.ndarray) -> float:
        """menpofit's rule: subtract the increment from the parameters themselves."""
        m = self.model
        q -= self._delta[:4]
        self._bs -= self._delta[4:]
        np.clip(self._bs, -m.shape_limit, m.shape_limit, out=self._bs)
        a, b, tx, ty = m.sim_coef @ q
        nmat = np.array([[1.0 + a, -b, tx], [b, 1.0 + a, ty]])
        shape = self._x0 + (m.shape_modes @ self._bs).reshape(-1, 2)
        new = shape @ nmat[:, :2].T + nmat[:, 2]
        move = float(np.max(np.abs(new - self._pts)))
        self._pts[:] = new
        return move

    def _finish(self, img: np.ndarray, it: int, converged: bool, history: tuple[float, ...]) -> Fit:
        """Normalise as the contract does, sample the colour texture once, and score it."""
        m = self.model
        pts32 = self._pts.astype(np.float32)
        to_ref = geometry.umeyama(pts32, m.ref_shape)
        x = geometry.apply_similarity(to_ref, self._pts)
        bs = m.shape_modes.T @ (x - self._x0).ravel()
        tex = sample_texture(m.sampler, img, pts32, out=self._tex)
        wr, wg, wb = self._w
        proj = self._proj
        sse = K.grey_stats(tex, m.fine.template, wr, wg, wb, m.res_t, self._diff, proj)
        if m.template_norm2 > 0:
            # Best gain increment γ along the template's free direction, within gain_range.
            c = float(proj[-1])
            g = min(max(c / m.template_norm2, m.gain_range[0] - 1), m.gain_range[1] - 1)
            kr = len(proj) - 1
            sse += g * g * m.template_norm2 - 2 * g * c
        else:
            kr = len(proj)
        sse -= float(np.dot(proj[:kr], proj[:kr]))
        residual = float(np.sqrt(max(sse, 0.0) / m.sampler.n_pixels))
        K.texture_params(tex, m.tex_mean, m.tex_modes_t, self._diff, self._bg)
        y = np.empty(m.n_y, np.float32)
        y[: m.n_shape] = m.ws * bs
        y[m.n_shape :] = m.wg * self._bg.ravel()
        return Fit(
            points=pts32,
            pose=geometry.invert_similarity(to_ref),
            bs=bs,
            y=y,
            residual=residual,
            iterations=it,
            converged=converged,
            history=history,
            texture=tex,
        )
