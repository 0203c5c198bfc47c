"""The command line end to end: pipes, UDP, exit codes and one-line errors."""

from __future__ import annotations

import itertools
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import av
import pytest
from conftest import probe, run_cli

from espace_live.cli import build_parser, main
from espace_live.media.testclip import read_index, write_test_clip


def test_help_shows_the_whole_contract(cli_env: dict[str, str]) -> None:
    out = run_cli(["--help"], env=cli_env)
    assert out.returncode == 0
    text = out.stdout.decode()
    for word in (
        "run",
        "train",
        "synth",
        "landmarks",
        "record",
        "info",
        "bench",
        "demo",
        "--passthrough",
        "--lookahead",
        "--drop",
        "--take",
        "--scenario",
        "--list-devices",
    ):
        assert word in text


@pytest.mark.parametrize(("ext", "fmt"), [("nut", "nut"), ("ts", "mpegts"), ("y4m", "y4m")])
def test_pipe_passthrough_keeps_every_frame(
    media: Path, tmp_path: Path, cli_env: dict[str, str], ext: str, fmt: str
) -> None:
    src = media / f"clip.{ext}"
    if not src.exists():
        write_test_clip(src, size=(320, 240), frames=45, audio=ext != "y4m")
    out = tmp_path / f"out.{ext}"
    with open(src, "rb") as fin, open(out, "wb") as fout:
        proc = subprocess.run(
            [sys.executable, "-m", "espace_live", "--passthrough", "-", "-o", "-", "-f", fmt],
            stdin=fin,
            stdout=fout,
            stderr=subprocess.PIPE,
            env=cli_env,
            timeout=120,
            check=False,
        )
    assert proc.returncode == 0, proc.stderr.decode()
    assert proc.stderr == b""
    a, b = probe(src), probe(out)
    assert b.indices == list(range(45))
    if ext == "nut":
        assert b.audio_bytes == a.audio_bytes


def test_paced_pipe_writer_sees_its_first_frame_within_200_ms(
    media: Path, cli_env: dict[str, str]
) -> None:
    data = (media / "clip.nut").read_bytes()
    proc = subprocess.Popen(
        [sys.executable, "-m", "espace_live", "--passthrough", "-", "-o", "-"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=cli_env,
        bufsize=0,
    )
    assert proc.stdin is not None and proc.stdout is not None
    time.sleep(2.0)  # let the interpreter start: latency is measured from the first byte
    first_out: list[float] = []
    frames: list[int] = []

    def reader() -> None:
        with av.open(proc.stdout, "r", format="nut", options={"probesize": "32"}) as c:
            for i, _ in enumerate(c.decode(video=0)):
                if i == 0:
                    first_out.append(time.perf_counter())
                frames.append(i)

    t = threading.Thread(target=reader)
    t.start()
    # Pace the writer at 30 fps: cut the stream at its packet boundaries.
    chunks = _nut_chunks(media / "clip.nut", data)
    t_first = time.perf_counter()
    for chunk in chunks:
        proc.stdin.write(chunk)
        proc.stdin.flush()
        time.sleep(1 / 30)
    proc.stdin.close()
    t.join(timeout=60)
    proc.wait(timeout=60)
    assert proc.returncode == 0, proc.stderr.read().decode() if proc.stderr else ""
    assert len(frames) == 45
    latency = first_out[0] - t_first
    print(f"first-frame latency {latency * 1000:.0f} ms")
    assert latency < 0.2, f"first frame came out {latency * 1000:.0f} ms after the first byte"


def _nut_chunks(path: Path, data: bytes) -> list[bytes]:
    """Split a NUT file into one chunk per video packet (header with the first)."""
    ends = []
    with av.open(str(path)) as c:
        for pk in c.demux(video=0):
            if pk.size and pk.pos is not None and pk.pos > 0:
                ends.append(pk.pos)
    cuts = [0, *sorted(set(ends))[1:], len(data)]
    return [data[a:b] for a, b in itertools.pairwise(cuts) if b > a]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_mpegts_over_udp_is_received_whole(media: Path, cli_env: dict[str, str]) -> None:
    port = _free_udp_port()
    got: list[int] = []
    ready = threading.Event()

    def receiver() -> None:
        url = (
            f"udp://127.0.0.1:{port}?timeout=3000000&overrun_nonfatal=1&fifo_size=1000000"
            "&buffer_size=8000000"
        )
        ready.set()
        try:
            with av.open(url, "r", format="mpegts", timeout=10) as c:
                for f in c.decode(video=0):
                    got.append(read_index(f.to_ndarray(format="rgb24")))
        except av.FFmpegError:
            pass  # the receive timeout after the stream ends

    t = threading.Thread(target=receiver)
    t.start()
    ready.wait()
    time.sleep(0.5)
    out = run_cli(
        ["--passthrough", str(media / "clip.mp4"), "-o", f"udp://127.0.0.1:{port}"], env=cli_env
    )
    t.join(timeout=30)
    assert out.returncode == 0, out.stderr.decode()
    assert got == list(range(45))


@pytest.mark.parametrize(
    ("args", "code", "needle"),
    [
        (["--passthrough", "missing.mp4", "-o", "null"], 1, "no such file"),
        (["--passthrough", "{media}/notes.txt", "-o", "null"], 1, "notes.txt"),
        (["--passthrough", "{media}/clip.mp4", "-o", "ftp://x/y"], 2, "unknown output kind"),
        (["--passthrough", "{media}/clip.mp4", "-o", "out.xyz"], 2, "unknown output kind"),
        (["--passthrough", "{media}/clip.mp4", "--bogus"], 2, "unrecognized arguments"),
        (["--passthrough", "{media}/clip.mp4", "--crf", "99", "-o", "null"], 2, "--crf"),
        (
            ["--passthrough", "{media}/clip.mp4", "-o", "/nonexistent/dir/x.mp4"],
            1,
            "does not exist",
        ),
        (["--passthrough", "{media}/clip.mp4", "-o", "x.y4m"], 2, "cannot carry"),
        (["--passthrough", "srt://127.0.0.1:9", "-o", "null"], 1, "srt"),
        (["--passthrough", "camera:9", "-o", "null"], 1, "no camera at camera:9"),
    ],
)
def test_bad_input_gives_one_line_and_exit_code(
    args: list[str], code: int, needle: str, media: Path, tmp_path: Path, cli_env: dict[str, str]
) -> None:
    args = [a.replace("{media}", str(media)) for a in args]
    out = subprocess.run(
        [sys.executable, "-m", "espace_live", *args],
        env=cli_env,
        capture_output=True,
        timeout=60,
        cwd=tmp_path,
        check=False,
    )
    err = out.stderr.decode().strip()
    assert out.returncode == code, err
    assert len(err.splitlines()) == 1, err
    assert needle in err
    assert "Traceback" not in err
    assert out.stdout == b""


def test_main_in_process_returns_exit_codes(media: Path) -> None:
    assert main(["--passthrough", str(media / "clip.mp4"), "-o", "null"]) == 0
    assert main(["--passthrough", str(media / "nope.mp4"), "-o", "null"]) == 1


def test_parser_knows_every_subcommand() -> None:
    parser = build_parser()
    for cmd in ("train", "synth", "landmarks", "record", "info", "bench", "demo"):
        with pytest.raises(SystemExit) as exc:
            parser.parse_args([cmd, "--help"])
        assert exc.value.code == 0


def test_the_console_script_is_installed_with_the_package() -> None:
    import espace_live

    script = Path(sys.executable).parent / "espace-live"
    if "site-packages" not in espace_live.__file__:
        pytest.skip("running from a checkout: the console script comes with pip install")
    out = subprocess.run([str(script), "--help"], capture_output=True, timeout=60, check=False)
    assert out.returncode == 0 and b"synopsis" in out.stdout
