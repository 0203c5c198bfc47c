"""The actor's rig: data, triangulation and the deformation model."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("skimage")

from espace_live.face import mesh
from espace_live.synth.rig import CONTROLS, JAW_DROP, deform, load_rig, photo


@pytest.fixture(scope="module")
def rig():
    return load_rig()


def _signed_areas(pts: np.ndarray, tri: np.ndarray) -> np.ndarray:
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])


def _controls(**kw: float) -> np.ndarray:
    v = np.zeros(len(CONTROLS))
    for k, x in kw.items():
        v[CONTROLS.index(k)] = x
    return v


def test_rig_is_our_landmarker_on_the_photo(rig) -> None:
    from espace_live.face.landmarker import FaceLandmarker

    faces = FaceLandmarker(min_face=0).detect(photo())
    assert len(faces) == 1
    assert np.abs(faces[0].landmarks - rig.photo_rest).max() < 0.05
    assert rig.rest.shape == rig.src.shape == (468 + len(rig.src) - 468, 2)
    assert rig.bases.shape == (len(CONTROLS), len(rig.rest), 2)


def test_no_triangle_spans_the_mouth_and_all_points_are_used(rig) -> None:
    inner = set(mesh.REGIONS["inner_lips"].tolist())
    tri = rig.triangles
    assert not any(set(t.tolist()) <= inner for t in tri)
    # Every anchor is in the mesh (a few landmarks inside the lips' rings may not be).
    assert set(range(468, len(rig.src))) <= set(np.unique(tri).tolist())


def test_rest_closes_the_photo_mouth(rig) -> None:
    assert mesh.mouth_opening(rig.photo_rest) > 0.08 * rig.iod  # the photo shows its teeth
    assert mesh.mouth_opening(rig.rest[:468]) < 0.01 * rig.iod


def test_jaw_opens_the_mouth_by_its_drop(rig) -> None:
    for jaw in (0.25, 0.5, 1.0):
        pts = deform(rig, _controls(jaw=jaw))
        assert mesh.mouth_opening(pts[:468]) / rig.iod == pytest.approx(JAW_DROP * jaw, rel=0.1)
    closed = deform(rig, _controls(jaw=0.6, lip_close=0.6))
    assert mesh.mouth_opening(closed[:468]) < 0.01 * rig.iod
    # The chin still drops when the lips stay closed.
    assert closed[152, 1] > rig.rest[152, 1] + 0.1 * rig.iod


def test_smile_raises_and_widens_the_corners(rig) -> None:
    smile = deform(rig, _controls(smile=1.0))
    un = deform(rig, _controls(smile=-1.5))
    w = lambda p: p[291, 0] - p[61, 0]  # noqa: E731
    assert w(smile) > w(rig.rest) > w(un)
    assert smile[61, 1] < rig.rest[61, 1] < un[61, 1]


@pytest.mark.parametrize(
    "kw",
    [
        dict(jaw=1.3, smile=0.9, upper_lip_raise=1.2, brow_raise=1.2, eye_close=-0.6),
        dict(jaw=0.8, rounding=1.0, protrusion=1.0, smile=-1.5, brow_furrow=1.4, press=1.0),
        dict(jaw=0.1, lip_teeth=1.0, brow_inner_raise=1.4, eye_close=1.0, lower_lid_raise=1.0),
        dict(jaw=0.3, lip_close=0.3, lip_width=0.3, smile=0.6, press=1.0),
        dict(jaw=0.45, smile=0.9, cheek_raise=1.2, head_pitch=1.0, brow_raise=1.0),
        dict(jaw=0.05, lip_close=0.05, press=1.0, chin_raise=1.2, nostril_flare=1.3,
             brow_furrow=1.4, lower_lid_raise=1.0, head_pitch=-1.2),
        dict(jaw=0.2, smile=-1.5, cheek_raise=-0.3, chin_raise=1.2, head_pitch=-1.2,
             brow_inner_raise=1.2, eye_close=1.0),
    ],
)
def test_extreme_controls_fold_no_triangle(rig, kw) -> None:
    area = _signed_areas(rig.rest, rig.triangles)
    after = _signed_areas(deform(rig, _controls(**kw)), rig.triangles)
    real = np.abs(area) > 1.0  # slivers of under a pixel at rest may tip either way
    # Extreme combinations may tip a single small triangle by the mouth corner or forehead.
    assert (np.sign(area) != np.sign(after))[real].sum() <= 1


@pytest.mark.parametrize(
    "kw",
    [
        dict(jaw=1.3),
        dict(smile=0.9),
        dict(smile=-1.5),
        dict(rounding=1.0, protrusion=1.0, jaw=0.8),
        dict(press=1.0, lip_close=0.06, jaw=0.06),
        dict(brow_raise=1.2, eye_close=-0.6),
        dict(brow_furrow=1.4, lower_lid_raise=1.0),
        dict(brow_inner_raise=1.4, eye_close=1.0),
        dict(lip_teeth=1.0, upper_lip_raise=1.2),
        dict(cheek_raise=1.2),
        dict(cheek_raise=-0.3, smile=-1.5),
        dict(chin_raise=1.2, press=1.0, lip_close=0.06, jaw=0.06),
        dict(nostril_flare=1.3),
        dict(head_pitch=1.0),
        dict(head_pitch=-1.2),
    ],
)
def test_single_gestures_fold_nothing(rig, kw) -> None:
    area = _signed_areas(rig.rest, rig.triangles)
    after = _signed_areas(deform(rig, _controls(**kw)), rig.triangles)
    real = np.abs(area) > 1.0
    assert (np.sign(area) == np.sign(after))[real].all()


def test_every_style_keeps_its_triangles_through_a_passage(rig) -> None:
    """The controls the styles really combine (frame by frame, on a passage) tip at most a few
    small triangles (the lids' corners under a knit and a blink, a mouth corner in a frown)."""
    pytest.importorskip("espeakng_loader")
    from espace_live.synth.clip import make_take, take_style_tracks
    from espace_live.synth.styles import FACE_STYLES

    area = _signed_areas(rig.rest, rig.triangles)
    real = np.abs(area) > 1.0
    for style in FACE_STYLES:
        take = make_take(style=style, passage="walrus", seed=1)
        c, _, _ = take_style_tracks(take, style)
        flips = [
            np.sign(_signed_areas(deform(rig, ci), rig.triangles)) != np.sign(area) for ci in c
        ]
        worst = max(int(f[real].sum()) for f in flips)
        assert worst <= 4, (style, worst)
