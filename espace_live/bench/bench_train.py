"""Benchmark ``train``: training time on three synthetic takes, and the alignment's accuracy.

The takes are synthetic-actor clips of one passage in three styles (different, per-word-varying
tempos); the alignment error is measured against their sidecars' ``content_time`` (DESIGN §3.5),
beside the linear-stretch baseline of the same takes.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from espace_live.bench.registry import Budget, register
from espace_live.bench.timing import trained_on
from espace_live.learn.report import alignment_error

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
        "| take | DTW error mean (frames) | DTW p95 | linear stretch mean | ratio |",
        "|---|---|---|---|---|",
    ]
    for style, row in result["alignment"].items():
        lines.append(f"| {style} | {row['dtw_mean']:.2f} | {row['dtw_p95']:.2f} | "
                     f"{row['linear_mean']:.2f} | {row['ratio']:.2f} |")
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
        dtw_mean = alignment_error(pairs, ct_ref, ct, fps)
        lin_mean = alignment_error(lin, ct_ref, ct, fps)
        rows[style] = {
            "dtw_mean": dtw_mean,
            "dtw_p95": float(np.percentile(_per_frame(pairs, ct_ref, ct, fps), 95)),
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
