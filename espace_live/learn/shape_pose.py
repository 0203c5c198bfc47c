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
``a = Lᵀ b`` of the shape code b. L is learnt per person from the takes themselves: within a
take the pose is the camera's (or the head's) motion composed with the absorbed similarity;
the camera moves slowly and independently of what the face does, so after a high-pass over
about half a second the pose's variation regressed on the shape code's gives L. The restyle
then synthesises ``Δx = (Ps + E Lᵀ) Δb`` (E: the similarity's four generators at the
reference shape): the shape change with the pose change it brings.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from espace_live.errors import UsageError
from espace_live.face import mesh

if TYPE_CHECKING:
    from espace_live.learn.appearance import AppearanceModel

__all__ = ["HIGH_PASS_S", "RIDGE", "delta_basis", "fit_shape_pose", "generators", "head_poses",
           "high_pass", "model_head_poses", "pose_params", "runs"]

#: The high-pass window (seconds) that takes the camera's slow motion out of a take's poses
#: before the regression. Measured on the tuning actors with ground-truth points: 0.3, 0.5 and
#: 1.0 s gave a shape-only floor of 0.132, 0.132 and 0.135.
HIGH_PASS_S = 0.5
#: Ridge of the regression, relative to the mean variance of the high-passed shape codes.
RIDGE = 1e-3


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
    """L: the similarity the pose fit absorbs, per unit of each shape parameter.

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
            prm = pose_params(p[lo:hi], centre)
            hp = high_pass(prm, window)
            # The image-pixel shift back into reference pixels by each frame's own pose.
            inv = np.linalg.inv(p[lo:hi, :, :2])
            hp[:, :2] = np.einsum("fij,fj->fi", inv, hp[:, :2])
            xs.append(high_pass(b[lo:hi], window))
            ys.append(hp)
    ks = np.asarray(codes[0]).shape[1]
    if not xs or sum(len(x) for x in xs) < 4 * ks:
        raise UsageError("too few frames with a face to learn how expressions move the pose")
    x = np.concatenate(xs)
    y = np.concatenate(ys)
    gram = x.T @ x
    lam = float(ridge) * float(np.trace(gram)) / ks
    return np.linalg.solve(gram + lam * np.eye(ks), x.T @ y).astype(np.float32)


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
    return head_poses(poses, b, app.shape_pose, app.ref_shape,
                      mesh.pose_weights(app.pose_points))
