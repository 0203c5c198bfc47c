"""Phonemes → visemes → mouth rig tracks at video frame times, with coarticulation.

Each phoneme (espeak's mnemonics for English) becomes one or more viseme segments (diphthongs
split into their parts). Every segment has a target value and a dominance for each rig
parameter; a parameter at time t is the dominance-weighted mean of the targets (Cohen & Massaro
1993), with a dominance that is flat over its segment and decays exponentially outside it.
Rounding spreads far (anticipatory rounding), tongue consonants barely touch the lips, and
labials dominate the lips. Two hard constraints follow: every p/b/m reaches full lip closure
and every f/v full lip–teeth contact, on at least one video frame however short the phoneme
(the plateau is widened to one frame period), and pauses of 80 ms or more relax to the rest
pose.

Rig parameters, all in [0, 1]:

``jaw``
    mouth opening (0 closed, 1 wide open as in "father").
``lip_width``
    mouth-corner spread (0 narrow as in "who", 0.5 neutral, 1 spread as in "see").
``rounding``
    lip rounding (1 as in "who").
``protrusion``
    lips pushed forward.
``closure``
    lips pressed together (1 for p/b/m).
``lower_lip_teeth``
    lower lip against the upper teeth (1 for f/v).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from espace_live.errors import UsageError

from .speech import Speech

__all__ = ["REST", "RIG_NAMES", "rig_tracks", "viseme_of", "vowel_openness"]

# fmt: off
RIG_NAMES: tuple[str, ...] = (
    "jaw", "lip_width", "rounding", "protrusion", "closure", "lower_lip_teeth",
)
# fmt: on
_R = len(RIG_NAMES)

REST = np.array([0.03, 0.5, 0.0, 0.0, 0.0, 0.0])  # relaxed, lips lightly together

_MIN_PAUSE = 0.08  # s: shorter gaps are co-articulated through, longer ones relax to rest
_RAMP = 0.025  # s: rise and fall of the hard closure / lip–teeth constraint


@dataclass(frozen=True)
class _Viseme:
    target: tuple[float, ...]  # per rig parameter
    alpha: tuple[float, ...]  # dominance magnitude per parameter
    theta: tuple[float, ...]  # dominance decay per parameter, 1/s


def _cons(
    jaw: float,
    width: float,
    rnd: float,
    prot: float,
    close: float,
    llt: float,
    alpha: tuple[float, ...],
    theta: float = 45.0,
    theta_round: float | None = None,
) -> _Viseme:
    tr = theta if theta_round is None else theta_round
    # Contacts (closure, lip on teeth) decay fast: their hard constraint already holds them.
    return _Viseme((jaw, width, rnd, prot, close, llt), alpha, (theta, theta, tr, tr, 120, 120))


# Consonant classes. Dominance alpha: (jaw, width, rounding, protrusion, closure, teeth).
_CONSONANTS: dict[str, _Viseme] = {
    "bilabial": _cons(0.06, 0.5, 0.0, 0.1, 1.0, 0.0, (3, 0.6, 0.4, 0.4, 3, 3)),
    "labiodental": _cons(0.12, 0.55, 0.0, 0.0, 0.0, 1.0, (2.5, 0.6, 0.4, 0.4, 3, 3)),
    "dental": _cons(0.2, 0.55, 0.0, 0.0, 0.0, 0.0, (1.2, 0.3, 0.15, 0.15, 1, 1)),
    "alveolar": _cons(0.15, 0.55, 0.0, 0.0, 0.0, 0.0, (1.0, 0.25, 0.15, 0.15, 1, 1)),
    "postalveolar": _cons(0.15, 0.3, 0.55, 0.75, 0.0, 0.0, (1.0, 1.2, 1.2, 1.5, 1, 1)),
    "velar": _cons(0.25, 0.5, 0.0, 0.0, 0.0, 0.0, (0.6, 0.2, 0.1, 0.1, 1, 1)),
    "glottal": _cons(0.3, 0.5, 0.0, 0.0, 0.0, 0.0, (0.05, 0.05, 0.05, 0.05, 0.3, 0.3)),
    "r": _cons(0.2, 0.35, 0.4, 0.35, 0.0, 0.0, (0.7, 0.7, 0.8, 0.8, 1, 1)),
    "w": _cons(0.1, 0.1, 1.0, 0.9, 0.0, 0.0, (1.5, 2, 2, 2, 1, 1), theta_round=15),
    "j": _cons(0.12, 0.8, 0.0, 0.0, 0.0, 0.0, (1.0, 1.0, 0.3, 0.3, 1, 1)),
}

_CONSONANT_CLASS = {
    **dict.fromkeys(("p", "b", "m"), "bilabial"),
    **dict.fromkeys(("f", "v"), "labiodental"),
    **dict.fromkeys(("T", "D"), "dental"),
    **dict.fromkeys(("t", "d", "n", "l", "s", "z", "t#", "d#", "n-", "l/", "t2", "d2"), "alveolar"),
    **dict.fromkeys(("S", "Z", "tS", "dZ"), "postalveolar"),
    **dict.fromkeys(("k", "g", "N", "x"), "velar"),
    **dict.fromkeys(("h", "?"), "glottal"),
    **dict.fromkeys(("r", "r-", "*", "R"), "r"),
    **dict.fromkeys(("w", "W"), "w"),
    **dict.fromkeys(("j", ";"), "j"),  # ";" is espeak's linking glide ("suddenly a")
}

# Monophthong qualities: (openness 0 close … 1 open, spread 0 … 1, rounding 0 … 1).
# fmt: off
_VOWELS: dict[str, tuple[float, float, float]] = {
    "i:": (0.0, 1.0, 0.0), "i": (0.05, 0.85, 0.0), "I": (0.17, 0.7, 0.0), "I2": (0.17, 0.6, 0.0),
    "I#": (0.17, 0.4, 0.0), "e": (0.33, 0.7, 0.0), "E": (0.5, 0.6, 0.0), "a": (0.83, 0.5, 0.0),
    "a#": (0.6, 0.35, 0.0), "A:": (1.0, 0.2, 0.0), "A": (1.0, 0.2, 0.0), "0": (0.85, 0.0, 0.35),
    "O:": (0.55, 0.0, 0.8), "O": (0.55, 0.0, 0.8), "o": (0.35, 0.0, 0.8), "V": (0.65, 0.2, 0.0),
    "@": (0.4, 0.25, 0.0), "3": (0.4, 0.25, 0.0), "3:": (0.45, 0.3, 0.0), "U": (0.2, 0.0, 0.65),
    "u:": (0.05, 0.0, 1.0), "u": (0.05, 0.0, 1.0),
}
# fmt: on

# Diphthongs (and vowel + l) as sequences of monophthongs or consonants, with time shares.
# fmt: off
_COMPOUND: dict[str, tuple[tuple[str, float], ...]] = {
    "aI": (("a", 0.5), ("I", 0.5)), "aI@": (("a", 0.4), ("I", 0.3), ("@", 0.3)),
    "aU": (("a", 0.5), ("U", 0.5)), "aU@": (("a", 0.4), ("U", 0.3), ("@", 0.3)),
    "eI": (("e", 0.55), ("I", 0.45)), "oU": (("@", 0.45), ("U", 0.55)),
    "OI": (("O:", 0.55), ("I", 0.45)), "i@": (("i", 0.55), ("@", 0.45)),
    "i@3": (("i", 0.55), ("@", 0.45)), "e@": (("E", 0.6), ("@", 0.4)),
    "U@": (("U", 0.55), ("@", 0.45)), "A@": (("A:", 0.7), ("@", 0.3)),
    "O@": (("O:", 0.7), ("@", 0.3)), "o@": (("O:", 0.7), ("@", 0.3)),
    "@L": (("@", 0.5), ("l", 0.5)), "@5": (("@", 0.5), ("l", 0.5)),
    "3r": (("3", 0.6), ("r", 0.4)), "aa": (("a", 1.0),), "IR": (("I", 1.0),),
}
# fmt: on


def _vowel(openness: float, spread: float, rnd: float) -> _Viseme:
    jaw = 0.12 + 0.78 * openness
    width = float(np.clip(0.5 + 0.4 * (spread - 0.3) - 0.4 * rnd, 0.0, 1.0))
    theta_round = 15.0 if rnd > 0.3 else 30.0
    return _Viseme(
        (jaw, width, rnd, 0.85 * rnd, 0.0, 0.0),
        (1.0, 1.0, 1.0, 1.0, 1.0, 1.0),
        (25.0, 25.0, theta_round, theta_round, 60.0, 60.0),
    )


def _base(symbol: str) -> str:
    """The mnemonic without espeak's stress and syllabicity marks."""
    return symbol.strip("',%=")


def viseme_of(symbol: str) -> list[tuple[str, float]]:
    """Viseme parts of an espeak phoneme mnemonic.

    Returns
    -------
    list of (str, float)
        ``(part, share)`` with shares summing to 1; a part is a consonant class name
        (``bilabial``, ``labiodental``, …), a monophthong mnemonic, or ``neutral`` for a
        symbol this table does not know (treated like a schwa).
    """
    base = _base(symbol)
    if base in _CONSONANT_CLASS:
        return [(_CONSONANT_CLASS[base], 1.0)]
    if base in _VOWELS:
        return [(base, 1.0)]
    if base in _COMPOUND:
        return [(_CONSONANT_CLASS.get(p, p), s) for p, s in _COMPOUND[base]]
    if base[:-1] in _VOWELS and base[-1] in "#:-":
        return [(base[:-1], 1.0)]
    return [("neutral", 1.0)]


def vowel_openness(symbol: str) -> float | None:
    """Phonetic openness (0 close … 1 open) of a vowel's first part; None for a consonant."""
    part = viseme_of(symbol)[0][0]
    return _VOWELS[part][0] if part in _VOWELS else None


def _viseme(part: str) -> _Viseme:
    if part in _CONSONANTS:
        return _CONSONANTS[part]
    return _vowel(*_VOWELS.get(part, _VOWELS["@"]))


_REST_VISEME = _Viseme(tuple(REST), (1.5,) * _R, (30.0,) * _R)
_FAR = 1e6  # s: the leading and trailing rest segments reach this far


def _segments(speech: Speech) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list]:
    """Viseme segments: spans (K, 2), targets, alphas, thetas (K, R); and the hard constraints."""
    spans, vis = [], []
    hard: list[tuple[int, float, float]] = []  # (rig index, start, end)
    times = speech.phoneme_times
    if len(times) == 0:
        spans.append((-_FAR, _FAR))
        vis.append(_REST_VISEME)
    else:
        spans.append((-_FAR, times[0, 0]))
        vis.append(_REST_VISEME)
    for k, (symbol, start, end) in enumerate(speech.phonemes):
        at = start
        for part, share in viseme_of(symbol):
            nxt = at + share * (end - start)
            spans.append((at, nxt))
            vis.append(_viseme(part))
            at = nxt
        cls = viseme_of(symbol)[0][0]
        if cls == "bilabial":
            hard.append((RIG_NAMES.index("closure"), start, end))
        elif cls == "labiodental":
            hard.append((RIG_NAMES.index("lower_lip_teeth"), start, end))
        if k + 1 < len(times) and times[k + 1, 0] - end >= _MIN_PAUSE:
            spans.append((end, times[k + 1, 0]))
            vis.append(_REST_VISEME)
    if len(times):
        spans.append((times[-1, 1], _FAR))
        vis.append(_REST_VISEME)
    return (
        np.array(spans, np.float64),
        np.array([v.target for v in vis], np.float64),
        np.array([v.alpha for v in vis], np.float64),
        np.array([v.theta for v in vis], np.float64),
        hard,
    )


def _plateau(t: np.ndarray, start: float, end: float, *, period: float) -> np.ndarray:
    """1 over [start, end] widened to at least one frame period, linear ramps of _RAMP."""
    centre, half = 0.5 * (start + end), max(0.5 * (end - start), 0.5 * period + 1e-6)
    d = np.abs(t - centre) - half
    return np.clip(1.0 - d / _RAMP, 0.0, 1.0)


def rig_tracks(
    speech: Speech, *, fps: float, n_frames: int, t0: float = 0.0, chunk: int = 256
) -> tuple[np.ndarray, tuple[str, ...]]:
    """Mouth rig parameters at video frame times.

    Parameters
    ----------
    speech : Speech
        Speech with phoneme timing.
    fps : float
        Video frame rate.
    n_frames : int
        Number of frames T.
    t0 : float
        Speech time (seconds from the first audio sample) of frame 0; frame i is at
        ``t0 + i / fps``. With DESIGN §3.3's ``audio_offset`` (audio start relative to the first
        frame), ``t0 = -audio_offset``.
    chunk : int
        Frames evaluated at once (bounds memory on long clips).

    Returns
    -------
    tracks : (T, R) float32 ndarray
        Rig parameters in [0, 1], columns in the order of ``names``.
    names : tuple of str
        :data:`RIG_NAMES`.
    """
    if fps <= 0 or n_frames < 0:
        raise UsageError(f"rig_tracks needs fps > 0 and n_frames >= 0, got {fps} and {n_frames}")
    t_all = t0 + np.arange(n_frames, dtype=np.float64) / fps
    spans, targets, alpha, theta, hard = _segments(speech)
    out = np.empty((n_frames, _R), np.float32)
    for a in range(0, n_frames, chunk):
        t = t_all[a : a + chunk]
        # Segments farther than 1.5 s weigh < e^-22 of their peak: leave them out.
        near = (spans[:, 0] <= t[-1] + 1.5) & (spans[:, 1] >= t[0] - 1.5)
        s = spans[near]
        d = np.maximum(0.0, np.maximum(s[:, :1] - t[None, :], t[None, :] - s[:, 1:]))  # (K, t)
        dom = alpha[near][:, None, :] * np.exp(-theta[near][:, None, :] * d[:, :, None])
        value = np.einsum("ktr,kr->tr", dom, targets[near]) / np.maximum(dom.sum(axis=0), 1e-12)
        out[a : a + chunk] = value
    period = 1.0 / fps
    jaw, closure = RIG_NAMES.index("jaw"), RIG_NAMES.index("closure")
    teeth = RIG_NAMES.index("lower_lip_teeth")
    # Lip closures last, so a neighbouring f/v never undoes one.
    for index, start, end in sorted(hard, key=lambda h: h[0] == closure):
        lo, hi = np.searchsorted(t_all, [start - period - _RAMP, end + period + _RAMP])
        if hi <= lo:
            continue
        bump = _plateau(t_all[lo:hi], start, end, period=period).astype(np.float32)
        seg = out[lo:hi]
        seg[:, index] = np.maximum(seg[:, index], bump)
        # A closed or lip-on-teeth mouth needs a nearly shut jaw and no competing contact.
        limit = 0.06 if index == closure else 0.14
        seg[:, jaw] = seg[:, jaw] * (1 - bump) + np.minimum(seg[:, jaw], limit) * bump
        other = teeth if index == closure else closure
        seg[:, other] *= 1 - bump
    np.clip(out, 0.0, 1.0, out=out)
    return out, RIG_NAMES
