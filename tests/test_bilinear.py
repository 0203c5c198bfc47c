"""Tests of espace_live.learn.bilinear: layouts, asymmetric and symmetric fits."""

from __future__ import annotations

import numpy as np
import pytest

from espace_live.errors import EspaceError, UsageError
from espace_live.learn import bilinear as bl


def _asymmetric_data(rng, s=3, c=40, k=12, j=4):
    w = rng.standard_normal((s, k, j))
    b = rng.standard_normal((j, c))
    return np.einsum("skj,jc->sck", w, b), w, b


def _symmetric_data(rng, s=4, c=30, k=6, i=2, j=3):
    a = rng.standard_normal((i, s))
    b = rng.standard_normal((j, c))
    core = rng.standard_normal((i, j, k))
    return np.einsum("is,jc,ijk->sck", a, b, core), a, b, core


def _principal_sines(x, y):
    """Sines of the principal angles between the row spaces of x and y (no cos² cancellation)."""
    qx = np.linalg.qr(x.T)[0]
    qy = np.linalg.qr(y.T)[0]
    return np.linalg.svd(qy - qx @ (qx.T @ qy), compute_uv=False)


# ------------------------------------------------------------------------------------------
# Layouts


def test_vt_twice_is_identity():
    rng = np.random.default_rng(0)
    for a, k, b in [(3, 5, 7), (1, 4, 2), (6, 1, 3)]:
        y = rng.standard_normal((a * k, b))
        once = bl.vt(y, k=k)
        assert once.shape == (b * k, a)
        np.testing.assert_array_equal(bl.vt(once, k=k), y)


def test_stacked_forms_match_the_canonical_array():
    rng = np.random.default_rng(1)
    s, c, k = 3, 5, 4
    y3 = rng.standard_normal((s, c, k))
    stacked = bl.stack(y3)
    direct = np.zeros((s * k, c))
    direct_vt = np.zeros((c * k, s))
    for si in range(s):
        for ci in range(c):
            direct[si * k : (si + 1) * k, ci] = y3[si, ci]
            direct_vt[ci * k : (ci + 1) * k, si] = y3[si, ci]
    np.testing.assert_array_equal(stacked, direct)
    np.testing.assert_array_equal(bl.stack_vt(y3), direct_vt)
    np.testing.assert_array_equal(bl.vt(stacked, k=k), direct_vt)
    np.testing.assert_array_equal(bl.unstack(stacked, k=k), y3)


def test_vt_rejects_bad_block_size():
    with pytest.raises(UsageError):
        bl.vt(np.zeros((7, 2)), k=3)


# ------------------------------------------------------------------------------------------
# Asymmetric model


def test_asymmetric_reconstruction_exact_at_true_j():
    rng = np.random.default_rng(2)
    y3, _, _ = _asymmetric_data(rng)
    model = bl.fit_asymmetric(y3, content_dim=4)
    assert model.W.shape == (3, 12, 4) and model.B.shape == (4, 40)
    assert model.W_pinv.shape == (3, 4, 12)
    np.testing.assert_allclose(bl.reconstruct(model), y3, atol=1e-10)
    # One dimension fewer cannot reproduce rank-4 data.
    small = bl.fit_asymmetric(y3, content_dim=3)
    assert np.abs(bl.reconstruct(small) - y3).max() > 1e-3
    np.testing.assert_allclose(model.B @ model.B.T, np.eye(4), atol=1e-12)


def test_asymmetric_restyle_reproduces_the_other_style():
    rng = np.random.default_rng(3)
    y3, w_true, _ = _asymmetric_data(rng)
    model = bl.fit_asymmetric(y3, content_dim=4)
    e = np.eye(3)
    # A training column, and a new content never seen in training.
    b_new = rng.standard_normal(4)
    for s, t in [(0, 1), (2, 0), (1, 1)]:
        for y_s, y_t in [(y3[s, 7], y3[t, 7]), (w_true[s] @ b_new, w_true[t] @ b_new)]:
            delta = bl.restyle_delta(model, y_s, source_weights=e[s], target_weights=e[t])
            np.testing.assert_allclose(y_s + delta, y_t, atol=1e-9)
            out = bl.absolute(model, y_s, source_weights=e[s], target_weights=e[t])
            np.testing.assert_allclose(out, y_t, atol=1e-9)


def test_asymmetric_restyle_of_a_mix_and_slices():
    rng = np.random.default_rng(4)
    y3, w_true, _ = _asymmetric_data(rng)
    model = bl.fit_asymmetric(y3, content_dim=4)
    b = rng.standard_normal(4)
    # One source style to a target mix: exact.
    src = np.array([0.0, 1.0, 0.0])
    tgt = np.array([0.0, 0.5, 0.5])
    y = w_true[1] @ b
    expected = np.einsum("s,skj,j->k", tgt, w_true, b) - y
    delta = bl.restyle_delta(model, y, source_weights=src, target_weights=tgt)
    np.testing.assert_allclose(delta, expected, atol=1e-9)
    rows = slice(4, 8)
    part = bl.restyle_delta(model, y, source_weights=src, target_weights=tgt, slice_rows=rows)
    np.testing.assert_allclose(part, delta[rows], atol=1e-12)
    # A batch of columns gives a batch of deltas.
    batch = bl.restyle_delta(model, np.stack([y, 2 * y]), source_weights=src, target_weights=tgt)
    np.testing.assert_allclose(batch, [delta, 2 * delta], atol=1e-9)
    # A source mix follows DESIGN §1's formula, b = Σ wₛ pinv(Wˢ) y (linear in the weights, so
    # it exports with fixed pseudo-inverses; exact only for a single source style).
    src = np.array([0.25, 0.75, 0.0])
    b_mix = sum(src[s] * np.linalg.pinv(model.W[s]) @ y for s in range(3))
    expected = sum((tgt[s] - src[s]) * model.W[s] @ b_mix for s in range(3))
    delta = bl.restyle_delta(model, y, source_weights=src, target_weights=tgt)
    np.testing.assert_allclose(delta, expected, atol=1e-9)


def test_restyle_with_source_equal_target_is_exactly_zero():
    rng = np.random.default_rng(5)
    y3, _, _ = _asymmetric_data(rng)
    y3 = y3 + 0.1 * rng.standard_normal(y3.shape)  # noise outside the content space
    model = bl.fit_asymmetric(y3, content_dim=4)
    for w in (np.array([1.0, 0, 0]), np.array([0.2, 0.3, 0.5])):
        delta = bl.restyle_delta(model, y3[1, 3], source_weights=w, target_weights=w)
        assert np.all(delta == 0)


def test_content_of_known_style():
    rng = np.random.default_rng(6)
    y3, _, _ = _asymmetric_data(rng)
    model = bl.fit_asymmetric(y3, content_dim=4)
    b = bl.content(model, y3[2, 11], source_weights=np.eye(3)[2])
    np.testing.assert_allclose(b, model.B[:, 11], atol=1e-10)


def test_fewer_columns_than_content_dim_is_an_error():
    y3 = np.zeros((3, 5, 12))
    with pytest.raises(UsageError) as info:
        bl.fit_asymmetric(y3, content_dim=10)
    assert isinstance(info.value, ValueError) and isinstance(info.value, EspaceError)
    with pytest.raises(UsageError):
        bl.fit_symmetric(y3, style_dim=3, content_dim=10)


def test_bad_weights_and_data_are_errors():
    rng = np.random.default_rng(7)
    y3, _, _ = _asymmetric_data(rng)
    model = bl.fit_asymmetric(y3, content_dim=4)
    with pytest.raises(UsageError):
        bl.content(model, y3[0, 0], source_weights=np.array([0.5, 0.2, 0.2]))
    with pytest.raises(UsageError):
        bl.content(model, y3[0, 0], source_weights=np.array([1.0, 0.0]))
    with pytest.raises(UsageError):
        bl.content(model, y3[0, 0, :5], source_weights=np.eye(3)[0])
    bad = y3.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(UsageError):
        bl.fit_asymmetric(bad, content_dim=4)


# ------------------------------------------------------------------------------------------
# Symmetric model


def test_symmetric_full_style_dim_converges_in_one_step():
    rng = np.random.default_rng(8)
    y3, _, _ = _asymmetric_data(rng, s=3, c=40, k=12, j=4)
    model = bl.fit_symmetric(y3, style_dim=3, content_dim=4)
    assert model.iterations == 1
    assert model.A.shape == (3, 3) and model.B.shape == (4, 40) and model.W.shape == (36, 4)
    np.testing.assert_allclose(bl.reconstruct(model), y3, atol=1e-10)
    # With I = S the symmetric fit is the asymmetric one, also on data it cannot fit exactly.
    noisy = y3 + 0.3 * rng.standard_normal(y3.shape)
    sym = bl.fit_symmetric(noisy, style_dim=3, content_dim=4)
    asym = bl.fit_asymmetric(noisy, content_dim=4)
    assert sym.iterations == 1
    np.testing.assert_allclose(bl.reconstruct(sym), bl.reconstruct(asym), atol=1e-10)


def test_symmetric_recovers_exact_low_rank_data():
    rng = np.random.default_rng(9)
    y3, a_true, b_true, _ = _symmetric_data(rng, s=4, c=30, k=6, i=2, j=3)
    model = bl.fit_symmetric(y3, style_dim=2, content_dim=3)
    np.testing.assert_allclose(bl.reconstruct(model), y3, atol=1e-10)
    assert np.all(_principal_sines(model.A, a_true) < 1e-8)
    assert np.all(_principal_sines(model.B, b_true) < 1e-8)
    assert model.errors[-1] < 1e-12


def _hooi(y3, i_dim, j_dim, iters=3000):
    """Partial Tucker over modes 0 (style) and 1 (content), written with tensordot unfoldings."""
    s, c, _ = y3.shape

    def leading(unfolded, n):
        return np.linalg.svd(unfolded, full_matrices=False)[0][:, :n]

    u_c = leading(np.moveaxis(y3, 1, 0).reshape(c, -1), j_dim)  # HOSVD start
    u_s = None
    for _ in range(iters):
        proj_c = np.tensordot(y3, u_c, axes=([1], [0]))  # (S, K, J)
        u_s = leading(proj_c.reshape(s, -1), i_dim)
        proj_s = np.tensordot(y3, u_s, axes=([0], [0]))  # (C, K, I)
        new_c = leading(proj_s.reshape(c, -1), j_dim)
        done = np.linalg.norm(new_c - u_c @ (u_c.T @ new_c)) < 1e-14
        u_c = new_c
        if done:
            break
    core = np.einsum("sck,si,cj->ijk", y3, u_s, u_c)
    return np.einsum("ijk,si,cj->sck", core, u_s, u_c)


def test_symmetric_fit_matches_partial_tucker():
    rng = np.random.default_rng(10)
    y3, _, _, _ = _symmetric_data(rng, s=5, c=25, k=4, i=2, j=3)
    y3 = y3 + 0.5 * rng.standard_normal(y3.shape)  # not of low rank: iterations matter
    model = bl.fit_symmetric(y3, style_dim=2, content_dim=3, max_iter=3000, tol=1e-15)
    assert model.iterations > 1
    assert np.all(np.diff(model.errors) <= 1e-12)  # alternations never raise the error
    np.testing.assert_allclose(bl.reconstruct(model), _hooi(y3, 2, 3), atol=1e-6)


def test_symmetric_convergence_test_stops_early_when_style_dim_is_small():
    rng = np.random.default_rng(11)
    y3 = rng.standard_normal((5, 25, 4))
    model = bl.fit_symmetric(y3, style_dim=2, content_dim=3, max_iter=500)
    assert 1 < model.iterations < 500
    assert model.errors[-2] - model.errors[-1] <= 1e-10 * model.errors[-2]


def test_new_observation_recovers_style_and_content():
    rng = np.random.default_rng(12)
    # K ≥ I·J makes a ⊗ b identifiable from y (the scale between a and b is not).
    y3, _, _, _ = _symmetric_data(rng, s=3, c=30, k=15, i=3, j=4)
    model = bl.fit_symmetric(y3, style_dim=3, content_dim=4)
    a, b = bl.fit_new_observation(model, y3[1, 17], iters=200)
    np.testing.assert_allclose(np.outer(a, b), np.outer(model.A[:, 1], model.B[:, 17]), atol=1e-7)
    # An unseen style and content: the fit reproduces the column.
    a_new, b_new = rng.standard_normal(3), rng.standard_normal(4)
    y = bl.render(model, a_new, b_new)
    a, b = bl.fit_new_observation(model, y, iters=300)
    np.testing.assert_allclose(bl.render(model, a, b), y, atol=1e-7 * np.linalg.norm(y))


def test_symmetric_rejects_bad_dimensions():
    y3 = np.ones((3, 20, 4))
    with pytest.raises(UsageError):
        bl.fit_symmetric(y3, style_dim=4, content_dim=2)
    with pytest.raises(UsageError):
        bl.fit_symmetric(y3, style_dim=1, content_dim=5)  # J > I·K


def test_ridge_pinv_is_the_pinv_at_zero_and_damps_small_directions() -> None:
    rng = np.random.default_rng(3)
    u, _ = np.linalg.qr(rng.normal(size=(12, 4)))
    v, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    w = (u * np.array([10.0, 5.0, 1.0, 0.1])) @ v.T
    np.testing.assert_allclose(bl.ridge_pinv(w, ridge=0.0), np.linalg.pinv(w), atol=1e-12)
    r = bl.ridge_pinv(w, ridge=0.1)
    gains = np.linalg.svd(r, compute_uv=False)
    # 1/σ for large σ, but σ/(σ² + 1) ≤ 0.5 instead of 10 for the smallest.
    assert gains.max() < 1.0 and abs(np.sort(gains)[0] - 10 / 101) < 1e-9
    model = bl.fit_asymmetric(rng.normal(size=(2, 30, 6)), content_dim=3, ridge=0.1)
    y = rng.normal(size=6)
    one = np.array([1.0, 0.0])
    d = bl.restyle_delta(model, y, source_weights=one, target_weights=one)
    assert np.abs(d).max() == 0


def test_ridge_pinv_reads_only_the_observed_rows() -> None:
    w = np.random.default_rng(11).normal(size=(12, 4))
    observed = np.arange(12) % 4 != 3  # every fourth row predicted, never read
    r = bl.ridge_pinv(w, ridge=0.15, observed=observed)
    assert r.shape == (4, 12)
    assert np.all(r[:, ~observed] == 0.0)
    np.testing.assert_allclose(r[:, observed], bl.ridge_pinv(w[observed], ridge=0.15))
