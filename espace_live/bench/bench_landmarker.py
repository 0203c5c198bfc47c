"""Benchmark ``landmarker``: face detection, landmarks and tracking at 640×480, one thread.

The frame is ``skimage.data.astronaut()`` scaled by 0.9 onto a 640×480 grey canvas (a face
≈ 87 px wide). Each figure is the median over calls of the wall time of one call, in ms:

- ``detection_ms``: one detector pass over the whole frame (letterbox warp, model, decoding,
  weighted NMS) — what a detection costs per call;
- ``detect_ms``: :meth:`FaceLandmarker.detect` as a whole (whole frame, the small-face tiles it
  adds at this size, and landmarks for each face found);
- ``landmarks_ms``: the landmark model on one ROI (crop warp, model, projection);
- ``tracking_ms_per_frame``: :meth:`FaceLandmarker.process` in tracking mode, end to end, on
  frames where the face drifts by a pixel per frame;
- ``*_model_ms``: the onnxruntime ``run`` call alone.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from espace_live.bench.registry import Budget, register

SIZE = (640, 480)
CALLS = {"quick": 60, "full": 300, "long": 1500}


def _frame(shift: float = 0.0) -> np.ndarray:
    import cv2

    try:
        from skimage import data
    except ImportError as exc:  # scikit-image is a test/synth dependency
        from espace_live.errors import MissingDependencyError

        raise MissingDependencyError("the landmarker benchmark needs scikit-image") from exc
    m = np.array([[0.9, 0.0, 100.0 + shift], [0.0, 0.9, 10.0 + 0.5 * shift]], np.float64)
    return cv2.warpAffine(
        data.astronaut(), m, SIZE, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
        borderValue=(120, 120, 120),
    )


def _median_ms(fn: Callable[[], object], calls: int) -> dict[str, float]:
    for _ in range(min(10, calls)):
        fn()
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    q = statistics.quantiles(times, n=10)
    return {"median": statistics.median(times), "p10": q[0], "p90": q[-1]}


def _render(result: dict[str, Any]) -> str:
    lines = [
        f"One intra-op thread, {result['size']} frame, median of {result['calls']} calls "
        "(p10–p90 in brackets), ms. Load average (1 min) at the start: "
        f"{result.get('load_average', float('nan')):.2f} on 2 cores.",
        "",
        "| stage | ms | budget |",
        "|---|---|---|",
    ]
    budgets = {"detection_ms": 2.0, "landmarks_ms": 2.5, "tracking_ms_per_frame": 3.0}
    for key in (
        "detection_ms", "detection_model_ms", "detect_ms", "landmarks_ms", "landmarks_model_ms",
        "tracking_ms_per_frame",
    ):
        r = result[key]
        b = budgets.get(key)
        lines.append(
            f"| {key} | {r['median']:.2f} ({r['p10']:.2f}–{r['p90']:.2f}) | "
            f"{'≤ ' + format(b, 'g') if b else ''} |"
        )
    lines.append("")
    lines.append(f"Detector passes per `detect()` at this size: {result['detector_passes']}.")
    return "\n".join(lines)


@register(
    "landmarker",
    summary="face detection, landmarks and tracking ms at 640x480 with one thread",
    render=_render,
)
def bench_landmarker(budget: Budget) -> dict[str, Any]:
    from espace_live.face.landmarker import (
        FaceLandmarker,
        Roi,
        detection_tiles,
        roi_from_detection,
    )

    calls = CALLS[budget]
    lm = FaceLandmarker(threads=1)
    img = _frame()
    w, h = SIZE
    whole = Roi(w / 2, h / 2, float(w), float(h))
    dets = lm.detect_in_roi(img, whole)
    if not dets:
        raise RuntimeError("benchmark frame: no face detected")
    roi = roi_from_detection(dets[0])

    det_in = np.zeros((1, 128, 128, 3), np.float32)
    lmk_in = np.zeros((1, 192, 192, 3), np.float32)
    det_sess, lmk_sess = lm._det, lm._lmk  # the sessions themselves, for model-only figures

    frames = [_frame(float(i % 20)) for i in range(40)]
    tracker = FaceLandmarker(threads=1, tracking=True)
    counter = iter(range(1 << 30))

    def track() -> None:
        tracker.process(frames[next(counter) % len(frames)])

    result: dict[str, Any] = {
        "load_average": os.getloadavg()[0],
        "size": f"{w}x{h}",
        "calls": calls,
        "threads": 1,
        "detector_passes": 1 + len(detection_tiles(w, h, min_face=lm.min_face)),
        "detection_ms": _median_ms(lambda: lm.detect_in_roi(img, whole), calls),
        "detection_model_ms": _median_ms(
            lambda: det_sess.run(None, {lm._det_in: det_in}), calls
        ),
        "detect_ms": _median_ms(lambda: lm.detect(img), max(10, calls // 4)),
        "landmarks_ms": _median_ms(lambda: lm.landmarks_in_roi(img, roi), calls),
        "landmarks_model_ms": _median_ms(
            lambda: lmk_sess.run(None, {lm._lmk_in: lmk_in}), calls
        ),
        "tracking_ms_per_frame": _median_ms(track, calls),
    }
    return result
