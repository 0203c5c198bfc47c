"""Similarity estimates and algebra (espace_live.face.geometry)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from espace_live.errors import InputError
from espace_live.face.geometry import (
    apply_similarity,
    compose_similarity,
    generalized_procrustes,
    invert_similarity,
    procrustes,
    rotation_matrix,
    similarity_matrix,
    similarity_params,
    umeyama,
)


@pytest.fixture(scope="module")
def shape() -> np.ndarray:
    rng = np.random.default_rng(1)
    return rng.normal(0, 50, (40, 2)) + np.array([300.0, 200.0])


@pytest.mark.parametrize("seed", range(5))
def test_procrustes_recovers_a_known_similarity(shape: np.ndarray, seed: int) -> None:
    rng = np.random.default_rng(seed)
    s, angle, t = rng.uniform(0.3, 3), rng.uniform(-math.pi, math.pi), rng.uniform(-200, 200, 2)
    target = s * shape @ rotation_matrix(angle).T + t
    es, er, et = procrustes(shape, target)
    assert es == pytest.approx(s, rel=1e-12)
    np.testing.assert_allclose(er, rotation_matrix(angle), atol=1e-12)
    np.testing.assert_allclose(et, t, atol=1e-9)
    m = umeyama(shape, target)
    np.testing.assert_allclose(apply_similarity(m, shape), target, atol=1e-9)
    ps, pa, pt = similarity_params(m)
    assert ps == pytest.approx(s) and pa == pytest.approx(angle) and np.allclose(pt, t)


def test_procrustes_never_returns_a_reflection(shape: np.ndarray) -> None:
    mirrored = shape * [-1.0, 1.0]
    s, r, _ = procrustes(shape, mirrored)
    assert np.linalg.det(r) == pytest.approx(1.0)
    assert s > 0
    # It is the best proper rotation: no angle on a fine grid does better.
    pc, qc = shape - shape.mean(0), mirrored - mirrored.mean(0)
    best = s * pc @ r.T
    err = np.sum((best - qc) ** 2)
    for angle in np.linspace(-math.pi, math.pi, 721):
        for scale in (0.5 * s, s, 1.5 * s):
            other = scale * pc @ rotation_matrix(angle).T
            assert np.sum((other - qc) ** 2) >= err - 1e-6


def test_rigid_estimate_keeps_unit_scale(shape: np.ndarray) -> None:
    target = 2.0 * shape @ rotation_matrix(0.3).T + 5
    s, r, _ = procrustes(shape, target, with_scale=False)
    assert s == 1.0
    np.testing.assert_allclose(r, rotation_matrix(0.3), atol=1e-12)


def test_least_squares_with_noise_beats_perturbations(shape: np.ndarray) -> None:
    rng = np.random.default_rng(7)
    target = 1.3 * shape @ rotation_matrix(-0.7).T + [10, -4] + rng.normal(0, 2, shape.shape)
    m = umeyama(shape, target)
    err = np.sum((apply_similarity(m, shape) - target) ** 2)
    for _ in range(200):
        dm = m.copy()
        s, a, t = similarity_params(m)
        dm = similarity_matrix(
            s * (1 + rng.normal(0, 1e-3)), a + rng.normal(0, 1e-3), t + rng.normal(0, 0.05, 2)
        )
        assert np.sum((apply_similarity(dm, shape) - target) ** 2) >= err


def test_matrix_algebra(shape: np.ndarray) -> None:
    a = similarity_matrix(1.7, 0.4, (3.0, -2.0))
    b = similarity_matrix(0.6, rotation_matrix(-1.1), np.array([10.0, 5.0]))
    np.testing.assert_allclose(
        apply_similarity(compose_similarity(a, b), shape),
        apply_similarity(a, apply_similarity(b, shape)),
        atol=1e-9,
    )
    np.testing.assert_allclose(
        apply_similarity(invert_similarity(a), apply_similarity(a, shape)), shape, atol=1e-9
    )
    f32 = apply_similarity(a, shape.astype(np.float32))
    assert f32.dtype == np.float32


def test_generalized_procrustes_aligns_similar_shapes(shape: np.ndarray) -> None:
    rng = np.random.default_rng(3)
    shapes = []
    for _ in range(12):
        m = similarity_matrix(rng.uniform(0.5, 2), rng.uniform(-1, 1), rng.uniform(-50, 50, 2))
        shapes.append(apply_similarity(m, shape + rng.normal(0, 0.5, shape.shape)))
    aligned, mean, transforms = generalized_procrustes(np.array(shapes))
    assert aligned.shape == (12, 40, 2) and mean.shape == (40, 2) and transforms.shape == (12, 2, 3)
    np.testing.assert_allclose(mean.mean(axis=0), 0.0, atol=1e-9)
    # Aligned shapes agree with each other to about the noise, far below the shape's spread.
    spread = np.sqrt(np.mean(np.sum((aligned - mean) ** 2, axis=2)))
    assert spread < 2.0
    # The mean is the base shape up to a similarity.
    m = umeyama(shape, mean)
    assert np.sqrt(np.mean(np.sum((apply_similarity(m, shape) - mean) ** 2, axis=1))) < 1.0
    for k in range(12):
        np.testing.assert_allclose(
            apply_similarity(transforms[k], shapes[k]), aligned[k], atol=1e-9
        )


def test_bad_input_raises() -> None:
    with pytest.raises(InputError):
        procrustes(np.zeros((5, 3)), np.zeros((5, 3)))
    with pytest.raises(InputError):
        procrustes(np.zeros((5, 2)), np.zeros((4, 2)))
    with pytest.raises(InputError):
        procrustes(np.ones((5, 2)), np.zeros((5, 2)))
    with pytest.raises(InputError):
        invert_similarity(np.zeros((2, 3)))
