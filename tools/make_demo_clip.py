"""Make the demo clip and the synthetic actor's contact sheets.

Writes ``models/demo/demo_happy.mp4`` + ``demo_happy.npz`` (the ``alice`` passage spoken in the
happy style, 640×480, 30 fps, seed 0; the clip ``espace-live demo`` restyles) and
``docs/synth/*.png``: one contact sheet of the same moments of one take in every style
(``styles.png``), one per style of an independent take (``STYLE.png``), and one of the
scenarios (``scenarios.png``).

Usage: ``python tools/make_demo_clip.py [--sheets-only]`` from the repository root.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from espace_live.synth.clip import Take, frames_for, make_take, render_clip
from espace_live.synth.styles import FACE_STYLES

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "models" / "demo" / "demo_happy.mp4"
SHEETS = ROOT / "docs" / "synth"
MAX_BYTES = 3_000_000


def _label(img: np.ndarray, text: str) -> np.ndarray:
    out = img.copy()
    cv2.putText(out, text, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, text, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 80), 1, cv2.LINE_AA)
    return out


def _crop(frame: np.ndarray, lm: np.ndarray) -> np.ndarray:
    c = lm.mean(axis=0)
    half = 0.8 * float(np.ptp(lm[:, 1]))
    x0, y0 = int(c[0] - 0.85 * half), int(c[1] - half)
    x1, y1 = int(c[0] + 0.85 * half), int(c[1] + 0.9 * half)
    h, w = frame.shape[:2]
    pad = cv2.copyMakeBorder(frame, h, h, w, w, cv2.BORDER_REPLICATE)
    crop = pad[y0 + h : y1 + h, x0 + w : x1 + w]
    return cv2.resize(crop, (180, 200), interpolation=cv2.INTER_AREA)


def _row(take: Take, style: str, idx: np.ndarray, *, label: str) -> np.ndarray:
    tiles: list[np.ndarray] = []
    want = set(idx.tolist())
    for i, (frame, lm, _, _) in enumerate(frames_for(take, style)):
        if i in want:
            t = take.times[i]
            tiles.append(
                _label(_crop(frame, lm), f"{label}  {t:.1f}s" if not tiles else f"{t:.1f}s")
            )
        if i >= idx.max():
            break
    return np.concatenate(tiles, axis=1)


def _write(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[:, :, ::-1])):
        raise SystemExit(f"cannot write {path}")
    print(f"wrote {path}")


def sheets() -> None:
    take = make_take(style="happy", passage="alice", seed=0)
    idx = np.linspace(0.08, 0.92, 6) * take.n_frames
    idx = idx.astype(int)
    rows = [_row(take, s, idx, label=s) for s in FACE_STYLES]
    _write(SHEETS / "styles.png", np.concatenate(rows, axis=0))
    for s in FACE_STYLES:
        own = make_take(style=s, passage="walrus", seed=1)
        ix = (np.linspace(0.1, 0.9, 5) * own.n_frames).astype(int)
        _write(SHEETS / f"{s}.png", _row(own, s, ix, label=f"{s} (own take)"))
    tiles: list[np.ndarray] = []
    for sc in ("leave-return", "two-faces", "stranger", "occlude", "light-jump", "small"):
        t = make_take(style="neutral", passage="piper", seed=2, scenario=sc)
        at = {"leave-return": 0.36, "occlude": 0.5, "light-jump": 0.6}.get(sc, 0.5)
        k = int(at * t.n_frames)
        for i, (frame, _, vis, _) in enumerate(frames_for(t, "neutral")):
            if i == k:
                small = cv2.resize(frame, (320, 240), interpolation=cv2.INTER_AREA)
                tiles.append(_label(small, f"{sc} (visible={vis})"))
                break
    grid = np.concatenate(
        [np.concatenate(tiles[:3], axis=1), np.concatenate(tiles[3:], axis=1)], axis=0
    )
    _write(SHEETS / "scenarios.png", grid)


def demo() -> None:
    DEMO.parent.mkdir(parents=True, exist_ok=True)
    for crf in (23, 26, 29, 32):
        render_clip(DEMO, style="happy", passage="alice", seed=0, crf=crf, preset="slow")
        size = DEMO.stat().st_size + DEMO.with_suffix(".npz").stat().st_size
        print(f"crf {crf}: {size / 1e6:.2f} MB")
        if size <= MAX_BYTES:
            return
    raise SystemExit("the demo clip does not fit in 3 MB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sheets-only", action="store_true")
    args = ap.parse_args()
    if not args.sheets_only:
        demo()
    sheets()


if __name__ == "__main__":
    main()
