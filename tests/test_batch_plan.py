"""Batch planning and state: inputs, output names, segments at keyframes, batch.json."""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path

import pytest

from espace_live.batch import plan
from espace_live.batch.state import BatchState
from espace_live.errors import InputError, UsageError
from espace_live.media.testclip import write_test_clip


def _touch(path: Path, data: bytes = b"x") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


def test_inputs_from_paths_globs_and_folders(tmp_path: Path) -> None:
    a = _touch(tmp_path / "lib" / "a.mp4")
    b = _touch(tmp_path / "lib" / "sub" / "b.mkv")
    _touch(tmp_path / "lib" / "notes.txt")
    c = _touch(tmp_path / "other" / "c.mov")
    out = tmp_path / "lib" / "out"
    _touch(out / "a.mp4")  # an earlier output: never an input
    got = plan.expand_inputs([str(tmp_path / "lib"), str(tmp_path / "other" / "*.mov"),
                              str(a), str(tmp_path / "missing.mp4")], exclude=out)
    assert got == [a, b, c, tmp_path / "missing.mp4"]
    with pytest.raises(UsageError, match="no input files"):
        plan.expand_inputs([str(tmp_path / "nothing" / "*.mp4")])


def test_output_format_follows_the_input_or_format() -> None:
    assert plan.output_format(None, Path("x/a.MKV")) == ("matroska", ".mkv")
    assert plan.output_format("mp4", Path("a.mkv")) == ("mp4", ".mp4")
    assert plan.output_format("mkv", Path("a.mp4")) == ("matroska", ".mkv")
    assert plan.output_format(None, Path("a.weird")) == ("matroska", ".mkv")
    with pytest.raises(UsageError):
        plan.output_format("gif", Path("a.mp4"))


def _probe(keyframes: tuple[int, ...], seconds: float = 100.0) -> plan.Probe:
    return plan.Probe(seconds, None, Fraction(1, 1000), 0, keyframes, "aac", 25.0)


def test_segments_cut_at_the_nearest_keyframe_and_warm_up_early() -> None:
    info = _probe(tuple(range(0, 100_000, 8000)))  # a keyframe every 8 s
    segs = plan.plan_segments(info, segment=30, overlap=1, fmt="mp4")
    assert [(s.start, s.end) for s in segs] == [(None, 32000), (32000, 56000), (56000, None)]
    assert [s.warm for s in segs] == [None, 31000, 55000]
    # Every pts belongs to exactly one segment.
    for pts in (0, 31999, 32000, 55999, 56000, 99999):
        owners = [s for s in segs if (s.start is None or pts >= s.start)
                  and (s.end is None or pts < s.end)]
        assert len(owners) == 1


def test_segments_fall_back_to_time_cuts_and_stay_whole_when_they_must() -> None:
    sparse = plan.plan_segments(_probe((0,)), segment=30, overlap=1, fmt="matroska")
    assert [s.start for s in sparse] == [None, 30000, 60000]  # 60–100 s: no 10 s tail
    whole = [plan.Segment(0, None, None, None)]
    assert plan.plan_segments(_probe((0,), 20.0), segment=30, overlap=1, fmt="mp4") == whole
    assert plan.plan_segments(_probe((0,)), segment=0, overlap=1, fmt="mp4") == whole
    assert plan.plan_segments(_probe((0,)), segment=30, overlap=1, fmt="webm") == whole
    # The last piece is never shorter than half a segment.
    short_tail = plan.plan_segments(_probe((0,), 70.0), segment=30, overlap=1, fmt="mp4")
    assert [s.start for s in short_tail] == [None, 30000]


def test_probe_reads_keyframes_of_long_files(tmp_path: Path) -> None:
    clip = write_test_clip(tmp_path / "a.mp4", size=(64, 48), fps=10, frames=30)
    info = plan.probe(clip, segment=1.0)
    assert info.keyframes[0] == info.start_pts and info.audio_codec == "aac"
    assert info.duration == pytest.approx(3.0, abs=0.15)
    assert plan.probe(clip, segment=60).keyframes == ()
    (tmp_path / "bad.mp4").write_bytes(b"not a video at all" * 10)
    with pytest.raises(InputError):
        plan.probe(tmp_path / "bad.mp4")


def test_identity_is_size_and_head_hash(tmp_path: Path) -> None:
    f = _touch(tmp_path / "a.bin", b"a" * (2 << 20))
    first = plan.file_identity(f)
    f.write_bytes(b"a" * (2 << 20) + b"tail")
    second = plan.file_identity(f)
    assert first["sha256_1mib"] == second["sha256_1mib"] and first["size"] != second["size"]


def test_state_is_atomic_and_decides_what_is_current(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "a.mp4").write_bytes(b"video")
    ident = {"size": 10, "sha256_1mib": "abc"}
    opts = {"style": "neutral"}
    state = BatchState(out)
    state.record("k", input="in", output=str(out / "a.mp4"), options=opts, status="done",
                 frames=3, seconds=1.0, **ident)
    assert json.loads((out / "batch.json").read_text())["files"]["k"]["status"] == "done"
    assert not list(out.glob(".batch.*"))  # no temporary left behind
    again = BatchState(out)
    assert again.is_current("k", ident, opts)
    assert not again.is_current("k", ident, {"style": "happy"})
    assert not again.is_current("k", {**ident, "size": 11}, opts)
    (out / "a.mp4").unlink()
    assert not again.is_current("k", ident, opts)
    (out / "batch.json").write_text("{not json")
    with pytest.raises(OSError, match=r"batch\.json"):
        BatchState(out)
