"""Sources: kinds, errors, timestamps as decoded, truncated files."""

from __future__ import annotations

from pathlib import Path

import pytest

from espace_live.errors import InputError, UsageError
from espace_live.media.frames import Frame
from espace_live.media.source import AudioPacket, ndarray_source, open_source, source_kind


def test_source_kinds() -> None:
    assert source_kind("-") == "pipe"
    assert source_kind("camera:0") == "camera" and source_kind("/dev/video2") == "camera"
    assert source_kind("udp://127.0.0.1:1234") == "network"
    assert source_kind("clip.mp4") == "file"
    with pytest.raises(UsageError):
        source_kind("gopher://x")


def test_file_source_yields_frames_and_audio_in_demux_order(media: Path) -> None:
    with open_source(str(media / "clip.mp4")) as src:
        assert (src.video.width, src.video.height) == (320, 240)
        assert src.video.frames == 45 and abs((src.video.fps or 0) - 30) < 1e-6
        items = list(src)
    frames = [i for i in items if isinstance(i, Frame)]
    audio = [i for i in items if isinstance(i, AudioPacket)]
    assert [f.index for f in frames] == list(range(45))
    assert all(f.image.shape == (240, 320, 3) for f in frames)
    assert [f.pts for f in frames] == sorted(f.pts for f in frames)
    assert audio and frames[0].time_base == src.video.time_base


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda d: d / "missing.mp4", "no such file"),
        (lambda d: d, "is a directory"),
        (lambda d: _write(d / "empty.mp4", b""), "is empty"),
        (lambda d: _write(d / "noise.mp4", bytes(range(256)) * 64), "cannot read|no video"),
        (lambda d: d / "notes.txt", "no video stream"),
    ],
)
def test_bad_files_raise_input_error(media: Path, tmp_path: Path, make, match: str) -> None:  # type: ignore[no-untyped-def]
    path = make(tmp_path if "missing" not in match else media)
    if match == "no video stream":
        path = media / "notes.txt"
    with pytest.raises(InputError, match=match), open_source(str(path)) as src:
        list(src)


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def test_truncated_file_gives_every_decodable_frame(media: Path, tmp_path: Path) -> None:
    data = (media / "clip.nut").read_bytes()
    cut = tmp_path / "cut.nut"
    cut.write_bytes(data[: len(data) * 2 // 3])
    with open_source(str(cut)) as src:
        frames = [i for i in src if isinstance(i, Frame)]
    assert 20 < len(frames) < 45
    assert [f.index for f in frames] == list(range(len(frames)))


def test_ndarray_source_times_frames() -> None:
    import numpy as np

    frames = list(ndarray_source([np.zeros((2, 2, 3), np.uint8)] * 3, fps=25))
    assert [f.time for f in frames] == [0.0, 0.04, 0.08]
