"""Identity embeddings (face/identity.py): alignment onto the template, SFace on real photos."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from espace_live.face.identity import (
    CROP,
    TEMPLATE,
    FaceEmbedder,
    aligned_crop,
    alignment,
    cosine,
    five_points,
)
from espace_live.face.landmarker import FaceLandmarker
from espace_live.face.mesh import SUBSET

skdata = pytest.importorskip("skimage.data")


@pytest.fixture(scope="module")
def astronaut() -> tuple[np.ndarray, np.ndarray]:
    image = skdata.astronaut()
    faces = FaceLandmarker(tracking=False).process(image)
    assert len(faces) == 1
    return image, faces[0].landmarks


@pytest.fixture(scope="module")
def embedder() -> FaceEmbedder:
    return FaceEmbedder()


def test_alignment_is_the_similarity_onto_the_template() -> None:
    assert np.allclose(alignment(TEMPLATE), [[1, 0, 0], [0, 1, 0]], atol=1e-9)
    angle, scale, shift = np.deg2rad(25.0), 2.5, np.array([300.0, 120.0])
    rot = scale * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    moved = TEMPLATE @ rot.T + shift
    m = alignment(moved)
    assert np.allclose(moved @ m[:, :2].T + m[:, 2], TEMPLATE, atol=1e-9)
    half = alignment(moved, size=CROP // 2)
    assert np.allclose(moved @ half[:, :2].T + half[:, 2], TEMPLATE / 2, atol=1e-9)


def test_five_points_from_the_mesh_and_from_its_subset_agree(astronaut: tuple) -> None:
    _, landmarks = astronaut
    five = five_points(landmarks)
    assert np.allclose(five, five_points(landmarks[SUBSET]))
    assert five[0, 0] < five[1, 0] and five[3, 0] < five[4, 0]  # image-left first
    assert five[0, 1] < five[2, 1] < five[3, 1]  # eyes above the nose above the mouth
    with pytest.raises(ValueError, match="must be"):
        five_points(landmarks[:10])


def test_the_crop_puts_the_face_on_the_template(astronaut: tuple) -> None:
    image, landmarks = astronaut
    crop = aligned_crop(image, landmarks)
    assert crop.shape == (CROP, CROP, 3) and crop.dtype == np.uint8
    again = FaceLandmarker(tracking=False).process(
        cv2.copyMakeBorder(crop, 56, 56, 56, 56, cv2.BORDER_CONSTANT))
    assert again, "no face found in the aligned crop"
    got = five_points(again[0].landmarks) - 56
    five = five_points(landmarks)
    m = alignment(five)
    assert np.abs(got - (five @ m[:, :2].T + m[:, 2])).max() < 2.0  # the warp is the alignment
    assert np.abs(got - TEMPLATE).max() < 8.0  # and it lands near the template (a smiling face)


def test_embeddings_tell_the_astronaut_from_other_people(
    astronaut: tuple, embedder: FaceEmbedder
) -> None:
    image, landmarks = astronaut
    e = embedder.embed(image, landmarks)
    assert e.shape == (128,) and e.dtype == np.float32
    assert abs(float(np.linalg.norm(e)) - 1) < 1e-5
    # The same face turned, scaled, darker and in grey stays close.
    h, w = image.shape[:2]
    m = cv2.getRotationMatrix2D((w / 2, h / 2), 12, 0.7)
    turned = (cv2.warpAffine(image, m, (w, h)) * 0.6).astype(np.uint8)
    grey = np.repeat(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)[..., None], 3, axis=2)
    lm = FaceLandmarker(tracking=False)
    for other in (turned, grey):
        faces = lm.process(other)
        assert cosine(embedder.embed(other, faces[0].landmarks), e) > 0.7
    # Other people: the cameraman and the faces of lfw_subset, upscaled.
    camera = np.repeat(skdata.camera()[..., None], 3, axis=2)
    faces = lm.process(camera)
    assert faces and cosine(embedder.embed(camera, faces[0].landmarks), e) < 0.35
    sims = []
    for face in skdata.lfw_subset()[:20]:
        big = cv2.resize((face * 255).astype(np.uint8), (200, 200), interpolation=cv2.INTER_CUBIC)
        rgb = np.repeat(cv2.copyMakeBorder(big, 60, 60, 60, 60, cv2.BORDER_CONSTANT,
                                           value=128)[..., None], 3, axis=2)
        found = lm.process(rgb)
        if found:
            sims.append(cosine(embedder.embed(rgb, found[0].landmarks), e))
    assert len(sims) >= 15 and max(sims) < 0.35


def test_cosine() -> None:
    a = np.array([1.0, 0.0])
    assert cosine(a, 3 * a) == pytest.approx(1.0)
    assert cosine(a, np.array([0.0, 2.0])) == pytest.approx(0.0)
    assert cosine(a, np.zeros(2)) == 0.0
