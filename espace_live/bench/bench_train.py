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
from espace_live.learn.align import linear_stretch_map
from espace_live.learn.lips import align_takes_by_lips
from espace_live.learn.report import alignment_error
from espace_live.train import TrainOptions

STYLES = ("neutral", "happy", "angry")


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
    actors = result.get("lips_actors", {})
    if actors:
        lines += [
            "", "Without sound, per synthetic actor (the trainer's own lips alignment with its "
            "reliability test, `learn.lips.align_takes_by_lips`: where a take mapped onto the "
            "reference by way of another take lands farther from its direct path than the lips "
            "move it from a linear stretch, it is stretched linearly and the trainer says so; "
            "frames):", "",
            "| actor | take | aligned by | error | linear stretch | by way of another take, "
            "off by | the lips correct a stretch by |",
            "|---|---|---|---|---|---|---|"]
        for actor, rows in actors.items():
            for style, r in rows["takes"].items():
                lines.append(f"| {actor} ({rows['role']}) | {style} | {r['by']} | "
                             f"{r['error']:.2f} | {r['linear']:.2f} | {r['disagreement']:.1f} | "
                             f"{r['correction']:.1f} |")
    return "\n".join(lines)


def _lips_rows(trained: Any) -> dict[str, dict[str, Any]]:
    """Per take after the reference: the trainer's lips alignment and its test, with errors."""
    sides = {s: np.load(p.with_suffix(".npz")) for s, p in zip(STYLES, trained.takes, strict=True)}
    points, take_fps = trained.result["take_points"], trained.result["take_fps"]
    ct_ref = sides[STYLES[0]]["content_time"]
    fps = float(sides[STYLES[0]]["fps"])
    every = align_takes_by_lips([points[s] for s in STYLES], [take_fps[s] for s in STYLES],
                                band=TrainOptions().dtw_band)
    rows = {}
    for style, got in zip(STYLES[1:], every[1:], strict=True):
        ct = sides[style]["content_time"]
        rows[style] = {
            "by": got.by, "error": alignment_error(got.pairs, ct_ref, ct, fps),
            "p95": float(np.percentile(_per_frame(got.pairs, ct_ref, ct, fps), 95)),
            "linear": alignment_error(linear_stretch_map(len(ct), len(ct_ref)), ct_ref, ct, fps),
            "disagreement": got.disagreement, "correction": got.correction,
        }
    return rows


@register("train", summary="training time and alignment error on synthetic takes",
          render=_render)
def bench_train(budget: Budget) -> dict[str, Any]:
    from espace_live.synth.actors import ACTORS, DEFAULT_ACTOR

    passage = "piper" if budget == "quick" else "alice"
    trained = trained_on(passage, STYLES)
    result, train_s = trained.result, trained.train_s
    sides = {s: np.load(p.with_suffix(".npz")) for s, p in zip(STYLES, trained.takes, strict=True)}
    ct_ref = sides[STYLES[0]]["content_time"]
    fps = float(sides[STYLES[0]]["fps"])
    seconds = sum(len(s["content_time"]) / float(s["fps"]) for s in sides.values())
    # Full runs: every actor's takes (the restyle benchmark trains the same ones: one training).
    lips_actors: dict[str, dict[str, Any]] = {} if budget == "quick" else {
        name: {"role": actor.role,
               "takes": _lips_rows(trained_on(passage, STYLES, actor=name))}
        for name, actor in ACTORS.items()}
    lips_rows = (lips_actors[DEFAULT_ACTOR]["takes"] if DEFAULT_ACTOR in lips_actors
                 else _lips_rows(trained))
    rows = {}
    for style in STYLES[1:]:
        ct = sides[style]["content_time"]
        pairs = result["frame_pairs"][style]
        dtw_mean = alignment_error(pairs, ct_ref, ct, fps)
        lin_mean = lips_rows[style]["linear"]
        rows[style] = {
            "dtw_mean": dtw_mean,
            "dtw_p95": float(np.percentile(_per_frame(pairs, ct_ref, ct, fps), 95)),
            "lips_mean": lips_rows[style]["error"],
            "lips_p95": lips_rows[style]["p95"],
            "lips_by": lips_rows[style]["by"],
            "linear_mean": lin_mean,
            "ratio": dtw_mean / lin_mean if lin_mean > 0 else float("nan"),
        }
    return {
        "passage": passage,
        "seconds_of_video": seconds,
        "train_s": train_s,
        "stages": {k: round(v, 2) for k, v in result["timings"].items()},
        "alignment": rows,
        "lips_actors": lips_actors,
    }
