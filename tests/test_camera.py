"""Cameras through the backend registry: a file played as a camera, and the missing-device path."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from conftest import probe

from espace_live.cli import main
from espace_live.commands import run as run_cmd
from espace_live.errors import DeviceError
from espace_live.media import camera
from espace_live.media.frames import Frame
from espace_live.media.sink import Sink
from espace_live.media.source import AudioPacket, open_source


@pytest.fixture
def file_camera(media: Path):  # type: ignore[no-untyped-def]
    """Register a backend that plays clip.mp4 at its frame rate as camera:7."""

    def factory(request: camera.CameraRequest) -> camera.PacedSource:
        if request.index != 7:
            raise DeviceError("not this test's camera")
        return camera.PacedSource(open_source(str(media / "clip.mp4")))

    camera.register_camera_backend("test-file", factory)
    yield "camera:7"
    camera.unregister_camera_backend("test-file")


def test_registry_order_and_parse() -> None:
    assert camera.parse_camera("camera:3").path == "/dev/video3"
    assert camera.parse_camera("/dev/video12").index == 12
    names = camera.camera_backends()
    assert names[-2:] == ["v4l2", "opencv"]


def test_missing_camera_is_a_clear_error() -> None:
    with pytest.raises(DeviceError, match=r"no camera at camera:9.*list-devices"):
        camera.open_camera("camera:9")


def test_file_camera_runs_in_real_time(file_camera: str, tmp_path: Path) -> None:
    out = tmp_path / "cam.mp4"
    t0 = time.perf_counter()
    assert main(["--passthrough", file_camera, "-o", str(out)]) == 0
    elapsed = time.perf_counter() - t0
    assert elapsed > 1.2  # 45 frames at 30 fps are played, not read at full speed
    got = probe(out)
    assert got.indices == list(range(45))  # a fast enough consumer drops nothing
    assert got.audio_codec == "aac"


class SlowSink(Sink):
    """Wraps a real sink and takes 80 ms per frame: slower than the camera's 33 ms."""

    def __init__(self, inner: Sink) -> None:
        self.inner = inner

    def write(self, item: Frame | AudioPacket) -> None:
        if isinstance(item, Frame):
            time.sleep(0.08)
        self.inner.write(item)

    def close(self) -> None:
        self.inner.close()


def test_slow_sink_makes_a_camera_drop_and_count(
    file_camera: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    real_open = run_cmd.open_sink
    monkeypatch.setattr(run_cmd, "open_sink", lambda *a, **k: SlowSink(real_open(*a, **k)))
    out = tmp_path / "slow.mp4"
    assert main(["--passthrough", file_camera, "-o", str(out), "--drop", "oldest"]) == 0
    err = capsys.readouterr().err
    got = probe(out)
    assert 0 < len(got.indices) < 45
    assert got.indices == sorted(got.indices) and got.indices[-1] == 44  # oldest went first
    dropped = 45 - len(got.indices)
    assert f"dropped {dropped} of 45 frames" in err
