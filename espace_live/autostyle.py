"""Style mixes and the ``--from auto`` style estimator (DESIGN §1).

A style spec is a name (``neutral``) or a mix (``happy:0.7,neutral:0.3``); :func:`parse_mix`
turns it into a weight vector over the model's styles, normalised to sum 1.

:class:`StyleEstimator` decides the source style from per-bundle residuals against each style's
affine subspace (the ``style_residuals`` graph): per window of N frames the summed residuals are
compared; the first window decides outright; after it, another style takes over only when it
wins by the margin in two windows in a row, so one ambiguous window never flips the output.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from espace_live.errors import UsageError


def parse_mix(spec: str, styles: Sequence[str]) -> np.ndarray:
    """Parse a style name or mix into weights over ``styles``.

    Parameters
    ----------
    spec : str
        ``NAME`` or ``NAME:W,NAME:W,…`` with non-negative weights.
    styles : sequence of str
        The model's styles, in the model's order.

    Returns
    -------
    (S,) float64 ndarray
        Non-negative weights summing to 1.

    Raises
    ------
    UsageError
        An unknown style, a bad weight, or weights summing to 0.
    """
    weights = np.zeros(len(styles), np.float64)
    parts = [p.strip() for p in spec.split(",") if p.strip()]
    if not parts:
        raise UsageError("empty style: give a style name or a mix like happy:0.7,neutral:0.3")
    for part in parts:
        name, _, w_text = part.partition(":")
        name = name.strip()
        if name not in styles:
            raise UsageError(f"unknown style {name!r}: this model has {', '.join(styles)}")
        try:
            w = float(w_text) if w_text else 1.0
        except ValueError:
            raise UsageError(f"bad weight in {part!r}: not a number") from None
        if not np.isfinite(w) or w < 0:
            raise UsageError(f"bad weight in {part!r}: must be a non-negative number")
        weights[list(styles).index(name)] += w
    total = weights.sum()
    if total <= 0:
        raise UsageError(f"style weights in {spec!r} sum to 0")
    return weights / total


class StyleEstimator:
    """Windowed, hysteretic choice of the source style from per-bundle residuals.

    Parameters
    ----------
    n_styles : int
    window : int
        Frames per decision window (the manifest's, default 15).
    margin : float
        Relative margin a challenger must win by: its window residual must be below
        ``(1 - margin)`` times the current style's.
    """

    def __init__(self, n_styles: int, *, window: int = 15, margin: float = 0.1) -> None:
        if window < 1:
            raise UsageError("the auto-style window must be at least 1 frame")
        self.n_styles = n_styles
        self.window = window
        self.margin = margin
        self.current: int | None = None
        self._acc = np.zeros(n_styles, np.float64)
        self._count = 0
        self._challenger: int | None = None
        self.decisions: list[int] = []

    def reset(self) -> None:
        """Forget the style (a new face, or a re-acquired track)."""
        self.current = None
        self._acc[:] = 0
        self._count = 0
        self._challenger = None

    def update(self, residuals: np.ndarray) -> int:
        """Add one bundle's residuals (S,); return the style in force for this frame.

        Before the first window completes, the running best is used.
        """
        self._acc += residuals
        self._count += 1
        if self._count >= self.window:
            self._decide()
            self._acc[:] = 0
            self._count = 0
        if self.current is None:
            return int(np.argmin(self._acc))
        return self.current

    def _decide(self) -> None:
        best = int(np.argmin(self._acc))
        if self.current is None:
            self.current = best
        elif best != self.current and self._acc[best] < (1 - self.margin) * self._acc[self.current]:
            if self._challenger == best:
                self.current = best
                self._challenger = None
            else:
                self._challenger = best
        else:
            self._challenger = None
        self.decisions.append(self.current)

    def weights(self, style: int) -> np.ndarray:
        """A one-hot weight vector for a style index."""
        w = np.zeros(self.n_styles, np.float64)
        w[style] = 1.0
        return w
