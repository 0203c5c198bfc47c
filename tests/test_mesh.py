"""Tests of espace_live.face.mesh: the subset, its regions, the fixed triangulation, IOD."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from espace_live.face import mesh

ROOT = Path(__file__).resolve().parent.parent


def _cross(shape: np.ndarray, tri: np.ndarray) -> np.ndarray:
    a, b, c = shape[tri[:, 0]], shape[tri[:, 1]], shape[tri[:, 2]]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])


def _polygon_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


@pytest.fixture(scope="module")
def astronaut_face() -> np.ndarray:
    data = pytest.importorskip("skimage.data")
    from espace_live.face.landmarker import FaceLandmarker

    return FaceLandmarker().detect(data.astronaut())[0].landmarks


def test_subset_is_unique_and_holds_the_named_points() -> None:
    s = mesh.SUBSET
    assert s.dtype == np.int64 and s.ndim == 1
    assert len(set(s.tolist())) == len(s)
    assert s.min() >= 0 and s.max() < 468
    for i in (13, 14, 33, 263, 1, 152, 61, 291):
        assert i in s
    with pytest.raises(ValueError):
        s[0] = 1  # read-only


def test_regions_partition_the_subset() -> None:
    names = ("face_oval", "right_brow", "left_brow", "right_eye", "left_eye", "nose",
             "outer_lips", "inner_lips")
    for n in names:
        assert n in mesh.REGIONS
    cat = np.concatenate([mesh.REGIONS[n] for n in mesh.REGION_NAMES])
    np.testing.assert_array_equal(cat, mesh.SUBSET)
    for n in mesh.REGION_NAMES:
        np.testing.assert_array_equal(mesh.SUBSET[mesh.REGION_POSITIONS[n]], mesh.REGIONS[n])
    assert mesh.REGIONS["right_eye"][0] == 33 and mesh.REGIONS["left_eye"][0] == 263
    assert {13, 14} <= set(mesh.REGIONS["inner_lips"].tolist())


def test_regions_lie_where_they_should(astronaut_face: np.ndarray) -> None:
    p = astronaut_face
    c = {n: p[mesh.REGIONS[n]].mean(axis=0) for n in mesh.REGION_NAMES}
    assert c["right_eye"][0] < c["nose"][0] < c["left_eye"][0]
    assert c["right_brow"][1] < c["right_eye"][1] < c["nose"][1] < c["outer_lips"][1]
    # Inner lips sit inside the outer lips; the oval encloses every other region.
    assert np.ptp(p[mesh.REGIONS["inner_lips"]][:, 0]) < np.ptp(p[mesh.REGIONS["outer_lips"]][:, 0])
    oval = p[mesh.REGIONS["face_oval"]]
    for n in mesh.REGION_NAMES:
        if n != "face_oval":
            pts = p[mesh.REGIONS[n]]
            assert (pts.min(axis=0) > oval.min(axis=0)).all()
            assert (pts.max(axis=0) < oval.max(axis=0)).all()


def test_triangulation_is_stored_and_deterministic() -> None:
    tri = mesh.triangles()
    assert tri.dtype == np.int64 and tri.shape[1] == 3 and len(tri) > 200
    assert tri.min() == 0 and tri.max() == len(mesh.SUBSET) - 1
    assert set(np.unique(tri).tolist()) == set(range(len(mesh.SUBSET)))  # every point used
    np.testing.assert_array_equal(mesh.compute_triangulation(mesh.reference_shape()), tri)
    np.testing.assert_array_equal(mesh.triangles_468(), mesh.SUBSET[tri])
    assert len({tuple(sorted(t)) for t in tri.tolist()}) == len(tri)


def test_triangles_tile_the_face_without_folds(astronaut_face: np.ndarray) -> None:
    tri = mesh.triangles()
    for shape in (mesh.reference_shape(), mesh.subset(astronaut_face)):
        shape = shape.astype(np.float64)
        cross = _cross(shape, tri)
        assert (cross < 0).all()  # counter-clockwise on screen, none folded
        # No holes or overlaps: the triangles' areas add up to the oval's.
        oval = shape[mesh.REGION_POSITIONS["face_oval"]]
        assert float(np.abs(cross).sum() / 2) == pytest.approx(_polygon_area(oval), rel=1e-6)


def test_no_triangle_bridges_the_lips() -> None:
    tri = mesh.triangles_468()
    inner = mesh.REGIONS["inner_lips"].tolist()
    upper = set(inner[1:10]) | set(mesh.REGIONS["outer_lips"][1:10].tolist())
    lower = set(inner[11:]) | set(mesh.REGIONS["outer_lips"][11:].tolist())
    for t in tri.tolist():
        s = set(t)
        # A triangle may touch both lips only through the inner mouth line (mouth interior).
        if s & upper and s & lower:
            assert s <= set(inner), t


def test_iod_and_mouth_opening(astronaut_face: np.ndarray) -> None:
    d = mesh.iod(astronaut_face)
    assert isinstance(d, float)
    assert d == pytest.approx(float(np.linalg.norm(astronaut_face[33] - astronaut_face[263])))
    assert 60 < d < 100  # her face box is 95 px wide
    stack = np.stack([astronaut_face, astronaut_face * 2])
    np.testing.assert_allclose(mesh.iod(stack), [d, 2 * d], rtol=1e-6)
    assert mesh.mouth_opening(astronaut_face) >= 0
    assert mesh.subset(stack).shape == (2, len(mesh.SUBSET), 2)


def test_docs_list_every_region() -> None:
    text = (ROOT / "docs" / "mesh.md").read_text()
    for name in mesh.REGION_NAMES:
        m = re.search(rf"\| `{name}` \| (\d+) \| [^|]+ \| ([\d, ]+) \|", text)
        assert m, name
        listed = [int(v) for v in m.group(2).split(",")]
        assert listed == mesh.REGIONS[name].tolist(), name
