"""The Frame type and rational conversion."""

from __future__ import annotations

from fractions import Fraction

import av
import numpy as np
import pytest

from espace_live.media.frames import Frame, as_fraction


def test_as_fraction_takes_any_rational() -> None:
    assert as_fraction(Fraction(1, 30)) == Fraction(1, 30)
    assert as_fraction((1001, 30000)) == Fraction(1001, 30000)
    assert as_fraction(None) is None
    assert as_fraction(0.5) == Fraction(1, 2)

    class Rational:  # what PyAV 19's own rational type looks like from outside
        numerator = 1
        denominator = 90000

    assert as_fraction(Rational()) == Fraction(1, 90000)
    with av.open("/dev/null", "w", format="nut") as c:
        s = c.add_stream("mpeg4", rate=25)
        assert isinstance(as_fraction(s.codec_context.time_base or Fraction(1, 25)), Fraction)


def test_frame_validates_and_times() -> None:
    img = np.zeros((4, 6, 3), np.uint8)
    f = Frame(img, 90, (1, 30))  # type: ignore[arg-type]
    assert isinstance(f.time_base, Fraction) and f.time == 3.0 and f.size == (6, 4)
    assert Frame(img).time is None
    with pytest.raises(ValueError, match="uint8"):
        Frame(img.astype(np.float32))
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        Frame(np.zeros((4, 6), np.uint8))
