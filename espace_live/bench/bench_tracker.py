"""Benchmark ``tracker``: the eigen-tracker on synthetic sequences at 640×480.

A person-specific appearance model is made from ``skimage.data.astronaut()`` (the committed 468
landmarks of the undeformed photo, the mesh subset) with a few smooth shape modes defined here
(mouth opening, smile, brow raise, a low-frequency field) and per-channel texture modes
(brightness and two lighting ramps). Frames are the photo warped piecewise-affinely to known
similarity + shape parameters, with a brightness change and noise. The benchmark times
:meth:`EigenTracker.track` per frame (one thread: every kernel is serial) and measures the point
error against the truth.

The synthetic scene (:func:`synthetic_face`) is shared with ``tests/test_tracker.py``.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from espace_live.bench.registry import Budget, register

# --------------------------------------------------------------------------------------------
# The synthetic scene
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SyntheticFace:
    """A photo, its mesh, and a known appearance model in the contract's arrays.

    Attributes
    ----------
    photo : (H, W, 3) uint8 ndarray
    photo_points : (n, 2) float32 ndarray
        The subset mesh in the photo, x, y.
    arrays : dict
        Keyword arguments of :func:`espace_live.face.tracker.build_tracker_model`.
    shape_sd : (Ks,) ndarray
        Standard deviations of bs.
    photo_to_ref : (2, 3) ndarray
        Similarity photo → reference frame.
    """

    photo: np.ndarray
    photo_points: np.ndarray
    arrays: dict[str, Any]
    shape_sd: np.ndarray
    photo_to_ref: np.ndarray

    def points(self, pose: np.ndarray, bs: np.ndarray) -> np.ndarray:
        """Image points ``pose(x0 + Ps·bs)``: (n, 2) float32 x, y."""
        x0 = self.arrays["ref_shape"].astype(np.float64)
        shape = x0 + (self.arrays["shape_modes"] @ np.asarray(bs, float)).reshape(-1, 2)
        return (shape @ pose[:, :2].T + pose[:, 2]).astype(np.float32)

    def render(
        self,
        pose: np.ndarray,
        bs: np.ndarray,
        *,
        size: tuple[int, int] = (640, 480),
        offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
        noise: float = 0.0,
        rng: np.random.Generator | None = None,
        photo: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """A frame of the face at ``pose`` (reference → image) with shape ``bs``.

        The photo is warped by the similarity as background, then its face mesh piecewise-
        affinely to the deformed points; a per-channel ``offset`` and Gaussian noise of sd
        ``noise`` are added. ``photo`` replaces the photo (same mesh positions).

        Returns
        -------
        frame : (h, w, 3) uint8 ndarray
        points : (n, 2) float32 ndarray, x, y
        """
        import cv2

        from espace_live.face.geometry import compose_similarity
        from espace_live.face.warp import warp_piecewise_affine

        src = self.photo if photo is None else photo
        w, h = size
        pts = self.points(pose, bs)
        m = compose_similarity(pose, self.photo_to_ref)
        frame = cv2.warpAffine(
            src, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
        )
        warp_piecewise_affine(src, self.photo_points, pts, self.arrays["triangles"], out=frame)
        if any(offset) or noise > 0:
            f = frame.astype(np.float32) + np.asarray(offset, np.float32)
            if noise > 0:
                rng = rng if rng is not None else np.random.default_rng(0)
                f += rng.normal(0.0, noise, f.shape).astype(np.float32)
            frame = np.clip(np.rint(f), 0, 255).astype(np.uint8)
        return frame, pts


def _shape_fields(x0: np.ndarray) -> np.ndarray:
    """Smooth deformation fields (k, n, 2) on the mesh subset: mouth open, smile, brows, wave."""
    from espace_live.face.mesh import REGION_POSITIONS as pos

    n = len(x0)
    iod = float(np.linalg.norm(x0[pos["right_eye"][0]] - x0[pos["left_eye"][0]]))
    lips = np.concatenate([pos["outer_lips"], pos["inner_lips"]])
    mouth_y = float(x0[pos["inner_lips"], 1].mean())
    cx = float(x0[lips, 0].mean())
    half = float(np.ptp(x0[pos["outer_lips"], 0])) / 2
    opening = np.zeros((n, 2))
    below = x0[:, 1] > mouth_y
    opening[below, 1] = np.exp(-(((x0[below, 0] - cx) / (1.2 * iod)) ** 2))
    opening[np.intersect1d(lips, np.nonzero(below)[0]), 1] = 1.0
    smile = np.zeros((n, 2))
    u = (x0[lips, 0] - cx) / half
    smile[lips, 0] = 0.5 * u
    smile[lips, 1] = -0.6 * u**2
    brows = np.zeros((n, 2))
    for name in ("right_brow", "left_brow"):
        brows[pos[name], 1] = -1.0
    lo, hi = x0.min(axis=0), x0.max(axis=0)
    s = (x0 - lo) / (hi - lo)
    wave = np.stack([np.sin(np.pi * s[:, 1]) * 0.5, np.sin(2 * np.pi * s[:, 0]) * 0.5], axis=1)
    return np.stack([opening, smile, brows, wave])


def _padding_modes(base: np.ndarray, coords: np.ndarray, k: int, seed: int) -> np.ndarray:
    """``k`` smooth random unit columns orthogonal to ``base``: random combinations of low-order
    polynomials of the (N, 2) ``coords``, a scalar per point if ``base`` has N rows, else a
    vector field (rows x0, y0, x1, …). The modes a full-size model has beyond the known ones."""
    rng = np.random.default_rng(seed)
    c = (coords - coords.mean(axis=0)) / np.ptp(coords, axis=0)
    poly = np.stack([c[:, 0] ** i * c[:, 1] ** j for i in range(5) for j in range(5)], axis=1)
    if base.shape[0] == 2 * len(coords):
        feats = np.zeros((2 * len(coords), 2 * poly.shape[1]))
        feats[0::2, : poly.shape[1]] = poly
        feats[1::2, poly.shape[1] :] = poly
    else:
        feats = poly
    cols = feats @ rng.normal(size=(feats.shape[1], k))
    cols -= base @ (base.T @ cols)
    q, _ = np.linalg.qr(cols)
    return q


def synthetic_face(
    *, scale: float = 1.0, margin: int = 4, shape_modes: int = 4, texture_modes: int = 3
) -> SyntheticFace:
    """The astronaut's appearance model: 4 known shape modes and 3 texture modes per channel.

    Parameters
    ----------
    scale : float
        Reference-frame pixels per photo pixel (the photo's IOD is ≈ 62 px).
    margin : int
        Pixels around the mesh in the reference frame.
    shape_modes, texture_modes : int
        Ks ≥ 4 and Kg ≥ 3: modes beyond the known ones are smooth random fields of small
        variance (a full-size model, e.g. 32 + 3·16, for timing).
    """
    from skimage import data

    from espace_live.face import mesh
    from espace_live.face.geometry import apply_similarity, similarity_basis, similarity_matrix
    from espace_live.face.warp import build_sampler, sample_texture

    photo = np.ascontiguousarray(data.astronaut())
    photo_pts = mesh.reference_shape().astype(np.float32)
    lo = photo_pts.min(axis=0)
    p2r = similarity_matrix(scale, 0.0, margin - scale * lo.astype(np.float64))
    x0 = apply_similarity(p2r, photo_pts.astype(np.float64))
    size = (math.ceil(x0[:, 0].max()) + margin + 1, math.ceil(x0[:, 1].max()) + margin + 1)
    tris = mesh.triangles().astype(np.int32)

    fields = _shape_fields(x0).reshape(4, -1).T  # (2n, 4)
    sim, _ = similarity_basis(x0)
    fields -= sim @ (sim.T @ fields)
    ps, _ = np.linalg.qr(fields)
    shape_sd = np.array([20.0, 14.0, 10.0, 10.0]) * scale
    if shape_modes > 4:
        extra = _padding_modes(np.hstack([sim, ps]), x0, shape_modes - 4, seed=1)
        ps = np.hstack([ps, extra])
        shape_sd = np.concatenate([shape_sd, np.full(shape_modes - 4, 1.0 * scale)])
    shape_var = shape_sd**2

    sampler = build_sampler(x0.astype(np.float32), tris, size=size)
    g0 = sample_texture(sampler, photo, photo_pts)
    p = sampler.n_pixels
    u = sampler.cols / size[0] - 0.5
    v = sampler.rows / size[1] - 0.5
    basis, _ = np.linalg.qr(np.stack([np.ones(p), u, v], axis=1))
    tex_sd = np.array([12.0, 4.0, 4.0]) * math.sqrt(p)
    if texture_modes > 3:
        uv = np.stack([u, v], axis=1)
        basis = np.hstack([basis, _padding_modes(basis, uv, texture_modes - 3, seed=2)])
        tex_sd = np.concatenate([tex_sd, np.full(texture_modes - 3, 1.0 * math.sqrt(p))])
    pg = np.ascontiguousarray(np.broadcast_to(basis, (3, *basis.shape)), dtype=np.float32)
    tex_var = np.tile(tex_sd**2, (3, 1))
    arrays = {
        "ref_shape": x0.astype(np.float32),
        "ref_size": size,
        "triangles": tris,
        "shape_modes": ps,
        "shape_var": shape_var,
        "tex_mean": g0,
        "tex_modes": pg,
        "ws": 1.0 / math.sqrt(float(shape_var.sum())),
        "wg": 1.0 / math.sqrt(float(tex_var.sum())),
    }
    return SyntheticFace(photo, photo_pts, arrays, shape_sd, p2r)


def face_pose(
    face_width: float, centre: tuple[float, float], angle_deg: float, sf: SyntheticFace
) -> np.ndarray:
    """The reference → image similarity that puts a face ``face_width`` px wide at ``centre``."""
    from espace_live.face.geometry import similarity_matrix

    x0 = sf.arrays["ref_shape"].astype(np.float64)
    s = face_width / float(np.ptp(x0[:, 0]))
    r = math.radians(angle_deg)
    c = x0.mean(axis=0)
    rot = np.array([[math.cos(r), -math.sin(r)], [math.sin(r), math.cos(r)]])
    return similarity_matrix(s, r, np.asarray(centre, float) - s * (rot @ c))


def sequence(
    sf: SyntheticFace,
    n_frames: int,
    *,
    face_width: float = 200.0,
    size: tuple[int, int] = (640, 480),
    noise: float = 0.0,
    seed: int = 0,
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Smooth motion: translation ±40 px, rotation ±8°, scale ±6 %, shape (±1.5 sd) and
    brightness (±8) sinusoids. Returns ``(frame, points, bs)`` per frame."""
    rng = np.random.default_rng(seed)
    out = []
    w, h = size
    for t in range(n_frames):
        ph = 2 * math.pi * t / 60.0
        pose = face_pose(
            face_width * (1 + 0.06 * math.sin(0.7 * ph)),
            (w / 2 + 40 * math.sin(ph), h / 2 + 20 * math.sin(1.3 * ph)),
            8 * math.sin(0.9 * ph),
            sf,
        )
        bs = np.zeros(len(sf.shape_sd))
        bs[:4] = sf.shape_sd[:4] * 1.5 * np.sin(ph * np.array([1.1, 0.8, 1.7, 0.5]) + np.arange(4))
        # The mouth opens from the photo's closed mouth only: closing it further would fold
        # the lips over each other, which no piecewise-affine warp can undo.
        bs[0] = abs(bs[0])
        off = (8 * math.sin(0.4 * ph),) * 3
        frame, pts = sf.render(pose, bs, size=size, offset=off, noise=noise, rng=rng)
        out.append((frame, pts, bs))
    return out


# --------------------------------------------------------------------------------------------
# The benchmark
# --------------------------------------------------------------------------------------------

_FRAMES = {"quick": 60, "full": 240, "long": 900}


def _render(result: dict[str, Any]) -> str:
    lines = [
        f"Face ≈ {result['face_width_px']} px wide at 640×480; reference {result['reference_size']}"
        f" ({result['texture_pixels']} texture pixels; coarse levels {result['coarse_pixels']}"
        f" blurred and {result['medium_pixels']} unblurred); "
        f"{result['frames']} frames per sequence; one thread; load average "
        f"{result['load_average']:.1f}.",
        "",
        "| sequence | p50 ms | p99 ms | mean iterations | mean error px | max error px |"
        " mean residual |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in result["sequences"].items():
        lines.append(
            f"| {name} | {r['p50_ms']:.2f} | {r['p99_ms']:.2f} | {r['mean_iterations']:.1f} | "
            f"{r['mean_error_px']:.3f} | {r['max_error_px']:.3f} | {r['mean_residual']:.2f} |"
        )
    jumps = result.get("jump_error_px", {})
    if jumps:
        lines += [
            "",
            "Mean point error (px) one frame after a jump of the face (σ=2 noise):",
            "",
            "| jump px | " + " | ".join(jumps) + " |",
            "|---|" + "---|" * len(jumps),
            "| error px | " + " | ".join(f"{v:.2f}" for v in jumps.values()) + " |",
        ]
    return "\n".join(lines) + "\n"


def _run_sequence(
    sf: SyntheticFace, model: Any, n_frames: int, noise: float, update: str = "compositional"
) -> dict[str, Any]:
    """Track one synthetic sequence: per-frame times (ms), iterations, point error (px)."""
    from espace_live.face.tracker import EigenTracker

    frames = sequence(sf, n_frames, noise=noise, seed=1)
    tracker = EigenTracker(model, update=update)  # type: ignore[arg-type]
    # Warm the kernels' compilation, then start from the truth nudged by 2 px.
    tracker.start(frames[0][0], frames[0][1] + 2.0)
    tracker.start(frames[0][0], frames[0][1] + 2.0)
    times, errs, iters, resid = [], [], [], []
    for frame, pts, _ in frames[1:]:
        t0 = time.perf_counter()
        fit = tracker.track(frame)
        times.append(time.perf_counter() - t0)
        errs.append(float(np.mean(np.linalg.norm(fit.points - pts, axis=1))))
        iters.append(fit.iterations)
        resid.append(fit.residual)
    ms = np.asarray(times) * 1e3
    return {
        "update": update,
        "shape_modes": model.n_shape,
        "texture_modes": model.n_texture,
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "mean_iterations": float(np.mean(iters)),
        "mean_error_px": float(np.mean(errs)),
        "max_error_px": float(np.max(errs)),
        "mean_residual": float(np.mean(resid)),
    }


def _basin(sf: SyntheticFace, model: Any) -> dict[str, float]:
    """Mean point error after one tracked frame for jumps of 5–30 px (200-px face)."""
    from espace_live.face.tracker import EigenTracker

    bs = np.zeros(len(sf.shape_sd))
    bs[:4] = sf.shape_sd[:4] * np.array([0.5, 0.3, -0.4, 0.2])
    f0, p0 = sf.render(face_pose(200, (320, 240), 0, sf), bs, noise=2.0)
    out = {}
    for jump in (5, 10, 15, 20, 25, 30):
        f1, p1 = sf.render(face_pose(200, (320 + jump, 240 + jump / 2), 3, sf), bs, noise=2.0)
        tracker = EigenTracker(model)
        tracker.start(f0, p0)
        fit = tracker.track(f1)
        out[str(jump)] = float(np.mean(np.linalg.norm(fit.points - p1, axis=1)))
    return out


@register(
    "tracker",
    summary="eigen-tracker (POIC) per frame at 640×480, face ≈ 200 px: ms p50/p99, "
    "iterations, point error on synthetic sequences",
    render=_render,
)
def bench_tracker(budget: Budget) -> dict[str, Any]:
    """Track synthetic sequences; return per-frame times and accuracy."""
    import cv2

    from espace_live.face.tracker import build_tracker_model

    n_frames = _FRAMES[budget]
    sf = synthetic_face(scale=1.6)
    model = build_tracker_model(**sf.arrays)
    result: dict[str, Any] = {
        "face_width_px": 200,
        "reference_size": list(model.ref_size),
        "texture_pixels": model.sampler.n_pixels,
        "coarse_pixels": model.coarse.n_pixels,
        "medium_pixels": model.levels[1].n_pixels,
        "frames": n_frames,
        "load_average": os.getloadavg()[0],
        "sequences": {},
    }
    # One thread: the numba kernels are serial; cv2 (grey box, pyramid) would use two.
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        for name, noise, update in (
            ("clean", 0.0, "compositional"),
            ("noise σ=2", 2.0, "compositional"),
            ("noise σ=2, additive", 2.0, "additive"),
        ):
            result["sequences"][name] = _run_sequence(sf, model, n_frames, noise, update)
        result["jump_error_px"] = _basin(sf, model)
        # The same with a model of the default size (Ks = 32, Kg = 16: K = 80), the extra
        # modes smooth random fields of small variance.
        big = synthetic_face(scale=1.6, shape_modes=32, texture_modes=16)
        big_model = build_tracker_model(**big.arrays)
        result["sequences"]["noise σ=2, K=80"] = _run_sequence(big, big_model, n_frames, 2.0)
    finally:
        cv2.setNumThreads(threads)
    return result
