"""``espace-live record`` with injected devices: sync, record → train, missing devices, PortAudio.

A camera is a clip played at its pace (PacedSource) through the camera-backend registry; the
microphone is a stand-in for sounddevice whose stream hears "the room": the clip's audio placed
at a known offset from the clip's first frame, sampled on the stand-in's own clock and delivered
in blocks with jitter, as PortAudio does.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import av
import numpy as np
import pytest

from espace_live import record as rec
from espace_live.cli import main
from espace_live.media.audio import read_audio
from espace_live.media.camera import PacedSource, register_camera_backend, unregister_camera_backend
from espace_live.media.frames import Frame
from espace_live.media.source import AudioPacket, AvSource, Source

FPS = 30
RATE = 48000


class Room:
    """What the devices see and hear: a clip whose first frame shows at ``video_t0`` (common
    clock) and whose audio's first sample sounds ``audio_delay`` s after it."""

    def __init__(self, samples: np.ndarray, *, audio_delay: float = 0.0) -> None:
        self.samples = samples
        self.audio_delay = audio_delay
        self.video_t0: float | None = None

    def hear(self, t: np.ndarray, rate: int) -> np.ndarray:
        if self.video_t0 is None:
            return np.zeros(len(t), np.float32)
        idx = np.round((t - self.video_t0 - self.audio_delay) * rate).astype(np.int64)
        ok = (idx >= 0) & (idx < len(self.samples))
        out = np.zeros(len(t), np.float32)
        out[ok] = self.samples[idx[ok]]
        return out


class RoomCamera(Source):
    """A file's frames, the first one shown at the room's ``video_t0`` (waits for it if set)."""

    def __init__(self, path: Path, room: Room) -> None:
        self._inner = AvSource(str(path))
        self.video = self._inner.video
        self.name = "test-camera"
        self.audio_stream = None
        self._room = room

    def __iter__(self) -> Iterator[Frame | AudioPacket]:
        first = True
        for item in self._inner:
            if not isinstance(item, Frame):
                continue
            if first:
                first = False
                if self._room.video_t0 is None:
                    self._room.video_t0 = time.perf_counter()
                else:
                    while time.perf_counter() < self._room.video_t0:
                        time.sleep(0.0005)
            yield item

    def close(self) -> None:
        self._inner.close()


class FakeInputStream:
    """sounddevice.InputStream's interface on an independent clock, delivering with jitter."""

    LATENCY = 0.040
    STAMP_JITTER = 0.002

    def __init__(self, room_of: Any, *, samplerate: float, blocksize: int, callback: Any,
                 clock_offset: float, jitter: float, seed: int, **_: Any) -> None:
        self._room_of = room_of
        self.samplerate = samplerate
        self._block = blocksize or 512
        self._callback = callback
        self._offset = clock_offset  # stream time = perf_counter + offset
        self._jitter = jitter
        self._rng = np.random.default_rng(seed)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def time(self) -> float:
        return time.perf_counter() + self._offset

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        rate = int(self.samplerate)
        t_start = time.perf_counter()
        k = 0
        while not self._stop.is_set():
            first = t_start + k * self._block / rate  # when the block's first sample was taken
            # Delivered a block plus the driver's latency later, with scheduling jitter.
            due = first + self._block / rate + self.LATENCY + self._rng.uniform(0, self._jitter)
            while time.perf_counter() < due:
                time.sleep(0.0005)
            t = first + np.arange(self._block) / rate
            data = self._room_of().hear(t, rate)[:, None]
            # Drivers' ADC stamps jitter too; and the callback runs a little after currentTime.
            adc = first + self._offset + self._rng.uniform(-self.STAMP_JITTER, self.STAMP_JITTER)
            info = SimpleNamespace(inputBufferAdcTime=adc, currentTime=self.time,
                                   outputBufferDacTime=0.0)
            time.sleep(self._rng.uniform(0, 0.002))
            self._callback(data, self._block, info, None)
            k += 1

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()

    def close(self) -> None:
        self.stop()


class FakeSoundDevice:
    """The parts of the sounddevice module that recording uses."""

    def __init__(self, room_of: Any, *, inputs: int = 1, clock_offset: float = -1234.5,
                 jitter: float = 0.010) -> None:
        self._room_of = room_of
        self._devices = [{"name": "Fake Output", "max_input_channels": 0,
                          "default_samplerate": RATE}]
        self._devices += [{"name": f"Fake Mic {i}", "max_input_channels": 1,
                           "default_samplerate": RATE} for i in range(inputs)]
        self.default = SimpleNamespace(device=[1 if inputs else -1, 0])
        self._clock_offset = clock_offset
        self._jitter = jitter
        self._streams = 0

    def query_devices(self) -> list[dict[str, Any]]:
        return list(self._devices)

    def InputStream(self, **kw: Any) -> FakeInputStream:  # sounddevice's name
        self._streams += 1
        return FakeInputStream(self._room_of, clock_offset=self._clock_offset + self._streams,
                               jitter=self._jitter, seed=self._streams, **kw)


def write_click_flash(path: Path, *, seconds: float = 2.5, events: tuple[float, ...] =
                      (0.5, 1.2, 1.9)) -> np.ndarray:
    """A clip (H.264 + FLAC) that flashes white for one frame and clicks at each event.

    Returns its audio samples ((N,) float32), whose sample 0 is at the first frame."""
    n = round(seconds * FPS)
    flash = {round(e * FPS) for e in events}
    audio = np.zeros(round(seconds * RATE), np.float32)
    for e in events:
        i = round(round(e * FPS) / FPS * RATE)
        audio[i : i + 96] = 0.8 * np.sign(np.sin(np.arange(96) * 0.9))
    with av.open(str(path), "w", format="matroska") as oc:
        vs: Any = oc.add_stream("libx264", rate=FPS)
        vs.width, vs.height, vs.pix_fmt = 160, 120, "yuv420p"
        vs.options = {"preset": "ultrafast", "crf": "20"}
        au: Any = oc.add_stream("flac", rate=RATE)
        au.layout, au.format = "mono", "s16"
        pcm = np.round(audio * 32767).astype(np.int16)
        for i in range(0, len(pcm), 4800):
            af = av.AudioFrame.from_ndarray(pcm[None, i : i + 4800], format="s16", layout="mono")
            af.sample_rate, af.pts, af.time_base = RATE, i, Fraction(1, RATE)
            for pk in au.encode(af):
                oc.mux(pk)
        for pk in au.encode(None):
            oc.mux(pk)
        for i in range(n):
            img = np.full((120, 160, 3), 240 if i in flash else 30, np.uint8)
            vf = av.VideoFrame.from_ndarray(img, format="rgb24")
            vf.pts, vf.time_base = i, Fraction(1, FPS)
            for pk in vs.encode(vf):
                oc.mux(pk)
        for pk in vs.encode(None):
            oc.mux(pk)
    return audio


def measured_offset(path: Path) -> tuple[list[float], list[float]]:
    """Flash times and click times (s from the recording's first frame)."""
    with av.open(str(path)) as c:
        tb = Fraction(c.streams.video[0].time_base or 0)
        frames = [(float((f.pts or 0) * tb), f.to_ndarray(format="gray").mean())
                  for f in c.decode(video=0)]
    t0 = frames[0][0]
    flashes = [t - t0 for t, m in frames if m > 128]
    track = read_audio(path)
    loud = np.flatnonzero(np.abs(track.samples) > 0.3)
    starts = loud[np.concatenate([[True], np.diff(loud) > track.sample_rate // 10])]
    clicks = [track.offset + i / track.sample_rate for i in starts]
    return flashes, clicks


@pytest.mark.parametrize("delay", [0.150, -0.080])
def test_recorded_audio_video_offset_matches_the_room(tmp_path: Path, delay: float,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    clip = tmp_path / "clickflash.mkv"
    write_click_flash(clip)
    track = read_audio(clip)
    assert abs(track.offset) < 1e-3
    room = Room(track.samples, audio_delay=delay)
    sd = FakeSoundDevice(lambda: room)
    monkeypatch.setattr(rec, "microphone_backend", lambda: sd)
    camera = PacedSource(RoomCamera(clip, room))
    room.video_t0 = time.perf_counter() + 0.3  # the camera starts 0.3 s after the microphone
    mic = rec.open_microphone(blocksize=1024)
    take = rec.record_take(camera, mic, tmp_path / "take.mkv")
    camera.close()
    flashes, clicks = measured_offset(take.path)
    assert len(flashes) == 3 and len(clicks) == 3, (flashes, clicks)
    errors = [c - f - delay for f, c in zip(flashes, clicks, strict=True)]
    print(f"A/V offset error, delay {delay * 1000:+.0f} ms: "
          f"{', '.join(f'{e * 1000:+.1f}' for e in errors)} ms")
    assert max(abs(e) for e in errors) <= 1.0 / FPS
    assert take.frames == 75 and abs(take.duration - 2.5) < 0.1
    with av.open(str(take.path)) as c:
        assert c.streams.video[0].codec_context.name == "h264"
        assert c.streams.audio[0].codec_context.name == "flac"


@pytest.fixture()
def camera_plays(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[Path]]:
    """Register a camera backend playing the listed files, one per take (the command's device
    check opens the first file and closes it unplayed), and a microphone hearing each file's
    audio at the file's own offset from its first frame."""
    files: list[Path] = []
    state: dict[str, Any] = {"room": Room(np.zeros(1, np.float32)), "opened": 0}

    def factory(request: Any) -> Source:
        n = state["opened"]
        state["opened"] += 1
        path = files[max(0, n - 1)]
        track = read_audio(path)
        state["room"] = Room(track.samples, audio_delay=track.offset)
        return PacedSource(RoomCamera(path, state["room"]))

    sd = FakeSoundDevice(lambda: state["room"])
    sd.default.device = [1, 0]
    monkeypatch.setattr(rec, "microphone_backend", lambda: sd)
    register_camera_backend("test-files", factory)
    try:
        yield files
    finally:
        unregister_camera_backend("test-files")


def test_record_then_train_makes_a_model(synthetic_takes: list[Any], tmp_path: Path,
                                         camera_plays: list[Path],
                                         capsys: pytest.CaptureFixture[str]) -> None:
    from espace_live.model import load_model

    camera_plays.extend(t.path for t in synthetic_takes)
    styles = ",".join(t.style for t in synthetic_takes)
    out, model_dir = tmp_path / "takes", tmp_path / "model"
    code = main(["record", "--styles", styles, "--passage", "piper", "-o", str(out), "--yes",
                 "--train", str(model_dir)])
    err = capsys.readouterr().err
    assert code == 0, err
    for take in synthetic_takes:
        path = out / f"{take.style}.mkv"
        src_frames = av.open(str(take.path)).streams.video[0].frames
        with av.open(str(path)) as c:
            n = sum(1 for _ in c.decode(video=0))
        assert abs(n - src_frames) <= 1, (take.style, n, src_frames)
        # The recorded audio keeps the clip's own offset from its first frame.
        assert abs(read_audio(path).offset - read_audio(take.path).offset) <= 1 / FPS
    assert "✗" not in err, err
    model = load_model(model_dir)
    assert model.styles == tuple(t.style for t in synthetic_takes)


def test_one_neutral_take_trains_on_the_donor_bank_and_says_so(
        synthetic_takes: list[Any], tmp_path: Path, camera_plays: list[Path],
        capsys: pytest.CaptureFixture[str]) -> None:
    from espace_live.model import load_model

    neutral = next(t for t in synthetic_takes if t.style == "neutral")
    camera_plays.append(neutral.path)
    out, model_dir = tmp_path / "takes", tmp_path / "model"
    code = main(["record", "--styles", "neutral", "--passage", "piper", "-o", str(out), "--yes",
                 "--train", str(model_dir)])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "the other styles are carried from the shipped donor bank" in err
    model = load_model(model_dir)
    assert model.styles == ("neutral", "happy", "angry", "sad", "surprised")
    donors = model.manifest["training"]["donors"]
    assert set(donors) == set(model.styles[1:]) and len(donors["happy"]) >= 4


def test_check_take_flags_no_face_silence_and_length(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    clip = tmp_path / "clickflash.mkv"
    write_click_flash(clip)
    room = Room(np.zeros(RATE, np.float32))
    monkeypatch.setattr(rec, "microphone_backend", lambda: FakeSoundDevice(lambda: room))
    camera = PacedSource(RoomCamera(clip, room), speed=4.0)
    take = rec.record_take(camera, rec.open_microphone(), tmp_path / "t.mkv")
    check = rec.check_take(take.path, first_length=5.0)
    assert not check.ok and check.face_share == 0.0 and len(check.problems) == 3
    text = " ".join(check.problems)
    assert "face" in text and "silent" in text and "first take" in text


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _real_sounddevice() -> Any:
    try:
        import sounddevice
    except (ImportError, OSError) as exc:  # OSError: no PortAudio
        pytest.skip(f"sounddevice unusable here: {exc}")
    return sounddevice


REC = ["record", "--styles", "neutral,happy", "--passage", "piper", "--yes"]


def test_no_microphone_says_so_and_how_to_list(tmp_path: Path, camera_plays: list[Path],
                                               monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    write_click_flash(tmp_path / "clip.mkv")
    camera_plays.append(tmp_path / "clip.mkv")
    sd = FakeSoundDevice(lambda: None, inputs=0)
    monkeypatch.setattr(rec, "microphone_backend", lambda: sd)
    code, _, err = _run([*REC, "-o", str(tmp_path / "t")], capsys)
    assert code == 1 and len(err.strip().splitlines()) == 1
    assert "no microphone" in err and "camera" not in err.split(";")[0]
    assert "espace-live record --list-devices" in err


def test_no_microphone_on_this_machine(tmp_path: Path, camera_plays: list[Path],
                                       monkeypatch: pytest.MonkeyPatch,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    # The real sounddevice, where PortAudio is installed but there is no sound card (CI).
    sd = _real_sounddevice()
    if any(d["max_input_channels"] > 0 for d in sd.query_devices()):
        pytest.skip("this machine has a microphone")
    monkeypatch.setattr(rec, "microphone_backend", lambda: sd)
    write_click_flash(tmp_path / "clip.mkv")
    camera_plays.append(tmp_path / "clip.mkv")
    code, _, err = _run([*REC, "-o", str(tmp_path / "t")], capsys)
    assert code == 1 and "no microphone;" in err and "--list-devices" in err


def test_no_camera_says_so_and_how_to_list(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    # This machine has no camera: the real backends fail; the microphone is a stand-in.
    monkeypatch.setattr(rec, "microphone_backend", lambda: FakeSoundDevice(lambda: None))
    code, _, err = _run([*REC, "--camera", "7", "-o", str(tmp_path / "t")], capsys)
    assert code == 1 and len(err.strip().splitlines()) == 1, err
    assert "no camera at --camera 7" in err and "microphone" not in err
    assert "espace-live record --list-devices" in err
    assert not (tmp_path / "t").exists()


def test_no_portaudio_says_to_install_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    # What sounddevice itself does on import when libportaudio2 is missing.
    fake = tmp_path / "fake_site"
    fake.mkdir()
    (fake / "sounddevice.py").write_text('raise OSError("PortAudio library not found")\n')
    monkeypatch.syspath_prepend(str(fake))
    monkeypatch.delitem(sys.modules, "sounddevice", raising=False)
    for argv in ([*REC, "-o", str(tmp_path / "t")], ["record", "--list-devices"]):
        code, _, err = _run(argv, capsys)
        assert code == 1 and len(err.strip().splitlines()) == 1, err
        assert "PortAudio library not found" in err
        assert "sudo apt-get install libportaudio2" in err
    monkeypatch.setitem(sys.modules, "sounddevice", None)  # the module itself missing
    code, _, err = _run([*REC, "-o", str(tmp_path / "t")], capsys)
    assert code == 1 and "pip install 'espace-live[record]'" in err


def test_list_devices_names_the_injected_devices(monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(rec, "microphone_backend",
                        lambda: FakeSoundDevice(lambda: None, inputs=2))
    monkeypatch.setattr(rec, "camera_enumerator",
                        lambda: [rec.DeviceInfo(0, "Test Cam", "/dev/video0")])
    code, out, _ = _run(["record", "--list-devices"], capsys)
    assert code == 0
    assert "0  Test Cam  (/dev/video0)" in out
    assert "1  Fake Mic 0  (1 ch, 48000 Hz)  [default]" in out
    assert "2  Fake Mic 1" in out and "Fake Output" not in out


def test_list_devices_on_this_machine(monkeypatch: pytest.MonkeyPatch,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    _real_sounddevice()
    monkeypatch.setattr(rec, "camera_enumerator", lambda: [])
    code, out, _ = _run(["record", "--list-devices"], capsys)
    assert code == 0 and "cameras (--camera N):\n  none found" in out


@pytest.mark.parametrize("argv, needle", [
    (["--styles", "happy", "--passage", "piper", "-o", "x"], "record neutral alone"),
    (["--styles", "a,a", "--passage", "piper", "-o", "x"], "once"),
    (["--styles", "a/b,c", "--passage", "piper", "-o", "x"], "bad style"),
    (["--styles", "a,b", "-o", "x"], "--passage NAME or --text-file"),
    (["--styles", "a,b", "--passage", "piper"], "-o TAKES_DIR"),
    (["--styles", "a,b", "--passage", "nope", "-o", "x"], "unknown passage"),
])
def test_usage_errors(argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = _run(["record", *argv], capsys)
    assert code == 2 and needle in err


def test_failed_check_offers_a_retake(tmp_path: Path, camera_plays: list[Path],
                                      monkeypatch: pytest.MonkeyPatch,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    import io

    clip = tmp_path / "noface.mkv"
    write_click_flash(clip, seconds=1.0, events=(0.5,))
    camera_plays.extend([clip] * 3)
    # Not a terminal: timed takes, no countdown; answers "yes, again", then "no", then nothing.
    monkeypatch.setattr(sys, "stdin", io.StringIO("y\nn\n"))
    out = tmp_path / "t"
    code, _, err = _run(["record", "--styles", "neutral,happy", "--passage", "piper",
                         "-o", str(out)], capsys)
    assert code == 0, err
    assert err.count("record this take again?") == 3 and err.count("take 1/2") == 2
    assert "no answer: kept" in err and "a face in only 0%" in err
    assert sorted(p.name for p in out.iterdir()) == ["happy.mkv", "neutral.mkv"]
    assert "espace-live train --take neutral=" in err
