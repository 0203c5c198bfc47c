"""``espace-live run --control``: the file path keeps every frame, its timestamp and the audio;
the keys work from a terminal; bad uses are usage errors."""

from __future__ import annotations

import os
import pty
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("aiohttp")

from conftest import probe, relative, run_cli


def test_a_file_keeps_every_frame_its_timestamp_and_the_audio(
        test_clip: Path, tmp_path: Path, cli_env: dict[str, str]) -> None:
    out = tmp_path / "out.mkv"
    proc = run_cli([str(test_clip), "-o", str(out), "--style", "angry", "--from", "happy",
                    "--control", "127.0.0.1:0"], env=cli_env, stdin=subprocess.DEVNULL)
    err = proc.stderr.decode()
    assert proc.returncode == 0, err
    assert "control page at http://127.0.0.1:" in err and "Traceback" not in err
    a, b = probe(test_clip), probe(out)
    assert len(b.video_times) == len(a.video_times)
    assert max(abs(relative(b.video_times, b.video_times[0])
                   - relative(a.video_times, a.video_times[0]))) < 0.5 / 30
    assert b.audio_bytes == a.audio_bytes and b.audio_bytes


def test_bad_control_uses_are_usage_errors(test_clip: Path, tmp_path: Path,
                                           cli_env: dict[str, str]) -> None:
    for extra in (["--control", "nope"], ["--control", "8080", "--passthrough"]):
        proc = run_cli([str(test_clip), "-o", str(tmp_path / "o.mkv"), *extra], env=cli_env,
                       stdin=subprocess.DEVNULL)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.decode().count("\n") == 1
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        proc = run_cli([str(test_clip), "-o", str(tmp_path / "o.mkv"), "--control", str(port)],
                       env=cli_env, stdin=subprocess.DEVNULL)
    err = proc.stderr.decode()
    assert proc.returncode == 1 and err.count("\n") == 1, err
    assert f"cannot serve the control page on 127.0.0.1:{port}" in err


@pytest.mark.slow
def test_keys_from_a_terminal_on_stdin(test_clip: Path, tmp_path: Path,
                                       cli_env: dict[str, str]) -> None:
    master, slave = pty.openpty()
    out = tmp_path / "keys.mkv"
    proc = subprocess.Popen(
        [sys.executable, "-m", "espace_live", str(test_clip), "-o", str(out), "--style", "happy",
         "--from", "happy", "--control", "127.0.0.1:0"],
        stdin=slave, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=cli_env)
    os.close(slave)
    try:
        assert proc.stderr is not None
        lines = []
        deadline = time.perf_counter() + 60
        while time.perf_counter() < deadline:
            line = proc.stderr.readline().decode()
            lines.append(line)
            if line.startswith("espace-live: keys:") or not line:
                break
        os.write(master, b"3 ")
        while not out.exists() and proc.poll() is None:  # the first frame is out
            time.sleep(0.005)
        os.write(master, b"q")
        rest = proc.communicate(timeout=60)[1].decode()
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
    err = "".join(lines) + rest
    assert proc.returncode == 0, err
    assert "style angry" in err and "bypass on" in err and "Traceback" not in err
    # q finishes early (or the short file ended first): either way the output is complete.
    frames = len(probe(out).video_times)
    assert frames > 0
    if "finished (q)" in err:
        assert f"finished (q): {frames} frames written" in err
