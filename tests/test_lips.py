"""Aligning takes without sound by the lips (espace_live.learn.lips)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from espace_live.errors import InputError
from espace_live.face.mesh import subset, subset_positions
from espace_live.learn import lips
from espace_live.learn.report import alignment_error


@pytest.fixture(scope="module")
def points(test_clip: Path) -> np.ndarray:
    """A speaking face's landmarks over a clip (subset order; ground truth of the synthetic
    actor, so the test is about the alignment and not the landmarker)."""
    return subset(np.load(test_clip.with_suffix(".npz"))["landmarks"]).astype(np.float64)


def _warp(n: int) -> np.ndarray:
    """A take read at another, varying tempo: take frame j shows reference frame f(j)."""
    j = np.arange(int(n * 1.15))
    f = j / 1.15 + 4.0 * np.sin(2 * np.pi * j / len(j))
    return np.clip(np.round(f), 0, n - 1).astype(int)


def test_a_retimed_take_maps_back_onto_the_reference(points: np.ndarray) -> None:
    f = _warp(len(points))
    take = points[f]
    take = take + np.array([7.0, -3.0])  # the face elsewhere in the frame
    pairs = lips.align_by_lips(points, take, fps_ref=30.0, fps_take=30.0)
    ct_ref = np.arange(len(points)) / 30.0
    ct_take = f / 30.0
    err = alignment_error(pairs, ct_ref, ct_take, 30.0)
    lin = np.stack([np.round(np.arange(len(f)) * (len(points) - 1) / (len(f) - 1)).astype(int),
                    np.arange(len(f))], axis=1)
    assert err <= 1.5 and err < 0.5 * alignment_error(lin, ct_ref, ct_take, 30.0)
    # every reference frame has a take frame: the training columns need one each
    assert set(pairs[:, 0]) == set(range(len(points))) and set(pairs[:, 1]) == set(range(len(f)))


def test_a_moods_constant_pull_on_the_mouth_does_not_move_the_path(points: np.ndarray) -> None:
    # A smile widens the mouth throughout and a face may be nearer the camera: the features
    # are the take's own deviations, so neither changes them.
    moved = points * 1.3
    corners = subset_positions((61, 291))
    moved[:, corners[0], 0] -= 4.0
    moved[:, corners[1], 0] += 4.0
    a = lips.lip_features(points, fps=30.0)
    b = lips.lip_features(moved, fps=30.0)
    assert np.allclose(a[:, :6], b[:, :6], atol=1e-9) and np.allclose(a[:, 8:], b[:, 8:])
    # (the width only nearly: a fixed push in pixels is not quite fixed in IOD as the head moves)
    assert np.abs(a[:, 6] - b[:, 6]).max() < 0.05 * np.abs(a[:, 6]).max()
    assert not np.allclose(lips.lip_features(points[::-1], fps=30.0), a)  # it sees the mouth


def test_frames_without_a_face_are_filled_and_bad_input_refused(points: np.ndarray) -> None:
    gappy = points.copy()
    gappy[10:14] = np.nan
    assert np.isfinite(lips.lip_features(gappy, fps=30.0)).all()
    with pytest.raises(InputError):
        lips.lip_features(np.full_like(points, np.nan), fps=30.0)
    with pytest.raises(InputError):
        lips.lip_features(points[:, :10], fps=30.0)
    with pytest.raises(InputError):
        lips.lip_features(points[:1], fps=30.0)
