"""Small PNG line and scatter plots drawn with OpenCV, for training reports.

No plotting library is a dependency of the trainer: these draw axes, ticks, lines, points and a
legend straight into an image and return PNG bytes.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

COLOURS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
           (0, 0, 128), (128, 0, 0))
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _nice_ticks(lo: float, hi: float, n: int = 5) -> np.ndarray:
    if not np.isfinite(lo) or not np.isfinite(hi) or hi <= lo:
        hi = lo + 1.0
    step = 10 ** np.floor(np.log10((hi - lo) / n))
    for m in (1, 2, 5, 10):
        if (hi - lo) / (m * step) <= n:
            step *= m
            break
    return np.arange(np.ceil(lo / step) * step, hi + step * 0.5, step)


def plot(
    series: Sequence[tuple[str, np.ndarray, np.ndarray]],
    *,
    title: str,
    xlabel: str,
    ylabel: str,
    size: tuple[int, int] = (640, 400),
    logy: bool = False,
    points: bool = False,
) -> bytes:
    """Draw named ``(label, x, y)`` series as lines (or points) and return PNG bytes."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 70, 20, 50, 50
    xs = np.concatenate([np.asarray(s[1], float) for s in series]) if series else np.zeros(1)
    ys = np.concatenate([np.asarray(s[2], float) for s in series]) if series else np.zeros(1)
    if logy:
        ys = np.log10(np.clip(ys, 1e-12, None))
    ok = np.isfinite(xs) & np.isfinite(ys)
    x_lo, x_hi = (float(xs[ok].min()), float(xs[ok].max())) if ok.any() else (0.0, 1.0)
    y_lo, y_hi = (float(ys[ok].min()), float(ys[ok].max())) if ok.any() else (0.0, 1.0)
    if x_hi <= x_lo:
        x_hi = x_lo + 1
    if y_hi <= y_lo:
        y_hi = y_lo + 1
    pad = 0.05 * (y_hi - y_lo)
    y_lo, y_hi = y_lo - pad, y_hi + pad

    def to_px(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        px = left + (x - x_lo) / (x_hi - x_lo) * (w - left - right)
        py = h - bottom - (y - y_lo) / (y_hi - y_lo) * (h - top - bottom)
        return np.stack([px, py], axis=1)

    cv2.rectangle(img, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
    for t in _nice_ticks(x_lo, x_hi):
        if x_lo <= t <= x_hi:
            px = int(to_px(np.array([t]), np.array([y_lo]))[0, 0])
            cv2.line(img, (px, h - bottom), (px, h - bottom + 4), (0, 0, 0), 1)
            cv2.putText(img, f"{t:g}", (px - 12, h - bottom + 18), _FONT, 0.4, (0, 0, 0), 1,
                        cv2.LINE_AA)
    for t in _nice_ticks(y_lo, y_hi):
        if y_lo <= t <= y_hi:
            py = int(to_px(np.array([x_lo]), np.array([t]))[0, 1])
            cv2.line(img, (left - 4, py), (left, py), (0, 0, 0), 1)
            label = f"1e{t:g}" if logy else f"{t:g}"
            cv2.putText(img, label, (4, py + 4), _FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    for i, (label, x, y) in enumerate(series):
        colour = COLOURS[i % len(COLOURS)]  # RGB: the image is RGB until encoding
        yv = np.log10(np.clip(np.asarray(y, float), 1e-12, None)) if logy else np.asarray(y, float)
        pts = to_px(np.asarray(x, float), yv)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if points:
            for p in pts:
                cv2.circle(img, (int(p[0]), int(p[1])), 3, colour, -1, cv2.LINE_AA)
        elif len(pts) > 1:
            cv2.polylines(img, [np.round(pts).astype(np.int32)], False, colour, 1, cv2.LINE_AA)
        cv2.putText(img, label, (left + 10, top + 16 + 16 * i), _FONT, 0.45, colour, 1, cv2.LINE_AA)
    cv2.putText(img, title, (left, 20), _FONT, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, xlabel, (w // 2 - 40, h - 12), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, ylabel, (4, top - 10), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    ok_png, data = cv2.imencode(".png", img[:, :, ::-1])
    if not ok_png:
        raise RuntimeError("PNG encoding failed")
    return bytes(data.tobytes())


def bars(
    labels: Sequence[str],
    series: Sequence[tuple[str, Sequence[float]]],
    *,
    title: str,
    xlabel: str,
    size: tuple[int, int] | None = None,
) -> bytes:
    """Draw grouped horizontal bars, one group per label and one bar per series; PNG bytes.

    ``series`` is ``(name, values)`` with one value per label; NaN values draw no bar.
    """
    n, k = len(labels), max(len(series), 1)
    bar_h = 12
    left = 12 + 7 * max((len(s) for s in labels), default=4)
    right, top, bottom = 60, 50 + 16 * k, 40
    w, h = size or (720, top + bottom + n * (k * bar_h + 10))
    img = np.full((h, w, 3), 255, np.uint8)
    values = np.array([[float(v) for v in vals] for _, vals in series], float).reshape(k, n)
    finite = values[np.isfinite(values)]
    hi = float(finite.max()) if finite.size else 1.0
    hi = hi if hi > 0 else 1.0
    span = w - left - right
    for t in _nice_ticks(0.0, hi):
        if 0 <= t <= hi * 1.001:
            px = int(left + t / hi * span)
            cv2.line(img, (px, top - 4), (px, h - bottom), (225, 225, 225), 1)
            cv2.putText(img, f"{t:g}", (px - 10, h - bottom + 16), _FONT, 0.4, (0, 0, 0), 1,
                        cv2.LINE_AA)
    for i, label in enumerate(labels):
        y0 = top + i * (k * bar_h + 10)
        cv2.putText(img, label, (6, y0 + k * bar_h // 2 + 5), _FONT, 0.4, (0, 0, 0), 1,
                    cv2.LINE_AA)
        for j in range(k):
            v = values[j, i]
            if not np.isfinite(v):
                continue
            x1 = int(left + max(v, 0.0) / hi * span)
            y = y0 + j * bar_h
            cv2.rectangle(img, (left, y), (max(x1, left + 1), y + bar_h - 2),
                          COLOURS[j % len(COLOURS)], -1)
            cv2.putText(img, f"{v:.3g}", (x1 + 4, y + bar_h - 3), _FONT, 0.35, (0, 0, 0), 1,
                        cv2.LINE_AA)
    for j, (name, _) in enumerate(series):
        cv2.putText(img, name, (left, 40 + 16 * j), _FONT, 0.45, COLOURS[j % len(COLOURS)], 1,
                    cv2.LINE_AA)
    cv2.line(img, (left, top - 4), (left, h - bottom), (0, 0, 0), 1)
    cv2.putText(img, title, (left, 20), _FONT, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, xlabel, (w // 2 - 40, h - 10), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    ok_png, data = cv2.imencode(".png", img[:, :, ::-1])
    if not ok_png:
        raise RuntimeError("PNG encoding failed")
    return bytes(data.tobytes())
