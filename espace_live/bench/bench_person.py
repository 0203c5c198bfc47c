"""Benchmark ``person``: the person check (DESIGN §1) with the shipped ``models/default``.

- strangers: frames restyled (must be 0) of every recorded clip of real people in
  ``../shared/realclips`` beside the checkout, when that folder is there (test data: never
  shipped; the first 15 frames of each with ``--quick``, all of them otherwise), and of
  synthetic strangers (the cameraman of ``skimage.data.camera()`` put where the actor's face
  was, and, but for ``--quick``, the synthetic ``stranger`` scenario);
- the own person (the synthetic actor, ``piper`` at 640×480): share of visible frames restyled,
  plain and under ±40 % exposure and a warmer and a cooler light (``--quick``: plain and −40 %),
  and but for ``--quick`` with the head rolled and turned by 30° (:func:`rolled`,
  :func:`turned`), in the ``small`` scenario and compressed at CRF 35;
- cost: the check's own time per frame (p50, p99 over every frame of the own-person runs; while
  tracking it runs in the periodic look beside the filter's thread, ``espace_live.recheck``;
  the background rechecks run in a worker thread of their own and are not in it), one
  embedding (p50, p99), and the filter's time per frame (``Restyler.push``) with the check and
  with it switched off, the runs interleaved (p50, p99).
"""

from __future__ import annotations

import itertools
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from espace_live.bench.registry import Budget, register

REPEATS = {"quick": 1, "full": 3, "long": 3}
REAL_FRAMES = {"quick": 15, "full": None, "long": None}
REALCLIPS = Path(__file__).resolve().parents[2].parent / "shared" / "realclips"


def _decode(path: Path, limit: int | None) -> list[np.ndarray]:
    from espace_live.synth.measure import decode_frames

    return list(itertools.islice(decode_frames(path), limit))


def _run(model: Any, frames: list[np.ndarray], *, check: bool = True) -> dict[str, Any]:
    from espace_live.media.frames import Frame
    from espace_live.restyle import Restyler

    said: list[str] = []
    r = Restyler(model, style="neutral", source_style="happy", warn=said.append)
    if not check:
        r._person = None  # the residual check alone, as a folder without a template
    r.prepare()
    fr = [Frame(im, i, None, i) for i, im in enumerate(frames)]
    out: list[Any] = []
    push = []
    for f in fr:
        t0 = time.perf_counter()
        out += r.push(f)
        push.append(time.perf_counter() - t0)
    out += r.flush()
    changed = np.array([o is not f for o, f in zip(out, fr, strict=True)])
    check_s = list(r._person.frame_s) if r._person is not None else []
    embeddings = r._person.embeddings if r._person is not None else 0
    if r._person is not None:
        r._person.close()
    return {"changed": changed, "push_s": push, "check_s": check_s, "messages": said,
            "embeddings": embeddings}


def _placed(stranger: np.ndarray, onto: np.ndarray) -> np.ndarray:
    import cv2

    from espace_live.face.identity import alignment, five_points
    from espace_live.face.landmarker import FaceLandmarker

    lm = FaceLandmarker(tracking=False)
    a = np.vstack([alignment(five_points(lm.process(stranger)[0].landmarks)), [0, 0, 1]])
    b = np.vstack([alignment(five_points(lm.process(onto)[0].landmarks)), [0, 0, 1]])
    h, w = onto.shape[:2]
    return cv2.warpAffine(stranger, (np.linalg.inv(b) @ a)[:2], (w, h),
                          borderMode=cv2.BORDER_REPLICATE)


def rolled(frames: list[np.ndarray], deg: float) -> list[np.ndarray]:
    """The frames rotated about their centre by up to ``deg`` (a sine over the clip): with the
    synthetic camera's own roll of up to 8°, 22° more rolls the head by 30°."""
    import cv2

    out = []
    for i, im in enumerate(frames):
        h, w = im.shape[:2]
        m = cv2.getRotationMatrix2D((w / 2, h / 2), deg * np.sin(2 * np.pi * i / len(frames)), 1)
        out.append(cv2.warpAffine(im, m, (w, h), borderMode=cv2.BORDER_REPLICATE))
    return out


def turned(frames: list[np.ndarray], deg: float) -> list[np.ndarray]:
    """A head turned by ``deg`` as the photo-based actor can show it: the frame narrowed by
    cos(deg) about its centre line."""
    import cv2

    k = float(np.cos(np.deg2rad(deg)))
    out = []
    for im in frames:
        h, w = im.shape[:2]
        m = np.array([[k, 0, (1 - k) * w / 2], [0, 1, 0]], np.float32)
        out.append(cv2.warpAffine(im, m, (w, h),
                                  borderMode=cv2.BORDER_REPLICATE))
    return out


def _ms(values: list[float]) -> dict[str, float]:
    v = np.asarray(values, np.float64) * 1e3
    return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99))}


def _render(r: dict[str, Any]) -> str:
    real = r["real_strangers"]
    lines = [
        f"`{r['model']}`, accept {r['threshold_accept']:.3f}, keep {r['threshold_keep']:.3f} "
        "(cosine similarity with the person's template). Load average (1 min) at the start: "
        f"{r.get('load_average', float('nan')):.2f} on 2 cores.",
        "",
        "| measure | value | target |",
        "|---|---|---|",
        f"| real strangers: frames restyled ({real['clips']} clips, {real['frames']} frames; "
        f"{real['folder']}) | {real['restyled']} | 0 |",
        f"| real strangers: runs with the message exactly once | "
        f"{real['runs_with_one_message']} of {real['clips']} | all |",
    ]
    for key, row in r["synthetic_strangers"].items():
        lines.append(f"| synthetic stranger {key}: frames restyled ({row['frames']} frames) | "
                     f"{row['restyled']} | 0 |")
    for key, share in r["own_person_kept"].items():
        lines.append(f"| own person kept, {key} ({r['own_frames']} frames) | "
                     f"{100 * share:.1f} % | ≥ 99 % |")
    c, w, o, e = (r["check_ms"], r["filter_ms_with_check"], r["filter_ms_without_check"],
                  r["embedding_ms"])
    lines += [
        f"| the check's own time per frame (while tracking, in the periodic look beside the "
        f"filter's thread), p50 / p99 / mean | {c['p50']:.2f} / "
        f"{c['p99']:.2f} / {r['check_ms_mean']:.2f} ms | |",
        f"| embeddings per frame | {r['embeddings_per_frame']:.4f} | |",
        f"| one embedding, p50 / p99 | {e['p50']:.1f} / {e['p99']:.1f} ms | |",
        f"| filter per frame with the check, p50 / p99 | {w['p50']:.2f} / {w['p99']:.2f} ms | "
        "≤ 6 / ≤ 12 ms |",
        f"| filter per frame without it, p50 / p99 | {o['p50']:.2f} / {o['p99']:.2f} ms | |",
        f"| the check's effect on the filter p50 | {r['filter_p50_added_ms']:+.2f} ms | "
        "≤ +0.5 ms |",
    ]
    return "\n".join(lines)


@register("person", summary="person check: strangers restyled (real and synthetic), own person "
          "kept, the check's cost per frame at 640×480", render=_render)
def bench_person(budget: Budget) -> dict[str, Any]:
    from skimage import data as skdata

    from espace_live.bench.timing import scratch_dir
    from espace_live.face.identity import FaceEmbedder
    from espace_live.face.landmarker import FaceLandmarker
    from espace_live.model import load_model
    from espace_live.synth.clip import render_clip
    from espace_live.synth.measure import decode_frames

    model = load_model(None)
    result: dict[str, Any] = {"model": "models/default",
                              "threshold_accept": model.manifest["identity"]["accept"],
                              "threshold_keep": model.manifest["identity"]["keep"],
                              "load_average": os.getloadavg()[0]}
    with scratch_dir() as name:
        tmp = Path(name)
        own_path = tmp / "own.mp4"
        render_clip(own_path, style="happy", passage="piper", seed=21)
        own = list(decode_frames(own_path))
        visible = np.load(own_path.with_suffix(".npz"))["visible"]
        synthetic = {}
        if budget != "quick":
            stranger_path = tmp / "stranger.mp4"
            render_clip(stranger_path, style="happy", passage="piper", seed=22,
                        scenario="stranger")
            synthetic["stranger-scenario"] = list(decode_frames(stranger_path))
    cam = np.repeat(skdata.camera()[..., None], 3, axis=2)
    synthetic["cameraman-in-place"] = [_placed(cam, own[0])] * 90

    # Strangers.
    real: dict[str, dict[str, int]] = {}
    if REALCLIPS.is_dir():
        for path in sorted(REALCLIPS.glob("*.mp4")) + sorted(REALCLIPS.glob("*/*.mp4")):
            run = _run(model, _decode(path, REAL_FRAMES[budget]))
            real[str(path.relative_to(REALCLIPS))] = {
                "frames": len(run["changed"]), "restyled": int(run["changed"].sum()),
                "messages": len(run["messages"])}
    synth_rows = {}
    for key, frames in synthetic.items():
        run = _run(model, frames)
        synth_rows[key] = {"frames": len(frames), "restyled": int(run["changed"].sum()),
                           "messages": len(run["messages"])}
    result["real_strangers"] = {
        "clips": len(real), "frames": sum(r["frames"] for r in real.values()),
        "restyled": sum(r["restyled"] for r in real.values()),
        "runs_with_one_message": sum(r["messages"] == 1 for r in real.values()),
        "per_clip": real, "folder": "../shared/realclips" if real else "absent"}
    result["synthetic_strangers"] = synth_rows

    # The own person, and the cost.
    alter = {"plain": (1.0, 1.0, 1.0), "exposure-40": (0.6, 0.6, 0.6),
             "exposure+40": (1.4, 1.4, 1.4), "warm": (1.15, 1.0, 0.8), "cool": (0.8, 1.0, 1.2)}
    if budget == "quick":
        alter = {k: alter[k] for k in ("plain", "exposure-40")}
    kept: dict[str, float] = {}
    check_s: list[float] = []
    with_s: list[float] = []
    without_s: list[float] = []
    embeddings = 0
    for key, gain in alter.items():
        frames = own if key == "plain" else [
            np.clip(f * np.asarray(gain, np.float32), 0, 255).astype(np.uint8) for f in own]
        for _ in range(REPEATS[budget]):
            run = _run(model, frames)
            off = _run(model, frames, check=False)
            with_s += run["push_s"]
            without_s += off["push_s"]
            check_s += run["check_s"]
            embeddings += run["embeddings"]
        kept[key] = float((run["changed"] & visible).sum() / visible.sum())
    if budget != "quick":
        # Once each, outside the timing: a rolled and a turned head, small and compressed.
        hard = {"rolled-30": (rolled(own, 22.0), visible),
                "turned-30": (turned(own, 30.0), visible)}
        with scratch_dir() as name:
            for key, options in (("small", {"scenario": "small"}), ("crf35", {"crf": 35})):
                path = Path(name) / f"{key}.mp4"
                render_clip(path, style="happy", passage="piper", seed=21, **options)
                seen = np.load(path.with_suffix(".npz"))["visible"]
                hard[key] = (list(decode_frames(path)), seen)
        for key, (frames, seen) in hard.items():
            changed = _run(model, frames)["changed"]
            kept[key] = float((changed & seen).sum() / seen.sum())
    result["own_person_kept"] = kept
    result["own_frames"] = len(own)
    result["check_ms"] = _ms(check_s)
    result["check_ms_mean"] = float(np.mean(check_s) * 1e3)
    result["embeddings_per_frame"] = embeddings / max(len(check_s), 1)
    result["filter_ms_with_check"] = _ms(with_s)
    result["filter_ms_without_check"] = _ms(without_s)
    result["filter_p50_added_ms"] = (result["filter_ms_with_check"]["p50"]
                                     - result["filter_ms_without_check"]["p50"])
    emb = FaceEmbedder()
    face = FaceLandmarker(tracking=False).process(own[0])[0]
    times = []
    for i in range(40):
        t0 = time.perf_counter()
        emb.embed(own[0], face.landmarks)
        if i >= 5:
            times.append(time.perf_counter() - t0)
    result["embedding_ms"] = _ms(times)
    return result
