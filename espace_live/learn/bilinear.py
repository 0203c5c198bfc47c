"""Bilinear style × content models (DESIGN §1; Tenenbaum & Freeman 2000; the paper §3.2, §4.2–4.3).

One canonical layout for training data: a ``(S, C, K)`` array ``Y3`` of S styles, C content
columns and column length K (a bundle of M frames has K = M·K_frame). The stacked matrix forms
of the paper are views of it, and :func:`vt` is the one vector transpose between them:

- :func:`stack`: ``(S·K, C)``, style blocks stacked vertically (eq. 6); row ``s·K + k``;
- :func:`stack_vt`: ``(C·K, S)``, its vector transpose (eq. 10); row ``c·K + k``.

The asymmetric model (eq. 7–8) gives each style a basis ``Wˢ`` (K × J) over a shared content
space; restyling is the change ``Δy`` of DESIGN §1 or the paper's absolute eq. 13. The symmetric
model (eq. 9–11) factors styles too: ``y^{sc}_k = Σᵢⱼ A[i, s] · W_k[i, j] · B[j, c]``, fitted by
alternating SVDs, which is a partial Tucker (HOOI) decomposition over the style and content modes.
Everything here is plain numpy; factors are unique only up to rotation and sign.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from espace_live.errors import UsageError

# --------------------------------------------------------------------------------------------
# Layouts


def vt(y: np.ndarray, *, k: int) -> np.ndarray:
    """Vector transpose (Tenenbaum & Freeman): transpose a block matrix of K-vectors.

    ``y`` is read as an ``A × B`` grid of column vectors of length ``k`` (row ``a·k + κ``,
    column ``b``); the result is the ``B × A`` grid, ``out[b·k + κ, a] = y[a·k + κ, b]``.
    ``vt(vt(y, k=k), k=k)`` is ``y`` exactly.

    Parameters
    ----------
    y : (A·k, B) ndarray
    k : int
        Length of one vector (block height).

    Returns
    -------
    (B·k, A) ndarray
    """
    y = np.asarray(y)
    if y.ndim != 2 or k < 1 or y.shape[0] % k:
        raise UsageError(f"vt needs a 2-D array with rows a multiple of k={k}, got {y.shape}")
    a = y.shape[0] // k
    b = y.shape[1]
    return y.reshape(a, k, b).transpose(2, 1, 0).reshape(b * k, a)


def stack(y3: np.ndarray) -> np.ndarray:
    """The paper's eq. 6 matrix: ``(S, C, K)`` → ``(S·K, C)``, style blocks stacked vertically."""
    s, c, k = _shape3(y3)
    return np.asarray(y3).transpose(0, 2, 1).reshape(s * k, c)


def stack_vt(y3: np.ndarray) -> np.ndarray:
    """The vector-transposed form (eq. 10): ``(S, C, K)`` → ``(C·K, S)``, content blocks stacked."""
    s, c, k = _shape3(y3)
    return np.asarray(y3).transpose(1, 2, 0).reshape(c * k, s)


def unstack(y: np.ndarray, *, k: int) -> np.ndarray:
    """Inverse of :func:`stack`: ``(S·K, C)`` → ``(S, C, K)``."""
    y = np.asarray(y)
    if y.ndim != 2 or k < 1 or y.shape[0] % k:
        raise UsageError(f"unstack needs (S·K, C) with K={k}, got {y.shape}")
    return y.reshape(y.shape[0] // k, k, y.shape[1]).transpose(0, 2, 1)


def _shape3(y3: np.ndarray) -> tuple[int, int, int]:
    shape = np.shape(y3)
    if len(shape) != 3 or min(shape) < 1:
        raise UsageError(f"training data must be a non-empty (S, C, K) array, got {shape}")
    return shape[0], shape[1], shape[2]


def _check_data(y3: np.ndarray) -> np.ndarray:
    y3 = np.asarray(y3, dtype=np.float64)
    _shape3(y3)
    if not np.isfinite(y3).all():
        raise UsageError("training data holds NaN or inf (leave out columns without a face)")
    return y3


def _top_rows(m: np.ndarray, n: int) -> np.ndarray:
    # First n rows of Vᵀ of SVD(m): an orthonormal basis of m's dominant row space.
    return np.linalg.svd(m, full_matrices=False)[2][:n]


# --------------------------------------------------------------------------------------------
# Asymmetric model


@dataclass(frozen=True)
class AsymmetricModel:
    """Style-specific bases over a shared content space (eq. 8), from :func:`fit_asymmetric`.

    Attributes
    ----------
    W : (S, K, J) ndarray
        Style bases ``Wˢ`` (the style blocks of ``(UΣ)[:, :J]``).
    B : (J, C) ndarray
        Content vectors of the training columns (first J rows of ``Vᵀ``).
    W_pinv : (S, J, K) ndarray
        ``pinv(Wˢ)`` per style, for eq. 12.
    singular_values : (min(S·K, C),) ndarray
        Every singular value of the stacked data, for choosing J.
    """

    W: np.ndarray
    B: np.ndarray
    W_pinv: np.ndarray
    singular_values: np.ndarray

    @property
    def n_styles(self) -> int:
        return int(self.W.shape[0])

    @property
    def column_length(self) -> int:
        return int(self.W.shape[1])

    @property
    def content_dim(self) -> int:
        return int(self.W.shape[2])


def read_rows(frame_length: int, read: int, bundle: int) -> np.ndarray | None:
    """(bundle·frame_length,) bool: the rows of a bundle column a content estimate reads, the
    first ``read`` of every frame's ``frame_length`` (the rest, the head's posture, is predicted,
    not read); None when every row is read."""
    if read >= frame_length:
        return None
    return np.tile(np.arange(frame_length) < read, bundle)


def ridge_pinv(w: np.ndarray, *, ridge: float, observed: np.ndarray | None = None) -> np.ndarray:
    """``(WᵀW + λI)⁻¹Wᵀ`` with ``λ = (ridge·σ_max(W))²``; ``ridge`` 0 is the pseudo-inverse.

    Parameters
    ----------
    w : (K, J) ndarray
    ridge : float
        Regularisation relative to W's largest singular value.
    observed : (K,) bool ndarray, optional
        The rows the content is read from; the others (the head's posture: predicted, not
        read) get zero columns.
    """
    if observed is not None:
        keep = np.asarray(observed, bool)
        out = np.zeros((w.shape[1], w.shape[0]))
        out[:, keep] = ridge_pinv(w[keep], ridge=ridge)
        return out
    if ridge <= 0:
        return np.linalg.pinv(w)
    u, sv, vh = np.linalg.svd(w, full_matrices=False)
    lam = (ridge * sv[0]) ** 2
    return (vh.T * (sv / (sv * sv + lam))) @ u.T


def fit_asymmetric(y3: np.ndarray, *, content_dim: int, ridge: float = 0.0,
                   observed: np.ndarray | None = None) -> AsymmetricModel:
    """Fit the asymmetric bilinear model: ``SVD(Y) = UΣVᵀ``, ``W = (UΣ)[:, :J]``, ``B = Vᵀ[:J]``.

    Parameters
    ----------
    y3 : (S, C, K) ndarray
        Training columns, styles first; columns of the same content index correspond.
    content_dim : int
        J, the content dimension.
    ridge : float
        Regularises each style's inverse (:func:`ridge_pinv`; 0 is eq. 12's pseudo-inverse).
        A style block Wˢ is not orthogonal; its small singular values amplify whatever part of
        a new observation the training content did not span, and the content estimate blows up.
    observed : (K,) bool ndarray, optional
        The rows of a column the content estimate reads (:func:`ridge_pinv`); default all.

    Returns
    -------
    AsymmetricModel

    Raises
    ------
    UsageError
        Fewer than J columns, J larger than S·K, or non-finite data.
    """
    y3 = _check_data(y3)
    s, c, k = y3.shape
    j = int(content_dim)
    if j < 1:
        raise UsageError(f"content dimension must be at least 1, got {j}")
    if c < j:
        raise UsageError(f"content dimension {j} needs at least {j} training columns, got {c}")
    if j > s * k:
        raise UsageError(f"content dimension {j} exceeds the stacked column length {s * k}")
    u, sv, vh = np.linalg.svd(stack(y3), full_matrices=False)
    w = (u[:, :j] * sv[:j]).reshape(s, k, j)
    pinv = np.stack([ridge_pinv(w[i], ridge=ridge, observed=observed) for i in range(s)])
    return AsymmetricModel(W=w, B=vh[:j].copy(), W_pinv=pinv, singular_values=sv)


def _weights(w: np.ndarray, n_styles: int, what: str) -> np.ndarray:
    w = np.asarray(w, dtype=np.float64)
    if w.shape != (n_styles,) or not np.isfinite(w).all():
        raise UsageError(f"{what} weights must be {n_styles} finite numbers, got shape {w.shape}")
    if abs(w.sum() - 1.0) > 1e-6:
        raise UsageError(f"{what} weights must sum to 1, got {w.sum():.6g}")
    return w


def _column(model: AsymmetricModel, y: np.ndarray) -> np.ndarray:
    y = np.asarray(y, dtype=np.float64)
    if y.ndim not in (1, 2) or y.shape[-1] != model.column_length:
        raise UsageError(
            f"y must be ({model.column_length},) or (N, {model.column_length}), got {y.shape}"
        )
    return y


def content(model: AsymmetricModel, y: np.ndarray, *, source_weights: np.ndarray) -> np.ndarray:
    """Content of a column of known (mixed) style: ``b = Σₛ wₛ · pinv(Wˢ) · y`` (eq. 12).

    Parameters
    ----------
    model : AsymmetricModel
    y : (K,) or (N, K) ndarray
        One column (a bundle, M·K_frame long) or N of them.
    source_weights : (S,) ndarray
        Source style mix, summing to 1.

    Returns
    -------
    (J,) or (N, J) ndarray
    """
    y = _column(model, y)
    w = _weights(source_weights, model.n_styles, "source")
    proj = np.einsum("s,sjk->jk", w, model.W_pinv)
    return np.asarray(y @ proj.T)


def _slice_basis(
    model: AsymmetricModel, weights: np.ndarray, rows: slice | np.ndarray | None
) -> np.ndarray:
    basis = np.einsum("s,skj->kj", weights, model.W)
    return basis if rows is None else basis[rows]


def restyle_delta(
    model: AsymmetricModel,
    y: np.ndarray,
    *,
    source_weights: np.ndarray,
    target_weights: np.ndarray,
    slice_rows: slice | np.ndarray | None = None,
) -> np.ndarray:
    """The change a restyle predicts (DESIGN §1): ``Δy = Σₜ vₜ Wᵗ_slice b − Σₛ wₛ Wˢ_slice b``.

    ``b`` is :func:`content` of ``y`` under the source mix. When the two mixes are equal Δy is
    exactly 0.

    Parameters
    ----------
    model : AsymmetricModel
    y : (K,) or (N, K) ndarray
        Column(s) in the source style.
    source_weights, target_weights : (S,) ndarray
        Style mixes, each summing to 1.
    slice_rows : slice or int ndarray, optional
        Rows of the column to return (the K_frame rows of the frame emitted); default all.

    Returns
    -------
    (R,) or (N, R) ndarray
        R the number of rows selected.
    """
    b = content(model, y, source_weights=source_weights)
    w = _weights(source_weights, model.n_styles, "source")
    v = _weights(target_weights, model.n_styles, "target")
    return np.asarray(b @ _slice_basis(model, v - w, slice_rows).T)


def absolute(
    model: AsymmetricModel,
    y: np.ndarray,
    *,
    source_weights: np.ndarray,
    target_weights: np.ndarray,
    slice_rows: slice | np.ndarray | None = None,
) -> np.ndarray:
    """The paper's eq. 13: ``y′ = Σₜ vₜ Wᵗ_slice b``, with b from the source mix (eq. 12).

    Same arguments and shapes as :func:`restyle_delta`; returns the restyled rows themselves.
    """
    b = content(model, y, source_weights=source_weights)
    v = _weights(target_weights, model.n_styles, "target")
    return np.asarray(b @ _slice_basis(model, v, slice_rows).T)


# --------------------------------------------------------------------------------------------
# Symmetric model


@dataclass(frozen=True)
class SymmetricModel:
    """Style vectors, content vectors and a shared interaction (eq. 9), from :func:`fit_symmetric`.

    Attributes
    ----------
    A : (I, S) ndarray
        Style vectors, one column per style (orthonormal rows).
    B : (J, C) ndarray
        Content vectors, one column per training column (orthonormal rows).
    W : (I·K, J) ndarray
        The interaction in Tenenbaum & Freeman's stacked form: block i (rows ``i·K … i·K+K−1``)
        maps content to the K-vector of style dimension i (eq. 11).
    iterations : int
        Alternations run (one alternation is an A update and a B update).
    errors : (iterations,) ndarray
        Relative reconstruction error ``‖Y − Ŷ‖ / ‖Y‖`` after each alternation.
    """

    A: np.ndarray
    B: np.ndarray
    W: np.ndarray
    iterations: int
    errors: np.ndarray

    @property
    def column_length(self) -> int:
        return int(self.W.shape[0] // self.A.shape[0])

    @property
    def core(self) -> np.ndarray:
        """The interaction as an ``(I, J, K)`` array: ``y_k = Σᵢⱼ a_i · core[i, j, k] · b_j``."""
        i, k = self.A.shape[0], self.column_length
        return self.W.reshape(i, k, -1).transpose(0, 2, 1)


def _symmetric_w(y: np.ndarray, a: np.ndarray, b: np.ndarray, k: int) -> np.ndarray:
    # eq. 11 with the paper's typo fixed: W = [[Y·Bᵀ]^VT · Aᵀ]^VT, (I·K) × J.
    return vt(vt(y @ b.T, k=k) @ a.T, k=k)


def _symmetric_y(w: np.ndarray, a: np.ndarray, b: np.ndarray, k: int) -> np.ndarray:
    # eq. 9: Y = [W^VT · A]^VT · B, (S·K) × C.
    return vt(vt(w, k=k) @ a, k=k) @ b


def fit_symmetric(
    y3: np.ndarray,
    *,
    style_dim: int,
    content_dim: int,
    max_iter: int = 100,
    tol: float = 1e-10,
) -> SymmetricModel:
    """Fit the symmetric bilinear model by alternating SVDs with the vector transpose.

    From ``B`` = first J rows of ``Vᵀ`` of ``SVD(Y)``, each alternation sets
    ``A ←`` first I rows of ``Vᵀ`` of ``SVD([Y·Bᵀ]^VT)`` and ``B ←`` first J rows of ``Vᵀ`` of
    ``SVD([Y^VT·Aᵀ]^VT)``; finally ``W = [[Y·Bᵀ]^VT·Aᵀ]^VT``. Each alternation cannot raise the
    reconstruction error (it is HOOI over the style and content modes). It stops when the content
    subspace no longer moves (a fixed point: with I = S this happens after one alternation, since
    A is then orthogonal and mixing style blocks leaves Y's row space unchanged), or when the
    relative error fell by no more than ``tol`` of itself (what matters when I < S).

    Parameters
    ----------
    y3 : (S, C, K) ndarray
        Training columns, a complete style × content grid.
    style_dim : int
        I, with 1 ≤ I ≤ S.
    content_dim : int
        J, with J ≤ C and J ≤ I·K.
    max_iter : int
        Most alternations.
    tol : float
        Relative error decrease below which the fit has converged.

    Returns
    -------
    SymmetricModel
    """
    y3 = _check_data(y3)
    s, c, k = y3.shape
    i_dim, j_dim = int(style_dim), int(content_dim)
    if not 1 <= i_dim <= s:
        raise UsageError(f"style dimension must be in 1..{s}, got {i_dim}")
    if j_dim < 1:
        raise UsageError(f"content dimension must be at least 1, got {j_dim}")
    if c < j_dim:
        raise UsageError(
            f"content dimension {j_dim} needs at least {j_dim} training columns, got {c}"
        )
    if j_dim > i_dim * k:
        raise UsageError(f"content dimension {j_dim} exceeds style dimension × K = {i_dim * k}")
    if max_iter < 1:
        raise UsageError(f"max_iter must be at least 1, got {max_iter}")
    y = stack(y3)
    y_vt = vt(y, k=k)
    norm = float(np.linalg.norm(y)) or 1.0
    b = _top_rows(y, j_dim)
    a = np.zeros((i_dim, s))
    errors: list[float] = []
    for _ in range(max_iter):
        a = _top_rows(vt(y @ b.T, k=k), i_dim)
        b_new = _top_rows(vt(y_vt @ a.T, k=k), j_dim)
        # How far the new content subspace lies outside the old one (sines of the angles).
        moved = float(np.linalg.norm(b_new - (b_new @ b.T) @ b))
        b = b_new
        w = _symmetric_w(y, a, b, k)
        errors.append(float(np.linalg.norm(y - _symmetric_y(w, a, b, k))) / norm)
        if moved <= 1e-12 * np.sqrt(j_dim):
            break
        if len(errors) > 1 and errors[-2] - errors[-1] <= tol * errors[-2]:
            break
    w = _symmetric_w(y, a, b, k)
    return SymmetricModel(A=a, B=b, W=w, iterations=len(errors), errors=np.asarray(errors))


def reconstruct(model: AsymmetricModel | SymmetricModel) -> np.ndarray:
    """The model's reconstruction of its training data, as an ``(S, C, K)`` array."""
    if isinstance(model, AsymmetricModel):
        return np.einsum("skj,jc->sck", model.W, model.B)
    k = model.column_length
    return unstack(_symmetric_y(model.W, model.A, model.B, k), k=k)


def fit_new_observation(
    model: SymmetricModel, y: np.ndarray, *, iters: int = 100
) -> tuple[np.ndarray, np.ndarray]:
    """Style and content of a column of unknown style and content (eq. 14–15).

    Starting from the mean training content vector, alternate
    ``a = pinv([W·b]^VT) · y`` (eq. 14) and ``b = pinv([W^VT·a]^VT) · y`` (eq. 15).
    Only the product of a and b is determined (a scale can move between them); this may stop
    in a local minimum on noisy data (the paper §4.4).

    Parameters
    ----------
    model : SymmetricModel
    y : (K,) ndarray
        The column.
    iters : int
        Number of alternations.

    Returns
    -------
    a : (I,) ndarray
        Style vector.
    b : (J,) ndarray
        Content vector.
    """
    k = model.column_length
    y = np.asarray(y, dtype=np.float64)
    if y.shape != (k,):
        raise UsageError(f"y must be ({k},), got {y.shape}")
    if iters < 1:
        raise UsageError(f"iters must be at least 1, got {iters}")
    w_vt = vt(model.W, k=k)
    b = model.B.mean(axis=1)
    a = np.zeros(model.A.shape[0])
    for _ in range(iters):
        a = np.linalg.pinv(vt((model.W @ b)[:, None], k=k)) @ y  # [W·b]^VT is K × I
        b = np.linalg.pinv(vt((w_vt @ a)[:, None], k=k)) @ y  # [W^VT·a]^VT is K × J
    return a, b


def render(model: SymmetricModel, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The column of style vector a and content vector b: ``y_k = Σᵢⱼ aᵢ core[i, j, k] bⱼ``."""
    return np.asarray(np.einsum("i,ijk,j->k", a, model.core, b))
