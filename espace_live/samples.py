"""Per-frame timing records of bounded size.

A filter in a video call runs for hours: a list that grows by a float per frame per stage
would grow without end (54,000 frames of seven lists is about 12 MiB, beyond the robustness
issue's 5 % drift budget). :class:`Samples` keeps the most recent ``capacity`` values in a ring
allocated once, so a run's memory is flat after its first frame.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np

#: 65,536 frames: 36 minutes at 30 fps, 512 KiB per record.
CAPACITY = 1 << 16


class Samples:
    """The last ``capacity`` float values appended, in order; array- and list-like to read."""

    def __init__(self, capacity: int = CAPACITY) -> None:
        self._buf = np.empty(capacity, np.float64)
        self._n = 0

    def append(self, value: float) -> None:
        self._buf[self._n % len(self._buf)] = value
        self._n += 1

    @property
    def total(self) -> int:
        """How many values were ever appended (``len`` counts the ones kept)."""
        return self._n

    def values(self) -> np.ndarray:
        """The kept values, oldest first, as a new (N,) float64 array."""
        cap = len(self._buf)
        if self._n <= cap:
            return self._buf[: self._n].copy()
        k = self._n % cap
        return np.concatenate([self._buf[k:], self._buf[:k]])

    def percentile_ms(self, q: float) -> float:
        """The ``q``-th percentile in milliseconds (values are seconds); NaN when empty."""
        return float(np.percentile(self.values(), q) * 1000) if len(self) else float("nan")

    def __len__(self) -> int:
        return min(self._n, len(self._buf))

    def __iter__(self) -> Iterator[float]:
        return iter(self.values().tolist())

    def __getitem__(self, index: Any) -> Any:
        return self.values()[index]

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        v = self.values()
        return v if dtype is None else v.astype(dtype)

    def __repr__(self) -> str:
        return f"Samples({len(self)} of {self._n})"
