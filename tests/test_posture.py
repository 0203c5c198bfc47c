"""The head's posture in y: measured about a running rest, and turned back into a head motion."""

from __future__ import annotations

import numpy as np

from espace_live.learn.posture import (
    REST_FRAMES,
    PostureFrame,
    RunningRest,
    head_similarity,
    posture_codes,
    rest_of,
    take_postures,
    training_postures,
)

FRAME = PostureFrame(point=(50.0, 40.0), iod=60.0)


def _pose(scale: float, angle: float, tx: float, ty: float) -> np.ndarray:
    c, s = scale * np.cos(angle), scale * np.sin(angle)
    return np.array([[c, -s, tx], [s, c, ty]])


def test_a_head_at_rest_has_no_posture_and_a_nod_is_measured_in_iod() -> None:
    base = _pose(2.0, 0.1, 100.0, 80.0)
    poses = np.stack([base] * 10)
    rest = rest_of(poses, FRAME)
    assert np.allclose(posture_codes(poses, rest, FRAME), 0.0, atol=1e-9)
    # The head moves down by 0.1 IOD in its own frame and turns by 0.05 rad.
    delta = np.array([0.0, 0.05, 0.0, 0.1])
    moved = head_similarity(delta, base, FRAME)
    pose2 = np.hstack([moved[:, :2] @ base[:, :2],
                       (moved[:, :2] @ base[:, 2] + moved[:, 2])[:, None]])
    got = posture_codes(pose2[None], rest, FRAME)[0]
    assert np.allclose(got, delta, atol=1e-9)


def test_head_similarity_keeps_the_pose_points_centre_for_a_pure_rotation() -> None:
    base = _pose(1.5, -0.3, 20.0, 10.0)
    h = head_similarity(np.array([0.02, 0.1, 0.0, 0.0]), base, FRAME)
    centre = base[:, :2] @ np.array(FRAME.point) + base[:, 2]
    assert np.allclose(h[:, :2] @ centre + h[:, 2], centre)


def test_the_running_rest_lets_a_slow_drift_go_and_keeps_a_quick_nod() -> None:
    t = np.arange(300)
    # A camera drifting 2 px a frame to the right, and a 4-frame nod down at frame 200.
    ty = np.where((t >= 200) & (t < 204), 12.0, 0.0)
    poses = np.stack([_pose(2.0, 0.0, 100.0 + 2.0 * i, 80.0 + ty[i]) for i in t])
    post = take_postures(poses, FRAME)
    drift_x = post[150:190, 2]
    assert np.allclose(drift_x, drift_x[0], atol=1e-3)  # a steady lag, not a growing offset
    assert abs(drift_x[0]) < 2.0 * REST_FRAMES / (2.0 * 60.0) + 1e-6
    assert post[202, 3] > 0.05  # the nod shows, in IOD (12 px at scale 2, IOD 60: 0.1)
    assert abs(post[260, 3]) < 0.01  # and is gone after it


def test_a_gap_restarts_the_rest() -> None:
    poses = np.stack([_pose(2.0, 0.0, 100.0, 80.0)] * 5 + [np.full((2, 3), np.nan)]
                     + [_pose(2.0, 0.0, 300.0, 80.0)] * 5)
    post = take_postures(poses, FRAME)
    assert np.isnan(post[5]).all()
    assert np.allclose(post[6:], 0.0, atol=1e-9)  # a new rest, not the old head's


def test_running_rest_matches_take_postures() -> None:
    rng = np.random.default_rng(0)
    poses = np.stack([_pose(2.0 + 0.01 * rng.standard_normal(), 0.02 * rng.standard_normal(),
                            100 + rng.standard_normal(), 80 + rng.standard_normal())
                      for _ in range(40)])
    live = RunningRest(FRAME)
    assert np.allclose(np.stack([live.update(p) for p in poses]), take_postures(poses, FRAME))


def test_training_postures_take_a_slow_camera_out_and_keep_the_nods() -> None:
    fps = 30.0
    t = np.arange(450) / fps
    # A camera swaying 40 px at 0.3 Hz (what a causal running rest keeps most of), and nods of
    # 6 px at 3 Hz (a stressed syllable's).
    sway = 40.0 * np.sin(2 * np.pi * 0.3 * t)
    nod = 6.0 * np.sin(2 * np.pi * 3.0 * t)
    poses = np.stack([_pose(2.0, 0.0, 100.0 + sway[i], 80.0 + nod[i]) for i in range(len(t))])
    post = training_postures(poses, FRAME, fps=fps)
    iod_px = 2.0 * FRAME.iod
    inner = slice(30, -30)
    assert np.abs(post[inner, 2]).max() < 0.06 * 40.0 / iod_px  # the sway: under 6 % is left
    causal = take_postures(poses, FRAME)
    assert np.abs(causal[inner, 2]).max() > 0.5 * 40.0 / iod_px  # the running rest keeps it
    corr = np.corrcoef(post[inner, 3], nod[inner])[0, 1]
    assert corr > 0.95 and np.std(post[inner, 3]) > 0.6 * np.std(nod / iod_px)


def test_training_postures_leave_faceless_frames_out() -> None:
    poses = np.stack([_pose(2.0, 0.0, 100.0 + i, 80.0) for i in range(40)])
    poses[20] = np.nan
    post = training_postures(poses, FRAME, fps=30.0)
    assert np.isnan(post[20]).all()
    assert np.isfinite(post[:20]).all() and np.isfinite(post[21:]).all()
