"""Benchmark ``realface``: a real person's own model, trained on silent takes, against the
person's real recordings (DESIGN §3.5, "real-face feature ratio").

``../shared/realclips/mead-W009`` (beside the checkout; test data, never shipped) holds one
person reading one sentence in eight moods, without sound. The model is trained with
``espace-live train``'s defaults on the neutral, happy, angry, sad and surprised takes (so the
takes are aligned by the lips); the neutral take is restyled into each other style and the
product's landmarker measures input, output and the real recording of that style. Besides: the
inner lips' brightness (where a real smile shows teeth), whether the model accepts the same
person's takes in moods it never saw (contempt, disgusted, fear), and whether it leaves every
other real person in ``realclips`` alone. ``--quick``: neutral and happy, one unseen take and
two strangers, 15 frames each.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from espace_live.bench.bench_person import REALCLIPS, _decode
from espace_live.bench.registry import Budget, register
from espace_live.bench.timing import scratch_dir

W009 = REALCLIPS / "mead-W009"
TAKES = {"neutral": "W009_front_neutral_level1_001.mp4",
         **{s: f"W009_front_{s}_level3_001.mp4"
            for s in ("happy", "angry", "sad", "surprised", "contempt", "disgusted", "fear")}}
TRAINED = {"quick": ("neutral", "happy"), "full": ("neutral", "happy", "angry", "sad", "surprised")}
UNSEEN = {"quick": ("fear",), "full": ("contempt", "disgusted", "fear")}
#: Frames of each unseen take and stranger clip with ``--quick`` (None: all of them).
CHECK_FRAMES = {"quick": 15, "full": None}
#: A contact sheet is built per run and handed to the report (PNG bytes by run id).
_SHEETS: dict[str, bytes] = {}


def _restyle(model: Any, frames: list[np.ndarray], target: str) -> tuple[list[np.ndarray], int]:
    from espace_live.media.frames import Frame
    from espace_live.restyle import Restyler

    r = Restyler(model, style=target, source_style="neutral", warn=lambda _m: None)
    pushed = [Frame(img, i, None, i) for i, img in enumerate(frames)]
    out: list[Any] = []
    for f in pushed:
        out += r.push(f)
    out += r.flush()
    return [o.image for o in out], sum(o is not f for o, f in zip(out, pushed, strict=True))


def _accepted(model: Any, frames: list[np.ndarray]) -> int:
    """Frames the model restyles (a changed output) in a plain neutral → happy run."""
    from espace_live.bench.bench_person import _run

    return int(_run(model, frames)["changed"].sum())


def accepted_in(model: Any, clips: dict[str, Path], level: str) -> dict[str, dict[str, int]]:
    """Per clip, the frames the model restyles (``CHECK_FRAMES[level]`` of each) and how many
    were shown."""
    out = {}
    for name, path in clips.items():
        frames = _decode(path, CHECK_FRAMES[level])
        out[name] = {"restyled": _accepted(model, frames), "frames": len(frames)}
    return out


def stranger_clips(level: str) -> dict[str, Path]:
    """Every real person in ``realclips`` but W009 (two with ``--quick``), by relative path."""
    clips = sorted(p for p in REALCLIPS.rglob("*.mp4") if W009 not in p.parents)
    return {str(p.relative_to(REALCLIPS)): p for p in (clips[:2] if level == "quick" else clips)}


def _sheet(rows: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]) -> bytes:
    """Input, output, real recording side by side, a row per style; PNG bytes."""
    import cv2

    tiles = []
    for name, *images in rows:
        row = np.concatenate([cv2.resize(im, (192, 192)) for im in images], axis=1)
        band = np.full((22, row.shape[1], 3), 255, np.uint8)
        for k, label in enumerate(("input (neutral)", f"restyled: {name}", f"real: {name}")):
            cv2.putText(band, label, (6 + 192 * k, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                        (0, 0, 0), 1, cv2.LINE_AA)
        tiles.append(np.concatenate([band, row]))
    ok, png = cv2.imencode(".png", cv2.cvtColor(np.concatenate(tiles), cv2.COLOR_RGB2BGR))
    return bytes(png) if ok else b""


def _share(rows: dict[str, dict[str, int]]) -> tuple[int, int]:
    return sum(r["restyled"] for r in rows.values()), sum(r["frames"] for r in rows.values())


def _render(r: dict[str, Any]) -> str:
    if r.get("folder") == "absent":
        return "`../shared/realclips/mead-W009` is not beside this checkout: nothing measured."
    from espace_live.bench.quality import EXPRESSION_FEATURES

    lines = [
        f"MEAD actor W009 (`{r['folder']}`, 256×256, 25 fps, no sound): a model trained by "
        f"`espace-live train`'s defaults on the {', '.join(r['styles'])} takes (aligned by the "
        f"{r['alignment']}; {r['train_s']:.1f} s), the neutral take restyled into each other "
        "style (`--from neutral`) and measured with the product's landmarker against the real "
        "recording of that style. Feature ratio (DESIGN §3.5): 1 = no closer than the input, "
        "0 = the real recording's expression.",
        "",
        "| style | feature ratio | " + " | ".join(
            f"{n} (in → out, real)" for n in EXPRESSION_FEATURES) + " | inner-lip luma "
        "(in → out, real) |",
        "|---|---|" + "---|" * len(EXPRESSION_FEATURES) + "---|",
    ]
    for style, row in r["per_style"].items():
        f = row["features"]
        cells = [f"{f['input'][k]:.3f} → {f['output'][k]:.3f}, {f['real'][k]:.3f}"
                 for k in range(len(EXPRESSION_FEATURES))]
        lu = row["inner_lip_luma"]
        lines.append(f"| {style} | **{row['ratio']:.2f}** | " + " | ".join(cells) +
                     f" | {lu['input']:.0f} → {lu['output']:.0f}, {lu['real']:.0f} |")
    kept, seen = _share(r["unseen"])
    taken, shown = _share(r["strangers"])
    lines += [
        "",
        f"Mean feature ratio **{r['mean_ratio']:.2f}** (target ≤ 0.25 mean, ≤ 0.35 each).",
        "",
        f"W009's own takes in moods the model never saw ({', '.join(r['unseen'])}): "
        f"{kept} of {seen} frames restyled ({100 * kept / max(seen, 1):.0f} %; target ≥ 95 %). "
        f"Every other real person in `realclips` ({len(r['strangers'])} clips): {taken} of "
        f"{shown} frames restyled (target 0).",
        "",
        "![input, restyled and real per style](bench/realface_sheet.png)",
    ]
    return "\n".join(lines)


def _plots(r: dict[str, Any]) -> dict[str, bytes]:
    png = _SHEETS.get(r.get("sheet", ""))
    return {"realface_sheet.png": png} if png else {}


@register("realface", summary="a real person's own model from silent takes (MEAD W009): "
          "real-face feature ratio per style, teeth, unseen moods accepted, strangers refused",
          render=_render, plots=_plots)
def bench_realface(budget: Budget) -> dict[str, Any]:
    from espace_live.bench import quality
    from espace_live.model import load_model
    from espace_live.synth.measure import detect_landmarks
    from espace_live.train import Take, train

    if not W009.is_dir():
        return {"folder": "absent"}
    level = "quick" if budget == "quick" else "full"
    styles = TRAINED[level]
    with scratch_dir() as name:
        folder = Path(name) / "w009"
        result = train([Take(s, W009 / TAKES[s]) for s in styles], folder)
        model = load_model(folder)
        source = _decode(W009 / TAKES["neutral"], None)
        lm_in = detect_landmarks(iter(source))
        per_style: dict[str, Any] = {}
        rows = []
        for target in styles[1:]:
            out, restyled = _restyle(model, source, target)
            real = _decode(W009 / TAKES[target], None)
            lm_out, lm_real = detect_landmarks(iter(out)), detect_landmarks(iter(real))
            f_in, f_out, f_real = (np.nanmean(quality.expression_features(x), axis=0)
                                   for x in (lm_in, lm_out, lm_real))
            per_style[target] = {
                "ratio": quality.feature_ratio(lm_in, lm_out, lm_real),
                "features": {"input": f_in.tolist(), "output": f_out.tolist(),
                             "real": f_real.tolist()},
                "inner_lip_luma": {
                    "input": quality.inner_lip_luma(source, lm_in),
                    "output": quality.inner_lip_luma(out, lm_out),
                    "real": quality.inner_lip_luma(real, lm_real)},
                "restyled_frames": restyled, "frames": len(out)}
            mid = len(out) // 2
            rows.append((target, source[mid], out[mid], real[len(real) // 2]))
        unseen = accepted_in(model, {s: W009 / TAKES[s] for s in UNSEEN[level]}, level)
        strangers = accepted_in(model, stranger_clips(level), level)
    key = f"sheet-{id(per_style)}"
    _SHEETS[key] = _sheet(rows)
    ratios = [v["ratio"] for v in per_style.values()]
    return {
        "folder": "../shared/realclips/mead-W009",
        "styles": list(styles),
        "alignment": result["training"]["alignment"],
        "train_s": float(sum(result["timings"].values())),
        "per_style": per_style,
        "mean_ratio": float(np.mean(ratios)) if ratios else float("nan"),
        "unseen": unseen,
        "strangers": strangers,
        "sheet": key,
    }
