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
    fit_shape_pose_across,
    generators,
    head_poses,
    pose_params,
    style_pose_change,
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


def _similarity(v: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """(2, 3) reference-frame similarity x → c + s·R(x − c) + t of v = (tx, ty, log s, rot)."""
    s = np.exp(v[2])
    a = s * np.array([[np.cos(v[3]), -np.sin(v[3])], [np.sin(v[3]), np.cos(v[3])]])
    return np.column_stack([a, centre + v[:2] - a @ centre])


def _styled_takes(ref, basis, rng, *, head: np.ndarray | None = None, n_frames: int = 450):
    """Three takes of one text aligned frame by frame, each in its own style (its gains and
    level of the text's controls) under its own camera; ``head`` (3, 3, 4) moves each style's
    head by a similarity linear in its controls (x, y, log scale, rotation per control)."""
    _, centre = generators(ref, _weights())
    t = np.arange(n_frames) / FPS
    content = np.stack([np.sin(2 * np.pi * rng.uniform(1, 3) * t + rng.uniform(0, 6))
                        for _ in range(3)], 1)
    takes = []
    for k in range(3):
        ctl = content * rng.uniform(0.3, 1.5, 3) + rng.uniform(-0.5, 0.5, 3)
        shapes = ref[None] + np.einsum("fk,knd->fnd", ctl, basis)
        if head is not None:
            moves = [_similarity(v, centre) for v in ctl @ head[k]]
            shapes = np.stack([x @ m[:, :2].T + m[:, 2] for x, m in zip(shapes, moves,
                                                                       strict=True)])
        cam = _camera(n_frames, rng)
        pts = np.einsum("fij,fnj->fni", cam[:, :, :2], shapes) + cam[:, None, :, 2]
        takes.append((pts, shapes, cam))
    return takes


def _across(ref, takes):
    w = _weights()
    normed = [_normalise(p, ref, w) for p, _, _ in takes]
    n_frames = len(takes[0][0])
    allx = np.concatenate([x for x, _ in normed]).reshape(-1, 2 * len(ref)) - ref.ravel()
    ps = np.linalg.svd(allx, full_matrices=False)[2][:6].T
    codes = np.stack([(x.reshape(n_frames, -1) - ref.ravel()) @ ps for x, _ in normed])
    poses = np.stack([p for _, p in normed])
    return ps, codes, poses


def _restyle_error(ref, takes, ps, codes, poses, L, M, *, s=0, t=1, frames=(50, 200, 300)):
    """Mean point error of frames of take s restyled into take t (under take s's camera), and
    the mean size of the change."""
    w = _weights()
    e, _ = generators(ref, w)
    err = size = 0.0
    for i in frames:
        (_, shapes_s, cam_s), (_, shapes_t, _) = takes[s], takes[t]
        truth_disp = (shapes_t[i] - shapes_s[i]) @ cam_s[i][:, :2].T
        db = codes[t, i] - codes[s, i]
        d = delta_basis(ps, L, ref, w) @ db
        if M is not None:
            a = style_pose_change(M, codes[s, i], db, np.eye(3)[s], np.eye(3)[t])
            d = d + e.reshape(4, -1).T @ a
        got = d.reshape(-1, 2) @ poses[s, i][:, :2].T
        err += np.abs(got - truth_disp).mean() / len(frames)
        size += np.abs(truth_disp).mean() / len(frames)
    return err, size


def test_l_across_takes_restores_the_expression_each_style_shows(ref):
    """L from the differences between aligned takes restores what the pose fit took."""
    rng = np.random.default_rng(11)
    takes = _styled_takes(ref, _expressions(ref, rng), rng)
    ps, codes, poses = _across(ref, takes)
    L, M = fit_shape_pose_across(codes, poses, ref, _weights(), fps=FPS)
    assert L.shape == (6, 4) and M.shape == (3, 6, 4)
    plain, size = _restyle_error(ref, takes, ps, codes, poses, None, None)
    restored, _ = _restyle_error(ref, takes, ps, codes, poses, L, M)
    print(f"plain {plain:.3f} restored {restored:.3f}")
    assert plain > 0.15 * size
    assert restored < 0.25 * plain


def test_each_styles_own_head_motion_is_given_back(ref):
    """A style that moves the head its own way with what it shows (the others keep it still):
    the shared L alone cannot give the motion back, L with each style's own share can."""
    rng = np.random.default_rng(5)
    head = np.zeros((3, 3, 4))
    head[1, 0] = [0.0, 1.5, 0.0, 0.03]  # style 1 tilts and lifts the head with control 0
    takes = _styled_takes(ref, _expressions(ref, rng), rng, head=head)
    ps, codes, poses = _across(ref, takes)
    L, M = fit_shape_pose_across(codes, poses, ref, _weights(), fps=FPS)
    for s, t in ((0, 1), (0, 2), (2, 1)):
        shared, size = _restyle_error(ref, takes, ps, codes, poses, L, None, s=s, t=t)
        own, _ = _restyle_error(ref, takes, ps, codes, poses, L, M, s=s, t=t)
        print(f"{s}→{t}: shared {shared:.3f} with each style's own {own:.3f} (change {size:.3f})")
        assert own < 0.5 * shared, (s, t)


def test_l_across_takes_needs_two_takes(ref):
    with pytest.raises(UsageError, match="two or more takes"):
        fit_shape_pose_across(np.zeros((1, 50, 6)), np.zeros((1, 50, 2, 3)), ref, _weights(),
                              fps=FPS)
