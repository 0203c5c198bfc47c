"""Phonemes to mouth rig tracks."""

from __future__ import annotations

import numpy as np
import pytest

from espace_live.synth import speech, visemes
from espace_live.synth.passages import PASSAGES, get_passage

pytest.importorskip("espeakng_loader")

LIPS = "My mum put a big map by the pub, and Bob made five heavy moves."


@pytest.fixture(scope="module")
def lips() -> speech.Speech:
    return speech.speak_styled(LIPS, style="angry", seed=2)


@pytest.fixture(scope="module")
def sad() -> speech.Speech:
    return speech.speak_styled(get_passage("alice"), style="sad", seed=0)


def _tracks(sp: speech.Speech, fps: float) -> np.ndarray:
    tracks, names = visemes.rig_tracks(sp, fps=fps, n_frames=int(sp.duration * fps) + 3)
    assert names == visemes.RIG_NAMES
    return tracks


def _frames_in(span: tuple[float, float], fps: float) -> np.ndarray:
    """Frames inside a span widened, if shorter, to one frame period about its centre."""
    centre, half = 0.5 * (span[0] + span[1]), max(0.5 * (span[1] - span[0]), 0.5 / fps + 1e-6)
    return np.arange(int(np.ceil((centre - half) * fps)), int(np.floor((centre + half) * fps)) + 1)


def test_shape_range_and_names(lips: speech.Speech) -> None:
    tracks, names = visemes.rig_tracks(lips, fps=30, n_frames=100)
    assert tracks.shape == (100, len(names)) and tracks.dtype == np.float32
    assert set(names) >= {"jaw", "lip_width", "rounding", "protrusion", "closure"}
    assert "lower_lip_teeth" in names
    assert tracks.min() >= 0.0 and tracks.max() <= 1.0


@pytest.mark.parametrize("fps", [24, 30, 60])
def test_every_bilabial_closes_and_every_labiodental_touches(
    lips: speech.Speech, fps: float
) -> None:
    tracks = _tracks(lips, fps)
    closure = visemes.RIG_NAMES.index("closure")
    teeth = visemes.RIG_NAMES.index("lower_lip_teeth")
    jaw = visemes.RIG_NAMES.index("jaw")
    n_bilabial = n_labiodental = 0
    for symbol, start, end in lips.phonemes:
        frames = _frames_in((start, end), fps)
        assert len(frames) >= 1
        kind = visemes.viseme_of(symbol)[0][0]
        if kind == "bilabial":
            n_bilabial += 1
            assert tracks[frames, closure].max() >= 0.99, (symbol, start, end)
            assert tracks[frames, jaw].min() <= 0.1
        elif kind == "labiodental":
            n_labiodental += 1
            assert tracks[frames, teeth].max() >= 0.99, (symbol, start, end)
    assert n_bilabial >= 10 and n_labiodental >= 3
    # Open vowels of 60 ms or more are open in the middle half of their span.
    checked = 0
    for symbol, start, end in lips.phonemes:
        if (visemes.vowel_openness(symbol) or 0) > 0.5 and end - start >= 0.06:
            quarter = 0.25 * (end - start)
            frames = np.arange(np.ceil((start + quarter) * fps), (end - quarter) * fps).astype(int)
            checked += len(frames)
            assert np.all(tracks[frames, closure] < 0.5), (symbol, start, end)
    assert checked >= 3


def test_jaw_follows_vowel_openness(sad: speech.Speech) -> None:
    tracks = _tracks(sad, 30)
    openness, jaw = [], []
    for symbol, start, end in sad.phonemes:
        value = visemes.vowel_openness(symbol)
        if value is None or end - start < 0.06:
            continue
        openness.append(value)
        jaw.append(tracks[round(0.5 * (start + end) * 30), 0])
    assert len(openness) >= 20
    assert np.corrcoef(openness, jaw)[0, 1] > 0.6


def test_rounded_vowels_round(lips: speech.Speech) -> None:
    sp = speech.synthesize("who will see food, we eat cheese", rate_wpm=140)
    tracks = _tracks(sp, 60)
    rounding = visemes.RIG_NAMES.index("rounding")
    width = visemes.RIG_NAMES.index("lip_width")

    def at(symbols: tuple[str, ...], column: int) -> float:
        rows = [round(0.5 * (a + b) * 60) for s, a, b in sp.phonemes if s.strip("'") in symbols]
        return float(tracks[rows, column].mean())

    assert at(("u:",), rounding) > at(("i:",), rounding) + 0.4
    assert at(("i:",), width) > at(("u:",), width) + 0.3


def test_pauses_relax_to_rest(sad: speech.Speech) -> None:
    fps = 30
    tracks = _tracks(sad, fps)
    gaps = speech.pause_spans(sad, min_s=0.35)
    assert len(gaps) >= 2
    for a, b in gaps:
        mid = round(0.5 * (a + b) * fps)
        assert np.abs(tracks[mid] - visemes.REST).max() < 0.05
    before, _ = visemes.rig_tracks(sad, fps=fps, n_frames=5, t0=-1.0)
    assert np.abs(before - visemes.REST).max() < 1e-3


def test_t0_shifts_frames(lips: speech.Speech) -> None:
    full, _ = visemes.rig_tracks(lips, fps=30, n_frames=90)
    shifted, _ = visemes.rig_tracks(lips, fps=30, n_frames=60, t0=30 / 30)
    assert np.allclose(shifted, full[30:], atol=1e-5)
    chunked, _ = visemes.rig_tracks(lips, fps=30, n_frames=90, chunk=7)
    assert np.allclose(chunked, full, atol=1e-6)


def test_every_passage_phoneme_has_a_viseme() -> None:
    for text in PASSAGES.values():
        for symbol, _, _ in speech.speak_styled(text, style="neutral", seed=0).phonemes:
            assert visemes.viseme_of(symbol)[0][0] != "neutral", symbol
