"""The control page in a real browser (Debian's chromium, headless, driven by Playwright): a
style button and the strength slider change /state and the output frames; the screenshot shows
the preview image.

Set ESPACE_CONTROL_SCREENSHOT=PATH to keep a screenshot of the page in angry at strength 1
(README's docs/control.png)."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from control_live import LiveRun

from espace_live.model import load_model
from espace_live.synth.measure import decode_frames

pytest.importorskip("aiohttp")
sync_api = pytest.importorskip("playwright.sync_api",
                               reason="playwright is not installed (pip install playwright)")

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
if CHROMIUM is None:
    pytest.skip("Debian's chromium is not installed (apt-get install chromium)",
                allow_module_level=True)

ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _until(cond: Any, timeout: float = 15.0) -> None:
    deadline = time.perf_counter() + timeout
    while not cond():
        assert time.perf_counter() < deadline, "timed out"
        time.sleep(0.02)


@pytest.mark.slow
def test_the_page_drives_the_restyler(test_clip: Path, tmp_path: Path) -> None:
    images = list(decode_frames(test_clip))
    with LiveRun(images, load_model(None), style="happy", source="happy") as live, \
            sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1100, "height": 560})
            page.goto(live.server.url)
            angry = page.locator('button[data-style="angry"]')
            angry.wait_for()
            live.wait_frames(12)

            angry.click()
            _until(lambda: live.state()["style"] == "angry")
            n = live.stage.frames  # where frames leave the filter
            live.wait_frames(n + 6)
            assert all(o.image is not live.sent[o.index].image for o in live.out[n + 2:n + 6])
            _until(lambda: "on" in (angry.get_attribute("class") or ""))
            keep = os.environ.get("ESPACE_CONTROL_SCREENSHOT")
            if keep:
                page.wait_for_timeout(1000)
                page.screenshot(path=keep)

            slider = page.locator("#strength")
            box = slider.bounding_box()
            assert box is not None
            # A real click an eighth of the way along the 0..4 slider: strength ≈ 0.5.
            page.mouse.click(box["x"] + box["width"] / 8, box["y"] + box["height"] / 2)
            _until(lambda: abs(live.state()["strength"] - 0.5) < 0.15)
            slider.focus()
            page.keyboard.press("Home")  # all the way down: strength 0
            _until(lambda: live.state()["strength"] == 0)
            n = live.stage.frames  # where frames leave the filter
            live.wait_frames(n + 8)
            assert all(o.image is live.sent[o.index].image for o in live.out[n + 5:n + 8])

            # The preview shows the output: the screenshot's preview area is the latest frame.
            page.wait_for_function(
                "document.getElementById('preview').naturalWidth > 0")
            page.wait_for_timeout(300)
            shot = tmp_path / "control.png"
            page.screenshot(path=str(shot))
            area = page.locator("#preview").bounding_box()
            assert area is not None
            recent = [o.image for o in live.out[-30:]]  # the preview is up to 0.1 s behind
        finally:
            browser.close()
    png = cv2.cvtColor(cv2.imread(str(shot)), cv2.COLOR_BGR2RGB)
    x, y, w, h = (round(area[k]) for k in ("x", "y", "width", "height"))
    crop = cv2.resize(png[y:y + h, x:x + w], (160, 120), interpolation=cv2.INTER_AREA)
    corr = max(np.corrcoef(crop.astype(float).ravel(),
                           cv2.resize(im, (160, 120), interpolation=cv2.INTER_AREA)
                           .astype(float).ravel())[0, 1] for im in recent)
    assert corr > 0.95, corr
