"""The mouth's interior from the person's own takes (espace_live.learn.mouth)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from espace_live.face.mesh import subset_positions
from espace_live.learn import mouth
from espace_live.model import load_model

_IDS = (13, 14, 78, 308, 81, 178, 311, 402)
ROW = dict(zip(_IDS, subset_positions(_IDS).tolist(), strict=True))


def _mouth_points(base: np.ndarray, opening: float) -> np.ndarray:
    """``base`` (n, 2) with the lower inner lip lowered so the middle opening is ``opening``
    inner widths."""
    p = base.copy()
    width = float(np.hypot(*(p[ROW[308]] - p[ROW[78]])))
    for a, b in ((81, 178), (13, 14), (311, 402)):
        p[ROW[b], 1] = p[ROW[a], 1] + opening * width * (1.0 if a == 13 else 0.8)
    return p


@pytest.fixture(scope="module")
def base() -> np.ndarray:
    app = load_model(None).appearance
    return (app.ref_shape * 1.5 + (100.0, 60.0)).astype(np.float64)


def test_the_lip_frame_maps_the_patch_centre_between_the_corners(base: np.ndarray) -> None:
    m = mouth.lip_frame(base)
    pw, ph = mouth.PATCH_SIZE
    centre = m @ np.array([pw / 2, ph / 2, 1.0])
    np.testing.assert_allclose(centre, 0.5 * (base[ROW[78]] + base[ROW[308]]), atol=1e-9)
    # a patch pixel step along x is PATCH_SPAN[0] / pw inner widths along the corners
    width = np.hypot(*(base[ROW[308]] - base[ROW[78]]))
    assert np.hypot(*m[:, 0]) == pytest.approx(mouth.PATCH_SPAN[0] / pw * width)


def test_the_bank_keeps_open_frames_of_each_style_and_round_trips(base: np.ndarray) -> None:
    openings = np.linspace(0.0, 0.5, 40)
    pts = np.stack([_mouth_points(base, o) for o in openings])
    frames = [np.full((400, 500, 3), int(20 + 200 * o), np.uint8) for o in openings]
    bank = mouth.build_mouth_bank([(0, pts, iter(frames)), (1, pts, iter(frames))])
    assert bank is not None and len(bank) == 2 * mouth.PER_STYLE
    assert set(bank.styles.tolist()) == {0, 1}
    assert (bank.shapes[:, 1] >= mouth.OPEN_MIN - 1e-6).all()  # shut frames show nothing
    # each patch is its frame's interior (here: its frame's flat grey level)
    levels = bank.patches.reshape(len(bank), -1).mean(axis=1)
    np.testing.assert_allclose(levels, 20 + 200 * bank.shapes[:, 1], atol=2.0)
    assert mouth.build_mouth_bank([(0, pts[:3], iter(frames[:3]))]) is None  # never open


def test_the_choice_follows_the_shape_and_the_style_without_flicker(base: np.ndarray) -> None:
    openings = np.linspace(0.0, 0.5, 40)
    pts = np.stack([_mouth_points(base, o) for o in openings])
    frames = [np.full((400, 500, 3), int(20 + 200 * o), np.uint8) for o in openings]
    bank = mouth.build_mouth_bank([(0, pts, iter(frames)), (1, pts, iter(frames))])
    assert bank is not None
    picker = mouth.MouthPicker(bank)
    rng = np.random.default_rng(1)
    chosen = []
    for t in range(120):  # a mouth opening slowly, with the tracker's jitter
        o = 0.1 + 0.3 * t / 119 + rng.normal(0, 0.004)
        chosen.append(picker.pick(_mouth_points(base, o), np.array([0.0, 1.0])))
    assert all(bank.styles[i] == 1 for i in chosen)
    assert picker.switches <= mouth.PER_STYLE  # each patch at most once along the way
    assert len(set(chosen)) == picker.switches + 1  # never back and forth
    wide = picker.pick(_mouth_points(base, 0.45), np.array([0.0, 1.0]))
    assert bank.shapes[wide, 1] > 0.3


def test_a_wider_mouth_shows_the_persons_interior_not_a_dark_cavity(base: np.ndarray) -> None:
    from espace_live.synthesis import Synthesizer, build_synthesis_mesh

    app = load_model(None).appearance
    shape = (480, 640, 3)
    pose = np.array([[1.4, -0.1, 170.0], [0.1, 1.4, 70.0]])
    src = (app.ref_shape @ pose[:, :2].T + pose[:, 2]).astype(np.float32)
    patches = np.full((3, mouth.PATCH_SIZE[1], mouth.PATCH_SIZE[0], 3), 235, np.uint8)
    bank = mouth.MouthBank(patches, np.array([[0.2, 0.3, 0.2]] * 3, np.float32),
                           np.array([0, 1, 2], np.int16))
    grey = np.full(shape, 128, np.uint8)
    inner = [ROW[i] for i in (13, 14)]
    dst = src.copy()
    dst[dst[:, 1] > dst[inner[1], 1] - 0.5, 1] += 14.0  # the lower lip and below drop
    m = build_synthesis_mesh(app.ref_shape)
    plain, _ = Synthesizer(m, app.sampler, shape).render(grey, src, dst, pose, None)
    own, _ = Synthesizer(m, app.sampler, shape, mouth=bank).render(
        grey, src, dst, pose, None, target=np.array([0.0, 1.0, 0.0]))
    from espace_live.face import mesh as face_mesh

    region = np.zeros(shape[:2], np.uint8)
    cv2.fillPoly(region, [np.round(dst[face_mesh.REGION_POSITIONS["inner_lips"]])
                          .astype(np.int32)], 1)
    core = cv2.erode(region, np.ones((3, 3), np.uint8)) > 0
    assert core.sum() > 50
    assert plain[core].mean() < 110 < 200 < own[core].mean()  # dark cavity → bright teeth
    outside = cv2.dilate(region, np.ones((9, 9), np.uint8)) == 0
    assert np.array_equal(plain[outside], own[outside])  # nothing else differs


def test_a_trained_model_carries_its_bank(trained_model: tuple[Path, dict]) -> None:
    model = load_model(trained_model[0])
    bank = model.mouth_bank
    assert bank is not None and len(bank) > 0
    assert set(bank.styles.tolist()) <= set(range(len(model.styles)))
    assert bank.patches.dtype == np.uint8 and bank.patches.shape[1:] == (
        mouth.PATCH_SIZE[1], mouth.PATCH_SIZE[0], 3)
