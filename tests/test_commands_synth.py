"""``espace-live synth`` on the command line."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("skimage")
pytest.importorskip("espeakng_loader")

from espace_live.cli import main
from espace_live.commands.synth import parse_size
from espace_live.errors import UsageError


def test_parse_size() -> None:
    assert parse_size("640x480") == (640, 480)
    for bad in ("640", "641x480", "16x16", "axb"):
        with pytest.raises(UsageError):
            parse_size(bad)


def test_synth_writes_clip_and_as_clip(tmp_path) -> None:
    out = tmp_path / "c.mp4"
    rc = main(
        [
            "synth",
            "--text",
            "Pop a bubble.",
            "--size",
            "160x120",
            "--style",
            "happy",
            "--as",
            "neutral",
            "--seed",
            "3",
            "-o",
            str(out),
        ]
    )
    assert rc == 0
    for p in (out, tmp_path / "c.as_neutral.mp4"):
        assert p.stat().st_size > 1000
        z = np.load(p.with_suffix(".npz"), allow_pickle=False)
        assert z["landmarks"].shape[1:] == (468, 2)


@pytest.mark.parametrize(
    "argv",
    [
        ["--style", "joy"],
        ["--as", "joy"],
        ["--scenario", "dance"],
        ["--size", "10x10"],
        ["--passage", "nope"],
    ],
)
def test_usage_errors_exit_2(tmp_path, argv, capsys) -> None:
    text = [] if "--passage" in argv else ["--text", "Hi."]
    rc = main(["synth", *text, *argv, "-o", str(tmp_path / "x.mp4")])
    assert rc == 2
    assert "espace-live" in capsys.readouterr().err
