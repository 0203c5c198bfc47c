"""Benchmark ``warp``: the pixel machinery of espace_live.face.warp on a face-sized mesh.

At 640×480, a 250-px-wide face-like mesh of 100 points / 167 triangles and a ≈ 200×200
reference frame: texture sampling (frame → reference), the piecewise-affine warp
(frame → frame), texture rendering (reference → frame), the warped soft mask and the
feathered composite, and the fused pass the synthesis uses; beside them the alternatives
considered.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from espace_live.bench.registry import Budget, register

_REPS = {"quick": 30, "full": 200, "long": 1000}


def _face_mesh() -> tuple[np.ndarray, np.ndarray]:
    """A face-like ellipse of jittered rings in [-1, 1] × [-1.2, 1.2]: 100 points."""
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(0)
    pts = [[0.0, 0.0]]
    for r, n in [(0.2, 8), (0.4, 14), (0.6, 20), (0.8, 26), (1.0, 31)]:
        th = 2 * np.pi * (np.arange(n) + rng.uniform(-0.2, 0.2, n)) / n
        pts += [[r * np.cos(a), 1.2 * r * np.sin(a)] for a in th]
    unit = np.array(pts)
    return unit, Delaunay(unit).simplices.astype(np.int32)


def _median_ms(fn: Callable[[], object], reps: int) -> float:
    fn()  # compile / warm caches
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def _cv2_sample(sampler: Any, image: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Frame → reference with numpy maps and one cv2.remap (the alternative to the kernel)."""
    import cv2

    corners = pts.astype(np.float64)[sampler.triangles]  # (M, 3, 2)
    aff = np.einsum("mkc,mkj->mjc", sampler.tri_inv, corners)  # (M, 2, 3)
    a = aff[sampler.tri_index]
    u = sampler.cols.astype(np.float64)
    v = sampler.rows.astype(np.float64)
    mx = (a[:, 0, 0] * u + a[:, 0, 1] * v + a[:, 0, 2]).astype(np.float32)[None]
    my = (a[:, 1, 0] * u + a[:, 1, 1] * v + a[:, 1, 2]).astype(np.float32)[None]
    return cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[0]


def _cv2_per_triangle_warp(
    src: np.ndarray, sp: np.ndarray, dp: np.ndarray, tris: np.ndarray, out: np.ndarray
) -> None:
    """The common cv2 recipe: per triangle, warpAffine of its box, a polygon mask, a copy."""
    import cv2

    h, w = out.shape[:2]
    for tri in tris:
        d = dp[tri]
        x0, y0 = np.floor(d.min(axis=0)).astype(int)
        x1, y1 = np.ceil(d.max(axis=0)).astype(int) + 1
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if x1 <= x0 or y1 <= y0:
            continue
        m = cv2.getAffineTransform(sp[tri].astype(np.float32), (d - [x0, y0]).astype(np.float32))
        patch = cv2.warpAffine(
            src, m, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillConvexPoly(mask, np.round((d - [x0, y0]) * 16).astype(np.int32), 1, cv2.LINE_8, 4)
        np.copyto(out[y0:y1, x0:x1], patch, where=mask[..., None].astype(bool))


def _numpy_composite(dst: np.ndarray, src: np.ndarray, alpha: np.ndarray, box: tuple) -> None:
    x0, y0, x1, y1 = box
    d = dst[y0:y1, x0:x1].astype(np.float32)
    a = alpha[y0:y1, x0:x1, None]
    dst[y0:y1, x0:x1] = np.floor(d + a * (src[y0:y1, x0:x1] - d) + 0.5).astype(np.uint8)


def _render(result: dict[str, Any]) -> str:
    lines = [
        f"640×480 frame, face {result['face_width_px']} px wide ({result['face_pixels']} pixels "
        f"inside the mesh), {result['points']} points / {result['triangles']} triangles, "
        f"reference frame {result['reference_size'][0]}×{result['reference_size'][1]} "
        f"({result['texture_pixels']} texture pixels). Medians of {result['reps']} runs; load "
        f"average {result['load_average']:.2f} on 2 shared cores.",
        "",
        "| step | espace-live (numba) ms | alternative ms (cv2/numpy; warp_blend: the 4 passes) |",
        "|---|---|---|",
    ]
    alt = result["alternatives_ms"]
    for key, label, other in [
        ("sample_texture", "sample_texture (frame → reference, float32)", "cv2_remap_sample"),
        ("warp_piecewise_affine", "warp_piecewise_affine (uint8)", "cv2_per_triangle_warp"),
        ("warp_with_alpha", "warp_piecewise_affine + alpha_out", None),
        ("render_texture", "render_texture (reference → frame)", None),
        ("render_texture_add", "render_texture, mode add (Δg)", None),
        ("warp_soft_mask", "warp_soft_mask (reference mask → frame)", "cv2_feather_mask"),
        ("composite", "composite (feathered, bbox)", "numpy_composite"),
        ("warp_blend", "warp_blend: warp + Δg + soft mask + composite in one pass", "four_passes"),
    ]:
        if key not in result["ms"]:
            continue  # a report written before the step existed
        o = f"{alt[other]:.3f}" if other and other in alt else "–"
        lines.append(f"| {label} | {result['ms'][key]:.3f} | {o} |")
    lines.append(f"| build_sampler (once) | {result['ms']['build_sampler']:.2f} | – |")
    return "\n".join(lines)


@register(
    "warp",
    summary="piecewise-affine warp, texture sampling/rendering, soft mask, "
    "composite at 640×480 (ms)",
    render=_render,
)
def bench_warp(budget: Budget) -> dict[str, Any]:
    """Time each warp step on a 250-px face; returns medians in milliseconds."""
    from espace_live.face import warp as W

    reps = _REPS[budget]
    rng = np.random.default_rng(1)
    h, w = 480, 640
    frame = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    unit, tris = _face_mesh()
    face = (unit * 125 + [320, 240]).astype(np.float32)  # 250 px wide, 300 px tall
    moved = face + rng.normal(0, 2.0, face.shape).astype(np.float32)
    span = unit.max(axis=0) - unit.min(axis=0)
    ref = ((unit - unit.min(axis=0)) * (196 / span.max()) + 2).astype(np.float32)
    size = (int(np.ceil(ref[:, 0].max())) + 3, int(np.ceil(ref[:, 1].max())) + 3)

    t0 = time.perf_counter()
    sampler = W.build_sampler(ref, tris, size=size)
    build_ms = (time.perf_counter() - t0) * 1e3
    sampler = W.build_sampler(ref, tris, size=size)  # again, compiled
    tex = np.empty((sampler.n_pixels, 3), np.float32)
    out = frame.copy()
    alpha = np.zeros((h, w), np.float32)
    soft = W.reference_soft_mask(sampler, feather_px=10)
    delta = rng.normal(0, 5, (sampler.n_pixels, 3)).astype(np.float32)
    box = W.mesh_bbox(moved, shape=frame.shape)
    dst = frame.copy()
    W.warp_soft_mask(sampler, soft, moved, out=alpha)
    face_pixels = int(np.count_nonzero(alpha))
    # The fused pass reads Δg and the soft mask from one 4-channel reference image.
    both = np.zeros((size[1], size[0], 4), np.float32)
    both[sampler.rows, sampler.cols, :3] = delta
    both[:, :, 3] = soft

    def four_passes() -> None:
        W.warp_piecewise_affine(frame, face, moved, tris, out=out)
        W.render_texture(sampler, delta, moved, out=out, mode="add")
        W.warp_soft_mask(sampler, soft, moved, out=alpha)
        W.composite(dst, out, alpha, bbox=box)

    ms = {
        "build_sampler": _median_ms(lambda: W.build_sampler(ref, tris, size=size), 5),
        "sample_texture": _median_ms(lambda: W.sample_texture(sampler, frame, face, out=tex), reps),
        "warp_piecewise_affine": _median_ms(
            lambda: W.warp_piecewise_affine(frame, face, moved, tris, out=out), reps
        ),
        "warp_with_alpha": _median_ms(
            lambda: W.warp_piecewise_affine(frame, face, moved, tris, out=out, alpha_out=alpha),
            reps,
        ),
        "render_texture": _median_ms(lambda: W.render_texture(sampler, tex, moved, out=out), reps),
        "render_texture_add": _median_ms(
            lambda: W.render_texture(sampler, delta, moved, out=out, mode="add"), reps
        ),
        "warp_soft_mask": _median_ms(
            lambda: W.warp_soft_mask(sampler, soft, moved, out=alpha), reps
        ),
        "composite": _median_ms(lambda: W.composite(dst, out, alpha, bbox=box), reps),
        "warp_blend": _median_ms(
            lambda: W.warp_blend(frame, face, moved, sampler, both, out=dst, bbox=box), reps
        ),
    }
    alt_reps = max(reps // 4, 10)
    scratch = frame.copy()
    alternatives = {
        "cv2_remap_sample": _median_ms(lambda: _cv2_sample(sampler, frame, face), alt_reps),
        "cv2_per_triangle_warp": _median_ms(
            lambda: _cv2_per_triangle_warp(frame, face, moved, tris, scratch), alt_reps
        ),
        "cv2_feather_mask": _median_ms(
            lambda: W.feather_mask(moved, shape=frame.shape, feather_px=10, out=alpha), alt_reps
        ),
        "numpy_composite": _median_ms(lambda: _numpy_composite(dst, out, alpha, box), alt_reps),
        "four_passes": _median_ms(four_passes, alt_reps),
    }
    return {
        "points": len(face),
        "triangles": len(tris),
        "face_width_px": 250,
        "face_pixels": face_pixels,
        "reference_size": list(sampler.size),
        "texture_pixels": sampler.n_pixels,
        "reps": reps,
        "first_build_sampler_ms": build_ms,
        "load_average": os.getloadavg()[0],
        "ms": ms,
        "alternatives_ms": alternatives,
    }
