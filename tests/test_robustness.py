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
