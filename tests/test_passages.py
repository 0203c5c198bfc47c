"""The registry of named passages."""

from __future__ import annotations

import re

import pytest

from espace_live.errors import UsageError
from espace_live.synth.passages import DEFAULT_PASSAGE, PASSAGES, get_passage


def test_registry() -> None:
    assert DEFAULT_PASSAGE == "alice"
    assert len(PASSAGES) >= 4
    assert get_passage("alice").startswith("Alice was beginning")
    for name, text in PASSAGES.items():
        assert get_passage(name) == text
        assert text == " ".join(text.split()) and "<" not in text and "&" not in text
    with pytest.raises(TypeError):
        PASSAGES["new"] = "x"  # type: ignore[index]


def test_unknown_passage_lists_names() -> None:
    with pytest.raises(UsageError, match="known: alice"):
        get_passage("hamlet")


@pytest.mark.parametrize("name", sorted(PASSAGES))
def test_passages_exercise_the_lips(name: str) -> None:
    text = PASSAGES[name].lower()
    words = len(text.split())
    assert len(re.findall(r"[pbm]", text)) >= max(6, 0.15 * words)
    assert len(re.findall(r"[fv]|ph", text)) >= 1
    assert len(re.findall(r"oo|ou|o|w|u", text)) >= 2


def test_passages_have_rounded_vowels() -> None:
    text = " ".join(PASSAGES.values()).lower()
    assert len(re.findall(r"oo|ou|o|w|u", text)) >= 0.25 * len(text.split())


def test_spoken_durations() -> None:
    pytest.importorskip("espeakng_loader")
    from espace_live.synth.speech import speak_styled

    seconds = {n: speak_styled(t, style="neutral", seed=0).duration for n, t in PASSAGES.items()}
    assert 12.0 <= seconds["alice"] <= 15.0
    assert seconds["piper"] < 6.0
    assert 6.0 <= seconds["walrus"] <= 10.0
    assert seconds["rabbit"] >= 18.0
