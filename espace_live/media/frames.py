"""The Frame type that every stage passes on.

A frame carries its presentation time as ``pts`` in units of ``time_base`` from decode to encode,
so no stage ever re-times the stream. ``time_base`` is always a :class:`fractions.Fraction`:
sources convert PyAV's rational type at the boundary (PyAV 19 no longer uses ``Fraction``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np


def as_fraction(value: Any) -> Fraction | None:
    """Convert any rational (PyAV's, ``Fraction``, a ``(num, den)`` pair, a float) to ``Fraction``.

    Returns ``None`` for ``None``.
    """
    if value is None:
        return None
    if isinstance(value, Fraction):
        return value
    if isinstance(value, tuple | list) and len(value) == 2:
        return Fraction(int(value[0]), int(value[1]))
    num = getattr(value, "numerator", None)
    den = getattr(value, "denominator", None)
    if num is not None and den is not None:
        return Fraction(int(num), int(den))
    return Fraction(value).limit_denominator(1_000_000)


@dataclass(frozen=True, slots=True)
class Frame:
    """One video frame.

    Parameters
    ----------
    image : (H, W, 3) uint8 ndarray
        RGB pixels, row-major (row, col, channel).
    pts : int or None
        Presentation timestamp in units of ``time_base``.
    time_base : Fraction or None
        Seconds per ``pts`` tick.
    index : int
        Position of the frame in its source, from 0 (decode order of presentation).
    arrival : float
        ``time.perf_counter()`` when the source delivered the frame; latency is measured from it.
    meta : dict
        Per-frame side data a stage wants to pass on (never read by the media layer).
    """

    image: np.ndarray
    pts: int | None = None
    time_base: Fraction | None = None
    index: int = 0
    arrival: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        img = self.image
        if not isinstance(img, np.ndarray) or img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(
                f"Frame.image must be an (H, W, 3) array, got {getattr(img, 'shape', type(img))}"
            )
        if img.dtype != np.uint8:
            raise ValueError(f"Frame.image must be uint8, got {img.dtype}")
        if self.time_base is not None and not isinstance(self.time_base, Fraction):
            object.__setattr__(self, "time_base", as_fraction(self.time_base))

    @property
    def time(self) -> float | None:
        """Presentation time in seconds, or ``None`` when the frame has no timestamp."""
        if self.pts is None or self.time_base is None:
            return None
        return float(self.pts * self.time_base)

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return int(self.image.shape[1]), int(self.image.shape[0])
