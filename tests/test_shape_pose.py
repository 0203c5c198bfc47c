"""The similarity the pose fit takes from an expression: learnt from takes, given back."""

from __future__ import annotations

import numpy as np
import pytest

from espace_live.errors import UsageError
from espace_live.face import mesh
from espace_live.learn.appearance import similarities_to
from espace_live.learn.shape_pose import (
    delta_basis,
    fit_shape_pose,
    generators,
    head_poses,
    pose_params,
)
from espace_live.model import load_model

FPS = 30.0


@pytest.fixture(scope="module")
def ref() -> np.ndarray:
    return np.asarray(load_model(None).appearance.ref_shape, np.float64)


def _weights() -> np.ndarray:
    return mesh.pose_weights(mesh.RIGID_468).astype(np.float64)


def _expressions(ref: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(3, n, 2) deformations that move every point, the pose points included (as a smile
    lifts the outline): a local bump plus a share of a global lift and widening."""
    n = len(ref)
    c = ref.mean(axis=0)
    out = np.empty((3, n, 2))
    for k in range(3):
        centre = ref[rng.integers(n)]
        bump = np.exp(-np.sum((ref - centre) ** 2, axis=1) / (2 * 15.0**2))
        out[k] = bump[:, None] * rng.normal(0, 3.0, 2)
        out[k, :, 1] += rng.uniform(-2, 2)  # a lift of the whole face
        out[k] += rng.uniform(-0.03, 0.03) * (ref - c)  # and a widening
    return out


def _camera(n_frames: int, rng: np.random.Generator) -> np.ndarray:
    """(F, 2, 3) slow camera similarities reference → image (under 0.4 Hz)."""
    t = np.arange(n_frames) / FPS
    f = rng.uniform(0.05, 0.35, 4)
    ph = rng.uniform(0, 2 * np.pi, 4)
    ang = 0.1 * np.sin(2 * np.pi * f[0] * t + ph[0])
    s = 3.0 * (1 + 0.05 * np.sin(2 * np.pi * f[1] * t + ph[1]))
    tx = 300 + 20 * np.sin(2 * np.pi * f[2] * t + ph[2])
    ty = 200 + 12 * np.sin(2 * np.pi * f[3] * t + ph[3])
    m = np.zeros((n_frames, 2, 3))
    m[:, 0, 0], m[:, 0, 1] = s * np.cos(ang), -s * np.sin(ang)
    m[:, 1, 0], m[:, 1, 1] = s * np.sin(ang), s * np.cos(ang)
    m[:, :, 2] = np.stack([tx, ty], 1)
    return m


def _take(ref, basis, rng, n_frames=450):
    """Image points of a take: expression controls at speech rate, a slow camera."""
    t = np.arange(n_frames) / FPS
    ctl = np.stack([np.sin(2 * np.pi * rng.uniform(1.5, 4) * t + rng.uniform(0, 6))
                    * (0.6 + 0.4 * np.sin(2 * np.pi * 0.2 * t + k)) for k in range(3)], 1)
    ctl += rng.uniform(-0.5, 0.5, 3)  # the style's own level
    shapes = ref[None] + np.einsum("fk,knd->fnd", ctl, basis)
    cam = _camera(n_frames, rng)
    pts = np.einsum("fij,fnj->fni", cam[:, :, :2], shapes) + cam[:, None, :, 2]
    return pts, shapes


def _normalise(pts, ref, w):
    sims = similarities_to(pts, ref, weights=w)
    x = np.einsum("fij,fnj->fni", sims[:, :, :2], pts) + sims[:, None, :, 2]
    inv = np.linalg.inv(np.concatenate([sims, np.tile([[[0, 0, 1.0]]], (len(sims), 1, 1))], 1))
    return x, inv[:, :2]


def test_learnt_pose_change_restores_the_expression_the_pose_fit_took(ref):
    rng = np.random.default_rng(7)
    w = _weights()
    basis = _expressions(ref, rng)
    takes = [_take(ref, basis, rng) for _ in range(3)]
    normed = [_normalise(p, ref, w) for p, _ in takes]
    allx = np.concatenate([x for x, _ in normed]).reshape(-1, 2 * len(ref)) - ref.ravel()
    ps = np.linalg.svd(allx, full_matrices=False)[2][:6].T  # (2n, 6)
    codes = [(x.reshape(len(x), -1) - ref.ravel()) @ ps for x, _ in normed]
    L = fit_shape_pose(codes, [p for _, p in normed], ref, w, fps=[FPS] * 3)
    assert L.shape == (6, 4)

    # A new frame pair under one camera: the input in one expression, the truth in another.
    pts, shapes = _take(ref, basis, rng, n_frames=120)
    x, pose = _normalise(pts, ref, w)
    b = (x.reshape(len(x), -1) - ref.ravel()) @ ps
    i, j = 10, 70
    # Frame i showing frame j's expression under frame i's camera: what a restyle should give.
    cam_i = np.linalg.lstsq(np.column_stack([shapes[i], np.ones(len(ref))]), pts[i],
                            rcond=None)[0].T  # (2, 3): the take's camera at frame i
    truth_disp = (shapes[j] - shapes[i]) @ cam_i[:, :2].T

    def synthesised(basis_2n):
        d = (basis_2n @ (b[j] - b[i])).reshape(-1, 2)
        return d @ pose[i][:, :2].T

    plain = np.abs(synthesised(ps) - truth_disp).mean()
    restored = np.abs(synthesised(delta_basis(ps, L, ref, w)) - truth_disp).mean()
    expression = np.abs(truth_disp).mean()
    print(f"plain {plain:.3f} restored {restored:.3f} expression {expression:.3f}")
    assert plain > 0.15 * expression  # the pose fit took a real part of the expression
    assert restored < 0.25 * plain


def test_pose_params_round_trip_and_generators(ref):
    w = _weights()
    e, centre = generators(ref, w)
    assert e.shape == (4, len(ref), 2)
    # A small rotation about the centre moves points along the rotation generator.
    th = 1e-4
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    moved = (ref - centre) @ rot.T + centre
    np.testing.assert_allclose((moved - ref) / th, e[3], atol=1e-2)
    m = np.array([[[2.0, 0.0, 5.0], [0.0, 2.0, 7.0]]])
    prm = pose_params(m, centre)
    np.testing.assert_allclose(prm[0, :2], 2.0 * centre + [5.0, 7.0])
    np.testing.assert_allclose(prm[0, 2:], [np.log(2.0), 0.0], atol=1e-12)


def test_without_shape_pose_the_basis_is_the_shape_modes(ref):
    ps = np.linalg.qr(np.random.default_rng(1).normal(size=(2 * len(ref), 4)))[0]
    np.testing.assert_array_equal(delta_basis(ps, None, ref, _weights()), ps.astype(np.float32))


def test_too_few_frames_is_a_usage_error(ref):
    codes = [np.zeros((20, 6))]
    poses = [np.tile(np.eye(2, 3), (20, 1, 1))]
    with pytest.raises(UsageError, match="too few frames"):
        fit_shape_pose(codes, poses, ref, _weights(), fps=[FPS])


def test_head_poses_take_the_expressions_share_out(ref):
    w = _weights()
    _, centre = generators(ref, w)
    lp = np.eye(4, dtype=np.float32)  # b = a: each parameter one of the similarity's own
    a = np.array([[1.5, -2.0, 0.03, 0.02], [0.0, 0.0, 0.0, 0.0]])
    cam = _camera(2, np.random.default_rng(3))
    # The pose fit sees the camera after the expression's similarity S(a) in the reference frame.
    s = np.exp(a[:, 2])
    sa = np.zeros((2, 2, 3))
    sa[:, 0, 0], sa[:, 0, 1] = s * np.cos(a[:, 3]), -s * np.sin(a[:, 3])
    sa[:, 1, 0], sa[:, 1, 1] = s * np.sin(a[:, 3]), s * np.cos(a[:, 3])
    sa[:, :, 2] = centre + a[:, :2] - np.einsum("fij,j->fi", sa[:, :, :2], centre)
    seen = np.empty_like(cam)
    seen[:, :, :2] = cam[:, :, :2] @ sa[:, :, :2]
    seen[:, :, 2] = np.einsum("fij,fj->fi", cam[:, :, :2], sa[:, :, 2]) + cam[:, :, 2]
    got = head_poses(seen, a, lp, ref, w)
    np.testing.assert_allclose(got, cam, atol=1e-9)
    np.testing.assert_allclose(head_poses(seen[0], a[0], lp, ref, w), cam[0], atol=1e-9)
