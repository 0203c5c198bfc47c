"""Aligning takes without sound by the lips (espace_live.learn.lips)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from espace_live.errors import InputError
from espace_live.face.mesh import subset, subset_positions
from espace_live.learn import lips
from espace_live.learn.align import linear_stretch_map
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


def _mouth_out_of_step(points: np.ndarray, k: int) -> np.ndarray:
    """The take with its mouth's motion moved ``k`` thirds of the take along (around its end):
    lips that move, as under a moustache, but not with what this take says."""
    out = points.copy()
    mouth = subset_positions(sorted({i for pair in (*lips.OPENINGS_468, *lips.WIDTHS_468)
                                     for i in pair}))
    order = np.roll(np.arange(len(points)), k * len(points) // 3)
    centre = points[:, mouth].mean(axis=1, keepdims=True)
    out[:, mouth] = centre + (points[order][:, mouth] - centre[order])
    return out


def _retimed(points: np.ndarray, rate: float, wobble: float) -> np.ndarray:
    j = np.arange(int(len(points) * rate))
    f = j / rate + wobble * np.sin(2 * np.pi * j / len(j))
    return np.clip(np.round(f), 0, len(points) - 1).astype(int)


@pytest.fixture(scope="module")
def three_takes(synthetic_takes: list) -> list[tuple[np.ndarray, np.ndarray]]:
    """The three synthetic takes of one passage (their own tempos): ground-truth points in
    subset order and content time."""
    out = []
    for t in synthetic_takes:
        with np.load(t.path.with_suffix(".npz")) as z:
            out.append((subset(z["landmarks"]).astype(np.float64), z["content_time"]))
    return out


def test_the_lips_are_trusted_where_the_takes_agree(three_takes: list) -> None:
    got = lips.align_takes_by_lips([p for p, _ in three_takes], [30.0] * 3)
    assert [g.by for g in got] == ["reference", "lips", "lips"]
    n_ref = len(three_takes[0][0])
    assert np.array_equal(got[0].pairs, np.stack([np.arange(n_ref)] * 2, axis=1))
    ct_ref = three_takes[0][1]
    for g, (pts, ct) in zip(got[1:], three_takes[1:], strict=True):
        assert g.disagreement < max(g.correction, lips.AGREE_S * 30.0)
        assert np.array_equal(g.pairs, lips.align_by_lips(three_takes[0][0], pts, fps_ref=30.0,
                                                          fps_take=30.0))
        assert alignment_error(g.pairs, ct_ref, ct, 30.0) <= 1.5


def test_lips_out_of_step_with_the_takes_are_stretched_linearly(three_takes: list) -> None:
    takes = [_mouth_out_of_step(p, k) for k, (p, _) in enumerate(three_takes)]
    got = lips.align_takes_by_lips(takes, [30.0] * 3)
    assert [g.by for g in got] == ["reference", "linear", "linear"]
    for g, t in zip(got[1:], takes[1:], strict=True):
        assert g.disagreement >= max(g.correction, lips.AGREE_S * 30.0)
        assert np.array_equal(g.pairs, linear_stretch_map(len(t), len(takes[0])))


def test_two_takes_are_aligned_by_the_lips_untested(points: np.ndarray) -> None:
    f = _retimed(points, 1.15, 4.0)
    got = lips.align_takes_by_lips([points[f], points], [30.0, 30.0], reference=1)
    assert [g.by for g in got] == ["lips", "reference"] and np.isnan(got[0].disagreement)
    with pytest.raises(InputError):
        lips.align_takes_by_lips([points], [30.0, 25.0])
