"""``espace-live demo`` end to end: every style, the comparison video with sound, the sheet."""

from __future__ import annotations

from pathlib import Path

import av
import cv2

from espace_live.model import load_model
from espace_live.resources import model_path


def test_demo_writes_every_style_a_comparison_and_a_sheet(tmp_path: Path) -> None:
    import os

    from conftest import run_cli

    env = dict(os.environ)
    out = run_cli(["demo", "-o", str(tmp_path / "d")], env=env, timeout=600)
    assert out.returncode == 0, out.stderr.decode()
    d = tmp_path / "d"
    with av.open(str(model_path("demo", "demo_happy.mp4"))) as c:
        n = c.streams.video[0].frames
    styles = [s for s in load_model(None).styles if s != "happy"]
    for style in styles:
        with av.open(str(d / f"as_{style}.mp4")) as c:
            assert sum(1 for _ in c.decode(video=0)) == n
            assert c.streams.audio
    with av.open(str(d / "comparison.mp4")) as c:
        assert c.streams.audio and c.streams.video[0].codec_context.width == 960
        assert sum(1 for _ in c.decode(video=0)) == n
    sheet = cv2.imread(str(d / "contact_sheet.png"))
    assert sheet is not None and sheet.shape[0] == 220 * (len(styles) + 1)
    assert str(d / "comparison.mp4") in out.stdout.decode()
