"""Synthetic speech for the synthetic actor: espeak-ng through ctypes, with styled prosody.

espeak-ng is GPL-3 and an optional extra: it comes from the ``espeakng-loader`` wheel (which
ships ``libespeak-ng`` and its data) and is loaded lazily, on the first synthesis, so importing
this module costs nothing and the filter never loads it. Install it with
``pip install 'espace-live[synth]'``.

Two entry points:

- :func:`synthesize` speaks a text at one rate and pitch.
- :func:`speak_styled` speaks it in a named style: each phrase (text up to a punctuation mark)
  is one espeak call whose words carry their own SSML ``<prosody>`` rate, pitch and range drawn
  from the style with a seeded RNG, over a tempo contour per phrase and over the whole text
  that each style shapes its own way, and the pauses between phrases vary by style. Two takes
  in different styles therefore differ by a non-uniform time warp, as acted takes do.

Every :class:`Speech` carries ``content_spans``: each phoneme's span in a *reference rendering*
of the same text (the neutral style at its fixed rate, no variation, every pause removed).
:func:`content_time_at` maps clip times through them, which gives DESIGN §3.3's
``content_time``: equal across styles at corresponding phonemes and constant through pauses.
espeak's phonemisation does not depend on the rate or on per-word prosody tags (checked across
80–450 wpm and random per-word tags), so all styles share one phoneme sequence.

The binding to libespeak-ng is :mod:`espace_live.synth.espeak`.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass

import numpy as np

from espace_live.errors import UsageError
from espace_live.synth.espeak import EV_PHONEME, LOCK, RawEvent, engine

__all__ = [
    "STYLES",
    "Speech",
    "SpeechStyle",
    "content_time_at",
    "pause_spans",
    "speak_styled",
    "speech_style",
    "synthesize",
]

# -- the result ------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Speech:
    """Synthetic speech with its phoneme and word timing.

    Attributes
    ----------
    samples : (N,) float32 ndarray
        Mono audio in [-1, 1].
    sample_rate : int
        Samples per second (22050 for espeak-ng).
    phonemes : tuple of (str, float, float)
        espeak's phoneme mnemonics (stress marks ``'`` and ``,`` kept) with start and end in
        seconds from the first sample, ordered and non-overlapping; pauses are the gaps. A stop's
        span starts at its closure (the silence espeak places before the burst).
    words : tuple of (str, float, float)
        Words with their spans. espeak joins some function words to their neighbour ("on the"),
        which then appear as one entry.
    text : str
        The text spoken.
    style : str
        The style name, or ``"plain"`` for :func:`synthesize`.
    seed : int or None
        The RNG seed of the styled prosody.
    content_spans : (P, 2) float64 ndarray
        Each phoneme's start and end in the reference tempo with pauses removed (see
        :func:`content_time_at`).
    """

    samples: np.ndarray
    sample_rate: int
    phonemes: tuple[tuple[str, float, float], ...]
    words: tuple[tuple[str, float, float], ...]
    text: str
    style: str
    seed: int | None
    content_spans: np.ndarray

    @property
    def duration(self) -> float:
        """Length of the audio in seconds."""
        return len(self.samples) / self.sample_rate

    @property
    def phoneme_symbols(self) -> np.ndarray:
        """``(P,)`` str ndarray of the phoneme mnemonics."""
        return np.array([p[0] for p in self.phonemes], dtype=str)

    @property
    def phoneme_times(self) -> np.ndarray:
        """``(P, 2)`` float64 ndarray of phoneme start and end times in seconds."""
        return np.array([(p[1], p[2]) for p in self.phonemes], dtype=np.float64).reshape(-1, 2)


def content_time_at(speech: Speech, t: np.ndarray) -> np.ndarray:
    """Position in the text, in seconds of the reference tempo, at clip times ``t``.

    Phoneme i's span in the clip maps linearly onto phoneme i's span in the reference rendering
    (the neutral style at its fixed rate with every pause removed, so the result is continuous).
    It is constant through pauses, 0 before the first phoneme and the reference length after the
    last; monotonic non-decreasing.

    Parameters
    ----------
    speech : Speech
    t : (T,) float ndarray
        Times in seconds from the first audio sample.

    Returns
    -------
    (T,) float64 ndarray
    """
    times = speech.phoneme_times
    if len(times) == 0:
        return np.zeros(np.shape(t), np.float64)
    return np.interp(np.asarray(t, np.float64), times.ravel(), speech.content_spans.ravel())


def pause_spans(speech: Speech, *, min_s: float = 0.05) -> np.ndarray:
    """Gaps between consecutive phonemes of at least ``min_s`` seconds.

    Returns
    -------
    (K, 2) float64 ndarray
        Start and end of each pause in seconds (leading and trailing silence not included).
    """
    times = speech.phoneme_times
    gaps = np.stack([times[:-1, 1], times[1:, 0]], axis=1) if len(times) > 1 else times[:0]
    return gaps[gaps[:, 1] - gaps[:, 0] >= min_s]


# -- styles ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SpeechStyle:
    """Prosody of one speaking style.

    Rates are espeak words per minute; pitch and range use espeak's 0–100 scale (50 normal).
    Per word, the rate factor is ``exp(drift + noise)`` where the drift is an AR(1) process
    (``drift_sd``, ``drift_rho``) and the noise is ``word_rate_sd``; an emphasised word
    (probability ``emphasis_p``) is slowed by ``emphasis_slow`` and raised by ``emphasis_pitch``
    per cent; a phrase's last word is slowed by ``final_slow``. Pauses after ``,`` / ``;:—`` /
    ``.!?`` are log-normal around their means.

    Each phrase also has its own tempo: a log-normal factor (``phrase_rate_sd``) and a contour
    across it, the log rate changing by ``phrase_slope`` from its first word to its last
    (positive: the phrase speeds up, as excited speakers rush; negative: it slows down and
    trails off) and, with ``phrase_curve`` > 0, a middle faster than its ends (< 0: slower),
    Over the whole text the log rate changes by ``passage_slope`` (warming up or tiring), so
    two styles' takes differ in the shape of their tempo, not only its scale.
    """

    rate_wpm: float
    pitch: float
    pitch_range: float
    word_rate_sd: float
    drift_sd: float
    drift_rho: float
    word_pitch_sd: float
    emphasis_p: float
    emphasis_slow: float
    emphasis_pitch: float
    final_slow: float
    pause_comma: float
    pause_clause: float
    pause_sentence: float
    pause_sd: float
    phrase_rate_sd: float = 0.0
    phrase_slope: float = 0.0
    phrase_curve: float = 0.0
    passage_slope: float = 0.0


# fmt: off
STYLES: dict[str, SpeechStyle] = {
    # rate, pitch, range | word rate sd, drift sd, drift rho, word pitch sd (%) |
    # emphasis p, slow, pitch (%) | phrase-final slow | pauses after , ;: .!? (s), log sd |
    # phrase tempo contour (slope, curve) and passage slope, in log rate (see SpeechStyle):
    # happy rushes to the end of its phrases and warms up; anger speeds through the middle of
    # a phrase and hammers its ends, heating up; sadness slows and trails off; surprise
    # lingers mid-phrase and calms down.
    "neutral": SpeechStyle(
        165, 45, 45, 0.10, 0.07, 0.7, 6, 0.05, 0.85, 8, 0.9, 0.22, 0.32, 0.45, 0.25,
        phrase_slope=0.06, passage_slope=0.02,
    ),
    "happy": SpeechStyle(
        185, 62, 80, 0.17, 0.10, 0.6, 14, 0.15, 0.75, 20, 0.8, 0.15, 0.3, 0.35, 0.35,
        phrase_slope=0.34, phrase_curve=-0.5, passage_slope=0.25,
    ),
    "angry": SpeechStyle(
        205, 40, 70, 0.20, 0.08, 0.5, 12, 0.2, 0.7, 25, 1.0, 0.08, 0.25, 0.4, 0.4,
        phrase_slope=-0.04, phrase_curve=0.5, passage_slope=0.22,
    ),
    "sad": SpeechStyle(
        125, 30, 15, 0.14, 0.12, 0.8, 4, 0.05, 0.8, 5, 0.7, 0.6, 0.65, 0.9, 0.35,
        phrase_slope=-0.46, phrase_curve=0.32, passage_slope=0.04,
    ),
    "surprised": SpeechStyle(
        170, 72, 95, 0.22, 0.10, 0.5, 18, 0.2, 0.65, 35, 0.75, 0.35, 0.3, 0.6, 0.45,
        phrase_slope=0.15, phrase_curve=-0.5, passage_slope=-0.23,
    ),
}
# fmt: on


def speech_style(name: str) -> SpeechStyle:
    """Return the :class:`SpeechStyle` called ``name``; UsageError naming the known ones."""
    try:
        return STYLES[name]
    except KeyError:
        raise UsageError(
            f"unknown speech style {name!r}; known: {', '.join(sorted(STYLES))}"
        ) from None


# -- synthesis -------------------------------------------------------------------------------------

_PHRASE = re.compile(r"[^,;:.!?—()]+[,;:.!?—()\"']*")
_STOPS = frozenset(("p", "b", "t", "d", "k", "g", "tS", "dZ"))
_SILENT = 64  # int16 amplitude below which espeak's output is silence


@dataclass
class _Take:
    """Integer-sample phoneme and word timing of one rendering (before pauses are removed)."""

    samples: np.ndarray  # int16
    phonemes: list[tuple[str, int, int]]
    words: list[tuple[str, int, int]]


def _clean(text: str) -> str:
    """Text safe inside SSML (no markup characters), whitespace collapsed."""
    text = text.replace("&", " and ").replace("<", " ").replace(">", " ")
    return " ".join(text.split())


def _phrases(text: str) -> list[str]:
    return [p.strip() for p in _PHRASE.findall(_clean(text)) if p.strip(" \"'")]


def _parse(
    audio: np.ndarray, events: list[RawEvent], tokens: list[str], token_pos: list[int]
) -> _Take:
    """Phoneme and word spans (samples) from one espeak message; trailing pause trimmed."""
    marks = [(s, name, pos) for typ, pos, s, name in events if typ == EV_PHONEME]
    # Keep espeak's order: a sample position can run backwards by a few samples at a tag.
    at = np.maximum.accumulate(np.array([m[0] for m in marks] or [0], np.int64))
    marks = [(int(a), m[1], m[2]) for a, m in zip(at, marks, strict=False)]
    ph: list[tuple[str, int, int, int]] = []  # symbol, start, end, text position
    for k, (s, name, pos) in enumerate(marks):
        if name.startswith("_"):
            continue
        end = marks[k + 1][0] if k + 1 < len(marks) else len(audio)
        ph.append((name, s, max(end, s), pos))
    if not ph:
        return _Take(audio[:0], [], [])
    if marks[-1][0] > len(audio):
        raise RuntimeError("espeak-ng returned less audio than its events describe")
    # espeak marks a stop at its burst and leaves the closure silence at the end of the previous
    # phoneme: move the stop's start back over that silence (at most 60 % of the previous span).
    for k in range(1, len(ph)):
        sym, s, e, pos = ph[k]
        psym, ps, pe, ppos = ph[k - 1]
        if sym.lstrip("',") in _STOPS and pe == s and s - ps > 2:
            loud = np.flatnonzero(np.abs(audio[ps:s].astype(np.int32)) > _SILENT)
            new = ps + (int(loud[-1]) + 1 if len(loud) else 0)
            new = max(new, ps + int(0.4 * (s - ps)))
            ph[k - 1] = (psym, ps, new, ppos)
            ph[k] = (sym, new, e, pos)
    end = ph[-1][2]
    audio = audio[:end].copy()
    fade = min(len(audio), 110)  # 5 ms, so the cut at the trailing pause never clicks
    audio[len(audio) - fade :] = (audio[len(audio) - fade :] * np.linspace(1, 0, fade)).astype(
        np.int16
    )
    # Words: phoneme events carry their word's text position; a word owns the tokens up to the
    # next word's (espeak joins some function words to a neighbour).
    starts = np.asarray(token_pos) + 1
    groups: dict[int, list[int]] = {}
    for k, p in enumerate(ph):
        groups.setdefault(p[3], []).append(k)
    firsts = [max(int(np.searchsorted(starts, pos, side="right")) - 1, 0) for pos in groups]
    bounds = [*firsts[1:], len(tokens)]
    words: list[tuple[str, int, int]] = []
    for ks, a, b in zip(groups.values(), firsts, bounds, strict=True):
        word = " ".join(re.sub(r"[^\w'-]", "", t) for t in tokens[a : max(b, a + 1)]).strip()
        words.append((word, ph[ks[0]][1], ph[ks[-1]][2]))
    return _Take(audio, [(p[0], p[1], p[2]) for p in ph], words)


def _render_phrase(
    phrase: str,
    *,
    voice: str,
    base_rate: float,
    pitch: float,
    pitch_range: float,
    rates: np.ndarray,
    pitches: np.ndarray,
) -> _Take:
    """One phrase as one SSML message, each word in its own ``<prosody>``.

    Only rate and pitch vary per word: espeak-ng 1.52 loses the start of a message's audio and
    events when one ``<prosody>`` sets both pitch and range.
    """
    tokens = phrase.split()
    parts, pos = ["<speak>"], [0] * len(tokens)
    length = len(parts[0])
    for i, tok in enumerate(tokens):
        head = f'<prosody rate="{rates[i] * 100:.0f}%" pitch="{pitches[i]:+.0f}%">'
        pos[i] = length + len(head)
        piece = f"{head}{tok}</prosody> "
        parts.append(piece)
        length += len(piece)
    parts.append("</speak>")
    with LOCK:
        audio, events = engine().run(
            "".join(parts),
            voice=voice,
            rate=round(base_rate),
            pitch=round(pitch),
            pitch_range=round(pitch_range),
            ssml=True,
        )
    return _parse(audio, events, tokens, pos)


def _pause_after(phrase: str, style: SpeechStyle) -> float:
    tail = phrase.rstrip(" \"')")
    if tail.endswith((".", "!", "?")):
        return style.pause_sentence
    if tail.endswith((";", ":", "—")):
        return style.pause_clause
    return style.pause_comma


def _join(takes: list[_Take], gaps: list[int]) -> _Take:
    """Concatenate phrase renderings with ``gaps[i]`` silent samples after take i."""
    audio, phon, words, at = [], [], [], 0
    for take, gap in zip(takes, gaps, strict=True):
        phon += [(s, a + at, b + at) for s, a, b in take.phonemes]
        words += [(w, a + at, b + at) for w, a, b in take.words]
        audio += [take.samples, np.zeros(gap, np.int16)]
        at += len(take.samples) + gap
    return _Take(np.concatenate(audio) if audio else np.zeros(0, np.int16), phon, words)


def _render(text: str, style: SpeechStyle, rng: np.random.Generator | None, voice: str) -> _Take:
    """Render ``text`` in ``style``; with ``rng`` None, no variation (the reference tempo)."""
    phrases = _phrases(text)
    if not phrases:
        raise UsageError("the text to speak has no words")
    sr = engine().sample_rate
    takes, gaps, drift = [], [], 0.0
    n_words, at_word = sum(len(p.split()) for p in phrases), 0
    for k, phrase in enumerate(phrases):
        n = len(phrase.split())
        rates, pitches = np.ones(n), np.zeros(n)
        if rng is not None:
            phrase_rate = style.phrase_rate_sd * rng.standard_normal()
            for i in range(n):
                drift = style.drift_rho * drift + style.drift_sd * rng.standard_normal()
                log_rate = drift + style.word_rate_sd * rng.standard_normal() + phrase_rate
                u = 2.0 * i / max(n - 1, 1) - 1.0  # -1 at a phrase's first word, 1 at its last
                log_rate += 0.5 * style.phrase_slope * u + style.phrase_curve * (1 / 3 - u * u)
                log_rate += style.passage_slope * ((at_word + i) / max(n_words - 1, 1) - 0.5)
                pitches[i] = style.word_pitch_sd * rng.standard_normal()
                if rng.random() < style.emphasis_p:
                    log_rate += np.log(style.emphasis_slow)
                    pitches[i] += style.emphasis_pitch
                if i == n - 1:
                    log_rate += np.log(style.final_slow)
                rates[i] = np.exp(log_rate)  # a rate factor: > 1 is faster
            rates = np.clip(rates, 80 / style.rate_wpm, 450 / style.rate_wpm)
        at_word += n
        takes.append(
            _render_phrase(
                phrase,
                voice=voice,
                base_rate=style.rate_wpm,
                pitch=style.pitch,
                pitch_range=style.pitch_range,
                rates=rates,
                pitches=pitches,
            )
        )
        if k + 1 == len(phrases):
            gaps.append(0)
            continue
        mean = _pause_after(phrase, style)
        jitter = float(np.exp(style.pause_sd * rng.standard_normal())) if rng is not None else 1.0
        gaps.append(round(mean * jitter * sr))
    return _join(takes, gaps)


def _squeezed_spans(phonemes: list[tuple[str, int, int]], sr: int) -> np.ndarray:
    """Phoneme spans laid end to end (every pause removed), in seconds: (P, 2) float64."""
    dur = np.array([b - a for _, a, b in phonemes], np.float64) / sr
    end = np.cumsum(dur)
    return np.stack([end - dur, end], axis=1).reshape(-1, 2)


@functools.lru_cache(maxsize=32)
def _reference(text: str, voice: str) -> tuple[tuple[str, ...], np.ndarray]:
    engine(fresh=True)
    take = _render(text, STYLES["neutral"], None, voice)
    spans = _squeezed_spans(take.phonemes, engine().sample_rate)
    spans.setflags(write=False)
    return tuple(p[0] for p in take.phonemes), spans


def _match_spans(symbols: list[str], ref_symbols: tuple[str, ...], ref: np.ndarray) -> np.ndarray:
    """Reference spans for ``symbols``; phonemes the reference lacks get interpolated spans."""
    if tuple(symbols) == ref_symbols:
        return ref.copy()
    import difflib

    n = len(symbols)
    idx_self: list[int] = []
    idx_ref: list[int] = []
    matcher = difflib.SequenceMatcher(a=symbols, b=list(ref_symbols), autojunk=False)
    for block in matcher.get_matching_blocks():
        idx_self += range(block.a, block.a + block.size)
        idx_ref += range(block.b, block.b + block.size)
    if not idx_self:
        return np.zeros((n, 2))
    pos = np.arange(n + 1, dtype=np.float64)
    starts = np.interp(pos, np.asarray(idx_self, np.float64), ref[np.asarray(idx_ref), 0])
    starts[-1] = ref[-1, 1] if n else 0.0
    return np.stack([starts[:-1], starts[1:]], axis=1)


def _finish(
    take: _Take, text: str, style: str, seed: int | None, spans: np.ndarray, sr: int
) -> Speech:
    samples = take.samples.astype(np.float32) / 32768.0
    phonemes = tuple((s, a / sr, b / sr) for s, a, b in take.phonemes)
    words = tuple((w, a / sr, b / sr) for w, a, b in take.words)
    spans = np.asarray(spans, np.float64)
    spans.setflags(write=False)
    samples.setflags(write=False)
    return Speech(samples, sr, phonemes, words, text, style, seed, spans)


def synthesize(
    text: str,
    *,
    rate_wpm: float = 175,
    pitch: float = 50,
    pitch_range: float = 50,
    voice: str = "en",
) -> Speech:
    """Speak ``text`` with one rate and pitch, in one espeak call.

    Parameters
    ----------
    text : str
        Plain text (no markup).
    rate_wpm : float
        espeak's rate, words per minute (80–450).
    pitch, pitch_range : float
        espeak's base pitch and pitch range, 0–100 (50 normal).
    voice : str
        espeak voice name.

    Returns
    -------
    Speech
        With ``style`` "plain"; its ``content_spans`` are its own spans with pauses removed.
    """
    text = " ".join(text.split())
    if not text:
        raise UsageError("the text to speak has no words")
    with LOCK:
        audio, events = engine(fresh=True).run(
            text,
            voice=voice,
            rate=round(rate_wpm),
            pitch=round(pitch),
            pitch_range=round(pitch_range),
            ssml=False,
        )
        sr = engine().sample_rate
    tokens = text.split(" ")
    pos = np.cumsum([0] + [len(t) + 1 for t in tokens[:-1]]).tolist()
    take = _parse(audio, events, tokens, pos)
    return _finish(take, text, "plain", None, _squeezed_spans(take.phonemes, sr), sr)


def speak_styled(text: str, *, style: str, seed: int, voice: str = "en") -> Speech:
    """Speak ``text`` in a named style with per-word prosody and per-pause lengths.

    The same ``(text, style, seed)`` gives identical samples. All styles share the phoneme
    sequence of the text; timing differs per word and per pause, so no uniform time scale maps
    one take onto another.

    Parameters
    ----------
    text : str
        Plain text; phrases end at ``, ; : . ! ? —``.
    style : str
        A key of :data:`STYLES`.
    seed : int
        Seed of the prosody RNG.
    voice : str
        espeak voice name.

    Returns
    -------
    Speech
    """
    params = speech_style(style)
    with LOCK:
        ref_symbols, ref = _reference(" ".join(text.split()), voice)
        engine(fresh=True)
        take = _render(text, params, np.random.default_rng(seed), voice)
        sr = engine().sample_rate
    spans = _match_spans([p[0] for p in take.phonemes], ref_symbols, ref)
    return _finish(take, " ".join(text.split()), style, seed, spans, sr)
