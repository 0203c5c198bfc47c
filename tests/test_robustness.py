"""Bad input and faults: a correct output or one clear line and exit 1, never a traceback or a
hang (docs/robustness.md lists every case tried)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest
from conftest import probe, run_cli

from espace_live.media.testclip import write_test_clip


def _one_line_error(out: subprocess.CompletedProcess[bytes], needle: str) -> None:
    err = out.stderr.decode().strip()
    assert out.returncode == 1, err
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err


def test_audio_only_and_noise_are_refused(tmp_path: Path, cli_env: dict[str, str]) -> None:
    audio = tmp_path / "audio.m4a"
    with av.open(str(audio), "w") as oc:
        a = oc.add_stream("aac", rate=48000)
        a.layout = "mono"
        for i in range(10):
            f = av.AudioFrame.from_ndarray(np.zeros((1, 1024), np.float32), format="fltp",
                                           layout="mono")
            f.sample_rate, f.pts = 48000, i * 1024
            for p in a.encode(f):
                oc.mux(p)
        for p in a.encode(None):
            oc.mux(p)
    _one_line_error(run_cli(["--passthrough", str(audio), "-o", "null"], env=cli_env),
                    "no video stream")
    noise = tmp_path / "noise.mp4"
    noise.write_bytes(np.random.default_rng(0).integers(0, 256, 50_000, np.uint8).tobytes())
    out = run_cli(["--passthrough", str(noise), "-o", "null"], env=cli_env)
    _one_line_error(out, "noise.mp4")


@pytest.mark.parametrize("pix", ["gray", "bgra", "yuv444p", "yuv420p10le"])
def test_other_pixel_formats_keep_every_frame_and_the_size(tmp_path: Path, pix: str,
                                                           cli_env: dict[str, str]) -> None:
    src = tmp_path / f"{pix}.mkv"
    with av.open(str(src), "w") as oc:
        vs = oc.add_stream("ffv1" if pix in ("gray", "bgra") else "libx264", rate=30)
        vs.width, vs.height, vs.pix_fmt = 320, 240, pix
        for i in range(8):
            rgb = np.full((240, 320, 3), 20 * i, np.uint8)
            f = av.VideoFrame.from_ndarray(rgb, format="rgb24").reformat(format=pix)
            f.pts, f.time_base = i, Fraction(1, 30)
            for p in vs.encode(f):
                oc.mux(p)
        for p in vs.encode(None):
            oc.mux(p)
    out = tmp_path / "out.mp4"
    assert run_cli(["--passthrough", str(src), "-o", str(out)], env=cli_env).returncode == 0
    got = probe(out)
    assert got.size == (320, 240) and len(got.video_times) == 8


def test_a_still_image_and_a_one_frame_video(tmp_path: Path, cli_env: dict[str, str]) -> None:
    still = tmp_path / "still.png"
    cv2.imwrite(str(still), np.full((240, 320, 3), 99, np.uint8))
    one = write_test_clip(tmp_path / "one.mp4", size=(320, 240), frames=1)
    for src in (still, one):
        out = tmp_path / f"out_{src.stem}.mp4"
        res = run_cli(["--passthrough", str(src), "-o", str(out)], env=cli_env)
        assert res.returncode == 0, res.stderr.decode()
        assert len(probe(out).video_times) == 1


def test_a_closed_reader_is_a_quiet_exit(media: Path, cli_env: dict[str, str]) -> None:
    clip = write_test_clip(media / "long.nut", size=(320, 240), frames=200)
    proc = subprocess.Popen(
        [sys.executable, "-m", "espace_live", "--passthrough", str(clip), "-o", "-"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=cli_env,
    )
    assert proc.stdout is not None
    proc.stdout.read(5000)
    proc.stdout.close()
    assert proc.wait(timeout=60) == 0
    assert proc.stderr is not None and proc.stderr.read() == b""


def test_a_full_disk_is_a_clear_error(media: Path, cli_env: dict[str, str]) -> None:
    out = run_cli(["--passthrough", str(media / "clip.nut"), "-o", "/dev/full", "-f", "nut"],
                  env=cli_env)
    _one_line_error(out, "No space left on device")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_before_any_input_ends_the_wait(tmp_path: Path, cli_env: dict[str, str],
                                                 sig: signal.Signals) -> None:
    # Opening stdin waits for its first bytes inside FFmpeg, where Python cannot run a signal
    # handler: the open runs beside the main thread, which stays free to be interrupted.
    proc = subprocess.Popen(
        [sys.executable, "-m", "espace_live", "--passthrough", "-", "-o",
         str(tmp_path / "out.mkv")],
        stdin=subprocess.PIPE, stderr=subprocess.PIPE, env=cli_env,
    )
    assert proc.stdin is not None and proc.stderr is not None
    try:
        time.sleep(2.0)  # started, and waiting for input that does not come
        proc.send_signal(sig)
        assert proc.wait(timeout=10) == 130
    finally:
        proc.kill()
        proc.stdin.close()
    err = proc.stderr.read().decode()
    assert err.strip() == "espace-live: interrupted", err
    assert not (tmp_path / "out.mkv").exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_finalises_the_output_with_every_frame_received(
    tmp_path: Path, cli_env: dict[str, str], sig: signal.Signals
) -> None:
    clip = write_test_clip(tmp_path / "in.nut", size=(320, 240), frames=120)
    data = clip.read_bytes()
    out = tmp_path / "out.mkv"
    proc = subprocess.Popen(
        [sys.executable, "-m", "espace_live", "--passthrough", "-", "-o", str(out)],
        stdin=subprocess.PIPE, stderr=subprocess.PIPE, env=cli_env, bufsize=0,
    )
    assert proc.stdin is not None and proc.stderr is not None
    time.sleep(2.0)
    proc.stdin.write(data[: len(data) // 2])
    time.sleep(1.5)  # let it decode and write what it was given
    proc.send_signal(sig)
    assert proc.wait(timeout=30) == 130
    assert "finalised" in proc.stderr.read().decode()
    got = probe(out)  # readable: the container was closed properly
    assert 30 < len(got.indices) < 120
    assert got.indices == list(range(len(got.indices)))


def _demo_frames(n: int) -> list[np.ndarray]:
    from espace_live.resources import model_path
    from espace_live.synth.measure import decode_frames

    frames = []
    for img in decode_frames(model_path("demo", "demo_happy.mp4")):
        frames.append(img)
        if len(frames) == n:
            break
    return frames


def _write(path: Path, frames: list[np.ndarray], *, rotation: int = 0,
           codec: str = "libx264") -> Path:
    with av.open(str(path), "w") as oc:
        vs = oc.add_stream(codec, rate=30)
        h, w = frames[0].shape[:2]
        vs.width, vs.height, vs.pix_fmt = w, h, "yuv444p" if (w % 2 or h % 2) else "yuv420p"
        vs.options = {"preset": "ultrafast", "crf": "12"}
        if rotation:
            vs.set_display_rotation(rotation)
        for i, img in enumerate(frames):
            f = av.VideoFrame.from_ndarray(img, format="rgb24")
            f.pts, f.time_base = i, Fraction(1, 30)
            for p in vs.encode(f):
                oc.mux(p)
        for p in vs.encode(None):
            oc.mux(p)
    return path


def _decoded(path: Path) -> tuple[list[np.ndarray], int]:
    with av.open(str(path)) as c:
        frames = [f for f in c.decode(video=0)]
        return [f.to_ndarray(format="rgb24") for f in frames], (frames[0].rotation if frames
                                                                else 0)


def test_odd_size_641x479_is_kept(tmp_path: Path, cli_env: dict[str, str]) -> None:
    rng = np.random.default_rng(1)
    src = _write(tmp_path / "odd.mkv", [rng.integers(0, 255, (479, 641, 3), np.uint8)] * 4)
    out = tmp_path / "out.mp4"
    res = run_cli(["--passthrough", str(src), "-o", str(out)], env=cli_env)
    assert res.returncode == 0 and "yuv444p" in res.stderr.decode()
    got = probe(out)
    assert got.size == (641, 479) and len(got.video_times) == 4


def test_rotation_is_kept_and_the_sideways_face_is_restyled(tmp_path: Path,
                                                           cli_env: dict[str, str]) -> None:
    upright = _demo_frames(20)
    # Stored sideways (a phone held upright): the player turns it 90° counter-clockwise.
    src = _write(tmp_path / "rot.mp4", [np.ascontiguousarray(np.rot90(f, -1)) for f in upright],
                 rotation=90)
    out = tmp_path / "out.mp4"
    res = run_cli(["run", str(src), "-o", str(out), "--style", "neutral", "--from", "happy"],
                  env=cli_env)
    assert res.returncode == 0, res.stderr.decode()
    ins, _ = _decoded(src)
    outs, rotation = _decoded(out)
    assert rotation == 90 and len(outs) == 20 and outs[0].shape == ins[0].shape == (640, 480, 3)
    # The face was found and changed though stored sideways (the tracker's similarity pose
    # takes the quarter turn: the result is within 0.02 grey levels mean of restyling the
    # upright frames, docs/robustness.md).
    diff = np.abs(outs[-1].astype(int) - ins[-1].astype(int)).max(axis=2)
    assert (diff > 20).sum() > 300, (diff > 20).sum()
    passthrough = tmp_path / "pass.mp4"
    assert run_cli(["--passthrough", str(src), "-o", str(passthrough)],
                   env=cli_env).returncode == 0
    assert _decoded(passthrough)[1] == 90


def test_a_4k_video_comes_out_whole(tmp_path: Path, cli_env: dict[str, str]) -> None:
    frames = [cv2.resize(f, (3840, 2160), interpolation=cv2.INTER_LINEAR)
              for f in _demo_frames(3)]
    src = _write(tmp_path / "uhd.mp4", frames)
    out = tmp_path / "out.mp4"
    res = run_cli(["run", str(src), "-o", str(out), "--style", "neutral", "--from", "happy"],
                  env=cli_env, timeout=300)
    assert res.returncode == 0, res.stderr.decode()
    got = probe(out)
    assert got.size == (3840, 2160) and len(got.video_times) == 3


def test_the_input_pipe_closing_mid_stream_keeps_every_frame_received(
    tmp_path: Path, cli_env: dict[str, str]
) -> None:
    clip = write_test_clip(tmp_path / "in.nut", size=(320, 240), frames=90)
    cut = clip.read_bytes()[: clip.stat().st_size // 2]
    part = tmp_path / "part.nut"
    part.write_bytes(cut)
    with av.open(str(part)) as c:
        expected = sum(1 for _ in c.decode(video=0))
    out = tmp_path / "out.mkv"
    res = run_cli(["--passthrough", "-", "-o", str(out)], env=cli_env, input=cut)
    assert res.returncode == 0, res.stderr.decode()
    got = probe(out)
    assert 10 < expected < 90 and got.indices == list(range(expected))


def test_a_file_size_limit_is_a_clear_error(tmp_path: Path, cli_env: dict[str, str]) -> None:
    import resource

    clip = write_test_clip(tmp_path / "in.mp4", size=(640, 480), frames=150)

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))

    out = subprocess.run(
        [sys.executable, "-m", "espace_live", "--passthrough", str(clip), "-o",
         str(tmp_path / "big.mkv")],
        env=cli_env, capture_output=True, timeout=120, preexec_fn=limit,
    )
    _one_line_error(out, "File too large")


def test_a_camera_that_stops_delivering_is_an_error_and_the_output_is_kept(
    tmp_path: Path,
) -> None:
    import threading

    from espace_live.cli import main
    from espace_live.media import camera
    from espace_live.media.frames import Frame
    from espace_live.media.source import Source, VideoInfo

    class StallingCamera(Source):
        """Delivers 15 frames, then nothing (a camera unplugged mid-call)."""

        def __init__(self) -> None:
            self.kind, self.name, self.audio_stream = "camera", "test camera", None
            self.video = VideoInfo(160, 120, camera.CLOCK_TB, 30.0, None, None, "raw",
                                   "rgb24")
            self.released = threading.Event()

        def __iter__(self):  # type: ignore[no-untyped-def]
            for i in range(15):
                time.sleep(1 / 30)  # at a camera's pace, so that none is dropped
                yield Frame(np.full((120, 160, 3), 8 * i, np.uint8), i * 33_333,
                            camera.CLOCK_TB, i, time.perf_counter())
            self.released.wait(60)

        def close(self) -> None:
            self.released.set()

    camera.register_camera_backend("test-stall", lambda request: StallingCamera())
    try:
        out = tmp_path / "cam.mkv"
        t0 = time.perf_counter()
        assert main(["--passthrough", "camera:3", "-o", str(out), "--timeout", "1"]) == 1
        assert time.perf_counter() - t0 < 20
    finally:
        camera.unregister_camera_backend("test-stall")
    assert len(probe(out).video_times) == 15


@pytest.fixture(scope="module")
def scenario_clips(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from espace_live.synth.clip import render_clip
    from espace_live.synth.scenarios import SCENARIOS

    d = tmp_path_factory.mktemp("scenarios")
    clips = {}
    for i, name in enumerate(SCENARIOS):
        path = d / f"{name}.mp4"
        render_clip(path, style="happy", text="Hello there. How are you today? I am fine.",
                    seed=40 + i, scenario=name)
        clips[name] = path
    return clips


@pytest.mark.parametrize("name", ["talk", "leave-return", "two-faces", "stranger", "occlude",
                                  "light-jump", "small"])
def test_every_scenario_keeps_every_frame_and_the_sound(
    scenario_clips: dict[str, Path], name: str, tmp_path: Path, cli_env: dict[str, str]
) -> None:
    src = scenario_clips[name]
    out = tmp_path / "out.mp4"
    res = run_cli(["run", str(src), "-o", str(out), "--style", "neutral", "--from", "happy"],
                  env=cli_env)
    assert res.returncode == 0, res.stderr.decode()
    want, got = probe(src), probe(out)
    assert len(got.video_times) == len(want.video_times) and got.size == want.size
    assert np.allclose(np.diff(got.video_times), np.diff(want.video_times), atol=1e-3)
    assert got.audio_codec == want.audio_codec and len(got.audio_times) == len(want.audio_times)
    warnings = res.stderr.decode().count("trained on another face")
    assert warnings == (1 if name == "stranger" else 0)
