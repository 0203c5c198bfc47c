"""Where the live restyle's error is: the residual ratio of each piece of the chain.

For a few source → target pairs on held-out passages of the synthetic actor (the model was
trained on ``alice``), against the ``--as`` truth, with DESIGN §3.5's residual ratio (decoded RGB
frames, face-mask pixels; 1 = unchanged, 0 = the truth), this reports:

``warp truth points``
    the input warped by the synthesis (``Synthesizer.render``) from its ground-truth points
    to the truth's ground-truth points: the floor of a shape-only restyle;
``+ truth texture``
    the same plus the truth's texture difference (sampled at both ground-truth meshes);
``warp pose-normalised``
    the truth's shape difference taken in the reference frame and mapped back by the input's
    pose (what y can express before the shape basis truncates it);
``ideal Δy shape`` / ``ideal Δy shape+tex`` / ``ideal Δy shape+tex ×0.5``
    Δy = y(truth) − y(input) through the real ``Restyler`` (its ``delta_hook`` seam), points
    injected from the ground truth (``push(points=…)``), texture strength 1 (or 0.5);
``ideal Δy, tracked``
    Δy = y(truth) − y(input) both by the Restyler's own tracking (the codes the model is
    trained on: its training takes are landmarked the same way), through the Restyler
    tracking the input;
``model GT points`` / ``model tracked`` / ``model auto``
    the model's Δy (``--from`` given, or ``auto``) with ground-truth points or the tracking;
``constant GT points`` / ``constant tracked``
    the constant-offset baseline (DESIGN §3.5);

and, in y space, the error of the model's and the baseline's Δy against the ideal Δy
(Σ‖Δy − Δy_ideal‖² / Σ‖Δy_ideal‖², shape and texture blocks; 1 = the untouched face), and the
tracking error (DESIGN §3.5: points against the input's ground truth, mesh subset, in IOD) of
the generic landmarker and of the eigen-tracker (``Restyler(tracking="eigen")``) on the same
frames, split into its bias (RMS over points of each point's mean error, after the frame's pose
is taken out) and the rest (the frame-to-frame part). The model's tracked Δy is compared with
the tracked ideal, the ground-truth one with the ground-truth ideal.

Run from a checkout (the synth extra installed)::

    python tools/diagnose_restyle.py                       # piper: neutral→happy, angry→neutral
    python tools/diagnose_restyle.py --pairs neutral:happy happy:angry --passages piper walrus
    python tools/diagnose_restyle.py --model DIR --cache /tmp/diag --json out.json
    python tools/diagnose_restyle.py --tracking eigen      # the tracked variants' tracking

``--cache DIR`` keeps the rendered clips between runs (they are deterministic per seed, the
seeds are ``bench restyle``'s). ``--quick`` skips the slower variants (auto, tracked ideal,
texture-strength sweep).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from espace_live.bench import stages  # noqa: E402
from espace_live.bench.bench_restyle import STYLES  # noqa: E402
from espace_live.bench.quality import face_mask, residual_ratio  # noqa: E402
from espace_live.face import mesh  # noqa: E402
from espace_live.model import Model, load_model  # noqa: E402

Hook = Callable[[int, np.ndarray, np.ndarray], np.ndarray]


def clip_pair(cache: Path, passage: str, source: str, target: str) -> dict[str, Any]:
    """The source clip and its ``--as target`` truth (rendered once into ``cache``)."""
    from espace_live.synth.clip import render_clip
    from espace_live.synth.measure import decode_frames

    path = cache / f"{passage}_{source}.mp4"
    tpath = path.with_name(f"{path.stem}.as_{target}.mp4")
    if not tpath.exists():
        others = [s for s in STYLES if s != source]
        render_clip(path, style=source, passage=passage, seed=900 + STYLES.index(source),
                    as_styles=others)
    return {
        "inputs": list(decode_frames(path)),
        "truths": list(decode_frames(tpath)),
        "lm_in": np.load(path.with_suffix(".npz"))["landmarks"].astype(np.float32),
        "lm_t": np.load(tpath.with_suffix(".npz"))["landmarks"].astype(np.float32),
    }


#: The Restyler's tracking for the "tracked" variants (``--tracking``).
TRACKING = {"tracking": "eigen"}


def run_restyler(model: Model, frames: list[np.ndarray], *, points: np.ndarray | None = None,
                 hook: Hook | None = None, **options: Any) -> tuple[list[np.ndarray], list]:
    """:func:`espace_live.bench.stages.run_restyler` with this tool's ``--tracking``."""
    return stages.run_restyler(model, frames, points=points, hook=hook,
                               **{**TRACKING, **options})


recorder = stages.recorder
codes = stages.codes


def warp_direct(model: Model, d: dict[str, Any], *, texture: bool,
                pose_normalised: bool) -> list[np.ndarray]:
    """The input warped by the real synthesis to the truth's ground-truth shape."""
    return stages.warp_direct(model, d["inputs"], d["truths"], d["lm_in"], d["lm_t"],
                              texture=texture, pose_normalised=pose_normalised)


def y_error(recorded: dict[int, np.ndarray], ideal: Callable[[int, np.ndarray], np.ndarray],
            ys: dict[int, np.ndarray], ks: int) -> dict[str, float]:
    """Σ‖Δy − Δy_ideal‖² / Σ‖Δy_ideal‖² over the recorded frames, shape and texture blocks."""
    num = np.zeros(2)
    den = np.zeros(2)
    for i, dy in recorded.items():
        want = ideal(i, ys[i])
        for b, sl in enumerate((slice(0, ks), slice(ks, None))):
            num[b] += float(np.sum((dy[sl] - want[sl]) ** 2))
            den[b] += float(np.sum(want[sl] ** 2))
    r = num / np.maximum(den, 1e-12)
    return {"shape": float(r[0]), "texture": float(r[1])}


def tracking_error(fits: list, lm: np.ndarray) -> dict[str, float]:
    """Points of the fits against the ground truth, mesh subset, in IOD (frames with a fit)."""
    errs = []
    vecs = []
    for fit, truth in zip(fits, lm, strict=True):
        if fit is None:
            continue
        d = (fit.points - mesh.subset(truth)) / mesh.iod(truth)
        errs.append(np.linalg.norm(d, axis=-1))
        # The error in the face's own axes (its pose's rotation taken out), so that a point's
        # constant bias is constant over frames.
        rot = fit.pose[:, :2] / np.sqrt(abs(np.linalg.det(fit.pose[:, :2])))
        vecs.append(d @ rot)
    if not errs:
        return {"mean": float("nan"), "median": float("nan"), "frames": 0}
    e = np.concatenate(errs)
    v = np.stack(vecs)
    bias = v.mean(axis=0)
    return {"mean": float(e.mean()), "median": float(np.median(e)), "frames": len(errs),
            "bias_rms": float(np.sqrt((bias ** 2).sum(-1).mean())),
            "rest_rms": float(np.sqrt(((v - bias) ** 2).sum(-1).mean()))}


def diagnose_pair(model: Model, d: dict[str, Any], source: str, target: str, *,
                  quick: bool) -> dict[str, Any]:
    inputs, truths = d["inputs"], d["truths"]
    masks = [face_mask(f.shape, a, b) for f, a, b in zip(inputs, d["lm_in"], d["lm_t"],
                                                          strict=True)]
    gt = mesh.subset(d["lm_in"])
    y_t = codes(model, truths, d["lm_t"])
    ks = model.appearance.Ks
    # The truth's codes by the Restyler's own tracking (recorded through its hook).
    y_tt: dict[int, np.ndarray] = {}
    run_restyler(model, truths, hook=recorder({}, y_tt), style=target, source_style=source)

    def ratio(outs: list[np.ndarray]) -> float:
        return residual_ratio(outs, inputs, truths, masks)

    def ideal(i: int, y: np.ndarray) -> np.ndarray:
        return y_t[i] - y

    def ideal_tracked(i: int, y: np.ndarray) -> np.ndarray:
        # A frame the truth's tracking missed: no change.
        return y_tt[i] - y if i in y_tt else np.zeros_like(y)

    def ideal_hook(shape_only: bool, tracked: bool = False) -> Hook:
        def hook(i: int, y: np.ndarray, _dy: np.ndarray) -> np.ndarray:
            dy = (ideal_tracked if tracked else ideal)(i, y)
            if shape_only:
                dy[ks:] = 0
            return dy
        return hook

    given: dict[str, Any] = {"style": target, "source_style": source}
    res: dict[str, float] = {}
    res["warp truth points"] = ratio(warp_direct(model, d, texture=False, pose_normalised=False))
    res["+ truth texture"] = ratio(warp_direct(model, d, texture=True, pose_normalised=False))
    res["warp pose-normalised"] = ratio(warp_direct(model, d, texture=False,
                                                    pose_normalised=True))
    res["ideal Δy shape"] = ratio(run_restyler(model, inputs, points=gt, hook=ideal_hook(True),
                                               texture_strength=1.0, **given)[0])
    res["ideal Δy shape+tex"] = ratio(run_restyler(model, inputs, points=gt,
                                                   hook=ideal_hook(False), texture_strength=1.0,
                                                   **given)[0])
    if not quick:
        res["ideal Δy shape+tex ×0.5"] = ratio(run_restyler(
            model, inputs, points=gt, hook=ideal_hook(False), texture_strength=0.5, **given)[0])
        res["ideal Δy, tracked"] = ratio(run_restyler(
            model, inputs, hook=ideal_hook(False, tracked=True), texture_strength=1.0,
            **given)[0])
        res["ideal Δy shape, tracked"] = ratio(run_restyler(
            model, inputs, hook=ideal_hook(True, tracked=True), texture_strength=1.0,
            **given)[0])
    yerr: dict[str, dict[str, float]] = {}
    for name, opts in (("model GT points", {"points": gt}), ("model tracked", {}),
                       ("constant GT points", {"points": gt, "baseline": "constant"}),
                       ("constant tracked", {"baseline": "constant"})):
        store: dict[int, np.ndarray] = {}
        ys: dict[int, np.ndarray] = {}
        outs, _ = run_restyler(model, inputs, hook=recorder(store, ys), **given, **opts)
        res[name] = ratio(outs)
        yerr[name] = y_error(store, ideal if "points" in opts else ideal_tracked, ys, ks)
    if not quick:
        res["model auto"] = ratio(run_restyler(model, inputs, style=target,
                                               source_style="auto")[0])
        for ts in (0.0, 1.0):
            res[f"model GT points, texture ×{ts:g}"] = ratio(run_restyler(
                model, inputs, points=gt, texture_strength=ts, **given)[0])
    return {"ratios": res, "y_error": yerr}


def diagnose(model: Model, pairs: list[tuple[str, str]], passages: list[str], cache: Path, *,
             quick: bool = False, say: Callable[[str], None] = print) -> dict[str, Any]:
    """Every piece for every pair and passage, plus tracking errors per source clip."""
    out: dict[str, Any] = {"pairs": {}, "tracking": {}}
    for passage in passages:
        for source, target in pairs:
            say(f"{passage}: {source} → {target} …")
            d = clip_pair(cache, passage, source, target)
            out["pairs"][f"{passage}: {source} → {target}"] = diagnose_pair(
                model, d, source, target, quick=quick)
            key = f"{passage}: {source}"
            if key not in out["tracking"]:
                trk: dict[str, Any] = {}
                for mode in ("landmarks", "eigen"):
                    _, fits = run_restyler(model, d["inputs"], style=target, source_style=source,
                                           tracking=mode)
                    trk[mode] = tracking_error(fits, d["lm_in"])
                trk["eigen / landmarks"] = trk["eigen"]["mean"] / trk["landmarks"]["mean"]
                out["tracking"][key] = trk
    names = list(next(iter(out["pairs"].values()))["ratios"])
    out["mean"] = {n: float(np.mean([p["ratios"][n] for p in out["pairs"].values()]))
                   for n in names}
    return out


def render(result: dict[str, Any]) -> str:
    pairs = result["pairs"]
    names = list(result["mean"])
    lines = ["| piece | " + " | ".join(pairs) + " | mean |",
             "|---|" + "---|" * (len(pairs) + 1)]
    for n in names:
        lines.append(f"| {n} | " + " | ".join(f"{p['ratios'][n]:.3f}" for p in pairs.values())
                     + f" | {result['mean'][n]:.3f} |")
    lines += ["", "y-space error of Δy against the ideal (1 = untouched), shape / texture:", "",
              "| Δy | " + " | ".join(pairs) + " |", "|---|" + "---|" * len(pairs)]
    for n in next(iter(pairs.values()))["y_error"]:
        cells = [f"{p['y_error'][n]['shape']:.3f} / {p['y_error'][n]['texture']:.3f}"
                 for p in pairs.values()]
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    lines += ["", "Tracking error (mesh subset, share of IOD, mean / median):", "",
              "| clip | landmarker | eigen-tracker | eigen / landmarker | bias / rest RMS "
              "(landmarker; eigen) |", "|---|---|---|---|---|"]
    for k, t in result["tracking"].items():
        lm, ei = t["landmarks"], t["eigen"]
        lines.append(f"| {k} | {lm['mean']:.4f} / {lm['median']:.4f} | "
                     f"{ei['mean']:.4f} / {ei['median']:.4f} | {t['eigen / landmarks']:.3f} | "
                     f"{lm['bias_rms']:.4f} / {lm['rest_rms']:.4f}; "
                     f"{ei['bias_rms']:.4f} / {ei['rest_rms']:.4f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="model folder (default models/default)")
    parser.add_argument("--pairs", nargs="+", default=["neutral:happy", "angry:neutral"],
                        help="SOURCE:TARGET pairs (styles of bench restyle)")
    parser.add_argument("--passages", nargs="+", default=["piper"])
    parser.add_argument("--cache", type=Path, default=None, help="keep rendered clips here")
    parser.add_argument("--quick", action="store_true", help="skip the slower variants")
    parser.add_argument("--tracking", choices=("landmarks", "eigen"), default="eigen",
                        help="the Restyler's tracking in the tracked variants")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    pairs = [tuple(p.split(":", 1)) for p in args.pairs]
    for p in pairs:
        if len(p) != 2 or any(s not in STYLES for s in p):
            raise SystemExit(f"pairs are SOURCE:TARGET of {', '.join(STYLES)}; got {':'.join(p)}")
    model = load_model(args.model)
    TRACKING["tracking"] = args.tracking

    def say(m: str) -> None:
        print(m, file=sys.stderr)

    with tempfile.TemporaryDirectory(prefix="espace-diagnose-") as tmp:
        cache = args.cache or Path(tmp)
        cache.mkdir(parents=True, exist_ok=True)
        result = diagnose(model, pairs, args.passages, cache, quick=args.quick, say=say)
    print(render(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
