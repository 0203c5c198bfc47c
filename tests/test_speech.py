"""Synthetic speech: espeak-ng binding, styled prosody, content time."""

from __future__ import annotations

import subprocess
import sys
import threading

import numpy as np
import pytest

from espace_live.errors import MissingDependencyError, UsageError
from espace_live.synth import espeak, speech
from espace_live.synth.passages import get_passage

pytest.importorskip("espeakng_loader")

SENTENCE = "Peter picked a big bunch of five fine violets by the old mill."


@pytest.fixture(scope="module")
def plain() -> speech.Speech:
    return speech.synthesize(SENTENCE)


@pytest.fixture(scope="module")
def takes() -> dict[str, speech.Speech]:
    text = get_passage("alice")
    return {style: speech.speak_styled(text, style=style, seed=7) for style in speech.STYLES}


def _check_timing(sp: speech.Speech) -> None:
    times = sp.phoneme_times
    assert len(times) > 10
    assert np.all(times[:, 1] >= times[:, 0])
    assert np.all(times[1:, 0] >= times[:-1, 1] - 1e-9)  # ordered, non-overlapping
    assert times[0, 0] < 0.1
    assert abs(times[-1, 1] - sp.duration) < 0.05  # events cover the audio to its end
    assert not any(s.startswith("_") for s in sp.phoneme_symbols)


def test_synthesize_audio_and_events(plain: speech.Speech) -> None:
    assert plain.sample_rate == 22050
    assert plain.samples.dtype == np.float32 and plain.samples.ndim == 1
    assert 2.0 < plain.duration < 5.0
    assert np.abs(plain.samples).max() <= 1.0
    assert np.sqrt(np.mean(plain.samples**2)) > 0.01
    _check_timing(plain)
    symbols = [s.strip("',") for s in plain.phoneme_symbols]
    assert symbols.count("b") >= 3 and "f" in symbols and "v" in symbols and "m" in symbols
    # Words in order and inside the audio; espeak may join function words to a neighbour.
    spoken = " ".join(w for w, _, _ in plain.words).lower().split()
    assert spoken == SENTENCE.lower().rstrip(".").split()
    starts = [a for _, a, _ in plain.words]
    assert starts == sorted(starts)


def test_rate_changes_duration_not_phonemes(plain: speech.Speech) -> None:
    slow = speech.synthesize(SENTENCE, rate_wpm=120)
    fast = speech.synthesize(SENTENCE, rate_wpm=260)
    assert slow.duration > plain.duration * 1.2 > fast.duration * 1.4
    assert list(slow.phoneme_symbols) == list(plain.phoneme_symbols) == list(fast.phoneme_symbols)


def test_stop_span_starts_at_its_closure() -> None:
    # espeak marks a stop at its burst; the span is moved back over the closure silence.
    sp = speech.synthesize("a map, a cap, a tap")
    for k, (sym, start, end) in enumerate(sp.phonemes[1:], 1):
        if sym in ("p", "t", "k") and sp.phonemes[k - 1][0].strip("'").startswith("a"):
            head = sp.samples[int(start * 22050) : int(start * 22050) + 220]
            assert np.abs(head).max() < 0.01
            assert end > start


def test_same_seed_same_samples(takes: dict[str, speech.Speech]) -> None:
    text = get_passage("alice")
    again = speech.speak_styled(text, style="angry", seed=7)
    assert np.array_equal(again.samples, takes["angry"].samples)
    assert again.phonemes == takes["angry"].phonemes
    other = speech.speak_styled(text, style="angry", seed=8)
    assert other.phonemes != again.phonemes


def test_styles_share_phonemes_with_nonuniform_timing(takes: dict[str, speech.Speech]) -> None:
    for sp in takes.values():
        _check_timing(sp)
        assert list(sp.phoneme_symbols) == list(takes["neutral"].phoneme_symbols)
    fps = 30
    for a, b in (("neutral", "angry"), ("happy", "sad"), ("neutral", "surprised")):
        ta, tb = takes[a].phoneme_times[:, 0], takes[b].phoneme_times[:, 0]
        design = np.stack([ta, np.ones_like(ta)], axis=1)
        coef, *_ = np.linalg.lstsq(design, tb, rcond=None)
        residual = np.abs(tb - design @ coef) * fps
        assert residual.max() >= 3.0, (a, b, residual.max())
        assert np.sqrt(np.mean(residual**2)) >= 1.2


def test_style_tempo_and_pauses(takes: dict[str, speech.Speech]) -> None:
    assert takes["sad"].duration > takes["neutral"].duration > takes["angry"].duration

    def pause_total(sp: speech.Speech) -> float:
        gaps = speech.pause_spans(sp, min_s=0.1)
        return float(np.sum(gaps[:, 1] - gaps[:, 0]))

    assert pause_total(takes["sad"]) > 1.5 * pause_total(takes["angry"])


def test_content_time(takes: dict[str, speech.Speech]) -> None:
    ref_total = takes["neutral"].content_spans[-1, 1]
    for sp in takes.values():
        t = np.arange(-0.2, sp.duration + 0.2, 1 / 30)
        ct = speech.content_time_at(sp, t)
        assert ct.dtype == np.float64
        assert np.all(np.diff(ct) >= 0)
        assert ct[0] == 0.0 and ct[-1] == pytest.approx(ref_total)
        # Equal across styles at corresponding phonemes (start and middle of each).
        times = sp.phoneme_times
        spans = takes["neutral"].content_spans
        assert np.allclose(speech.content_time_at(sp, times[:, 0]), spans[:, 0], atol=1e-9)
        mid = speech.content_time_at(sp, times.mean(axis=1))
        assert np.allclose(mid, spans.mean(axis=1), atol=1e-9)
        # Constant through pauses.
        gaps = speech.pause_spans(sp, min_s=0.05)
        assert len(gaps) >= 2
        for a, b in gaps:
            inside = speech.content_time_at(sp, np.linspace(a, b, 7))
            assert np.ptp(inside) < 1e-9


def test_mismatched_phonemes_still_map_monotonically() -> None:
    ref_symbols = ("a", "b", "c", "d")
    ref = np.array([[0.0, 1.0], [1.0, 2.0], [2.0, 3.0], [3.0, 4.0]])
    spans = speech._match_spans(["a", "c", "x", "d"], ref_symbols, ref)
    assert spans.shape == (4, 2) and np.all(np.diff(spans.ravel()) >= 0)
    assert spans[0, 0] == 0.0 and spans[1, 0] == 2.0 and spans[-1, 1] == 4.0


def test_unknown_style() -> None:
    with pytest.raises(UsageError, match="known: angry"):
        speech.speak_styled("hello", style="bored", seed=0)


def test_threads_are_serialised() -> None:
    text = get_passage("piper")
    expected = speech.speak_styled(text, style="happy", seed=1).samples
    results: list[np.ndarray] = []

    def work() -> None:
        results.append(speech.speak_styled(text, style="happy", seed=1).samples)

    threads = [threading.Thread(target=work) for _ in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert len(results) == 4 and all(np.array_equal(r, expected) for r in results)


def test_missing_espeak_gives_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(espeak, "_ENGINE", None)
    monkeypatch.setitem(sys.modules, "espeakng_loader", None)  # makes the import fail
    with pytest.raises(MissingDependencyError, match=r"pip install 'espace-live\[synth\]'"):
        speech.synthesize("hello")
    with pytest.raises(ImportError):
        speech.speak_styled("hello", style="neutral", seed=0)


def test_importing_does_not_load_espeak() -> None:
    code = (
        "import sys, espace_live, espace_live.synth.speech, espace_live.synth.visemes;"
        "print('espeakng_loader' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
