"""The similarity the pose fit takes from an expression, recovered from the shape.

Each frame's shape is normalised onto the reference by the similarity of its pose points
(:func:`~espace_live.learn.appearance.normalise`). No point of a face is rigid under
expression: a smile lifts the cheeks and the outline, knit brows pull the forehead down, a nod
on a stressed word shifts the relief. So the pose fit takes part of every expression into the
pose, the normalised shape keeps only the rest, and a restyle that maps the shape change back
through the *input's* pose loses that part: measured on the synthetic actors with ground-truth
points, a shape-only restyle fell from a residual ratio of 0.13 (the truth's own pose) to 0.56
(docs/method.md, "The pose an expression moves").

For small deformations the absorbed similarity is a linear function of the deformation, and
the deformation shows in the normalised shape too, so the absorbed part is a linear function
``a = Lᵀ b`` of the shape code b. L is learnt per person from the takes themselves. A pose is
the camera's (or the head's) motion composed with the absorbed similarity, and the camera moves
slowly and independently of what the face does, so after a high-pass over about half a second
the pose's variation regressed on the shape code's gives L. With several takes the regression
runs on the differences between takes at the same moment of the text
(:func:`fit_shape_pose_across`: a change of style, the change a restyle makes); with one take,
on the take's own variation (:func:`fit_shape_pose`). The restyle
then synthesises ``Δx = (Ps + E Lᵀ) Δb`` (E: the similarity's four generators at the
reference shape): the shape change with the pose change it brings; with several takes, plus
each style's own share of it (:func:`style_pose_change`: the pose a style holds or moves the
head to with what it shows).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from espace_live.errors import UsageError

if TYPE_CHECKING:
    from espace_live.learn.appearance import AppearanceModel

__all__ = ["HIGH_PASS_S", "RIDGE", "STYLE_RIDGE", "delta_basis", "fit_shape_pose",
           "fit_shape_pose_across", "generators", "head_poses", "high_pass", "model_head_poses",
           "pose_params", "runs", "style_pose_change"]

#: The high-pass window (seconds) that takes the camera's slow motion out of a take's poses
#: before the regression. Measured on the tuning actors with ground-truth points: 0.3, 0.5 and
#: 1.0 s gave a shape-only floor of 0.132, 0.132 and 0.135.
HIGH_PASS_S = 0.5
#: Ridge of the regression, relative to the mean variance of the high-passed shape codes.
RIDGE = 1e-3
#: Ridge of each style's own share (:func:`fit_shape_pose_across`), relative as :data:`RIDGE`:
#: 100× the shared map's, so a style keeps its own only where the takes show it. Chosen on the
#: tuning actors (six pairs each, product residual ratio, mean of four): the shared map alone
#: 0.506; 1e-3 0.492, 3e-2 0.474, **1e-1 0.474**, 1 0.487.
STYLE_RIDGE = 1e-1


def generators(ref_shape: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The similarity's generators at the reference shape, about the pose points' centre.

    Parameters
    ----------
    ref_shape : (n, 2) ndarray
        Reference-frame points, x, y.
    weights : (n,) ndarray
        The pose fit's point weights.

    Returns
    -------
    E : (4, n, 2) float64 ndarray
        Displacement of every point per unit of x shift, y shift (reference pixels), log scale
        and rotation (radians).
    centre : (2,) float64 ndarray
        The weighted centre the scale and rotation act about.
    """
    ref = np.asarray(ref_shape, np.float64)
    w = np.asarray(weights, np.float64)
    centre = (w / w.sum()) @ ref
    q = ref - centre
    e = np.zeros((4, len(ref), 2))
    e[0, :, 0] = 1.0
    e[1, :, 1] = 1.0
    e[2] = q
    e[3, :, 0], e[3, :, 1] = -q[:, 1], q[:, 0]
    return e, centre


def pose_params(poses: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """(F, 4) x, y of the reference centre in the image (pixels), log scale, rotation.

    Parameters
    ----------
    poses : (F, 2, 3) ndarray
        Similarities reference → image.
    centre : (2,) ndarray
        Reference-frame point whose image position is reported.
    """
    p = np.asarray(poses, np.float64)
    out = np.empty((len(p), 4))
    out[:, :2] = p[:, :, :2] @ np.asarray(centre, np.float64) + p[:, :, 2]
    out[:, 2] = np.log(np.hypot(p[:, 0, 0], p[:, 1, 0]))
    out[:, 3] = np.unwrap(np.arctan2(p[:, 1, 0], p[:, 0, 0]))
    return out


def high_pass(v: np.ndarray, window: int) -> np.ndarray:
    """``v`` minus its centred moving average over ``window`` frames (edges repeated)."""
    lo, hi = window // 2, window - 1 - window // 2
    pad = np.pad(v, ((lo, hi), (0, 0)), mode="edge")
    c = np.cumsum(np.vstack([np.zeros((1, v.shape[1])), pad]), axis=0)
    return v - (c[window:] - c[:-window]) / window


def runs(valid: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of each run of True."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], valid.astype(np.int8), [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def fit_shape_pose(
    codes: Sequence[np.ndarray],
    poses: Sequence[np.ndarray],
    ref_shape: np.ndarray,
    weights: np.ndarray,
    *,
    fps: Sequence[float],
    high_pass_s: float = HIGH_PASS_S,
    ridge: float = RIDGE,
) -> np.ndarray:
    """L from each take on its own: the high-passed pose regressed on the high-passed shape.

    The one-take estimate (a person who recorded one take). With tracked points it is biased:
    within a take the fast changes are the speech's and the tracker's own, and a tracker's pose
    error comes with a shape error that makes up for it, so the regression learns the tracker
    rather than the face. With several takes, :func:`fit_shape_pose_across` is the estimate.

    Parameters
    ----------
    codes : sequence of (F_t, Ks) ndarray
        Each take's shape parameters b (``Psᵀ(x − x0)``, not weighted by ``ws``); NaN rows
        have no face.
    poses : sequence of (F_t, 2, 3) ndarray
        Each take's poses, reference → image (NaN without a face).
    ref_shape : (n, 2) ndarray
    weights : (n,) ndarray
        The pose fit's point weights.
    fps : sequence of float
        Each take's frame rate.
    high_pass_s : float
        The high-pass window, seconds.
    ridge : float
        Relative ridge.

    Returns
    -------
    (Ks, 4) float32 ndarray
        ``a = Lᵀ b``: x, y shift (reference pixels), log scale and rotation taken into the pose.

    Raises
    ------
    UsageError
        Fewer usable frames than parameters.
    """
    if not len(codes) == len(poses) == len(fps):
        raise UsageError("give codes, poses and fps for every take")
    _, centre = generators(ref_shape, weights)
    xs, ys = [], []
    for b, p, rate in zip(codes, poses, fps, strict=True):
        b = np.asarray(b, np.float64)
        p = np.asarray(p, np.float64)
        window = max(3, round(high_pass_s * float(rate)))
        valid = np.isfinite(b).all(axis=1) & np.isfinite(p).all(axis=(1, 2))
        for lo, hi in runs(valid):
            if hi - lo < 2 * window:
                continue  # too short to tell the camera from the face
            hb, ha = _high_passed(b[lo:hi], p[lo:hi], centre, window)
            xs.append(hb)
            ys.append(ha)
    return _solve(xs, ys, np.asarray(codes[0]).shape[1], ridge)


def _high_passed(b: np.ndarray, poses: np.ndarray, centre: np.ndarray,
                 window: int) -> tuple[np.ndarray, np.ndarray]:
    """A run of frames' high-passed shape parameters and pose change (x, y shift in reference
    pixels, log scale, rotation): the camera's slow motion taken out."""
    hp = high_pass(pose_params(poses, centre), window)
    # The image-pixel shift back into reference pixels by each frame's own pose.
    inv = np.linalg.inv(poses[:, :, :2])
    hp[:, :2] = np.einsum("fij,fj->fi", inv, hp[:, :2])
    return high_pass(b, window), hp


def fit_shape_pose_across(
    codes: np.ndarray,
    poses: np.ndarray,
    ref_shape: np.ndarray,
    weights: np.ndarray,
    *,
    fps: float,
    high_pass_s: float = HIGH_PASS_S,
    ridge: float = RIDGE,
    style_ridge: float = STYLE_RIDGE,
) -> tuple[np.ndarray, np.ndarray]:
    """L, and each style's own share of it, from the differences between takes.

    Two takes of one text in two styles, frame by frame on the alignment, differ in shape by
    the change of expression and in pose by the pose it brings, plus the two cameras' motion,
    which is slow and has nothing to do with the text: with each take's pose and shape
    high-passed on its own (its camera taken out, as :func:`fit_shape_pose` does), the pose
    differences regressed on the shape differences give L. Measured with tracked points
    on the tuning actors, this estimate gives the pose change between styles back better than
    the one-take estimate (:func:`fit_shape_pose`), which learnt the tracker's own errors
    (docs/method.md, "L across takes").

    A style may also move the head its own way with what it shows (a happy speaker tilts the
    head with a smile, an angry one drops it with a frown): the pose of a take in style s is
    ``(L + M_s)ᵀ b``, and the difference between styles s and t is
    ``Lᵀ(b_t − b_s) + M_tᵀ b_t − M_sᵀ b_s``. The shared L and every M_s are fitted together, the
    M_s with the stronger ridge ``style_ridge`` so that a style keeps its own share only where
    the takes show it.

    Parameters
    ----------
    codes : (S, C, Ks) ndarray
        Each take's shape parameters b on the reference's C frames (NaN where unmatched).
    poses : (S, C, 2, 3) ndarray
        Each take's poses on the same frames, reference → image.
    ref_shape, weights
        As :func:`fit_shape_pose`.
    fps : float
        The reference take's frame rate.
    high_pass_s, ridge
        As :func:`fit_shape_pose`.
    style_ridge : float
        Relative ridge of the styles' own shares.

    Returns
    -------
    L : (Ks, 4) float32 ndarray
        As :func:`fit_shape_pose`.
    M : (S, Ks, 4) float32 ndarray
        Each take's style's own share, in the order of ``codes``.

    Raises
    ------
    UsageError
        Fewer than two takes, or too few matched frames.
    """
    b = np.asarray(codes, np.float64)
    p = np.asarray(poses, np.float64)
    if b.ndim != 3 or p.shape[:2] != b.shape[:2] or len(b) < 2:
        raise UsageError("give two or more takes' codes and poses on the same frames")
    n_styles, _, ks = b.shape
    _, centre = generators(ref_shape, weights)
    window = max(3, round(high_pass_s * float(fps)))
    # Each take's high-passed pose (its camera taken out on its own, the shift back in
    # reference pixels by the take's own pose) and shape, on the reference's frames.
    own_b = np.full(b.shape, np.nan)
    own_a = np.full((*b.shape[:2], 4), np.nan)
    for s in range(n_styles):
        valid = np.isfinite(b[s]).all(axis=1) & np.isfinite(p[s]).all(axis=(1, 2))
        for lo, hi in runs(valid):
            if hi - lo >= 2 * window:
                own_b[s, lo:hi], own_a[s, lo:hi] = _high_passed(b[s, lo:hi], p[s, lo:hi],
                                                                 centre, window)
    xs, ys = [], []
    for s in range(n_styles):
        for t in range(s + 1, n_styles):
            ok = np.isfinite(own_a[s]).all(axis=1) & np.isfinite(own_a[t]).all(axis=1)
            x = np.zeros((int(ok.sum()), (n_styles + 1) * ks))
            x[:, :ks] = own_b[t, ok] - own_b[s, ok]
            x[:, (t + 1) * ks : (t + 2) * ks] = own_b[t, ok]
            x[:, (s + 1) * ks : (s + 2) * ks] = -own_b[s, ok]
            xs.append(x)
            ys.append(own_a[t, ok] - own_a[s, ok])
    ridges = np.full((n_styles + 1) * ks, float(style_ridge))
    ridges[:ks] = float(ridge)
    sol = _solve(xs, ys, ks, ridges).reshape(n_styles + 1, ks, 4)
    return sol[0], sol[1:]


def style_pose_change(style_pose: np.ndarray, b: np.ndarray, db: np.ndarray,
                      source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The styles' own pose change of a restyle: ``Σ w_t M_tᵀ(b + Δb) − Σ w_s M_sᵀ b``.

    Parameters
    ----------
    style_pose : (S, Ks, 4) ndarray
        M of :func:`fit_shape_pose_across`, in the model's style order.
    b, db : (Ks,) or (T, Ks) ndarray
        The frame's (or each frame's) shape parameters and their change; the result is (4,)
        or (T, 4).
    source, target : (S,) ndarray
        Style weights of the input and of the output.
    """
    m = np.asarray(style_pose, np.float64)
    src = np.tensordot(np.asarray(source, np.float64), m, axes=1)  # (Ks, 4)
    tgt = np.tensordot(np.asarray(target, np.float64), m, axes=1)
    bb = np.asarray(b, np.float64)
    return np.asarray((bb + np.asarray(db, np.float64)) @ tgt - bb @ src)


def _solve(xs: list[np.ndarray], ys: list[np.ndarray], ks: int,
           ridge: float | np.ndarray) -> np.ndarray:
    """The ridge regression of ``ys`` on ``xs``; ``ridge`` per column (or one for all),
    relative to the mean variance of the first ``ks`` columns (the shape codes)."""
    if not xs or sum(len(x) for x in xs) < 4 * ks:
        raise UsageError("too few frames with a face to learn how expressions move the pose")
    x = np.concatenate(xs)
    y = np.concatenate(ys)
    gram = x.T @ x
    lam = np.broadcast_to(np.asarray(ridge, np.float64), len(gram))
    lam = lam * (float(np.trace(gram[:ks, :ks])) / ks)
    return np.linalg.solve(gram + np.diag(lam), x.T @ y).astype(np.float32)


def delta_basis(ps: np.ndarray, shape_pose: np.ndarray | None, ref_shape: np.ndarray,
                weights: np.ndarray) -> np.ndarray:
    """(2n, Ks) float32: the reference-frame displacement per unit of each shape parameter,
    the pose change it brings included (``Ps + E Lᵀ``; ``Ps`` when ``shape_pose`` is None)."""
    if shape_pose is None:
        return np.asarray(ps, np.float32)
    e, _ = generators(ref_shape, weights)
    flat = e.reshape(4, -1).T  # (2n, 4)
    return (np.asarray(ps, np.float64) + flat @ np.asarray(shape_pose, np.float64).T).astype(
        np.float32)


def head_poses(poses: np.ndarray, codes: np.ndarray, shape_pose: np.ndarray,
               ref_shape: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The poses with the similarity the expression brought taken out: the head's own.

    Parameters
    ----------
    poses : (F, 2, 3) or (2, 3) ndarray
        Similarities reference → image, as the pose fit gave them.
    codes : (F, Ks) or (Ks,) ndarray
        The frames' shape parameters b.
    shape_pose : (Ks, 4) ndarray
        L (:func:`fit_shape_pose`).
    ref_shape, weights
        As :func:`generators`.

    Returns
    -------
    ndarray, the shape of ``poses``
        ``P ∘ S(a)⁻¹`` with ``S(a)`` the reference-frame similarity of ``a = Lᵀ b`` about the pose
        points' centre (what the head posture is measured from, so that a posture does not carry
        the expression's share a second time).
    """
    p = np.asarray(poses, np.float64)
    single = p.ndim == 2
    p = p.reshape(-1, 2, 3)
    a = np.asarray(codes, np.float64).reshape(len(p), -1) @ np.asarray(shape_pose, np.float64)
    _, centre = generators(ref_shape, weights)
    k = np.exp(-a[:, 2])
    cos, sin = k * np.cos(-a[:, 3]), k * np.sin(-a[:, 3])
    inv = np.empty((len(p), 2, 3))
    inv[:, 0, 0], inv[:, 0, 1], inv[:, 1, 0], inv[:, 1, 1] = cos, -sin, sin, cos
    # S(a): x → c + s·R(x − c) + t, so S(a)⁻¹: x → c + R⁻¹(x − c − t)/s.
    shifted = centre[None] + a[:, :2]
    inv[:, :, 2] = centre[None] - np.einsum("fij,fj->fi", inv[:, :, :2], shifted)
    out = np.empty_like(p)
    out[:, :, :2] = p[:, :, :2] @ inv[:, :, :2]
    out[:, :, 2] = np.einsum("fij,fj->fi", p[:, :, :2], inv[:, :, 2]) + p[:, :, 2]
    return out[0] if single else out


def model_head_poses(app: AppearanceModel, poses: np.ndarray, y: np.ndarray) -> np.ndarray:
    """:func:`head_poses` for frames coded by ``app``: ``y`` (F, ≥K) or (≥K,) their codes
    (shape block first); the poses unchanged when the model has no ``shape_pose``."""
    if app.shape_pose is None:
        return np.asarray(poses, np.float64)
    b = np.asarray(y)[..., : app.Ks] / app.ws
    return head_poses(poses, b, app.shape_pose, app.ref_shape, app.pose_weights)
