"""``espace-live landmarks`` on an image and a video: the JSON contract and the drawing."""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from espace_live.cli import main

skdata = pytest.importorskip("skimage.data")


@pytest.fixture(scope="module")
def astronaut_png(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("lm") / "astronaut.png"
    cv2.imwrite(str(path), skdata.astronaut()[:, :, ::-1])
    return path


def test_image_json_and_draw(astronaut_png: Path, tmp_path: Path) -> None:
    out, png = tmp_path / "a.json", tmp_path / "a.png"
    assert main(["landmarks", str(astronaut_png), "--json", str(out), "--draw", str(png)]) == 0
    data = json.loads(out.read_text())
    (face,) = data["faces"]
    pts = np.array(face["landmarks"])
    assert pts.shape == (468, 2) and face["score"] > 0.5
    x0, y0, x1, y1 = face["box"]
    assert 150 < x0 < x1 < 300 and 50 < y0 < y1 < 200  # the astronaut's face, x then y
    assert np.all((pts[:, 0] > x0 - 20) & (pts[:, 0] < x1 + 20))
    drawn = cv2.imread(str(png))
    assert drawn.shape == (512, 512, 3)
    assert np.abs(drawn.astype(int) - skdata.astronaut()[:, :, ::-1]).sum() > 0


def test_video_json_has_every_frame(tmp_path: Path) -> None:
    img = skdata.astronaut()
    path = tmp_path / "v.mp4"
    with av.open(str(path), "w") as oc:
        vs = oc.add_stream("libx264", rate=30)
        vs.width, vs.height, vs.pix_fmt = 512, 512, "yuv420p"
        for i in range(6):
            shifted = np.roll(img, 3 * i, axis=1)
            f = av.VideoFrame.from_ndarray(shifted, format="rgb24")
            f.pts, f.time_base = i, Fraction(1, 30)
            for p in vs.encode(f):
                oc.mux(p)
        for p in vs.encode(None):
            oc.mux(p)
    out = tmp_path / "v.json"
    assert main(["landmarks", str(path), "--json", str(out)]) == 0
    frames = json.loads(out.read_text())["frames"]
    assert len(frames) == 6
    assert all(len(f["faces"]) == 1 for f in frames)
    xs = [np.array(f["faces"][0]["landmarks"])[:, 0].mean() for f in frames]
    assert np.allclose(np.diff(xs), 3, atol=1.0)  # the face moves 3 px a frame
    assert frames[1]["time"] == pytest.approx(1 / 30)


def test_no_face_and_bad_input(tmp_path: Path) -> None:
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((200, 300, 3), 128, np.uint8))
    out = tmp_path / "b.json"
    assert main(["landmarks", str(blank), "--json", str(out)]) == 0
    assert json.loads(out.read_text()) == {"faces": []}
    assert main(["landmarks", str(tmp_path / "missing.png")]) == 1
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    assert main(["landmarks", str(bad)]) == 1
