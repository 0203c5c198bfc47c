"""Style mixes and the windowed auto-style decision."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from espace_live.autostyle import StyleEstimator, parse_mix
from espace_live.errors import UsageError

STYLES = ("neutral", "happy", "angry")


def test_parse_names_and_mixes() -> None:
    np.testing.assert_allclose(parse_mix("happy", STYLES), [0, 1, 0])
    np.testing.assert_allclose(parse_mix("happy:0.7,neutral:0.3", STYLES), [0.3, 0.7, 0])
    np.testing.assert_allclose(parse_mix("happy:2, angry:2", STYLES), [0, 0.5, 0.5])
    for bad in ("sad", "happy:x", "happy:-1", "happy:0", "", "happy:nan"):
        with pytest.raises(UsageError):
            parse_mix(bad, STYLES)


@given(st.lists(st.tuples(st.sampled_from(STYLES), st.floats(0.01, 10)), min_size=1, max_size=5))
def test_mix_weights_always_sum_to_one(parts: list[tuple[str, float]]) -> None:
    w = parse_mix(",".join(f"{n}:{v}" for n, v in parts), STYLES)
    assert w.min() >= 0 and abs(w.sum() - 1) < 1e-12


def _run(est: StyleEstimator, styles: list[int]) -> list[int]:
    out = []
    for s in styles:
        r = np.ones(3)
        r[s] = 0.2
        out.append(est.update(r))
    return out


def test_first_window_decides_then_hysteresis() -> None:
    est = StyleEstimator(3, window=5, margin=0.1)
    out = _run(est, [1] * 10)
    assert out[-1] == 1 and est.current == 1
    # One window of another style is not enough to switch...
    out = _run(est, [2] * 5 + [1] * 5)
    assert est.current == 1 and set(out) == {1}
    # ...two in a row are.
    out = _run(est, [2] * 10)
    assert est.current == 2 and out[-1] == 2
    est.reset()
    assert est.current is None
    assert _run(est, [0] * 5)[-1] == 0


def test_a_narrow_win_does_not_switch() -> None:
    est = StyleEstimator(2, window=3, margin=0.2)
    for _ in range(3):
        est.update(np.array([1.0, 2.0]))
    for _ in range(9):
        est.update(np.array([1.0, 0.9]))  # 10 % better: within the 20 % margin
    assert est.current == 0
