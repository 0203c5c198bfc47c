"""``espace-live batch`` on both engines: good and corrupt files, resume, a killed worker."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import probe, run_cli

from espace_live.media.testclip import write_test_clip

FRAMES = 20
ENGINES = ["local", pytest.param("dask", marks=pytest.mark.slow)]


@pytest.fixture(scope="module")
def library(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four good clips (H.264 + AAC) and one corrupt one."""
    d = tmp_path_factory.mktemp("library")
    for i in range(4):
        write_test_clip(d / f"clip{i}.mp4", size=(96, 64), fps=10, frames=FRAMES + i)
    (d / "broken.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + os.urandom(3000))
    return d


def _engine_args(engine: str) -> list[str]:
    if engine == "dask":
        pytest.importorskip("distributed")
    return ["--engine", engine, "--workers", "2"]


def _check_outputs(library: Path, out: Path) -> dict[str, dict[str, object]]:
    files = json.loads((out / "batch.json").read_text())["files"]
    assert len(files) == 5
    for i in range(4):
        src = library / f"clip{i}.mp4"
        rec = files[str(src.resolve())]
        assert rec["status"] == "done" and rec["frames"] == FRAMES + i
        assert rec["size"] == src.stat().st_size and len(rec["sha256_1mib"]) == 64
        got, want = probe(out / f"clip{i}.mp4"), probe(src)
        assert got.indices == list(range(FRAMES + i))  # every frame once, in order
        assert got.video_times == want.video_times
        assert got.audio_bytes == want.audio_bytes  # the audio copied whole
    bad = files[str((library / "broken.mp4").resolve())]
    assert bad["status"] == "failed" and "broken.mp4" in bad["reason"]
    assert "\n" not in bad["reason"]
    assert not list(out.glob(".*.part*"))  # no temporary left behind
    return files


@pytest.mark.parametrize("engine", ENGINES)
def test_good_corrupt_and_killed_then_a_rerun_redoes_nothing(
    library: Path, tmp_path: Path, cli_env: dict[str, str], engine: str
) -> None:
    # One worker dies mid-file in the first run (the test seam: the first task to find the
    # marker removes it and exits at once); its file must be retried and complete.
    marker = tmp_path / "die-once"
    marker.write_text("")
    out = tmp_path / "out"
    args = ["batch", str(library), "-o", str(out), "--passthrough", *_engine_args(engine)]
    first = run_cli(args, env={**cli_env, "ESPACE_BATCH_DIE_ONCE": str(marker)})
    assert not marker.exists()  # a worker took it and died
    assert first.returncode == 1, first.stderr.decode()
    err = first.stderr.decode()
    assert "Traceback" not in err and "4 done, 1 failed" in err
    records = _check_outputs(library, out)
    mtimes = {p.name: p.stat().st_mtime_ns for p in out.glob("clip*.mp4")}
    second = run_cli(args, env=cli_env)
    assert second.returncode == 1
    assert "0 done, 1 failed, 4 skipped" in second.stderr.decode()
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("clip*.mp4")} == mtimes
    after = _check_outputs(library, out)
    assert {k: v["updated"] for k, v in after.items() if v["status"] == "done"} == {
        k: v["updated"] for k, v in records.items() if v["status"] == "done"}
    if engine == "local":
        # Other options make every file stale: they are all redone.
        third = run_cli([*args, "--crf", "30"], env=cli_env)
        assert "4 done, 1 failed, 0 skipped" in third.stderr.decode()


def test_ctrl_c_stops_cleanly_and_a_rerun_resumes(
    library: Path, tmp_path: Path, cli_env: dict[str, str]
) -> None:
    # Restyling faceless clips is slow enough (the detector searches every frame) to be
    # interrupted part-way: long enough that each file takes seconds (120 frames took 0.3 s
    # a file, and the whole batch could end between two looks for a part file).
    big = tmp_path / "big"
    big.mkdir()
    for i in range(4):
        write_test_clip(big / f"long{i}.mp4", size=(96, 64), fps=10, frames=900)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "espace_live", "batch", str(big), "-o", str(out),
           "--workers", "1", "--segment", "0"]
    proc = subprocess.Popen(cmd, env=cli_env, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not list(out.glob(".*.part*")):
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()
    assert "interrupted" in err.decode() and "Traceback" not in err.decode()
    assert not list(out.glob(".*.part*"))
    state = out / "batch.json"
    files = json.loads(state.read_text())["files"] if state.exists() else {}
    for rec in files.values():  # whatever is recorded done is complete
        assert rec["status"] == "done" and probe(rec["output"]).indices
    assert len(files) < 4
    res = run_cli(cmd[3:], env=cli_env, timeout=300)
    assert res.returncode == 0, res.stderr.decode()
    files = json.loads(state.read_text())["files"]
    assert sorted(r["status"] for r in files.values()) == ["done"] * 4


def test_a_full_disk_fails_its_files_with_one_line_each(tmp_path: Path,
                                                        cli_env: dict[str, str]) -> None:
    import resource

    (tmp_path / "in").mkdir()
    for i in range(2):
        write_test_clip(tmp_path / "in" / f"big{i}.mp4", size=(160, 120), fps=10, frames=30)
    out = tmp_path / "out"

    def small_files() -> None:  # as a full disk does: writes past 8 KiB fail (EFBIG)
        resource.setrlimit(resource.RLIMIT_FSIZE, (8192, 8192))

    res = subprocess.run([sys.executable, "-m", "espace_live", "batch", str(tmp_path / "in"),
                          "-o", str(out), "--passthrough", "--workers", "1"],
                         env=cli_env, capture_output=True, timeout=120, check=False,
                         preexec_fn=small_files)
    assert res.returncode == 1, res.stderr.decode()
    files = json.loads((out / "batch.json").read_text())["files"]
    assert [r["status"] for r in files.values()] == ["failed", "failed"]
    assert all("File too large" in r["reason"] for r in files.values()), files
    assert not list(out.glob(".*.part*")) and not list(out.glob("big*"))


def test_a_file_whose_worker_always_dies_fails_after_three_attempts(
    library: Path, tmp_path: Path, cli_env: dict[str, str]
) -> None:
    markers = [tmp_path / f"die{i}" for i in range(4)]
    for m in markers:
        m.write_text("")
    env = {**cli_env, "ESPACE_BATCH_DIE_ONCE": os.pathsep.join(map(str, markers))}
    out = tmp_path / "out"
    res = run_cli(["batch", str(library / "clip0.mp4"), "-o", str(out), "--passthrough",
                   "--workers", "1"], env=env)
    assert res.returncode == 1, res.stderr.decode()
    assert sum(m.exists() for m in markers) == 1  # three deaths, then no fourth attempt
    rec = next(iter(json.loads((out / "batch.json").read_text())["files"].values()))
    assert rec["status"] == "failed" and rec["reason"] == "a worker died on it 3 times"
