"""``espace-live demo``: the README's main job, on the shipped default model and demo clip.

Restyles the shipped demo clip (the synthetic actor reading the ``alice`` passage, happily) into
every other style of ``models/default``, then writes a side-by-side comparison video (with the
clip's audio) and a PNG contact sheet into ``./espace-demo/`` and prints where they are. It
needs no network and no extras.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import av
import cv2
import numpy as np

from espace_live import aot, pipeline
from espace_live.errors import ModelError
from espace_live.media.frames import Frame
from espace_live.media.sink import open_sink
from espace_live.media.source import open_source
from espace_live.model import load_model
from espace_live.resources import model_path
from espace_live.restyle import Restyler

DEMO_CLIP = ("demo", "demo_happy.mp4")
DEMO_STYLE = "happy"
SHEET_TIMES = (0.15, 0.35, 0.55, 0.75)


def _label(image: np.ndarray, text: str) -> None:
    cv2.putText(image, text, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 0, 0), 4, cv2.LINE_AA)
    cv2.putText(image, text, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 1,
                cv2.LINE_AA)


def _decode(path: Path) -> list[np.ndarray]:
    with av.open(str(path)) as c:
        return [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]


def _grid(tiles: list[np.ndarray], cols: int) -> np.ndarray:
    h, w = tiles[0].shape[:2]
    rows = -(-len(tiles) // cols)
    out = np.zeros((rows * h, cols * w, 3), np.uint8)
    for i, tile in enumerate(tiles):
        r, c = divmod(i, cols)
        out[r * h : (r + 1) * h, c * w : (c + 1) * w] = tile
    return out


def main(args: argparse.Namespace) -> int:
    out_dir = Path(args.output)
    out_dir.mkdir(parents=True, exist_ok=True)
    clip = model_path(*DEMO_CLIP)
    if not clip.exists():
        raise ModelError(f"the demo clip is missing from this installation ({clip})")
    model = load_model(None)
    aot.schedule()  # as `run` does: the kernels compiled ahead of time for the next command
    targets = [s for s in model.styles if s != DEMO_STYLE]
    results: dict[str, Path] = {}
    for style in targets:
        dst = out_dir / f"as_{style}.mp4"
        stage = Restyler(model, style=style, source_style=DEMO_STYLE, inplace=True,
                         warn=lambda m: print(f"espace-live: {m}", file=sys.stderr))
        with open_source(str(clip)) as src:
            sink = open_sink(str(dst), audio_stream=src.audio_stream, fps=src.video.fps)
            stats = pipeline.run(src, sink, stage=stage)
        filter_ms = 1000 * float(np.median(stats.stage_s)) if stats.stage_s else float("nan")
        print(f"espace-live: {DEMO_STYLE} → {style}: {stats.frames_out} frames, "
              f"{stats.fps:.0f} fps, filter {filter_ms:.1f} ms/frame p50 → {dst}",
              file=sys.stderr)
        results[style] = dst

    # Side by side: the input and every style, each at half size, with the input's audio.
    names = [f"input ({DEMO_STYLE})", *targets]
    videos = [_decode(clip)] + [_decode(results[s]) for s in targets]
    n = min(len(v) for v in videos)
    cols = 3
    comparison = out_dir / "comparison.mp4"
    with open_source(str(clip)) as src:
        tb = src.video.time_base
        sink = open_sink(str(comparison), audio_stream=src.audio_stream, fps=src.video.fps)
        index = 0
        for item in src:
            if not isinstance(item, Frame):
                sink.write(item)
                continue
            if index >= n:
                continue
            tiles = []
            for name, frames in zip(names, videos, strict=True):
                tile = cv2.resize(frames[index], None, fx=0.5, fy=0.5,
                                  interpolation=cv2.INTER_AREA)
                _label(tile, name)
                tiles.append(tile)
            grid = _grid(tiles, cols)
            grid = grid[: grid.shape[0] // 2 * 2, : grid.shape[1] // 2 * 2]
            sink.write(Frame(np.ascontiguousarray(grid), item.pts, tb, index))
            index += 1
        sink.close()

    # Contact sheet: face crops at a few moments, one row per style.
    side = np.load(clip.with_suffix(".npz"), allow_pickle=False)["landmarks"]
    rows = []
    for name, frames in zip(names, videos, strict=True):
        tiles = []
        for t in SHEET_TIMES:
            i = int(t * (n - 1))
            c = side[i].mean(axis=0)
            half = int(0.75 * float(np.ptp(side[i][:, 1])))
            x0, y0 = max(int(c[0]) - half, 0), max(int(c[1]) - half, 0)
            crop = frames[i][y0 : y0 + 2 * half, x0 : x0 + 2 * half]
            tile = cv2.resize(crop, (220, 220), interpolation=cv2.INTER_AREA)
            tiles.append(tile)
        row = np.hstack(tiles)
        _label(row, name)
        rows.append(row)
    sheet = out_dir / "contact_sheet.png"
    cv2.imwrite(str(sheet), np.vstack(rows)[:, :, ::-1])
    print(f"espace-live: demo done: {comparison} (side by side, with sound) and {sheet}",
          file=sys.stderr)
    for path in (comparison, sheet, *results.values()):
        print(path)
    return 0
