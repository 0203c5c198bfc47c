"""Benchmark ``restyle``: quality against the ``--as`` truth and the baselines, tracking, speed.

A model is trained on synthetic takes of ``alice`` in three styles (``quick``: the shipped
``models/default``, trained the same way, and one short clip); clips of three other passages
are restyled for every source → target pair, with the source style given and ``auto``, and
measured as DESIGN §3.5 defines, on the restyled frames before encoding:

- residual ratio, against the untouched input (1), the constant-offset baseline and the paper's
  absolute form (eq. 13) through the same synthesis;
- mouth sync, output landmark error and jitter ratio (the landmarker on the output pixels), with
  the untouched input's figures as the identity baseline; background change;
- auto style's accuracy per window; tracking error of the eigen-tracker and of the generic
  landmarker on the input frames; frames to re-acquire after the face leaves and returns;
- the filter's time per frame (track, restyle, synthesis, composite) at 640×480, and the time of
  the frames on which the tracker restarted.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from espace_live.bench import quality
from espace_live.bench.registry import Budget, register
from espace_live.bench.timing import scratch_dir, trained_on
from espace_live.media.frames import Frame

STYLES = ("neutral", "happy", "angry")
TRAIN_PASSAGE = "alice"
PASSAGES: dict[str, tuple[str, ...]] = {
    "quick": ("piper",),
    "full": ("piper", "walrus", "northwind"),
    "long": ("piper", "walrus", "northwind"),
}
QUICK_FRAMES = 120
VARIANTS = ("given", "auto", "constant", "absolute")
MEASURED = ("given", "auto", "input")  # output landmarks, mouth sync, jitter


def restyle_frames(model: Any, frames: list[np.ndarray], **options: Any) -> dict[str, Any]:
    """Restyle decoded frames in memory as a stream; the outputs and what was measured.

    Returns
    -------
    dict
        ``outputs`` (list of (H, W, 3) uint8), ``restyler``, ``push_s`` (seconds per push),
        ``points`` ((T, n, 2) the tracked mesh-subset points per pushed frame, NaN where no
        face was restyled), ``restart_s`` (push times of the frames the tracker restarted on).
    """
    from espace_live.restyle import Restyler

    r = Restyler(model, warn=lambda _m: None, **options)
    out: list[Frame] = []
    push_s, restart_s, points = [], [], []
    n = len(model.appearance.subset)
    for i, img in enumerate(frames):
        restarts = r.stats.restarts
        t0 = time.perf_counter()
        out += r.push(Frame(img, i, None, i))
        dt = time.perf_counter() - t0
        push_s.append(dt)
        if r.stats.restarts > restarts and i > 0:
            restart_s.append(dt)
        fit = r.last_fit
        points.append(fit.points if fit is not None else np.full((n, 2), np.nan, np.float32))
    out += r.flush()
    return {"outputs": [f.image for f in out], "restyler": r, "push_s": push_s,
            "restart_s": restart_s, "points": np.asarray(points, np.float64)}


def _clip(path: Path, *, passage: str, style: str, seed: int, others: list[str],
          frames: int | None, scenario: str = "talk") -> dict[str, Any]:
    from espace_live.synth.clip import render_clip
    from espace_live.synth.measure import decode_frames

    render_clip(path, style=style, passage=passage, seed=seed, as_styles=others,
                scenario=scenario)

    def load(p: Path) -> dict[str, Any]:
        imgs = list(decode_frames(p))[:frames]
        side = dict(np.load(p.with_suffix(".npz")))
        n = len(imgs)
        for key in ("landmarks", "camera", "visible"):
            side[key] = side[key][:n]
        return {"frames": imgs, "side": side}

    clips = {style: load(path)}
    for t in others:
        clips[t] = load(path.with_name(f"{path.stem}.as_{t}{path.suffix}"))
    return clips


def _detect(frames: list[np.ndarray], truth: np.ndarray) -> np.ndarray:
    from espace_live.synth.measure import detect_landmarks

    return detect_landmarks(iter(frames), truth=truth)


def reacquire(model: Any, tmp: Path, *, source: str, target: str) -> tuple[float, list[float]]:
    """Frames from the face coming back into view (``leave-return``) to it being tracked, and
    the push times of the frames the tracker restarted on."""
    clip = _clip(tmp / "leave.mp4", passage="piper", style=source, seed=5, others=[],
                 frames=None, scenario="leave-return")[source]
    run = restyle_frames(model, clip["frames"], style=target, source_style=source)
    visible = np.asarray(clip["side"]["visible"], bool)
    tracked = ~np.isnan(run["points"][:, 0, 0])
    back = np.nonzero(visible[1:] & ~visible[:-1])[0] + 1
    if not back.size:
        return float("nan"), run["restart_s"]
    after = np.nonzero(tracked[back[0]:])[0]
    return (float(after[0]) if after.size else float("inf")), run["restart_s"]


def _mean(rows: list[dict[str, float]], key: str) -> float:
    vals = [r[key] for r in rows if np.isfinite(r[key])]
    return float(np.mean(vals)) if vals else float("nan")


def _plots(result: dict[str, Any]) -> dict[str, bytes]:
    from espace_live.learn.plots import bars

    labels = list(result["pairs"])
    series = [(v, [result["pairs"][p][v] for p in labels]) for v in ("given", "auto", "constant")]
    return {"restyle_ratio.png": bars(labels, series, title="Residual ratio per pair "
                                      "(1 = untouched, 0 = truth)", xlabel="residual ratio")}


def _render(result: dict[str, Any]) -> str:
    frames = (f", first {result['frames_per_clip']} frames of each clip"
              if result["frames_per_clip"] else "")
    lines = [
        f"Model: {result['model']} ({', '.join(result['styles'])}); held-out passages "
        f"{', '.join(result['passages'])} at 640×480{frames}. Residual ratio: 1 = the untouched "
        "input, 0 = the truth (DESIGN §3.5); lower is better.",
        "",
        "| pair | `--from` given | `auto` | constant offset | absolute (eq. 13) |",
        "|---|---|---|---|---|",
    ]
    for pair, row in result["pairs"].items():
        lines.append(f"| {pair} | " + " | ".join(f"{row[v]:.3f}" for v in VARIANTS) + " |")
    mean = result["mean"]
    lines.append("| **mean** | " + " | ".join(f"**{mean[v]:.3f}**" for v in VARIANTS) + " |")
    lines += ["", "![residual ratio per pair](bench/restyle_ratio.png)", "",
              "Measured with the landmarker on the frames (means over pairs):", "",
              "| frames | inner-lip correlation with the truth | p/b/m closures kept | "
              "landmark error (IOD) | jitter ratio |", "|---|---|---|---|---|"]
    names = {"given": "restyled, `--from` given", "auto": "restyled, `auto`",
             "input": "untouched input (identity)"}
    for m, row in result["measured"].items():
        lines.append(f"| {names[m]} | {row['corr']:.3f} | {100 * row['pbm']:.0f} % | "
                     f"{100 * row['landmark_error']:.2f} % | {row['jitter']:.2f} |")
    tr, sp = result["tracking"], result["speed"]
    lines += [
        "",
        f"Auto style picked the right source in {100 * result['auto_accuracy']:.0f} % of its "
        f"windows (pooled). Beats the constant offset by {100 * result['beats_constant_by']:.0f} "
        f"%. Background (farther than 25 px from the face mask) changed by at most "
        f"{result['background_max_change']} grey levels.",
        "",
        f"Tracking error on the input frames (mesh subset, median, % of IOD): eigen-tracker "
        f"{tr['eigen_iod_pct']:.2f}, generic landmarker {tr['landmarker_iod_pct']:.2f} (ratio "
        f"{tr['eigen_iod_pct'] / tr['landmarker_iod_pct']:.2f}). After `leave-return` the face "
        f"is tracked {result['reacquire_frames']:.0f} frames after it is back in view.",
        "",
        "Filter time per frame at 640×480 (one `push`: track, restyle, synthesis, composite): "
        f"p50 {sp['filter_ms_p50']:.2f} ms, p99 {sp['filter_ms_p99']:.2f} ms; restart frames "
        f"at most {sp['restart_ms_max']:.1f} ms ({sp['restarts']} restarts).",
    ]
    return "\n".join(lines)


@register("restyle", summary="restyle quality against the --as truth and baselines, tracking, "
          "filter time", render=_render, plots=_plots)
def bench_restyle(budget: Budget) -> dict[str, Any]:
    from espace_live.model import load_model

    quick = budget == "quick"
    if quick:
        model, trained = load_model(None), None
    else:
        trained = trained_on(TRAIN_PASSAGE, STYLES)
        model = load_model(trained.folder)
    styles = [s for s in STYLES if s in model.styles]
    frames = QUICK_FRAMES if quick else None
    pairs: dict[str, dict[str, float]] = {}
    sync_rows: dict[str, list[dict[str, float]]] = {m: [] for m in MEASURED}
    tracking: dict[str, list[float]] = {"eigen": [], "landmarker": []}
    background = 0
    auto_hits = auto_total = 0
    filter_s: list[float] = []
    restart_s: list[float] = []
    with scratch_dir() as name:
        tmp = Path(name)
        for passage in PASSAGES[budget]:
            for k, source in enumerate(styles):
                others = [s for s in styles if s != source]
                clips = _clip(tmp / f"{passage}_{source}.mp4", passage=passage, style=source,
                              seed=900 + k, others=others, frames=frames)
                inputs = clips[source]["frames"]
                lm_src = clips[source]["side"]["landmarks"]
                in_det = _detect(inputs, lm_src)
                tracking["landmarker"].append(quality.landmark_error(in_det, lm_src))
                for target in others:
                    truth = clips[target]
                    lm_t, side_t = truth["side"]["landmarks"], truth["side"]
                    masks = [quality.face_mask(f.shape, a, b)
                             for f, a, b in zip(inputs, lm_src, lm_t, strict=True)]
                    truth_det = _detect(truth["frames"], lm_t)
                    row: dict[str, float] = {}
                    dets = {"input": in_det}
                    for variant in VARIANTS:
                        opts: dict[str, Any] = {"style": target, "source_style": source}
                        if variant == "auto":
                            opts["source_style"] = "auto"
                        elif variant == "constant":
                            opts["baseline"] = "constant"
                        elif variant == "absolute":
                            opts["absolute"] = True
                        run = restyle_frames(model, inputs, **opts)
                        outs = run["outputs"]
                        row[variant] = quality.residual_ratio(outs, inputs, truth["frames"],
                                                              masks)
                        if variant in ("given", "auto"):
                            dets[variant] = _detect(outs, lm_t)
                        if variant == "auto":
                            want = model.styles.index(source)
                            decisions = run["restyler"]._estimator.decisions
                            auto_hits += sum(d == want for d in decisions)
                            auto_total += len(decisions)
                        if variant == "given":
                            filter_s += run["push_s"]
                            restart_s += run["restart_s"]
                            background = max(background,
                                             quality.background_change(outs, inputs, masks))
                            if target == others[0]:
                                tracking["eigen"].append(
                                    quality.subset_error(run["points"], lm_src))
                    for m, det in dets.items():
                        sync = quality.mouth_sync(det, lm_t, side_t)
                        sync_rows[m].append({
                            "corr": sync["corr"], "pbm": sync["pbm"],
                            "landmark_error": quality.landmark_error(det, lm_t),
                            "jitter": quality.jitter_ratio(det, truth_det, side_t["camera"]),
                        })
                    pairs[f"{passage}: {source} → {target}"] = row
        reacquire_n, restarts = reacquire(model, tmp, source=styles[1], target=styles[0])
        restart_s += restarts
    mean = {v: _mean(list(pairs.values()), v) for v in VARIANTS}
    measured = {m: {k: _mean(rows, k) for k in ("corr", "pbm", "landmark_error", "jitter")}
                for m, rows in sync_rows.items()}
    ft = np.asarray(filter_s) * 1000
    return {
        "model": "models/default" if quick else f"trained here on {TRAIN_PASSAGE}",
        "train_s": None if trained is None else trained.train_s,
        "styles": styles,
        "passages": list(PASSAGES[budget]),
        "frames_per_clip": frames,
        "pairs": pairs,
        "mean": mean,
        "beats_constant_by": 1 - mean["given"] / mean["constant"],
        "auto_accuracy": auto_hits / auto_total if auto_total else float("nan"),
        "measured": measured,
        "mouth": {"corr": measured["given"]["corr"], "pbm": measured["given"]["pbm"],
                  "input_corr": measured["input"]["corr"], "input_pbm": measured["input"]["pbm"]},
        "jitter_ratio": measured["given"]["jitter"],
        "background_max_change": background,
        "tracking": {"eigen_iod_pct": 100 * float(np.nanmean(tracking["eigen"])),
                     "landmarker_iod_pct": 100 * float(np.nanmean(tracking["landmarker"]))},
        "reacquire_frames": reacquire_n,
        "speed": {
            "filter_ms_p50": float(np.percentile(ft, 50)),
            "filter_ms_p99": float(np.percentile(ft, 99)),
            "restart_ms_max": float(max(restart_s) * 1000) if restart_s else float("nan"),
            "restarts": len(restart_s),
        },
    }
