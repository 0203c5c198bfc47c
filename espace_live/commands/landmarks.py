"""``espace-live landmarks``: find faces and their 468 landmarks in an image or a video.

The diagnostic a user runs to check that their face is found. JSON for an image:
``{"faces": [{"landmarks": [[x, y], …], "box": [x0, y0, x1, y1], "score": s}, …]}``; for a video,
``{"frames": [{"pts": …, "time": …, "faces": [...]}, …]}`` (tracking mode, as training uses).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from espace_live.errors import InputError, OutputError
from espace_live.face.landmarker import Face, FaceLandmarker
from espace_live.media.frames import Frame
from espace_live.media.source import open_source

IMAGE_EXTS = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp"}


def face_json(face: Face) -> dict[str, Any]:
    """One face as the JSON contract gives it (pixels, x then y)."""
    return {
        "landmarks": np.round(face.landmarks.astype(np.float64), 3).tolist(),
        "box": np.round(face.box.astype(np.float64), 2).tolist(),
        "score": round(float(face.score), 4),
    }


def read_image(path: Path) -> np.ndarray:
    """Read an image file as (H, W, 3) uint8 RGB."""
    data = np.fromfile(str(path), np.uint8)
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if bgr is None:
        raise InputError(f"cannot read {path} as an image")
    return np.ascontiguousarray(bgr[:, :, ::-1])


def draw(image: np.ndarray, faces: list[Face], out: Path) -> None:
    """Write ``image`` with every face's points and box drawn over it, as PNG."""
    canvas = np.ascontiguousarray(image[:, :, ::-1]).copy()
    radius = max(1, round(min(image.shape[:2]) / 400))
    for face in faces:
        x0, y0, x1, y1 = np.rint(face.box).astype(int).tolist()
        cv2.rectangle(canvas, (x0, y0), (x1, y1), (0, 200, 255), 1, cv2.LINE_AA)
        for x, y in np.rint(face.landmarks).astype(int).tolist():
            cv2.circle(canvas, (x, y), radius, (60, 255, 60), -1, cv2.LINE_AA)
    if not cv2.imwrite(str(out), canvas):
        raise OutputError(f"cannot write {out}")


def main(args: argparse.Namespace) -> int:
    path = Path(args.path)
    if not path.exists():
        raise InputError(f"no such file: {path}")
    result: dict[str, Any]
    if path.suffix.lower() in IMAGE_EXTS:
        image = read_image(path)
        faces = FaceLandmarker().detect(image)
        result = {"faces": [face_json(f) for f in faces]}
        first, first_faces = image, faces
        summary = f"{len(faces)} face(s) in {path}"
    else:
        landmarker = FaceLandmarker(tracking=True)
        frames = []
        first = None
        first_faces = []
        found = 0
        with open_source(str(path)) as src:
            for item in src:
                if not isinstance(item, Frame):
                    continue
                faces = landmarker.process(item.image)
                found += bool(faces)
                if first is None:
                    first, first_faces = item.image, faces
                frames.append({"pts": item.pts, "time": item.time,
                               "faces": [face_json(f) for f in faces]})
        result = {"frames": frames}
        summary = f"a face in {found} of {len(frames)} frames of {path}"
    if args.json:
        text = json.dumps(result)
        if args.json == "-":
            sys.stdout.write(text + "\n")
        else:
            Path(args.json).write_text(text)
    if args.draw and first is not None:
        draw(first, first_faces, Path(args.draw))
    print(f"espace-live: {summary}", file=sys.stderr)
    return 0
