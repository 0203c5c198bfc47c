"""Cross-validated capacity: the validation finds the content dimension the data has, and the
gains of a change the model shrinks."""

from __future__ import annotations

import numpy as np
import pytest

from espace_live.errors import UsageError
from espace_live.learn.capacity import Capacity, choose_capacity, default_grid


def _data(rng: np.random.Generator, *, j: int, noise: float, c: int = 240):
    """Three styles' shape and texture parameters with a J-dimensional shared content that
    moves smoothly over the columns (as speech does), plus independent noise."""
    s, ks, kg = 3, 12, 4
    t = np.arange(c)
    content = np.stack([np.sin(2 * np.pi * t / rng.uniform(15, 60) + rng.uniform(0, 6))
                        for _ in range(j)])  # (J, C)
    w = rng.standard_normal((s, ks + 3 * kg, j))
    y = np.einsum("skj,jc->sck", w, content) + noise * rng.standard_normal((s, c, ks + 3 * kg))
    bs, bg = y[:, :, :ks], y[:, :, ks:].reshape(s, c, 3, kg)
    return bs, bg, np.var(bs, axis=(0, 1)), np.var(bg, axis=(0, 1))


def test_the_validation_finds_the_content_dimension_of_the_data() -> None:
    rng = np.random.default_rng(0)
    bs, bg, sv, tv = _data(rng, j=6, noise=0.3)
    cands = [Capacity(12, 4, j, 0.0) for j in (2, 4, 6, 10, 20)]
    # One-frame bundles: a bundle's content is then the J dimensions themselves.
    choice = choose_capacity(bs, bg, sv, tv, bundle=1, slot=0, candidates=cands)
    assert choice.best.content_dim == 6
    assert choice.error < 0.5  # far better than leaving the face untouched
    errs = {int(r["content_dim"]): r["error"] for r in choice.curve}
    assert errs[2] > errs[6] and errs[20] > errs[6]  # too little averages, too much fits noise
    assert choice.curve[0]["error"] == min(r["error"] for r in choice.curve)


def test_a_strong_ridge_shrinks_the_change_and_the_gain_puts_it_back() -> None:
    rng = np.random.default_rng(1)
    bs, bg, sv, tv = _data(rng, j=4, noise=0.05)
    weak = choose_capacity(bs, bg, sv, tv, bundle=3, slot=1,
                           candidates=[Capacity(12, 4, 4, 0.01)])
    strong = choose_capacity(bs, bg, sv, tv, bundle=3, slot=1,
                             candidates=[Capacity(12, 4, 4, 1.0)])
    assert 0.85 < weak.shape_gain < 1.15
    assert strong.shape_gain > weak.shape_gain + 0.2
    row = strong.curve[0]
    assert row["error"] < row["error_unit_gain"]


def test_missing_frames_leave_their_bundles_out_and_too_little_data_is_refused() -> None:
    rng = np.random.default_rng(2)
    bs, bg, sv, tv = _data(rng, j=3, noise=0.2, c=120)
    bs[:, 50:55] = np.nan
    choice = choose_capacity(bs, bg, sv, tv, bundle=3, slot=1,
                             candidates=[Capacity(12, 4, 3, 0.05)])
    assert np.isfinite(choice.error)
    with pytest.raises(UsageError, match="two styles"):
        choose_capacity(bs[:1], bg[:1], sv, tv, bundle=3, slot=1,
                        candidates=[Capacity(12, 4, 3, 0.05)])
    with pytest.raises(UsageError):
        choose_capacity(bs[:, :4], bg[:, :4], sv, tv, bundle=3, slot=1,
                        candidates=[Capacity(12, 4, 3, 0.05)])


def test_the_default_grid_stays_within_what_the_model_has() -> None:
    grid = default_grid(max_shape=32, max_texture=8, n_columns=12)
    assert grid and all(g.shape_modes <= 32 and g.texture_modes <= 8 and g.content_dim < 12
                        for g in grid)


def test_a_truncation_pays_for_the_change_its_dropped_modes_lose() -> None:
    # The style change lives in the last shape modes only: a candidate that drops them must
    # score as leaving the shape untouched, not as perfect on the modes it kept.
    rng = np.random.default_rng(3)
    bs, bg, sv, tv = _data(rng, j=4, noise=0.05)
    bs[:, :, :8] = 0.05 * rng.standard_normal(bs[:, :, :8].shape)
    sv = np.var(bs, axis=(0, 1))
    cands = [Capacity(4, 4, 4, 0.05), Capacity(12, 4, 4, 0.05)]
    choice = choose_capacity(bs, bg, sv, tv, bundle=1, slot=0, candidates=cands)
    errs = {int(r["shape_modes"]): r["shape_error"] for r in choice.curve}
    assert errs[4] > 0.95
    assert errs[12] < 0.5
    assert choice.best.shape_modes == 12
