"""The synthesis: warp to the restyled shape, texture change, clipped feathered composite."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import pytest

from espace_live.face import mesh
from espace_live.model import load_model
from espace_live.synthesis import CLIP_PX, RING_MARGIN, Synthesizer, build_synthesis_mesh

SHAPE = (480, 640, 3)


@pytest.fixture(scope="module")
def setup() -> dict[str, Any]:
    app = load_model(None).appearance
    synth = Synthesizer(build_synthesis_mesh(app.ref_shape), app.sampler, SHAPE)
    pose = np.array([[1.4, -0.1, 170.0], [0.1, 1.4, 70.0]])  # reference → image
    src = (app.ref_shape @ pose[:, :2].T + pose[:, 2]).astype(np.float32)
    rng = np.random.default_rng(3)
    noise = rng.uniform(0, 255, SHAPE).astype(np.float32)
    image = np.clip(cv2.GaussianBlur(noise, (0, 0), 3) * 4 - 380, 0, 255).astype(np.uint8)
    return {"app": app, "synth": synth, "pose": pose, "src": src, "image": image}


def _distance_from_hull(points: np.ndarray) -> np.ndarray:
    inside = np.zeros(SHAPE[:2], np.uint8)
    cv2.fillConvexPoly(inside, cv2.convexHull(points).astype(np.int32), 1)
    return cv2.distanceTransform(1 - inside, cv2.DIST_L2, 5)


def test_the_same_shape_and_no_texture_change_leave_the_frame(setup: dict[str, Any]) -> None:
    s = setup
    out, box = s["synth"].render(s["image"], s["src"], s["src"], s["pose"], None)
    assert out is not s["image"] and out.shape == SHAPE
    assert np.abs(out.astype(int) - s["image"]).max() <= 2  # the warp's rounding
    x0, y0, x1, y1 = box
    outside = np.ones(SHAPE[:2], bool)
    outside[y0:y1, x0:x1] = False
    np.testing.assert_array_equal(out[outside], s["image"][outside])


def test_nothing_changes_beyond_the_clip_whatever_the_restyled_shape(
    setup: dict[str, Any]
) -> None:
    s = setup
    dst = s["src"].copy()
    # A chin that overshoots by far more than the ring: the lower face 60 px down.
    low = dst[:, 1] > np.percentile(dst[:, 1], 60)
    dst[low, 1] += 60.0
    dg = np.full((s["app"].n_pixels, 3), 30.0, np.float32)
    out, _ = s["synth"].render(s["image"], s["src"], dst, s["pose"], dg)
    changed = np.any(out != s["image"], axis=2)
    dist = _distance_from_hull(s["src"])
    size = float(np.ptp(cv2.convexHull(s["src"]).reshape(-1, 2), axis=0).max())
    limit = RING_MARGIN * size + CLIP_PX + 1.5  # the clip polygon's rasterisation
    assert changed.sum() > 5000  # the face did change
    assert dist[changed].max() <= limit
    # Without a change of shape the face still changes by the texture alone, inside its hull.
    out2, _ = s["synth"].render(s["image"], s["src"], s["src"], s["pose"], dg)
    inside = dist == 0
    assert np.mean(out2[inside].astype(int) - s["image"][inside]) > 20


def test_opacity_scales_the_change(setup: dict[str, Any]) -> None:
    s = setup
    dg = np.full((s["app"].n_pixels, 3), 40.0, np.float32)
    full, _ = s["synth"].render(s["image"], s["src"], s["src"], s["pose"], dg)
    half, _ = s["synth"].render(s["image"], s["src"], s["src"], s["pose"], dg, opacity=0.5)
    none, _ = s["synth"].render(s["image"], s["src"], s["src"], s["pose"], dg, opacity=0.0)
    inside = _distance_from_hull(s["src"][mesh.REGION_POSITIONS["face_oval"]]) == 0
    d_full = np.mean(full[inside].astype(float) - s["image"][inside])
    d_half = np.mean(half[inside].astype(float) - s["image"][inside])
    assert d_full > 25 and abs(d_half - d_full / 2) < 0.1 * d_full
    assert np.abs(none.astype(int) - s["image"]).max() <= 2


def test_a_mouth_opened_wider_than_the_input_is_darkened_towards_the_cavity(
    setup: dict[str, Any]
) -> None:
    s = setup
    grey = np.full(SHAPE, 128, np.uint8)
    inner = mesh.REGION_POSITIONS["inner_lips"]
    up, lo = inner[[5, 15]]
    dst = s["src"].copy()
    lower = dst[:, 1] > dst[lo, 1] - 0.5  # the lower lip and everything below it
    dst[lower, 1] += 12.0
    out, _ = s["synth"].render(grey, s["src"], dst, s["pose"], None)
    before = float(np.hypot(*(s["src"][lo] - s["src"][up])))
    after = float(np.hypot(*(dst[lo] - dst[up])))
    k = 0.75 * (1.0 - before / after)
    mouth = np.zeros(SHAPE[:2], np.uint8)
    cv2.fillPoly(mouth, [np.round(dst[inner]).astype(np.int32)], 1)
    core = cv2.erode(mouth, np.ones((3, 3), np.uint8)) > 0
    assert core.sum() > 50
    expected = 128 * (1 - k) + np.array([40.0, 18.0, 20.0]) * k
    np.testing.assert_allclose(out[core].mean(axis=0), expected, atol=2.0)
    # Without a change of shape nothing darkens.
    same, _ = s["synth"].render(grey, s["src"], s["src"], s["pose"], None)
    assert np.abs(same.astype(int) - 128).max() <= 1


def test_a_head_motion_moves_the_head_and_fades_out_before_the_background(
    setup: dict[str, Any]
) -> None:
    from espace_live.learn.posture import PostureFrame, head_similarity
    from espace_live.synthesis import HEAD_MARGIN

    s = setup
    app = s["app"]
    synth = Synthesizer(build_synthesis_mesh(app.ref_shape, head=True), app.sampler, SHAPE)
    # No motion: the frame stays (within the warp's rounding), head ring or not.
    out0, _ = synth.render(s["image"], s["src"], s["src"], s["pose"], None)
    assert np.abs(out0.astype(int) - s["image"]).max() <= 2
    # The head drops by 0.15 IOD: the face moves with it, the far background does not.
    frame = PostureFrame(point=tuple(app.ref_shape.mean(axis=0)), iod=60.0)
    head = head_similarity(np.array([0.0, 0.0, 0.0, 0.15]), s["pose"], frame)
    dst = (s["src"] @ head[:, :2].T + head[:, 2]).astype(np.float32)
    out, _ = synth.render(s["image"], s["src"], dst, s["pose"], None, head=head)
    shift = float(dst[0, 1] - s["src"][0, 1])
    assert shift > 5.0
    # Inside the face the picture is the input moved down by the shift.
    inner = cv2.convexHull(s["src"]).reshape(-1, 2)
    c = inner.mean(axis=0)
    x, y = int(c[0]), int(c[1])
    moved = s["image"][y - 10 : y + 10, x - 10 : x + 10].astype(int)
    got = out[y - 10 + round(shift) : y + 10 + round(shift), x - 10 : x + 10].astype(int)
    still = out[y - 10 : y + 10, x - 10 : x + 10].astype(int)
    assert np.abs(got - moved).mean() < 0.4 * np.abs(still - moved).mean()
    changed = np.any(out != s["image"], axis=2)
    dist = _distance_from_hull(s["src"])
    size = float(np.ptp(inner, axis=0).max())
    limit = (RING_MARGIN + HEAD_MARGIN) * size + CLIP_PX + 1.5
    assert changed.any() and dist[changed].max() <= limit
