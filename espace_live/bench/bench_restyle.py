"""Benchmark ``restyle``: quality against the ``--as`` truth and the baselines, tracking, speed.

For every synthetic actor (``synth.actors``; ``quick``: the astronaut with the shipped
``models/default``, two styles and 60 frames: a smoke run) a model is trained with
``espace-live train``'s defaults on takes of ``alice`` in three styles, and an oracle
(DESIGN §3.5: the same trainer fed the takes' ground-truth points and alignment); clips of
other passages are restyled for every source → target pair, with the source style given and
``auto``, and measured as DESIGN §3.5 defines, on the restyled frames before encoding:

- per actor, the stage table of :mod:`espace_live.bench.stages` (warp to the true points, the
  ideal change with true points and with our tracking, the model with true points and with our
  tracking, the constant offset, the oracle) and how far the output's brows, lids and mouth
  corners move the way the truth's do (:func:`quality.feature_shift`);

- residual ratio, against the untouched input (1), the constant-offset baseline and the paper's
  absolute form (eq. 13) through the same synthesis;
- mouth sync, output landmark error and jitter ratio (the landmarker on the output pixels), with
  the untouched input's figures as the identity baseline and the truth's own frames, read the
  same way, as their ceiling; background change;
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
    "full": ("piper",),
    "long": ("piper", "walrus", "northwind"),
}
#: Frames of each clip measured (None: all).
FRAMES: dict[str, int | None] = {"quick": 60, "full": 150, "long": None}
#: Styles restyled into one another (None: all of STYLES): ``quick`` is a smoke run of every
#: measurement (two pairs), not a figure to quote.
PAIR_STYLES: dict[str, int | None] = {"quick": 2, "full": None, "long": None}
VARIANTS = ("given", "auto", "constant", "absolute")
# Output landmarks, mouth sync, jitter; "truth" is the truth's own frames measured the same way
# (the landmarker on them against their ground truth): the ceiling of those figures.
MEASURED = ("given", "auto", "input", "truth")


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
    push_s, restart_s, points, tracking_s = [], [], [], []
    n = len(model.appearance.subset)
    for i, img in enumerate(frames):
        restarts = r.stats.restarts
        was_tracking = r.stats.state == "track"
        t0 = time.perf_counter()
        out += r.push(Frame(img, i, None, i))
        dt = time.perf_counter() - t0
        push_s.append(dt)
        if was_tracking and r.stats.state == "track":
            tracking_s.append(dt)
        if r.stats.restarts > restarts and i > 0:
            restart_s.append(dt)
        fit = r.last_fit
        points.append(fit.points if fit is not None else np.full((n, 2), np.nan, np.float32))
    out += r.flush()
    r.close()
    return {"outputs": [f.image for f in out], "restyler": r, "push_s": push_s,
            "tracking_s": tracking_s, "restart_s": restart_s,
            "points": np.asarray(points, np.float64)}


def _clip(path: Path, *, passage: str, style: str, seed: int, others: list[str],
          frames: int | None, scenario: str = "talk", actor: str | None = None
          ) -> dict[str, Any]:
    from espace_live.synth.clip import render_clip
    from espace_live.synth.measure import decode_frames

    render_clip(path, style=style, passage=passage, seed=seed, as_styles=others,
                scenario=scenario, actor=actor)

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
    frames = (f", the first {result['frames_per_clip']} frames of each clip"
              if result["frames_per_clip"] else "")
    lines = [
        f"Models: {result['model']}; held-out passages {', '.join(result['passages'])} at "
        f"640×480{frames}. Residual ratio: 1 = the untouched input, 0 = the truth (DESIGN §3.5); "
        "lower is better. Actors: " + ", ".join(
            f"`{a}` ({r['role']})" for a, r in result["actors"].items()) + ".",
        "",
        "| actor | `--from` given | `auto` | constant offset | absolute (eq. 13) | oracle | "
        "given / oracle | below constant by |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in result["actors"].items():
        m = r["mean"]
        lines.append(f"| {name} | " + " | ".join(f"{m[v]:.3f}" for v in VARIANTS)
                     + f" | {r['oracle']:.3f} | {r['given_over_oracle']:.2f} | "
                     f"{100 * r['beats_constant_by']:.0f} % |")
    mean = result["mean"]
    lines.append("| **all** | " + " | ".join(f"**{mean[v]:.3f}**" for v in VARIANTS)
                 + " | | | |")
    stage_names = [n for n in next(iter(result["actors"].values()))["stages"]]
    if stage_names:
        lines += ["", "Stage table (DESIGN §3.5; `espace_live/bench/stages.py`), mean residual "
                  "ratio over each actor's pairs:", "",
                  "| stage | " + " | ".join(result["actors"]) + " |",
                  "|---|" + "---|" * len(result["actors"])]
        for n in stage_names:
            lines.append(f"| {n} | " + " | ".join(
                f"{r['stages'][n]:.3f}" for r in result["actors"].values()) + " |")
    lines += ["", "How far the output's features move the way the truth's do (landmarker on "
              "input, truth and output; share of the truth's mean shift, 1 = as far; mean over "
              "pairs; the truth's own shift in IOD in brackets):", "",
              "| actor | " + " | ".join(FEATURES) + " |", "|---|" + "---|" * len(FEATURES)]
    for name, r in result["actors"].items():
        lines.append(f"| {name} | " + " | ".join(
            f"{r['features'][f]['share']:.2f} ({r['features'][f]['truth']:.3f})"
            for f in FEATURES) + " |")
    lines += ["", "Per pair:", "", "| pair | `--from` given | `auto` | constant offset | "
              "absolute (eq. 13) |", "|---|---|---|---|---|"]
    for pair, row in result["pairs"].items():
        lines.append(f"| {pair} | " + " | ".join(f"{row[v]:.3f}" for v in VARIANTS) + " |")
    lines += ["", "![residual ratio per pair](bench/restyle_ratio.png)", "",
              "Measured with the landmarker on the frames (means over pairs and actors):", "",
              "| frames | inner-lip correlation with the truth | p/b/m closures kept | "
              "landmark error (IOD) | jitter ratio |", "|---|---|---|---|---|"]
    names = {"given": "restyled, `--from` given", "auto": "restyled, `auto`",
             "input": "untouched input (identity)",
             "truth": "the truth itself (the landmarker's ceiling)"}
    for m, row in result["measured"].items():
        lines.append(f"| {names[m]} | {row['corr']:.3f} | {100 * row['pbm']:.0f} % | "
                     f"{100 * row['landmark_error']:.2f} % | {row['jitter']:.2f} |")
    lines += ["", "Inner-lip correlation per actor, restyled (`--from` given) / the truth itself: "
              + ", ".join(f"{a} {r['inner_lip_corr']['given']:.3f} / "
                          f"{r['inner_lip_corr']['truth']:.3f}"
                          for a, r in result["actors"].items()
                          if "inner_lip_corr" in r) + "."]
    tr, sp = result["tracking"], result["speed"]
    lines += [
        "",
        f"Auto style picked the right source in {100 * result['auto_accuracy']:.0f} % of its "
        f"windows (pooled). Beats the constant offset by {100 * result['beats_constant_by']:.0f} "
        f"% (all pairs). Background (farther than 25 px from the face mask) changed by at most "
        f"{result['background_max_change']} grey levels on the actors whose styles keep the "
        f"head still ({result['background_max_change_posture']} where they move it).",
        "",
        f"Tracking error on the input frames (mesh subset, median, % of IOD): eigen-tracker "
        f"{tr['eigen_iod_pct']:.2f}, generic landmarker {tr['landmarker_iod_pct']:.2f} (ratio "
        f"{tr['eigen_iod_pct'] / tr['landmarker_iod_pct']:.2f}). After `leave-return` the face "
        f"is tracked {result['reacquire_frames']:.0f} frames after it is back in view.",
        "",
        "Filter time per frame at 640×480 (one `push`: track, restyle, synthesis, composite, "
        "pushed back to back): while the face is tracked "
        f"p50 {sp.get('tracking_ms_p50', float('nan')):.2f} ms, "
        f"p99 {sp.get('tracking_ms_p99', float('nan')):.2f} ms; over every push, the first "
        "frames of each clip (the landmarker finds the face and the person check verifies it) "
        f"included, p50 {sp['filter_ms_p50']:.2f} ms, p99 {sp['filter_ms_p99']:.2f} ms; restart "
        f"frames at most {sp['restart_ms_max']:.1f} ms ({sp['restarts']} restarts).",
    ]
    return "\n".join(lines)


FEATURES = ("brows", "lids", "mouth corners")
ACTORS: dict[str, tuple[str, ...] | None] = {"quick": ("astronaut",), "full": None,
                                             "long": None}


def _actor_run(actor: str, role: str, budget: Budget, tmp: Path,
               acc: dict[str, Any]) -> dict[str, Any]:
    """Every pair of one actor: variants, stages and feature shifts; pooled figures into acc."""
    from espace_live.bench.stages import stage_ratios
    from espace_live.model import load_model
    from espace_live.synth.actors import get_actor

    quick = budget == "quick"
    if quick:
        model, oracle = load_model(None), None
    else:
        model = load_model(trained_on(TRAIN_PASSAGE, STYLES, actor=actor).folder)
        oracle = load_model(trained_on(TRAIN_PASSAGE, STYLES, actor=actor, oracle=True).folder)
    styles = [s for s in STYLES if s in model.styles][: PAIR_STYLES[budget]]
    frames = FRAMES[budget]
    moves_head = get_actor(actor).posture > 0
    pairs: dict[str, dict[str, float]] = {}
    lip_corr: dict[str, list[float]] = {m: [] for m in MEASURED}
    stages: list[dict[str, float]] = []
    shifts: list[dict[str, dict[str, float]]] = []
    for passage in PASSAGES[budget]:
        for k, source in enumerate(styles):
            others = [s for s in styles if s != source]
            clips = _clip(tmp / f"{actor}_{passage}_{source}.mp4", passage=passage,
                          style=source, seed=900 + k, others=others, frames=frames, actor=actor)
            inputs = clips[source]["frames"]
            lm_src = clips[source]["side"]["landmarks"]
            in_det = _detect(inputs, lm_src)
            acc["tracking"]["landmarker"].append(quality.landmark_error(in_det, lm_src))
            for target in others:
                truth = clips[target]
                lm_t, side_t = truth["side"]["landmarks"], truth["side"]
                masks = [quality.face_mask(f.shape, a, b)
                         for f, a, b in zip(inputs, lm_src, lm_t, strict=True)]
                truth_det = _detect(truth["frames"], lm_t)
                row: dict[str, float] = {}
                dets = {"input": in_det, "truth": truth_det}
                outs_of: dict[str, list[np.ndarray]] = {}
                for variant in VARIANTS:
                    opts: dict[str, Any] = {"style": target, "source_style": source}
                    if variant == "auto":
                        opts["source_style"] = "auto"
                    elif variant == "constant":
                        opts["baseline"] = "constant"
                    elif variant == "absolute":
                        opts["absolute"] = True
                    run = restyle_frames(model, inputs, **opts)
                    outs = outs_of[variant] = run["outputs"]
                    row[variant] = quality.residual_ratio(outs, inputs, truth["frames"], masks)
                    if variant in ("given", "auto"):
                        dets[variant] = _detect(outs, lm_t)
                    if variant == "auto":
                        want = model.styles.index(source)
                        decisions = run["restyler"]._estimator.decisions
                        acc["auto_hits"] += sum(d == want for d in decisions)
                        acc["auto_total"] += len(decisions)
                    if variant == "given":
                        acc["filter_s"] += run["push_s"]
                        acc["tracking_s"] += run["tracking_s"]
                        acc["restart_s"] += run["restart_s"]
                        key = "background_posture" if moves_head else "background"
                        acc[key] = max(acc[key], quality.background_change(outs, inputs, masks))
                        if target == others[0]:
                            acc["tracking"]["eigen"].append(
                                quality.subset_error(run["points"], lm_src))
                shifts.append(quality.feature_shift(in_det, truth_det, dets["given"]))
                if not quick:
                    stages.append(stage_ratios(
                        model, oracle, inputs, truth["frames"], lm_src, lm_t, masks,
                        source=source, target=target, given_outputs=outs_of["given"],
                        constant_outputs=outs_of["constant"]))
                for m, det in dets.items():
                    sync = quality.mouth_sync(det, lm_t, side_t)
                    lip_corr[m].append(sync["corr"])
                    acc["sync"][m].append({
                        "corr": sync["corr"], "pbm": sync["pbm"],
                        "landmark_error": quality.landmark_error(det, lm_t),
                        "jitter": quality.jitter_ratio(det, truth_det, side_t["camera"]),
                    })
                pairs[f"{actor}, {passage}: {source} → {target}"] = row
    mean = {v: _mean(list(pairs.values()), v) for v in VARIANTS}
    stage_mean = {n: _mean(stages, n) for n in (stages[0] if stages else {})}
    oracle_mean = stage_mean.get("oracle", float("nan"))
    return {
        "role": role,
        "model_capacity": model.manifest.get("training", {}).get("capacity", {}),
        "restyle_gains": model.manifest.get("restyle", {}),
        "pairs": pairs,
        "mean": mean,
        "oracle": oracle_mean,
        "given_over_oracle": mean["given"] / oracle_mean if oracle_mean > 0 else float("nan"),
        "beats_constant_by": 1 - mean["given"] / mean["constant"],
        "stages": stage_mean,
        "inner_lip_corr": {m: float(np.mean(v)) for m, v in lip_corr.items()},
        "features": {f: {k: float(np.nanmean([s[f][k] for s in shifts]))
                         for k in ("truth", "output", "share")} for f in FEATURES},
    }


@register("restyle", summary="restyle quality per synthetic actor against the --as truth, the "
          "baselines and the oracle; stage table; tracking, filter time", render=_render,
          plots=_plots)
def bench_restyle(budget: Budget) -> dict[str, Any]:
    from espace_live.synth.actors import ACTORS as ALL_ACTORS

    names = ACTORS[budget] or tuple(ALL_ACTORS)
    acc: dict[str, Any] = {
        "sync": {m: [] for m in MEASURED}, "tracking": {"eigen": [], "landmarker": []},
        "background": 0, "background_posture": 0, "auto_hits": 0, "auto_total": 0,
        "filter_s": [], "tracking_s": [], "restart_s": [],
    }
    actors: dict[str, dict[str, Any]] = {}
    with scratch_dir() as name:
        tmp = Path(name)
        for actor in names:
            actors[actor] = _actor_run(actor, ALL_ACTORS[actor].role, budget, tmp, acc)
        from espace_live.model import load_model

        model = (load_model(None) if budget == "quick"
                 else load_model(trained_on(TRAIN_PASSAGE, STYLES, actor=names[0]).folder))
        styles = [s for s in STYLES if s in model.styles]
        reacquire_n, restarts = reacquire(model, tmp, source=styles[1], target=styles[0])
        acc["restart_s"] += restarts
    pairs = {p: r for a in actors.values() for p, r in a["pairs"].items()}
    mean = {v: _mean(list(pairs.values()), v) for v in VARIANTS}
    measured = {m: {k: _mean(rows, k) for k in ("corr", "pbm", "landmark_error", "jitter")}
                for m, rows in acc["sync"].items()}
    ft = np.asarray(acc["filter_s"]) * 1000
    tt = np.asarray(acc["tracking_s"] or [np.nan]) * 1000
    rs = acc["restart_s"]
    return {
        "model": ("models/default" if budget == "quick" else
                  f"trained here per actor on {TRAIN_PASSAGE} with the trainer's defaults"),
        "styles": list(STYLES),
        "passages": list(PASSAGES[budget]),
        "frames_per_clip": FRAMES[budget],
        "actors": actors,
        "pairs": pairs,
        "mean": mean,
        "beats_constant_by": 1 - mean["given"] / mean["constant"],
        "auto_accuracy": (acc["auto_hits"] / acc["auto_total"] if acc["auto_total"]
                          else float("nan")),
        "measured": measured,
        "mouth": {"corr": measured["given"]["corr"], "pbm": measured["given"]["pbm"],
                  "input_corr": measured["input"]["corr"], "input_pbm": measured["input"]["pbm"]},
        "jitter_ratio": measured["given"]["jitter"],
        "background_max_change": acc["background"],
        "background_max_change_posture": acc["background_posture"],
        "tracking": {"eigen_iod_pct": 100 * float(np.nanmean(acc["tracking"]["eigen"])),
                     "landmarker_iod_pct": 100 * float(np.nanmean(acc["tracking"]["landmarker"]))},
        "reacquire_frames": reacquire_n,
        "speed": {
            "filter_ms_p50": float(np.percentile(ft, 50)),
            "filter_ms_p99": float(np.percentile(ft, 99)),
            "tracking_ms_p50": float(np.percentile(tt, 50)),
            "tracking_ms_p99": float(np.percentile(tt, 99)),
            "restart_ms_max": float(max(rs) * 1000) if rs else float("nan"),
            "restarts": len(rs),
        },
    }
