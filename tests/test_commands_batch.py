"""The ``batch`` command: usage errors, and what it prints on a terminal and off one."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from espace_live.cli import main
from espace_live.commands.batch import BatchProgress


def _status(argv: list[str]) -> int | str | None:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse's own errors
        return exc.code


@pytest.mark.parametrize("extra", [
    ["--address", "tcp://127.0.0.1:1"],          # an address needs the dask engine
    ["--style", "grumpy"],                       # not a style of the model
    ["--segment", "2", "--overlap", "3"],        # warm-up longer than a piece
    ["--engine", "spark"],
    ["--workers", "0"],
])
def test_bad_options_are_usage_errors(tmp_path: Path, extra: list[str],
                                      capsys: pytest.CaptureFixture[str]) -> None:
    clip = tmp_path / "a.mp4"
    clip.write_bytes(b"x")
    assert _status(["batch", str(clip), "-o", str(tmp_path / "out"), *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "out" / "batch.json").exists()


def test_no_input_files_is_a_usage_error(tmp_path: Path) -> None:
    assert _status(["batch", str(tmp_path / "none" / "*.mp4"), "-o", str(tmp_path / "o")]) == 2


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_is_one_bar_on_a_terminal_and_lines_elsewhere() -> None:
    done = {"status": "done", "input": "/x/a.mp4", "output": "/o/a.mp4", "frames": 30,
            "seconds": 1.5}
    failed = {"status": "failed", "input": "/x/b.mp4", "reason": "no video stream"}
    tty = _Tty()
    bar = BatchProgress(tty)
    bar.planned(2, 60)
    bar.task_done(30)
    bar.file_done(done)
    bar.file_done(failed)
    assert "files 2/2 (1 failed)  frames 30/60" in bar.line()
    bar.finish()
    text = tty.getvalue()
    assert "\r" in text and "failed b.mp4: no video stream" in text  # failures stay visible
    assert "done a.mp4" not in text  # on a terminal the bar says it
    plain = io.StringIO()
    lines = BatchProgress(plain)
    lines.planned(2, 60)
    lines.file_done(done)
    lines.file_done(failed)
    assert plain.getvalue().splitlines() == [
        "espace-live: done a.mp4 → /o/a.mp4 (30 frames, 1.5 s)",
        "espace-live: failed b.mp4: no video stream",
    ]
