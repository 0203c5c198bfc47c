"""File → file passthrough through the pipeline keeps frames, times and audio."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import probe, relative

from espace_live import pipeline
from espace_live.media.frames import Frame
from espace_live.media.sink import NullSink, open_sink
from espace_live.media.source import AudioPacket, open_source


def strip_adts(packet: bytes) -> bytes:
    """AAC payload without its ADTS header (which MPEG-TS requires and MP4 forbids)."""
    if len(packet) > 7 and packet[0] == 0xFF and packet[1] & 0xF6 == 0xF0:
        return packet[7 if packet[1] & 1 else 9 :]
    return packet


def passthrough(src_path: Path, out: Path, **kw: object) -> pipeline.PipelineStats:
    with open_source(str(src_path)) as src:
        sink = open_sink(str(out), audio_stream=src.audio_stream, fps=src.video.fps)
        return pipeline.run(src, sink, **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("name", "out_name"),
    [
        ("clip.mp4", "out.mp4"),
        ("clip.mp4", "out.mkv"),
        ("clip.mp4", "out.nut"),
        ("clip.nut", "out.ts"),
        ("flac.mkv", "out.mp4"),
        ("flac.mkv", "out.mkv"),
    ],
)
def test_file_to_file_keeps_frames_times_and_audio(
    media: Path, tmp_path: Path, name: str, out_name: str
) -> None:
    src, out = media / name, tmp_path / out_name
    stats = passthrough(src, out)
    a, b = probe(src), probe(out)
    assert stats.frames_out == len(a.video_times) == len(b.video_times)
    assert b.indices == list(range(len(a.indices)))  # every frame, once, in order
    # Relative presentation times equal within half a tick (Matroska's tick is 1 ms).
    np.testing.assert_allclose(
        relative(b.video_times, b.video_times[0]),
        relative(a.video_times, a.video_times[0]),
        atol=0.5e-3 + 1e-9,
    )
    # Audio stream-copied: the same packets, byte for byte (MPEG-TS adds ADTS headers)...
    assert b.audio_codec == a.audio_codec
    assert [strip_adts(p) for p in b.audio_bytes] == [strip_adts(p) for p in a.audio_bytes]
    # ...and the audio/video offset kept (a muxer may shift both streams by one constant).
    offset_a = a.audio_times[0] - a.video_times[0]
    offset_b = b.audio_times[0] - b.video_times[0]
    assert abs(offset_a - offset_b) < 1e-3
    np.testing.assert_allclose(
        relative(b.audio_times, b.video_times[0]),
        relative(a.audio_times, a.video_times[0]),
        atol=1e-3,
    )


def test_variable_frame_rate_keeps_timestamps(media: Path, tmp_path: Path) -> None:
    for out_name in ("vfr.mp4", "vfr.nut", "vfr.mkv"):
        out = tmp_path / out_name
        passthrough(media / "vfr.mkv", out)
        a, b = probe(media / "vfr.mkv"), probe(out)
        assert len(b.video_times) == len(a.video_times) == 12
        np.testing.assert_allclose(
            np.array(b.video_times) - b.video_times[0],
            np.array(a.video_times) - a.video_times[0],
            atol=1e-3,
        )


def test_audio_is_reencoded_where_the_container_cannot_copy(media: Path, tmp_path: Path) -> None:
    out = tmp_path / "flac.ts"  # MPEG-TS takes no FLAC
    passthrough(media / "flac.mkv", out)
    a, b = probe(media / "flac.mkv"), probe(out)
    assert b.audio_codec == "aac"
    dur_a = a.audio_times[-1] - a.audio_times[0]
    dur_b = b.audio_times[-1] - b.audio_times[0]
    assert abs(dur_a - dur_b) < 0.05
    assert len(b.indices) == len(a.indices)


class SlowStage:
    """A stage slower than the source, to make a live queue overflow."""

    def __init__(self, delay: float) -> None:
        self.delay = delay
        self.seen: list[int] = []

    def push(self, frame: Frame) -> list[Frame]:
        time.sleep(self.delay)
        self.seen.append(frame.index)
        return [frame]

    def flush(self) -> list[Frame]:
        return []


def _live(n: int, interval: float):  # type: ignore[no-untyped-def]
    img = np.zeros((8, 8, 3), np.uint8)
    for i in range(n):
        time.sleep(interval)
        yield Frame(img, i, None, i, time.perf_counter())


def test_drop_never_applies_back_pressure() -> None:
    stage = SlowStage(0.01)
    sink = NullSink()
    stats = pipeline.run(_live(40, 0.0), sink, stage=stage, drop="never", queue_size=2)
    assert stats.dropped == 0
    assert stage.seen == list(range(40))
    assert sink.frames_written == 40


def test_drop_oldest_drops_and_counts() -> None:
    stage = SlowStage(0.02)
    sink = NullSink()
    stats = pipeline.run(_live(60, 0.004), sink, stage=stage, drop="oldest", queue_size=2)
    assert stats.dropped > 0
    assert stats.dropped + len(stage.seen) == 60
    assert stage.seen == sorted(stage.seen)  # what survives keeps its order
    assert stage.seen[-1] == 59  # the newest frame is never the one dropped


def test_audio_is_never_dropped() -> None:
    img = np.zeros((8, 8, 3), np.uint8)

    def items():  # type: ignore[no-untyped-def]
        for i in range(30):
            yield Frame(img, i, None, i, time.perf_counter())
            yield AudioPacket(None, None)  # type: ignore[arg-type]

    class Counting(NullSink):
        audio = 0

        def write(self, item: Frame | AudioPacket) -> None:
            super().write(item)
            if isinstance(item, AudioPacket):
                self.audio += 1

    sink = Counting()
    stats = pipeline.run(items(), sink, stage=SlowStage(0.005), drop="oldest", queue_size=2)
    assert sink.audio == 30
    assert stats.audio_packets == 30


def test_errors_reach_the_caller_and_the_sink_is_closed() -> None:
    closed = threading.Event()

    class Failing(NullSink):
        def write(self, item: Frame | AudioPacket) -> None:
            raise OSError("disk full")

        def close(self) -> None:
            closed.set()

    with pytest.raises(OSError, match="disk full"):
        pipeline.run(_live(5, 0.0), Failing())
    assert closed.is_set()


def test_stats_summary_has_medians() -> None:
    stats = pipeline.run(_live(10, 0.0), NullSink())
    s = stats.summary()
    assert s["frames_out"] == 10 and s["stage_ms_p50"] >= 0 and np.isfinite(s["latency_ms_p50"])
