"""Benchmark ``train``: training time on three synthetic takes, and the alignment's accuracy.

The takes are synthetic-actor clips of one passage in three styles (different, per-word-varying
tempos); the alignment error is measured against their sidecars' ``content_time`` (DESIGN §3.5),
for the audio DTW the training used and for the lips' DTW (what ``train`` does with takes
without sound, on the same takes' landmarks), beside the linear-stretch baseline.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from espace_live.bench.registry import Budget, register
from espace_live.bench.timing import trained_on
from espace_live.learn.lips import align_by_lips
from espace_live.learn.report import alignment_error
from espace_live.train import TrainOptions

STYLES = ("neutral", "happy", "angry")


def _linear_pairs(n_take: int, n_ref: int) -> np.ndarray:
    take = np.arange(n_take)
    ref = np.round(take * (n_ref - 1) / max(n_take - 1, 1)).astype(int)
    return np.stack([ref, take], axis=1)


def _per_frame(pairs: np.ndarray, ct_ref: np.ndarray, ct: np.ndarray, fps: float) -> np.ndarray:
    return fps * np.abs(ct_ref[pairs[:, 0]] - ct[pairs[:, 1]])


def _render(result: dict[str, Any]) -> str:
    lines = [
        f"Three takes of the `{result['passage']}` passage at 640×480, "
        f"{result['seconds_of_video']:.1f} s of video in all; one training run.",
        "",
        f"**Training time: {result['train_s']:.1f} s** (budget ≤ 60 s for three 15 s takes); "
        + ", ".join(f"{k} {v:.1f} s" for k, v in result["stages"].items()),
        "",
        "Alignment error onto the reference take, frames (mean over the take's frames outside "
        "pauses; DESIGN §3.5):",
        "",
        "| take | audio DTW mean | audio p95 | lips DTW mean (no sound) | lips p95 | "
        "linear stretch mean | audio / linear | lips / linear |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for style, row in result["alignment"].items():
        lips = row.get("lips_mean", float("nan"))
        lines.append(f"| {style} | {row['dtw_mean']:.2f} | {row['dtw_p95']:.2f} | "
                     f"{lips:.2f} | {row.get('lips_p95', float('nan')):.2f} | "
                     f"{row['linear_mean']:.2f} | {row['ratio']:.2f} | "
                     f"{lips / row['linear_mean']:.2f} |")
    means = [r["lips_mean"] for r in result["alignment"].values() if "lips_mean" in r]
    if means:
        lines += ["", f"Lips alignment, mean over the takes: **{sum(means) / len(means):.2f} "
                  "frames** (target ≤ 1.5)."]
    return "\n".join(lines)


@register("train", summary="training time and alignment error on synthetic takes",
          render=_render)
def bench_train(budget: Budget) -> dict[str, Any]:
    passage = "piper" if budget == "quick" else "alice"
    trained = trained_on(passage, STYLES)
    result, train_s = trained.result, trained.train_s
    sides = {s: np.load(p.with_suffix(".npz")) for s, p in zip(STYLES, trained.takes, strict=True)}
    ct_ref = sides[STYLES[0]]["content_time"]
    fps = float(sides[STYLES[0]]["fps"])
    seconds = sum(len(s["content_time"]) / float(s["fps"]) for s in sides.values())
    rows = {}
    for style in STYLES[1:]:
        ct = sides[style]["content_time"]
        pairs = result["frame_pairs"][style]
        lin = _linear_pairs(len(ct), len(ct_ref))
        points, take_fps = result["take_points"], result["take_fps"]
        by_lips = align_by_lips(points[STYLES[0]], points[style], fps_ref=take_fps[STYLES[0]],
                                fps_take=take_fps[style], band=TrainOptions().dtw_band)
        dtw_mean = alignment_error(pairs, ct_ref, ct, fps)
        lin_mean = alignment_error(lin, ct_ref, ct, fps)
        rows[style] = {
            "dtw_mean": dtw_mean,
            "dtw_p95": float(np.percentile(_per_frame(pairs, ct_ref, ct, fps), 95)),
            "lips_mean": alignment_error(by_lips, ct_ref, ct, fps),
            "lips_p95": float(np.percentile(_per_frame(by_lips, ct_ref, ct, fps), 95)),
            "linear_mean": lin_mean,
            "ratio": dtw_mean / lin_mean if lin_mean > 0 else float("nan"),
        }
    return {
        "passage": passage,
        "seconds_of_video": seconds,
        "train_s": train_s,
        "stages": {k: round(v, 2) for k, v in result["timings"].items()},
        "alignment": rows,
    }
