"""Benchmark ``synth``: the synthetic actor's speed and its acceptance figures (issue 4).

- render speed: frames per second of :func:`espace_live.synth.clip.frames_for` at 640×480
  (warp, mouth, texture, camera, noise; no encoding), median of ≥ 3 runs, and of the whole
  clip writer with libx264 CRF 18;
- ground truth against pixels: our landmarker (tracking mode) on the decoded frames of talk
  clips against the sidecar on the mesh subset, in % of IOD (median and p99 of point errors),
  and the detection rate;
- mouth sync: correlation of the detected inner-lip opening with the jaw parameter, and the
  share of p/b/m at which the detected lips close (< 3.5 % IOD);
- not a constant offset: for every style pair, takes of one passage matched at equal
  content time, camera removed: the share of Σ‖d_t‖² carried by the mean and the RMS of d_t
  (per point, % IOD); for independent takes (each speaking in its own style) and for ``--as``
  renderings of one take;
- tempo: the alignment error of a linear stretch between two styles' takes, in frames.

Budgets: quick uses the ``piper`` passage (≈ 4.5 s) and three styles, full ``alice`` and all
five, long ``alice`` and ``rabbit``.
"""

from __future__ import annotations

import itertools
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from espace_live.bench.registry import Budget, register

_STYLES = ("neutral", "happy", "angry", "sad", "surprised")


def _render(result: dict[str, Any]) -> str:
    lines = [
        f"Budget `{result['budget']}`, passages {', '.join(result['passages'])}; timings under "
        "load on a shared 2-core machine.",
        "",
        "| figure | value |",
        "|---|---|",
        f"| render fps at 640×480 (no encoding) | {result['render_fps']:.0f} |",
        f"| clip writer fps (render + libx264 CRF 18) | {result['writer_fps']:.0f} |",
    ]
    for s, a in result["agreement"].items():
        lines.append(
            f"| landmarks vs truth, {s}: median / p99 % IOD, detection | "
            f"{100 * a['median']:.2f} / {100 * a['p99']:.1f}, {100 * a['detection_rate']:.1f} % |"
        )
        lines.append(
            f"| mouth sync, {s}: jaw correlation, p/b/m closed | "
            f"{a['jaw_correlation']:.3f}, {100 * a['pbm_closure_rate']:.0f} % of {a['pbm_count']} |"
        )
    lines += ["", "Style differences at equal content time (camera removed):", ""]
    lines += [
        "| pair | takes: mean share | takes: RMS % IOD | --as: mean share | --as: RMS % IOD |"
    ]
    lines += ["|---|---|---|---|---|"]
    for key, v in result["offset"].items():
        lines.append(
            f"| {key} | {v['takes_share']:.2f} | {100 * v['takes_rms']:.1f} | "
            f"{v['as_share']:.2f} | {100 * v['as_rms']:.1f} |"
        )
    lines += ["", "| takes | linear-stretch error (frames) |", "|---|---|"]
    for key, v in result["stretch"].items():
        lines.append(f"| {key} | {v:.2f} |")
    return "\n".join(lines)


def _shapes(take: Any, style: str) -> np.ndarray:
    from espace_live.synth.clip import take_style_tracks
    from espace_live.synth.rig import load_rig

    rig = load_rig()
    c, _, _ = take_style_tracks(take, style)
    rest = np.einsum("tk,knd->tnd", c, rig.bases[:, :468]) + rig.rest[:468]
    cam = take.plan.camera
    return np.einsum("tij,tnj->tni", cam[:, :, :2], rest) + cam[:, None, :, 2]


@register(
    "synth",
    summary="synthetic actor: render fps and ground-truth acceptance figures",
    render=_render,
)
def bench_synth(budget: Budget) -> dict[str, Any]:
    """Render speed and the acceptance figures of the synthetic actor."""
    from espace_live.synth import measure as m
    from espace_live.synth.clip import frames_for, make_take, render_clip
    from espace_live.synth.rig import load_rig

    passages = {"quick": ["piper"], "full": ["alice"], "long": ["alice", "rabbit"]}[budget]
    styles = _STYLES[:3] if budget == "quick" else _STYLES
    rig = load_rig()
    # Speed: frames_for at 640×480.
    take = make_take(style="happy", passage="piper", seed=1)
    n = min(take.n_frames, 90)
    runs = []
    for _ in range(3 if budget == "quick" else 5):
        frames = frames_for(take, "happy")
        next(frames)  # set-up (style tracks, texture layers, noise bank) is not per frame
        t0 = time.perf_counter()
        for i, _f in enumerate(frames):
            if i + 2 >= n:
                break
        runs.append((n - 1) / (time.perf_counter() - t0))
    result: dict[str, Any] = {
        "budget": budget,
        "passages": passages,
        "render_fps": float(np.median(runs)),
        "agreement": {},
        "offset": {},
        "stretch": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "clip.mp4"
        t0 = time.perf_counter()
        written = render_clip(
            out, style=styles[1], passage=passages[0], seed=0, as_styles=styles[:1] + styles[2:]
        )
        main = make_take(style=styles[1], passage=passages[0], seed=0)
        result["writer_fps"] = len(written) * main.n_frames / (time.perf_counter() - t0)
        for path in written:
            z = dict(np.load(path.with_suffix(".npz"), allow_pickle=False))
            det = m.detect_landmarks(m.decode_frames(path), truth=z["landmarks"])
            agree = m.landmark_agreement(det, z["landmarks"], z["visible"])
            agree.pop("frame_error")
            agree.update(m.mouth_sync(det, z))
            result["agreement"][str(z["style"])] = agree
    for passage in passages:
        takes = {s: make_take(style=s, passage=passage, seed=0) for s in styles}
        shapes = {s: _shapes(takes[s], s) for s in styles}
        as_shapes = {s: _shapes(takes[styles[1]], s) for s in styles}
        for a, b in itertools.combinations(styles, 2):
            take_a, take_b = takes[a], takes[b]
            r1 = m.offset_share(
                shapes[a],
                take_a.plan.camera,
                take_a.content_time,
                shapes[b],
                take_b.plan.camera,
                take_b.content_time,
                iod=rig.iod,
            )
            t1 = takes[styles[1]]
            r2 = m.offset_share(
                as_shapes[a],
                t1.plan.camera,
                t1.content_time,
                as_shapes[b],
                t1.plan.camera,
                t1.content_time,
                iod=rig.iod,
            )
            result["offset"][f"{passage}: {a}–{b}"] = {
                "takes_share": r1["mean_energy_share"],
                "takes_rms": r1["rms_iod"],
                "as_share": r2["mean_energy_share"],
                "as_rms": r2["rms_iod"],
            }
            result["stretch"][f"{passage}: {a}→{b}"] = m.linear_stretch_error(
                take_a.content_time, take_b.content_time, take_a.fps
            )
    return result
