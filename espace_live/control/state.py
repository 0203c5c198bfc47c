"""The live settings of a running Restyler, and their blend from one value to the next (§3.7).

A controller (the control server's thread, the terminal keys, a script) writes requested
settings into a :class:`Control`; the stream's thread calls :meth:`Control.step` once per frame,
between frames, and reads the blended values it gives. The controller never touches what the
stream reads: it only replaces a small pending record under a lock, so neither side waits on
the other for longer than a few attribute assignments.

Every quantity blends linearly from where it is to its new value over :data:`BLEND_FRAMES`
frames: the target mix and the source mix (weights, so Δy blends linearly with them), the
strength, and an "effect" factor that bypass takes to 0. The frame after a change is already
a third of the way and the third reaches it; the Restyler's own temporal smoothing of Δy (a lag
of under half a frame) settles by the fifth.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from espace_live.autostyle import parse_mix
from espace_live.errors import UsageError

#: Frames over which a change blends in (DESIGN §3.7: at most 5, no jump).
BLEND_FRAMES = 3
#: The strength's range, as the command line's ``--strength``.
MAX_STRENGTH = 4.0

Mix = str | Mapping[str, float] | Sequence[float] | np.ndarray


@dataclass(frozen=True)
class Settings:
    """What a controller asked for.

    Attributes
    ----------
    target : (S,) float64 ndarray
        Target weights, summing to 1.
    source : (S,) float64 ndarray or None
        Source weights, or None for ``auto``.
    strength : float
    bypass : bool
    """

    target: np.ndarray
    source: np.ndarray | None
    strength: float
    bypass: bool


def as_weights(mix: Mix, styles: Sequence[str]) -> np.ndarray:
    """A style name, ``"a:0.7,b:0.3"``, ``{"a": 0.7, "b": 0.3}`` or (S,) weights → (S,) weights.

    Raises
    ------
    UsageError
        An unknown style, a bad or negative weight, weights summing to 0, a wrong type.
    """
    if isinstance(mix, str):
        return parse_mix(mix, styles)
    if isinstance(mix, Mapping):
        if not mix:
            raise UsageError("empty style mix")
        parts = []
        for name, weight in mix.items():
            if (not isinstance(name, str) or ":" in name or "," in name or isinstance(weight, bool)
                    or not isinstance(weight, int | float)):
                raise UsageError("a style mix maps style names to numbers")
            parts.append(f"{name}:{float(weight)!r}")
        return parse_mix(",".join(parts), styles)
    try:
        w: np.ndarray = np.asarray(mix, np.float64)
    except (TypeError, ValueError):
        raise UsageError(f"not a style mix: {mix!r}") from None
    if w.shape != (len(styles),) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise UsageError(f"style weights must be {len(styles)} non-negative numbers, not all 0")
    return w / w.sum()


def mix_text(weights: np.ndarray | None, styles: Sequence[str]) -> str:
    """Weights as the command line writes a mix: ``"angry"`` or ``"happy:0.7,neutral:0.3"``."""
    if weights is None:
        return "auto"
    nz = [(styles[i], float(w)) for i, w in enumerate(weights) if w > 1e-9]
    if len(nz) == 1:
        return nz[0][0]
    return ",".join(f"{name}:{round(w, 4):g}" for name, w in nz)


def check_strength(x: Any) -> float:
    """A strength in 0..:data:`MAX_STRENGTH` (a number, not a bool) or UsageError."""
    if isinstance(x, bool) or not isinstance(x, int | float) or not np.isfinite(x):
        raise UsageError(f"strength must be a number, got {x!r}")
    if not 0.0 <= x <= MAX_STRENGTH:
        raise UsageError(f"strength must be in 0..{MAX_STRENGTH:g}, got {x!r}")
    return float(x)


class _Ramp:
    """One quantity's linear ramp from ``start`` to ``end`` over ``frames`` steps."""

    def __init__(self, value: Any, frames: int) -> None:
        self.start = self.end = value
        self.frames = frames
        self.k = frames

    def retarget(self, value: Any, now: Any) -> None:
        self.start, self.end, self.k = now, value, 0

    def step(self) -> None:
        if self.k < self.frames:
            self.k += 1

    @property
    def a(self) -> float:
        return self.k / self.frames

    @property
    def moving(self) -> bool:
        return self.k < self.frames


class Control:
    """Requested settings (any one thread) and their per-frame blend (the stream's thread).

    Parameters
    ----------
    styles : sequence of str
        The model's styles, in manifest order.
    target : (S,) ndarray
    source : (S,) ndarray or None
        None: ``auto``.
    strength : float
    frames : int
        Frames a change takes to blend in.

    Attributes (stream side, valid after :meth:`step`)
    --------------------------------------------------
    target : (S,) float32 ndarray
        The blended target weights for this frame.
    strength : float
        The blended strength times the bypass effect (0 once bypass is in).
    needs_estimate : bool
        Whether :meth:`source` needs the auto-style estimate for this frame.
    frames : int
        Steps taken (frames pushed since the control began).
    taken_at : int
        The step (from 0) that took the latest change, -1 before any.
    touched : bool
        A controller has spoken (or :meth:`attach` was called): the Restyler keeps tracking even
        while its output is its input, so that a change shows within two frames.
    """

    def __init__(self, styles: Sequence[str], *, target: np.ndarray, source: np.ndarray | None,
                 strength: float, frames: int = BLEND_FRAMES) -> None:
        self.styles = tuple(styles)
        self._lock = threading.Lock()
        self._requested = Settings(np.asarray(target, np.float64),
                                   None if source is None else np.asarray(source, np.float64),
                                   float(strength), False)
        self._pending: Settings | None = None
        self._applied = self._requested
        self.touched = False
        self._target = _Ramp(self._requested.target.astype(np.float32), frames)
        self._source = _Ramp(self._requested.source, frames)
        self._strength = _Ramp(float(strength), frames)
        self._effect = _Ramp(1.0, frames)
        self._last_source: np.ndarray | None = self._requested.source
        self.target = self._target.end
        self.strength = float(strength)
        self.needs_estimate = source is None
        self.frames = 0
        self.taken_at = -1

    # -- the controller's side (any one thread) ------------------------------------------------

    def attach(self) -> None:
        """Say a controller will speak: keep the stream ready to change (see ``touched``)."""
        self.touched = True

    def update(self, *, style: Mix | None = None, source: Mix | None = None,
               strength: float | None = None, bypass: bool | None = None) -> Settings:
        """Validate every given value, then request them all at once; returns the request.

        ``source`` may be ``"auto"``. Nothing changes when any value is bad.

        Raises
        ------
        UsageError
            A bad value (one line, naming it).
        """
        target = None if style is None else as_weights(style, self.styles)
        if source is None:
            src: np.ndarray | bool | None = False  # False: unchanged
        elif isinstance(source, str) and source.strip() == "auto":
            src = None
        else:
            src = as_weights(source, self.styles)
        x = None if strength is None else check_strength(strength)
        if bypass is not None and not isinstance(bypass, bool):
            raise UsageError(f"bypass must be true or false, got {bypass!r}")
        with self._lock:
            r = self._pending or self._requested
            new = Settings(
                r.target if target is None else target,
                r.source if src is False else src,  # type: ignore[arg-type]
                r.strength if x is None else x,
                r.bypass if bypass is None else bypass,
            )
            self._requested = new
            self._pending = new
            self.touched = True
        return new

    def requested(self) -> Settings:
        """The settings last asked for (what ``GET /state`` shows)."""
        with self._lock:
            return self._requested

    # -- the stream's side ---------------------------------------------------------------------

    def step(self) -> None:
        """Take any pending change and advance every blend by one frame (call between frames)."""
        with self._lock:
            new, self._pending = self._pending, None
        old = self._applied
        if new is not None:
            self.taken_at = self.frames
            if not np.array_equal(new.target, old.target):
                self._target.retarget(new.target.astype(np.float32), self.target)
            if not _same_source(new.source, old.source):
                self._source.retarget(new.source, self._last_source)
            if new.strength != old.strength:
                self._strength.retarget(new.strength, self._strength_now())
            if new.bypass != old.bypass:
                self._effect.retarget(0.0 if new.bypass else 1.0, self._effect_now())
            self._applied = new
        for ramp in (self._target, self._source, self._strength, self._effect):
            ramp.step()
        t = self._target
        self.target = (t.start + (t.end - t.start) * np.float32(t.a)).astype(np.float32)
        self.strength = self._strength_now() * self._effect_now()
        s = self._source
        self.needs_estimate = s.end is None or (s.moving and s.start is None)
        self.frames += 1

    @property
    def bypassed(self) -> bool:
        """Bypass is in and fully blended (the output is the input)."""
        return self._effect.end == 0.0 and not self._effect.moving

    def source(self, estimate: np.ndarray | None) -> np.ndarray:
        """The blended source weights (S,) for this frame; ``estimate`` stands in for ``auto``.

        Raises
        ------
        ValueError
            ``auto`` is involved (:attr:`needs_estimate`) and no estimate was given.
        """
        s = self._source

        def value(v: np.ndarray | None) -> np.ndarray:
            if v is not None:
                return np.asarray(v, np.float64)
            if estimate is None:
                raise ValueError("the auto-style estimate is needed for this frame")
            return np.asarray(estimate, np.float64)

        end = value(s.end)
        w = end if not s.moving else value(s.start) + (end - value(s.start)) * s.a
        self._last_source = w
        return w

    def _strength_now(self) -> float:
        r = self._strength
        return float(r.start + (r.end - r.start) * r.a)

    def _effect_now(self) -> float:
        r = self._effect
        return float(r.start + (r.end - r.start) * r.a)


def _same_source(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is b
    return bool(np.array_equal(a, b))
