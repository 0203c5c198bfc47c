"""Frame rendering: determinism, noise, mouth interior, textures."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("skimage")

from espace_live.face import mesh
from espace_live.synth.camera import base_placement, camera_path
from espace_live.synth.render import TEXTURES, Renderer
from espace_live.synth.rig import CONTROLS, load_rig


def _controls(**kw: float) -> np.ndarray:
    v = np.zeros(len(CONTROLS))
    for k, x in kw.items():
        v[CONTROLS.index(k)] = x
    return v


@pytest.fixture(scope="module")
def setup():
    rig = load_rig()
    return rig, base_placement(rig, (320, 240))


def test_frames_are_deterministic_and_noise_is_small(setup) -> None:
    rig, cam = setup
    tex = np.zeros(len(TEXTURES))
    a = (
        Renderer(rig, size=(320, 240), seed=3)
        .render(_controls(jaw=0.4), tex, cam, gain=1.0, index=7)[0]
        .copy()
    )
    b = (
        Renderer(rig, size=(320, 240), seed=3)
        .render(_controls(jaw=0.4), tex, cam, gain=1.0, index=7)[0]
        .copy()
    )
    assert a.shape == (240, 320, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b)
    quiet = Renderer(rig, size=(320, 240), noise_sigma=0.0).render(
        _controls(jaw=0.4), tex, cam, gain=1.0, index=7
    )[0]
    d = a.astype(float) - quiet
    unclipped = (quiet > 5) & (quiet < 250)
    assert 1.5 < d[unclipped].std() < 2.5  # σ = 2 grey levels
    c = Renderer(rig, size=(320, 240), seed=3).render(
        _controls(jaw=0.4), tex, cam, gain=1.0, index=8
    )[0]
    assert not np.array_equal(a, c)  # each frame its own realisation


def test_open_mouth_shows_a_dark_interior_and_teeth(setup) -> None:
    rig, cam = setup
    ren = Renderer(rig, size=(320, 240), noise_sigma=0.0)
    frame, lm = ren.render(_controls(jaw=0.8), np.zeros(len(TEXTURES)), cam, gain=1.0, index=0)
    import cv2

    mask = np.zeros(frame.shape[:2], np.uint8)
    cv2.fillPoly(mask, [np.round(lm[mesh.REGIONS["inner_lips"]]).astype(np.int32)], 1)
    inner = cv2.erode(mask, np.ones((3, 3), np.uint8)).astype(bool)
    lum = frame.mean(axis=2)[inner]
    assert inner.sum() > 50
    assert (lum < 70).mean() > 0.3  # the cavity
    assert (lum > 170).mean() > 0.05  # teeth


def test_closed_mouth_hides_the_photo_teeth(setup) -> None:
    rig, cam = setup
    frame, lm = Renderer(rig, size=(320, 240), noise_sigma=0.0).render(
        _controls(), np.zeros(len(TEXTURES)), cam, gain=1.0, index=0
    )
    c = 0.5 * (lm[13] + lm[14])
    patch = frame[int(c[1]) - 2 : int(c[1]) + 3, int(c[0]) - 8 : int(c[0]) + 9]
    p = patch.astype(int)
    whitish = (p.min(axis=2) > 175) & (p.max(axis=2) - p.min(axis=2) < 40)
    assert not whitish.any()  # lips only: no white teeth between closed lips


def test_textures_change_only_the_face(setup) -> None:
    rig, cam = setup
    ren = Renderer(rig, size=(320, 240), noise_sigma=0.0)
    a = ren.render(_controls(), np.zeros(len(TEXTURES)), cam, gain=1.0, index=0)[0].copy()
    w = np.zeros(len(TEXTURES))
    w[TEXTURES.index("redness")] = 1.0
    b, lm = ren.render(_controls(), w, cam, gain=1.0, index=0)
    diff = np.abs(a.astype(int) - b).sum(axis=2) > 2
    assert diff.sum() > 500
    m = 0.15 * mesh.iod(lm)
    x0, y0 = lm.min(0) - m
    x1, y1 = lm.max(0) + m
    ys, xs = np.nonzero(diff)
    assert ((xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1)).mean() > 0.98
    assert (b[..., 0].astype(int) - a[..., 0])[diff].mean() > 0  # redder


def test_camera_motion_is_smooth_and_bounded(setup) -> None:
    rig, _ = setup
    cams = camera_path(rig, 300, fps=30.0, size=(640, 480), seed=5)
    scale = np.hypot(cams[:, 0, 0], cams[:, 1, 0])
    ang = np.degrees(np.arctan2(cams[:, 1, 0], cams[:, 0, 0]))
    assert np.abs(ang).max() <= 8.0 and np.ptp(ang) > 2.0
    assert np.abs(scale / scale.mean() - 1).max() <= 0.055
    assert np.abs(np.diff(ang, 2)).max() < 0.05  # smooth: tiny second differences
