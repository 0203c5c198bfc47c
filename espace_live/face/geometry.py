"""Similarity transforms of 2-D point sets: Procrustes / Umeyama estimates and their algebra.

Points are ``(N, 2)`` arrays of x, y (x = column, y = row, pixel centres at integer coordinates).
A similarity is kept either as its parameters ``(scale, rotation, translation)`` — ``rotation`` a
``(2, 2)`` proper rotation matrix, ``translation`` a ``(2,)`` vector — mapping ``p`` to
``scale * rotation @ p + translation``, or as the equivalent ``(2, 3)`` matrix ``M`` that
``cv2.warpAffine`` takes (``p' = M[:, :2] @ p + M[:, 2]``).

The estimates are least squares and never return a reflection: in 2-D the optimal rotation has a
closed form (the angle of ``Σ conj(p)·q`` in complex notation), so no SVD sign fix is needed.
"""

from __future__ import annotations

import math

import numpy as np

from espace_live.errors import InputError

__all__ = [
    "apply_similarity",
    "compose_similarity",
    "generalized_procrustes",
    "invert_similarity",
    "procrustes",
    "rotation_matrix",
    "similarity_basis",
    "similarity_matrix",
    "similarity_params",
    "umeyama",
]


def _as_points(points: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InputError(f"{name} must be an (N, 2) array of x, y points, got shape {arr.shape}")
    return arr


def rotation_matrix(angle: float) -> np.ndarray:
    """The ``(2, 2)`` float64 matrix rotating x, y points by ``angle`` radians (x towards y)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def procrustes(
    points: np.ndarray, ref: np.ndarray, *, with_scale: bool = True
) -> tuple[float, np.ndarray, np.ndarray]:
    """The similarity that best maps ``points`` onto ``ref`` in least squares (no reflection).

    Parameters
    ----------
    points, ref : (N, 2) ndarray
        Corresponding x, y points, N ≥ 2 (N ≥ 1 when ``with_scale`` is False).
    with_scale : bool
        Estimate the scale (similarity); if False the scale is fixed at 1 (rigid motion).

    Returns
    -------
    scale : float
    rotation : (2, 2) float64 ndarray
        A proper rotation (determinant +1).
    translation : (2,) float64 ndarray
        Such that ``ref ≈ scale * points @ rotation.T + translation``.
    """
    p = _as_points(points, "points")
    q = _as_points(ref, "ref")
    if p.shape != q.shape or len(p) == 0:
        raise InputError(f"points {p.shape} and ref {q.shape} must be equal, non-empty shapes")
    mp, mq = p.mean(axis=0), q.mean(axis=0)
    pc, qc = p - mp, q - mq
    # Complex form: q ≈ z·p with z = s·e^{iθ}; least squares gives z ∝ Σ conj(p)·q.
    a = float(np.sum(pc[:, 0] * qc[:, 0] + pc[:, 1] * qc[:, 1]))
    b = float(np.sum(pc[:, 0] * qc[:, 1] - pc[:, 1] * qc[:, 0]))
    var_p = float(np.sum(pc * pc))
    if with_scale and var_p <= 1e-24:
        raise InputError("points are all coincident: the similarity is undefined")
    angle = math.atan2(b, a) if (a != 0.0 or b != 0.0) else 0.0
    scale = math.hypot(a, b) / var_p if with_scale else 1.0
    rot = rotation_matrix(angle)
    trans = mq - scale * (rot @ mp)
    return scale, rot, trans


def umeyama(src: np.ndarray, dst: np.ndarray, *, with_scale: bool = True) -> np.ndarray:
    """The least-squares similarity ``src → dst`` as a ``(2, 3)`` float64 matrix (no reflection).

    Parameters
    ----------
    src, dst : (N, 2) ndarray
        Corresponding x, y points.
    with_scale : bool
        Estimate the scale; if False a rigid motion is estimated.

    Returns
    -------
    (2, 3) float64 ndarray
        ``M`` with ``dst ≈ apply_similarity(M, src)``.
    """
    s, r, t = procrustes(src, dst, with_scale=with_scale)
    return similarity_matrix(s, r, t)


def similarity_matrix(
    scale: float, rotation: float | np.ndarray, translation: np.ndarray | tuple[float, float]
) -> np.ndarray:
    """Build the ``(2, 3)`` float64 matrix of a similarity.

    Parameters
    ----------
    scale : float
    rotation : float or (2, 2) ndarray
        An angle in radians, or a rotation matrix.
    translation : (2,) array-like
        x, y translation.
    """
    rot = rotation_matrix(float(rotation)) if np.ndim(rotation) == 0 else np.asarray(rotation)
    if rot.shape != (2, 2):
        raise InputError(f"rotation must be an angle or a (2, 2) matrix, got shape {rot.shape}")
    m = np.empty((2, 3))
    m[:, :2] = scale * rot
    m[:, 2] = np.asarray(translation, dtype=np.float64).reshape(2)
    return m


def similarity_params(m: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Split a ``(2, 3)`` similarity matrix into ``(scale, angle in radians, translation (2,))``."""
    m = np.asarray(m, dtype=np.float64)
    scale = math.hypot(m[0, 0], m[1, 0])
    angle = math.atan2(m[1, 0], m[0, 0])
    return scale, angle, m[:, 2].copy()


def apply_similarity(m: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Map x, y points through a ``(2, 3)`` matrix (any affine); keeps float32 inputs float32.

    Parameters
    ----------
    m : (2, 3) ndarray
    pts : (..., 2) ndarray of x, y

    Returns
    -------
    (..., 2) ndarray, float32 if ``pts`` is float32 else float64.
    """
    p = np.asarray(pts)
    m64 = np.asarray(m, dtype=np.float64)
    out = p @ m64[:, :2].T + m64[:, 2]
    return out.astype(np.float32) if p.dtype == np.float32 else out


def invert_similarity(m: np.ndarray) -> np.ndarray:
    """The inverse of a ``(2, 3)`` affine (similarity) matrix, as ``(2, 3)`` float64."""
    m = np.asarray(m, dtype=np.float64)
    a = m[:, :2]
    det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    if abs(det) < 1e-300:
        raise InputError("the transform is singular and has no inverse")
    ainv = np.array([[a[1, 1], -a[0, 1]], [-a[1, 0], a[0, 0]]]) / det
    out = np.empty((2, 3))
    out[:, :2] = ainv
    out[:, 2] = -ainv @ m[:, 2]
    return out


def compose_similarity(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """``outer ∘ inner`` as a ``(2, 3)`` matrix: first ``inner``, then ``outer``."""
    o = np.asarray(outer, dtype=np.float64)
    i = np.asarray(inner, dtype=np.float64)
    out = np.empty((2, 3))
    out[:, :2] = o[:, :2] @ i[:, :2]
    out[:, 2] = o[:, :2] @ i[:, 2] + o[:, 2]
    return out


def similarity_basis(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The infinitesimal similarities of a shape: scale, rotation, x and y shift.

    Parameters
    ----------
    points : (n, 2) ndarray of x, y

    Returns
    -------
    q : (2n, 4) float64 ndarray
        Orthonormal basis, in the flattened x0, y0, x1, y1, … order.
    coef : (4, 4) float64 ndarray
        Maps coordinates in ``q`` to (a, b, tx, ty) of ``[[1 + a, −b], [b, 1 + a]]`` and the shift:
        ``B·(coef @ c) = q @ c`` for the raw directions B.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    n = len(p)
    b = np.zeros((2 * n, 4))
    b[0::2, 0], b[1::2, 0] = p[:, 0], p[:, 1]
    b[0::2, 1], b[1::2, 1] = -p[:, 1], p[:, 0]
    b[0::2, 2] = 1.0
    b[1::2, 3] = 1.0
    q, r = np.linalg.qr(b)
    return np.ascontiguousarray(q), np.linalg.inv(r)


def generalized_procrustes(
    shapes: np.ndarray, *, max_iter: int = 50, tol: float = 1e-7
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Align a set of shapes to their common mean by similarities (generalised Procrustes).

    The mean is pinned so that the fit is unique: centred at the origin, with the orientation of
    the first shape and the root-mean-square size (distance of points from their centroid) of
    the average input shape, so it stays in the input's units (pixels).

    Parameters
    ----------
    shapes : (T, N, 2) ndarray
        T shapes of N x, y points.
    max_iter : int
        Iteration cap; the loop stops earlier when the mean moves less than ``tol`` (relative).
    tol : float

    Returns
    -------
    aligned : (T, N, 2) float64 ndarray
        Each shape mapped by its similarity into the mean's frame.
    mean : (N, 2) float64 ndarray
    transforms : (T, 2, 3) float64 ndarray
        ``aligned[k] = apply_similarity(transforms[k], shapes[k])``.
    """
    x = np.asarray(shapes, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 2 or x.shape[0] == 0:
        raise InputError(f"shapes must be a (T, N, 2) array, got shape {x.shape}")
    centred = x - x.mean(axis=1, keepdims=True)
    size = float(np.mean(np.sqrt(np.mean(np.sum(centred**2, axis=2), axis=1))))
    first = centred[0] * (
        size / max(float(np.sqrt(np.mean(np.sum(centred[0] ** 2, axis=1)))), 1e-300)
    )
    mean = first
    transforms = np.empty((len(x), 2, 3))
    aligned = np.empty_like(x)
    for _ in range(max_iter):
        for k in range(len(x)):
            transforms[k] = umeyama(x[k], mean)
            aligned[k] = apply_similarity(transforms[k], x[k])
        new = aligned.mean(axis=0)
        # Re-pin the mean to the first shape's orientation and the average size.
        new = apply_similarity(umeyama(new, first), new)
        delta = float(np.sqrt(np.mean(np.sum((new - mean) ** 2, axis=1)))) / size
        mean = new
        if delta < tol:
            break
    for k in range(len(x)):
        transforms[k] = umeyama(x[k], mean)
        aligned[k] = apply_similarity(transforms[k], x[k])
    return aligned, mean, transforms
