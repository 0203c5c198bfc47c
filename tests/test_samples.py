"""Bounded per-frame timing records."""

from __future__ import annotations

import numpy as np

from espace_live.samples import Samples


def test_keeps_the_most_recent_values_in_order() -> None:
    s = Samples(capacity=4)
    assert len(s) == 0 and not s and np.isnan(s.percentile_ms(50))
    for v in range(1, 7):
        s.append(float(v))
    assert len(s) == 4 and s.total == 6
    assert s.values().tolist() == [3.0, 4.0, 5.0, 6.0]
    assert list(s) == [3.0, 4.0, 5.0, 6.0] and s[-2:].tolist() == [5.0, 6.0]
    assert np.asarray(s).tolist() == [3.0, 4.0, 5.0, 6.0]
    assert s.percentile_ms(50) == 4500.0


def test_memory_is_allocated_once() -> None:
    s = Samples(capacity=8)
    buf = s._buf
    for v in range(100):
        s.append(v)
    assert s._buf is buf and s.values().tolist() == list(range(92, 100))
