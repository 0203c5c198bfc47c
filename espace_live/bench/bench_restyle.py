"""Benchmark ``restyle``: quality against the ``--as`` truth and baselines, and filter speed.

Quality (DESIGN §3.5) on synthetic-actor clips of passages the shipped model was not trained on
(it was trained on ``alice``): for every source → target pair of the styles measured, the
residual ratio of the restyled frames (before encoding) against the truth clip, with the
source style given, with ``auto``, and for the constant-offset baseline and the paper's
absolute form through the same synthesis. Speed: the filter's time per frame at 640×480
(track, restyle, synthesis, composite), and file → file at 1280×720 against ``--passthrough``
in the same run.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from espace_live.bench.registry import Budget, register
from espace_live.bench.timing import median_of, scratch_dir, time_run
from espace_live.media.frames import Frame

STYLES = ("neutral", "happy", "angry")
VARIANTS = ("given", "auto", "constant", "absolute")


def face_mask(shape: tuple[int, ...], *point_sets: np.ndarray) -> np.ndarray:
    """DESIGN §3.5's face mask: the filled hull of the landmark sets, dilated by 5 px."""
    mask = np.zeros(shape[:2], np.uint8)
    pts = np.vstack(point_sets).astype(np.float32)
    cv2.fillConvexPoly(mask, cv2.convexHull(pts).astype(np.int32), 1)
    return cv2.dilate(mask, np.ones((11, 11), np.uint8)) > 0


def residual_ratio(outputs: list[np.ndarray], inputs: list[np.ndarray],
                   truths: list[np.ndarray], masks: list[np.ndarray]) -> float:
    """Σ (out − truth)² over face-mask pixels, over the same for (in − truth)²."""
    num = den = 0.0
    for o, i, t, m in zip(outputs, inputs, truths, masks, strict=True):
        tt = t[m].astype(np.float64)
        num += float(((o[m].astype(np.float64) - tt) ** 2).sum())
        den += float(((i[m].astype(np.float64) - tt) ** 2).sum())
    return num / den if den > 0 else float("nan")


def _restyle_all(
    model: Any, frames: list[np.ndarray], **options: Any
) -> tuple[list[np.ndarray], Any, list[float]]:
    """Restyle decoded frames in memory; returns the outputs, the Restyler and per-push times."""
    from espace_live.restyle import Restyler

    r = Restyler(model, warn=lambda _m: None, **options)
    out: list[Frame] = []
    times = []
    for i, img in enumerate(frames):
        t0 = time.perf_counter()
        out += r.push(Frame(img, i, None, i))
        times.append(time.perf_counter() - t0)
    out += r.flush()
    return [f.image for f in out], r, times


def _render(result: dict[str, Any]) -> str:
    lines = [
        f"Model: the shipped `models/default` (trained on `alice`); clips: "
        f"{', '.join(result['passages'])} at 640×480. Residual ratio: 1 = unchanged, 0 = the "
        "truth (DESIGN §3.5); lower is better.",
        "",
        "| pair | `--from` given | `auto` | constant offset | absolute (eq. 13) |",
        "|---|---|---|---|---|",
    ]
    for pair, row in result["pairs"].items():
        lines.append(f"| {pair} | " + " | ".join(f"{row[v]:.3f}" for v in VARIANTS) + " |")
    mean = result["mean"]
    lines.append("| **mean** | " + " | ".join(f"**{mean[v]:.3f}**" for v in VARIANTS) + " |")
    sp = result["speed"]
    lines += [
        "",
        f"Auto style picked the right source in {100 * result['auto_accuracy']:.0f} % of "
        "its 15-frame windows (pooled over clips).",
        "",
        "Filter time per frame at 640×480 (one `push`: track, restyle, synthesis, composite): "
        f"p50 {sp['filter_ms_p50']:.2f} ms, p99 {sp['filter_ms_p99']:.2f} ms "
        f"(track p50 {sp['track_ms_p50']:.2f}, synthesis p50 {sp['synthesis_ms_p50']:.2f}).",
        "",
        f"File → file at 1280×720, default encoder: restyle {sp['fps_720_restyle']:.1f} fps, "
        f"`--passthrough` {sp['fps_720_passthrough']:.1f} fps in the same run: ratio "
        f"{sp['ratio_720']:.2f} (medians of {sp['runs']} runs).",
    ]
    return "\n".join(lines)


@register("restyle", summary="restyle quality against the truth and baselines; filter speed",
          render=_render)
def bench_restyle(budget: Budget) -> dict[str, Any]:
    from espace_live.model import load_model
    from espace_live.pipeline import PipelineStats
    from espace_live.restyle import Restyler
    from espace_live.synth.clip import render_clip
    from espace_live.synth.measure import decode_frames

    model = load_model(None)
    styles = [s for s in STYLES if s in model.styles]
    passages = ["piper"] if budget == "quick" else ["piper", "walrus"]
    pairs: dict[str, dict[str, float]] = {}
    auto_hits = auto_total = 0
    filter_times: list[float] = []
    last: Any = None
    with scratch_dir() as tmp:
        for passage in passages:
            for k, source in enumerate(styles):
                path = Path(tmp) / f"{passage}_{source}.mp4"
                others = [s for s in styles if s != source]
                render_clip(path, style=source, passage=passage, seed=900 + k, as_styles=others)
                inputs = list(decode_frames(path))
                lm_src = np.load(path.with_suffix(".npz"))["landmarks"]
                for target in others:
                    tpath = path.with_name(f"{path.stem}.as_{target}.mp4")
                    truths = list(decode_frames(tpath))
                    lm_t = np.load(tpath.with_suffix(".npz"))["landmarks"]
                    masks = [face_mask(f.shape, a, b)
                             for f, a, b in zip(inputs, lm_src, lm_t, strict=True)]
                    row = {}
                    for variant in VARIANTS:
                        opts: dict[str, Any] = {"style": target, "source_style": source}
                        if variant == "auto":
                            opts["source_style"] = "auto"
                        elif variant == "constant":
                            opts["baseline"] = "constant"
                        elif variant == "absolute":
                            opts["absolute"] = True
                        outs, r, times = _restyle_all(model, inputs, **opts)
                        row[variant] = residual_ratio(outs, inputs, truths, masks)
                        if variant == "auto":
                            want = model.styles.index(source)
                            decisions = r._estimator.decisions
                            auto_hits += sum(d == want for d in decisions)
                            auto_total += len(decisions)
                        if variant == "given":
                            filter_times += times
                            last = r
                    pairs[f"{passage}: {source} → {target}"] = row
        mean = {v: float(np.mean([row[v] for row in pairs.values()])) for v in VARIANTS}

        # Speed at 720p, against passthrough in the same run.
        clip720 = Path(tmp) / "talk720.mp4"
        render_clip(clip720, style="happy", passage="piper", seed=7, size=(1280, 720))
        runs = 3 if budget != "quick" else 1

        def restyle_fps() -> float:
            stage = Restyler(model, style="neutral", source_style="happy",
                             warn=lambda _m: None)
            stats: PipelineStats = time_run(clip720, str(Path(tmp) / "out720.mp4"), stage=stage)
            return stats.fps

        def passthrough_fps() -> float:
            return time_run(clip720, str(Path(tmp) / "pass720.mp4")).fps

        fps_r = median_of(runs, restyle_fps)["median"]
        fps_p = median_of(runs, passthrough_fps)["median"]
    ft = np.asarray(filter_times) * 1000
    summary = last.stats.summary() if last is not None else {}
    return {
        "passages": passages,
        "pairs": pairs,
        "mean": mean,
        "auto_accuracy": auto_hits / auto_total if auto_total else float("nan"),
        "speed": {
            "filter_ms_p50": float(np.percentile(ft, 50)) if ft.size else float("nan"),
            "filter_ms_p99": float(np.percentile(ft, 99)) if ft.size else float("nan"),
            "track_ms_p50": float(summary.get("track_ms_p50", float("nan"))),
            "synthesis_ms_p50": float(summary.get("synthesis_ms_p50", float("nan"))),
            "fps_720_restyle": fps_r,
            "fps_720_passthrough": fps_p,
            "ratio_720": fps_r / fps_p if fps_p > 0 else float("nan"),
            "runs": runs,
        },
    }
