"""Benchmark ``transfer``: a new person from one neutral take, the styles carried from donors
(DESIGN §1; ``espace-live train --take neutral=… --styles-from …``).

Synthetic: for every actor in turn, a model from its neutral take of ``alice`` alone, with every
*other* actor's full model (on ``bench restyle``'s takes, trained as a donor is:
``train.DONOR_OPTIONS``) as donors, restyles the
held-out ``piper`` clips of ``bench restyle`` for every source → target pair. Beside it, the
same actor's full own-takes model and its oracle (DESIGN §3.5) on the same clips; the share of
the actor's own frames the neutral-only model restyles, and of every other actor's (the person
check). Real: W009 (``../shared/realclips/mead-W009``) from its neutral take alone with the
shipped donor bank (``models/donors``), measured as ``bench realface`` measures W009's own full
model: the real-face feature ratio per style, W009's other moods kept, every other real person
refused. ``--quick``: one actor from a short take with the shipped bank's astronaut, two
styles, 60 frames.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from espace_live.bench.registry import Budget, register
from espace_live.bench.timing import scratch_dir, trained_on

STYLES = ("neutral", "happy", "angry")
TRAIN_PASSAGE = "alice"
PASSAGE = "piper"
ACTORS: dict[str, tuple[str, ...] | None] = {"quick": ("hopper",), "full": None,
                                             "long": None}
FRAMES = {"quick": 60, "full": 150, "long": None}
#: ``--quick`` trains on this short text (a smoke run, not a figure to quote).
QUICK_TEXT = "The north wind and the sun were arguing which was the stronger."


def _restyled(model: Any, frames: list[np.ndarray], **options: Any) -> tuple[list[np.ndarray],
                                                                             int]:
    from espace_live.bench.bench_restyle import restyle_frames

    run = restyle_frames(model, frames, **options)
    outs = run["outputs"]
    return outs, sum(o is not f for o, f in zip(outs, frames, strict=True))


def _actor(actor: str, names: tuple[str, ...], budget: Budget, tmp: Path) -> dict[str, Any]:
    from espace_live.bench import quality
    from espace_live.bench.bench_restyle import _clip
    from espace_live.bench.stages import run_restyler
    from espace_live.face import mesh
    from espace_live.learn.donors import donor_from_model, load_donors
    from espace_live.model import load_model
    from espace_live.resources import model_path
    from espace_live.synth.clip import render_clip
    from espace_live.train import Take, train_from_neutral

    quick = budget == "quick"
    if quick:
        donors = [d for d in load_donors(model_path("donors")) if d.name == "astronaut"]
        take = tmp / f"{actor}_neutral.mp4"
        render_clip(take, style="neutral", text=QUICK_TEXT, seed=100, actor=actor)
        own = oracle = None
    else:
        donors = [donor_from_model(load_model(trained_on(TRAIN_PASSAGE, STYLES, actor=o,
                                                         donor=True).folder), name=o)
                  for o in names if o != actor]
        base = trained_on(TRAIN_PASSAGE, STYLES, actor=actor)
        take = base.takes[STYLES.index("neutral")]
        own = load_model(base.folder)
        oracle = load_model(trained_on(TRAIN_PASSAGE, STYLES, actor=actor, oracle=True).folder)
    folder = tmp / f"{actor}_from_neutral"
    t0 = time.perf_counter()
    result = train_from_neutral(Take("neutral", take), donors, folder)
    train_s = time.perf_counter() - t0
    model = load_model(folder)
    styles = STYLES[:2] if quick else STYLES
    pairs: dict[str, dict[str, float]] = {}
    kept = total = 0
    clips_of: dict[str, list[np.ndarray]] = {}
    for k, source in enumerate(styles):
        others = [s for s in styles if s != source]
        clips = _clip(tmp / f"{actor}_{PASSAGE}_{source}.mp4", passage=PASSAGE, style=source,
                      seed=900 + k, others=others, frames=FRAMES[budget], actor=actor)
        inputs = clips[source]["frames"]
        clips_of[source] = inputs
        lm_src = clips[source]["side"]["landmarks"]
        for target in others:
            truth = clips[target]
            masks = [quality.face_mask(f.shape, a, b) for f, a, b in
                     zip(inputs, lm_src, truth["side"]["landmarks"], strict=True)]

            def ratio(outs: list[np.ndarray], truth: dict[str, Any] = truth,
                      masks: list[np.ndarray] = masks, inputs: list[np.ndarray] = inputs
                      ) -> float:
                return quality.residual_ratio(outs, inputs, truth["frames"], masks)

            outs, n = _restyled(model, inputs, style=target, source_style=source)
            kept += n
            total += len(inputs)
            row = {"given": ratio(outs),
                   "auto": ratio(_restyled(model, inputs, style=target, source_style="auto")[0])}
            if own is not None and oracle is not None:
                row["own"] = ratio(_restyled(own, inputs, style=target, source_style=source)[0])
                row["oracle"] = ratio(run_restyler(oracle, inputs,
                                                   points=mesh.subset(lm_src).astype(np.float32),
                                                   style=target, source_style=source)[0])
            pairs[f"{source} → {target}"] = row
    mean = {v: float(np.mean([r[v] for r in pairs.values()])) for v in next(iter(pairs.values()))}
    return {"donors": [d.name for d in donors], "train_s": train_s,
            "take_frames": int(result["training"]["takes"]["neutral"]["frames"]),
            "pairs": pairs, "mean": mean, "own_kept": kept / max(total, 1),
            "model": model, "neutral_clip": clips_of["neutral"]}


def _real(budget: Budget, tmp: Path) -> dict[str, Any]:
    from espace_live.bench import quality
    from espace_live.bench.bench_person import _decode
    from espace_live.bench.bench_realface import (
        TAKES,
        TRAINED,
        UNSEEN,
        W009,
        _restyle,
        accepted_in,
        stranger_clips,
    )
    from espace_live.model import load_model
    from espace_live.resources import model_path
    from espace_live.synth.measure import detect_landmarks
    from espace_live.train import Take, train_from_neutral

    if not W009.is_dir():
        return {"folder": "absent"}
    level = "quick" if budget == "quick" else "full"
    t0 = time.perf_counter()
    train_from_neutral(Take("neutral", W009 / TAKES["neutral"]), [model_path("donors")],
                       tmp / "w009")
    train_s = time.perf_counter() - t0
    model = load_model(tmp / "w009")
    source = _decode(W009 / TAKES["neutral"], None)
    lm_in = detect_landmarks(iter(source))
    per_style = {}
    for target in TRAINED[level][1:]:
        out, restyled = _restyle(model, source, target)
        lm_out = detect_landmarks(iter(out))
        lm_real = detect_landmarks(iter(_decode(W009 / TAKES[target], None)))
        per_style[target] = {"ratio": quality.feature_ratio(lm_in, lm_out, lm_real),
                             "restyled_frames": restyled, "frames": len(out)}
    moods = accepted_in(model, {s: W009 / TAKES[s] for s in (*TRAINED[level][1:],
                                                             *UNSEEN[level])}, level)
    strangers = accepted_in(model, stranger_clips(level), level)
    return {"folder": "../shared/realclips/mead-W009", "train_s": train_s,
            "per_style": per_style,
            "mean_ratio": float(np.mean([v["ratio"] for v in per_style.values()])),
            "moods": moods, "strangers": strangers}


def _render(r: dict[str, Any]) -> str:
    from espace_live.bench.bench_realface import _share

    lines = ["Models from each actor's neutral take of `alice` alone, the other actors' full "
             "models as donors; held-out `piper` clips, the first "
             f"{r['frames_per_clip']} frames, every source → target pair (residual ratio, "
             "DESIGN §3.5; lower is better). Beside it the actor's own full model (three takes) "
             "and its oracle on the same clips.", "",
             "| actor | from the neutral take, `--from` given | `auto` | own full model | "
             "oracle | neutral / own | training s (take frames) | own frames restyled | "
             "other actors' frames restyled |", "|---|---|---|---|---|---|---|---|---|"]
    for name, a in r["actors"].items():
        m = a["mean"]
        own = m.get("own", float("nan"))
        lines.append(
            f"| {name} | {m['given']:.3f} | {m['auto']:.3f} | {own:.3f} | "
            f"{m.get('oracle', float('nan')):.3f} | {m['given'] / own:.2f} | "
            f"{a['train_s']:.1f} ({a['take_frames']}) | {100 * a['own_kept']:.1f} % | "
            f"{a['strangers_restyled']} of {a['strangers_frames']} |")
    lines += ["", "Per pair (from the neutral take / own full model):", "",
              "| actor | " + " | ".join(next(iter(r["actors"].values()))["pairs"]) + " |",
              "|---|" + "---|" * len(next(iter(r["actors"].values()))["pairs"])]
    for name, a in r["actors"].items():
        lines.append(f"| {name} | " + " | ".join(
            f"{p['given']:.3f} / {p.get('own', float('nan')):.3f}" for p in a["pairs"].values())
            + " |")
    real = r["real"]
    if real.get("folder") == "absent":
        lines += ["", "W009: `../shared/realclips/mead-W009` is not beside the checkout."]
    else:
        kept, seen = _share(real["moods"])
        bad, frames = _share(real["strangers"])
        lines += ["", f"W009 from its neutral take alone with the shipped donor bank "
                  f"(trained in {real['train_s']:.1f} s): real-face feature ratio "
                  + ", ".join(f"{s} {v['ratio']:.2f}" for s, v in real["per_style"].items())
                  + f", **mean {real['mean_ratio']:.2f}**; W009's other takes restyled "
                  f"{kept} of {seen} frames; every other real person in `realclips`: {bad} of "
                  f"{frames} frames."]
    return "\n".join(lines)


@register("transfer", summary="a new person from one neutral take: styles carried from the "
          "other actors (synthetic) and from the donor bank (W009), against the own full model",
          render=_render)
def bench_transfer(budget: Budget) -> dict[str, Any]:
    from espace_live.synth.actors import ACTORS as ALL_ACTORS

    names = ACTORS[budget] or tuple(ALL_ACTORS)
    actors: dict[str, dict[str, Any]] = {}
    from espace_live.bench.bench_realface import _accepted

    with scratch_dir() as name:
        tmp = Path(name)
        every = tuple(ALL_ACTORS)
        for actor in names:
            actors[actor] = _actor(actor, every, budget, tmp)
        for actor, a in actors.items():  # the person check: every other actor is a stranger
            restyled = frames = 0
            for other, b in actors.items():
                if other != actor:
                    restyled += _accepted(a["model"], b["neutral_clip"])
                    frames += len(b["neutral_clip"])
            a["strangers_restyled"], a["strangers_frames"] = restyled, frames
        for a in actors.values():
            del a["model"], a["neutral_clip"]
        real = _real(budget, tmp)
    return {"frames_per_clip": FRAMES[budget], "actors": actors, "real": real,
            "mean": float(np.mean([a["mean"]["given"] for a in actors.values()]))}
