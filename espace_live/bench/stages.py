"""Where a restyle loses the change: the residual ratio of each stage of the chain.

For one source clip and its ``--as`` truth (ground-truth landmarks of both), every stage is run
through the real :class:`~espace_live.restyle.Restyler` and
:class:`~espace_live.synthesis.Synthesizer` (seams: ``push(points=…)`` injects points,
``delta_hook`` replaces Δy) and scored with DESIGN §3.5's residual ratio:

``warp to true points``
    the input warped by the synthesis from its ground-truth points to the truth's: the floor
    of a shape-only restyle with this synthesis;
``ideal Δy, true points``
    Δy = y(truth) − y(input), both at ground-truth points, the input's points injected;
``ideal Δy, our tracking``
    the same with both codes from the Restyler's own tracking (the codes the model is trained
    on), through the Restyler tracking the input;
``model, true points`` / ``model, our tracking``
    the model's Δy (``--from`` given) with ground-truth points or its own tracking (the product);
``constant offset, our tracking``
    DESIGN §3.5's constant-offset baseline;
``oracle``
    a model trained on ground-truth points and alignment, run with ground-truth points
    (DESIGN §3.5): what the method reaches with perfect tracking and alignment.

``tools/diagnose_restyle.py`` prints the same table for chosen pairs, with more variants.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from espace_live.bench.quality import residual_ratio
from espace_live.face import mesh
from espace_live.face.warp import sample_texture
from espace_live.learn.appearance import encode, normalise
from espace_live.learn.posture import take_postures
from espace_live.learn.shape_pose import model_head_poses
from espace_live.media.frames import Frame

__all__ = ["STAGES", "Hook", "codes", "recorder", "run_restyler", "stage_ratios", "warp_direct"]

Hook = Callable[[int, np.ndarray, np.ndarray], np.ndarray]

STAGES: tuple[str, ...] = (
    "warp to true points",
    "ideal Δy, true points",
    "ideal Δy, our tracking",
    "model, true points",
    "model, our tracking",
    "constant offset, our tracking",
    "oracle",
)


def run_restyler(model: Any, frames: Sequence[np.ndarray], *, points: np.ndarray | None = None,
                 hook: Hook | None = None, **options: Any) -> tuple[list[np.ndarray], list]:
    """The Restyler over decoded frames; the outputs and each pushed frame's fit.

    Parameters
    ----------
    points : (T, n, 2) ndarray, optional
        Mesh-subset points to inject per frame instead of tracking (x, y pixels).
    hook : callable, optional
        The Restyler's ``delta_hook``.
    """
    from espace_live.restyle import Restyler

    r = Restyler(model, warn=lambda _m: None, delta_hook=hook, **options)
    out: list[Frame] = []
    fits = []
    for i, img in enumerate(frames):
        out += r.push(Frame(img, i, None, i), points=None if points is None else points[i])
        fits.append(r.last_fit)
    out += r.flush()
    return [f.image for f in out], fits


def recorder(store: dict[int, np.ndarray], ys: dict[int, np.ndarray]) -> Hook:
    """A delta hook that keeps each frame's Δy in ``store`` and y in ``ys``, changing nothing."""
    def hook(i: int, y: np.ndarray, dy: np.ndarray) -> np.ndarray:
        store[i] = dy.copy()
        ys[i] = y.copy()
        return dy
    return hook


def codes(model: Any, frames: Sequence[np.ndarray], lm: np.ndarray) -> np.ndarray:
    """(T, K) y of each frame at its (T, 468, 2) ground-truth points, as the Restyler codes
    (with the posture block about the clip's running rest, if the model carries one)."""
    app = model.appearance
    tex = np.stack([sample_texture(app.sampler, f, mesh.subset(p))
                    for f, p in zip(frames, lm, strict=True)])
    y = np.asarray(encode(app, mesh.subset(lm), tex), np.float32)
    if model.posture is None:
        return y
    poses = np.stack([normalise(app, mesh.subset(p))[1] for p in lm])
    poses = model_head_poses(app, poses, y)
    post = take_postures(poses, model.posture) * model.posture_weight
    return np.concatenate([y, post.astype(np.float32)], axis=1)


def warp_direct(model: Any, inputs: Sequence[np.ndarray], truths: Sequence[np.ndarray],
                lm_in: np.ndarray, lm_t: np.ndarray, *, texture: bool = False,
                pose_normalised: bool = False) -> list[np.ndarray]:
    """The inputs warped by the real synthesis to the truths' ground-truth shapes.

    ``texture`` adds the truth's texture difference; ``pose_normalised`` maps the truth's shape
    change in the reference frame back through the input's pose (what a pose-free y sees).
    """
    from espace_live.synthesis import Synthesizer, build_synthesis_mesh

    app = model.appearance
    synth = Synthesizer(build_synthesis_mesh(app.ref_shape), app.sampler, inputs[0].shape)
    outs = []
    for img, timg, a, b in zip(inputs, truths, lm_in, lm_t, strict=True):
        src, dst = mesh.subset(a), mesh.subset(b)
        x_in, pose = normalise(app, src)
        if pose_normalised:
            x_t, _ = normalise(app, dst)
            dst = src + (x_t - x_in).reshape(-1, 2) @ pose[:, :2].T
        dg = None
        if texture:
            dg = (sample_texture(app.sampler, timg, mesh.subset(b))
                  - sample_texture(app.sampler, img, src))
        out, _ = synth.render(img, src.astype(np.float32), dst.astype(np.float32), pose, dg)
        outs.append(out.copy())
    return outs


def stage_ratios(model: Any, oracle: Any | None, inputs: Sequence[np.ndarray],
                 truths: Sequence[np.ndarray], lm_in: np.ndarray, lm_t: np.ndarray,
                 masks: Sequence[np.ndarray], *, source: str, target: str,
                 given_outputs: Sequence[np.ndarray] | None = None,
                 constant_outputs: Sequence[np.ndarray] | None = None,
                 texture_strength: float | None = None) -> dict[str, float]:
    """The residual ratio of every stage of :data:`STAGES` for one pair.

    Parameters
    ----------
    model, oracle : Model
        The product's model and the oracle's (None: the oracle stage is NaN).
    inputs, truths : sequence of (H, W, 3) uint8 ndarray
    lm_in, lm_t : (T, 468, 2) ndarray
        Ground-truth landmarks of the input and the truth.
    masks : sequence of (H, W) bool ndarray
        DESIGN §3.5 face masks.
    given_outputs, constant_outputs : sequence of ndarray, optional
        The product's and the constant offset's outputs if already computed.
    texture_strength : float, optional
        The Restyler's texture strength for the model stages (default its own).
    """
    gt = mesh.subset(lm_in)
    given: dict[str, Any] = {"style": target, "source_style": source}
    if texture_strength is not None:
        given["texture_strength"] = texture_strength

    def ratio(outs: Sequence[np.ndarray]) -> float:
        return residual_ratio(outs, inputs, truths, masks)

    y_t = codes(model, truths, lm_t)
    y_tt: dict[int, np.ndarray] = {}
    run_restyler(model, truths, hook=recorder({}, y_tt), **given)

    def ideal_hook(tracked: bool) -> Hook:
        def hook(i: int, y: np.ndarray, dy: np.ndarray) -> np.ndarray:
            if tracked:
                return y_tt[i] - y if i in y_tt else np.zeros_like(y)
            return y_t[i] - y
        return hook

    res: dict[str, float] = {}
    res["warp to true points"] = ratio(warp_direct(model, inputs, truths, lm_in, lm_t))
    res["ideal Δy, true points"] = ratio(run_restyler(
        model, inputs, points=gt, hook=ideal_hook(False), **{**given, "texture_strength": 1.0}
    )[0])
    res["ideal Δy, our tracking"] = ratio(run_restyler(
        model, inputs, hook=ideal_hook(True), **{**given, "texture_strength": 1.0})[0])
    res["model, true points"] = ratio(run_restyler(model, inputs, points=gt, **given)[0])
    res["model, our tracking"] = ratio(
        given_outputs if given_outputs is not None else run_restyler(model, inputs, **given)[0])
    res["constant offset, our tracking"] = ratio(
        constant_outputs if constant_outputs is not None
        else run_restyler(model, inputs, baseline="constant", **given)[0])
    res["oracle"] = (ratio(run_restyler(oracle, inputs, points=gt, **given)[0])
                     if oracle is not None else float("nan"))
    return res
