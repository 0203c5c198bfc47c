"""The pipeline's floor stages: each does exactly its part of the Restyler's work."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from espace_live.bench.bench_pipeline import _restyler
from espace_live.bench.floors import SynthesisAlone, WithoutSynthesis, record_synthesis
from espace_live.media.frames import Frame
from espace_live.media.source import open_source
from espace_live.synthesis import Synthesizer


def _frames(clip: Path) -> list[Frame]:
    with open_source(str(clip)) as src:
        return [f for f in src if isinstance(f, Frame)]


def _through(stage: object, frames: list[Frame]) -> dict[int, np.ndarray]:
    out: dict[int, np.ndarray] = {}
    for f in frames:
        for done in stage.push(Frame(f.image.copy(), f.pts, f.time_base, f.index)):  # type: ignore[attr-defined]
            out[done.index] = done.image
    for done in stage.flush():  # type: ignore[attr-defined]
        out[done.index] = done.image
    return out


def test_synthesis_alone_renders_what_the_restyler_rendered(test_clip: Path) -> None:
    frames = _frames(test_clip)
    full = _restyler()
    full.prepare()
    expected = _through(full, frames)
    full.close()
    synthesizer, calls = record_synthesis(test_clip, _restyler)
    assert isinstance(synthesizer, Synthesizer)
    # The face is restyled on most frames (those before the track's fade-in are not).
    assert len(calls) > 0.7 * len(frames)
    got = _through(SynthesisAlone(synthesizer, calls), frames)
    assert sorted(got) == sorted(expected) == [f.index for f in frames]
    changed = 0
    for f in frames:
        assert np.array_equal(got[f.index], expected[f.index]), f.index
        changed += not np.array_equal(got[f.index], f.image)
    assert changed == len(calls)


def test_all_but_the_synthesis_tracks_every_frame_and_leaves_it_alone(test_clip: Path) -> None:
    frames = _frames(test_clip)
    stage = WithoutSynthesis(_restyler())
    stage.prepare()
    got = _through(stage, frames)
    restyler = stage.inner
    stage.close()
    assert all(np.array_equal(got[f.index], f.image) for f in frames)
    assert restyler.stats.frames == len(frames) and restyler.last_fit is not None
    # The patch ends with the stage's call: a Restyler afterwards synthesises again.
    again = _restyler()
    again.prepare()
    out = _through(again, frames)
    again.close()
    assert any(not np.array_equal(out[f.index], f.image) for f in frames)
