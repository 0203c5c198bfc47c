"""Sinks: the virtual camera through pyvirtualcam's backend registry, encoder defaults, kinds."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
from conftest import probe

from espace_live.cli import main
from espace_live.errors import DeviceError, UsageError
from espace_live.media.sink import default_encoder, open_sink, output_format, sink_kind

pyvirtualcam = pytest.importorskip("pyvirtualcam")


class RecordingBackend:
    """A pyvirtualcam backend that keeps what it is sent, and when."""

    instances: ClassVar[list[RecordingBackend]] = []

    def __init__(
        self, *, width: int, height: int, fps: float, fourcc: int, device: str | None, **kw: Any
    ) -> None:
        self.width, self.height, self.fps = width, height, fps
        self.frames: list[np.ndarray] = []
        self.times: list[float] = []
        self.closed = False
        RecordingBackend.instances.append(self)

    def send(self, frame: np.ndarray) -> None:
        self.frames.append(frame.copy())
        self.times.append(time.perf_counter())

    def close(self) -> None:
        self.closed = True

    def device(self) -> str:
        return "test-vcam"

    def native_fourcc(self) -> None:
        return None


@pytest.fixture
def vcam_backend():  # type: ignore[no-untyped-def]
    RecordingBackend.instances.clear()
    pyvirtualcam.register_backend("test-recording", RecordingBackend)
    yield RecordingBackend
    pyvirtualcam.camera.BACKENDS.pop("test-recording", None)


def test_vcam_gets_every_frame_at_its_size_and_pace(
    media: Path, vcam_backend: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["--passthrough", str(media / "clip.mp4"), "-o", "vcam"]) == 0
    (cam,) = vcam_backend.instances
    assert (cam.width, cam.height) == (320, 240)
    assert len(cam.frames) == 45 and cam.closed
    span = cam.times[-1] - cam.times[0]
    assert 44 / 30 * 0.95 < span < 44 / 30 + 1.0  # paced at 30 fps, not as fast as decoded
    assert "audio is discarded" in capsys.readouterr().err


def test_vcam_without_a_device_says_how_to_set_up_v4l2loopback(media: Path) -> None:
    sink = open_sink("vcam")
    from espace_live.media.frames import Frame

    with pytest.raises(DeviceError, match="v4l2loopback"):
        sink.write(Frame(np.zeros((4, 4, 3), np.uint8), 0, None))


def test_vcam_missing_is_exit_1_with_one_line(
    media: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["--passthrough", str(media / "clip.mp4"), "-o", "vcam"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "v4l2loopback" in err[-1]  # the audio notice, then the error


def test_sink_kinds_and_formats() -> None:
    assert sink_kind("-") == "pipe" and sink_kind("null") == "null"
    assert sink_kind("vcam:/dev/video9") == "vcam" and sink_kind("udp://1.2.3.4:5") == "network"
    assert output_format("x.mkv", "file", None) == "matroska"
    assert output_format("-", "pipe", None) == "nut"
    assert output_format("-", "pipe", "y4m") == "yuv4mpegpipe"
    with pytest.raises(UsageError):
        sink_kind("rtmp://host/app")
    with pytest.raises(UsageError):
        output_format("x.abc", "file", None)


def test_encoder_defaults_follow_the_sink_kind() -> None:
    f = default_encoder("file", "mp4")
    assert (f.codec, f.preset, f.tune) == ("libx264", "veryfast", None)
    p = default_encoder("pipe", "nut")
    assert (p.preset, p.tune) == ("ultrafast", "zerolatency")
    o = default_encoder("file", "mp4", codec="mpeg4", crf=20, preset="slow")
    assert o.codec == "mpeg4" and o.crf == 20
    with pytest.raises(UsageError):
        default_encoder("file", "mp4", codec="nonesuch")


def test_codec_override_and_odd_size(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from espace_live.media.testclip import write_test_clip

    odd = write_test_clip(tmp_path / "odd.mkv", size=(321, 241), frames=5, codec="ffv1")
    out = tmp_path / "odd.mp4"
    assert main(["--passthrough", str(odd), "-o", str(out)]) == 0
    got = probe(out)
    assert got.size == (321, 241) and len(got.indices) == 5
    assert "yuv444p" in capsys.readouterr().err
    assert (
        main(["--passthrough", str(odd), "-o", str(tmp_path / "m4.mkv"), "--codec", "mpeg4"]) == 2
    )  # mpeg4 has no 4:4:4
    assert "cannot encode an odd size" in capsys.readouterr().err
    even = write_test_clip(tmp_path / "even.mp4", size=(320, 240), frames=5)
    out2 = tmp_path / "m4.mkv"
    assert (
        main(["--passthrough", str(even), "-o", str(out2), "--codec", "mpeg4", "--crf", "8"]) == 0
    )
    import av

    with av.open(str(out2)) as c:
        assert c.streams.video[0].codec_context.name == "mpeg4"
    assert probe(out2).indices == list(range(5))
