"""The appearance model (espace_live.learn.appearance) on synthetic faces with known structure.

Shapes: the astronaut's subset points (``mesh.reference_shape()``) plus a known low-rank shape
model (modes orthogonal to the similarities), each frame moved by a random similarity; a few
frames have no face. Textures: a known low-rank model per channel, or the astronaut photo itself
warped by each frame's similarity.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from skimage import data as skdata

from espace_live.errors import InputError, UsageError
from espace_live.face import mesh
from espace_live.face.geometry import (
    apply_similarity,
    similarity_basis,
    similarity_matrix,
    umeyama,
)
from espace_live.face.warp import build_sampler, sample_texture
from espace_live.learn import appearance as A

F = 60
MISSING = (3, 17)
SHAPE_SD = np.array([6.0, 4.0, 2.0, 1.0])
TEX_SD = np.array([[20.0, 8.0, 3.0], [15.0, 6.0, 2.0], [10.0, 5.0, 1.0]])  # per channel


def _similarity_complement(points: np.ndarray) -> np.ndarray:
    q, _ = np.linalg.qr(similarity_basis(points)[0], mode="complete")
    return q[:, 4:]


def _random_similarity(rng: np.random.Generator) -> np.ndarray:
    return similarity_matrix(
        rng.uniform(0.8, 1.25), rng.uniform(-0.3, 0.3), rng.uniform(-30, 30, 2) + 40
    )


@pytest.fixture(scope="module")
def synthetic() -> dict:
    rng = np.random.default_rng(1)
    ref = mesh.reference_shape().astype(np.float64)
    n = len(ref)
    comp = _similarity_complement(ref)
    modes = comp @ np.linalg.qr(rng.normal(size=(comp.shape[1], 4)))[0]
    # Like real expressions, the modes leave the pose points (forehead, nose ridge) in place.
    modes[np.repeat(np.isin(mesh.SUBSET, mesh.RIGID_468), 2)] = 0.0
    modes = np.linalg.qr(modes)[0]
    coef = rng.normal(size=(F, 4)) * SHAPE_SD
    local = ref[None] + (coef @ modes.T).reshape(F, n, 2)
    sims = [_random_similarity(rng) for _ in range(F)]
    shapes = np.stack([apply_similarity(m, s) for m, s in zip(sims, local, strict=True)])
    shapes[list(MISSING)] = np.nan
    ref_shape, ref_size = A.reference_frame(shapes)
    p = build_sampler(ref_shape, mesh.triangles(), size=ref_size).n_pixels
    # Zero-mean modes keep every face at one level, so gain normalisation leaves them exact.
    tmodes = np.stack(
        [np.linalg.qr(r - r.mean(axis=0))[0] for r in rng.normal(size=(3, p, 3))]
    )
    tcoef = rng.normal(size=(F, 3, 3)) * TEX_SD * np.sqrt(p) / 10
    base = rng.uniform(60, 200, size=(p, 3))
    tex = (base[None] + np.einsum("cpk,fck->fpc", tmodes, tcoef)).astype(np.float32)
    fit = A.fit_appearance_codes(shapes, tex, shape_modes=4, texture_modes=3)
    return {
        "shapes": shapes,
        "modes": modes,
        "tex": tex,
        "tmodes": tmodes,
        "fit": fit,
        "ref": ref,
        "valid": np.isfinite(shapes).all(axis=(1, 2)),
    }


def test_reference_frame_levels_scales_and_places_the_mean(synthetic: dict) -> None:
    ref_shape, (w, h) = A.reference_frame(synthetic["shapes"], iod_px=60, margin=4)
    right = ref_shape[mesh.REGION_POSITIONS["right_eye"][0]]
    left = ref_shape[mesh.REGION_POSITIONS["left_eye"][0]]
    assert np.linalg.norm(left - right) == pytest.approx(60, abs=1e-3)
    assert abs(left[1] - right[1]) < 1e-3 and right[0] < left[0]  # level, right eye image-left
    assert ref_shape.min(axis=0) == pytest.approx([4, 4], abs=1e-4)
    assert np.all(ref_shape.max(axis=0) <= np.array([w, h]) - 4 - 1 + 1e-4)
    assert 80 < w < 200 and 80 < h < 200
    # The shape (similarity-free) is the Procrustes mean: close to the astronaut's own points.
    m = umeyama(synthetic["ref"], ref_shape)
    err = np.abs(apply_similarity(m, synthetic["ref"]) - ref_shape).max()
    assert err < 1.0


def test_fit_skips_frames_without_a_face(synthetic: dict) -> None:
    fit = synthetic["fit"]
    assert fit.model.n_frames == F - len(MISSING)
    assert np.isnan(fit.codes[list(MISSING)]).all()
    assert np.isnan(fit.poses[list(MISSING)]).all()
    assert np.isfinite(np.delete(fit.codes, MISSING, axis=0)).all()


def test_shape_modes_span_the_true_modes(synthetic: dict) -> None:
    model = synthetic["fit"].model
    # Carry the true modes into the reference frame by its similarity to the astronaut.
    m = umeyama(synthetic["ref"], model.ref_shape)
    rot = m[:, :2]
    true = np.stack(
        [(synthetic["modes"][:, k].reshape(-1, 2) @ rot.T).ravel() for k in range(4)], 1
    )
    true /= np.linalg.norm(true, axis=0)
    # The pose comes from the points expressions barely move, so a mode may carry a little of a
    # similarity with it: the true modes lie in the span of Ps and the four similarities.
    span, _ = np.linalg.qr(np.hstack([model.Ps.astype(np.float64), similarity_basis(model.x0)[0]]))
    leftover = np.linalg.norm(true - span @ (span.T @ true), axis=0)
    assert leftover.max() < 0.02
    scale2 = np.linalg.det(rot)
    assert np.sqrt(model.shape_var / scale2) == pytest.approx(SHAPE_SD, rel=0.35)
    assert model.shape_explained > 0.999


def test_bases_are_orthonormal_and_free_of_similarities(synthetic: dict) -> None:
    model = synthetic["fit"].model
    assert np.abs(model.Ps.T @ model.Ps - np.eye(model.Ks)).max() < 1e-5
    for c in range(3):
        assert np.abs(model.Pg[c].T @ model.Pg[c] - np.eye(model.Kg)).max() < 1e-5
    # Normalised shapes have no similarity left in the pose fit's own (weighted) sense: the
    # modes are orthogonal to the similarity directions under the pose weights.
    sim = similarity_basis(model.x0)[0]
    w = np.repeat(mesh.pose_weights(), 2)
    assert np.abs(sim.T @ (w[:, None] * model.Ps)).max() < 2e-3
    np.testing.assert_array_equal(model.x0, model.ref_shape.ravel())


def test_texture_modes_and_variance_explained(synthetic: dict) -> None:
    model = synthetic["fit"].model
    for c in range(3):
        t = synthetic["tmodes"][c]
        leftover = np.linalg.norm(t - model.Pg[c] @ (model.Pg[c].T @ t), axis=0)
        assert leftover.max() < 1e-3
    assert min(model.texture_explained) > 0.9999
    assert np.all(np.diff(model.tex_var, axis=1) <= 0)
    assert np.all(np.diff(model.shape_var) <= 0)


def test_block_weights_give_unit_block_variance(synthetic: dict) -> None:
    fit = synthetic["fit"]
    m = fit.model
    y = fit.codes[synthetic["valid"]].astype(np.float64)
    assert np.mean(np.sum(y[:, : m.Ks] ** 2, axis=1)) == pytest.approx(1.0, rel=1e-5)
    assert np.mean(np.sum(y[:, m.Ks :] ** 2, axis=1)) == pytest.approx(1.0, rel=1e-5)
    assert m.ws**2 * float(m.shape_var.sum()) == pytest.approx(1.0, rel=1e-5)
    assert m.wg**2 * float(m.tex_var.sum()) == pytest.approx(1.0, rel=1e-5)
    assert m.K == m.Ks + 3 * m.Kg == 13


def test_encode_reproduces_the_training_codes(synthetic: dict) -> None:
    fit, v = synthetic["fit"], synthetic["valid"]
    y = A.encode(fit.model, synthetic["shapes"][v], synthetic["tex"][v])
    np.testing.assert_allclose(y, fit.codes[v], atol=1e-4 * np.abs(fit.codes[v]).max())
    y1 = A.encode(fit.model, synthetic["shapes"][0], synthetic["tex"][0])
    assert y1.shape == (fit.model.K,)
    np.testing.assert_allclose(y1, y[0], atol=1e-5)


def test_encode_of_decode_recovers_y(synthetic: dict) -> None:
    model = synthetic["fit"].model
    rng = np.random.default_rng(5)
    codes = synthetic["fit"].codes[synthetic["valid"]]
    for i in range(3):
        # Shape: any code; texture: a face's own (at the model's level, as real faces are).
        y = (rng.normal(size=model.K) * 0.5).astype(np.float32)
        y[model.Ks :] = codes[i, model.Ks :]
        shape_ref, tex = A.decode(model, y)
        pose = _random_similarity(rng)
        pts = apply_similarity(pose, shape_ref)
        y2 = A.encode(model, pts, tex)
        # Texture exactly; shape to second order (a least-squares similarity of x0 + δ onto x0
        # shrinks it by about ‖δ‖² / ‖x0 − mean‖² over the nine pose points, here ~2e-2).
        np.testing.assert_allclose(y2[model.Ks :], y[model.Ks :], atol=1e-5)
        shape_scale = float(np.abs(y[: model.Ks]).max())
        np.testing.assert_allclose(y2[: model.Ks], y[: model.Ks], atol=3e-2 * shape_scale)


def test_normalise_removes_the_pose(synthetic: dict) -> None:
    model = synthetic["fit"].model
    pts = synthetic["shapes"][0]
    x, pose = A.normalise(model, pts)
    np.testing.assert_allclose(apply_similarity(pose, x.reshape(-1, 2)), pts, atol=1e-3)
    moved = apply_similarity(similarity_matrix(1.7, 0.9, (100, -50)), pts)
    x2, _ = A.normalise(model, moved)
    np.testing.assert_allclose(x2, x, atol=1e-3)
    # The same similarity umeyama estimates.
    np.testing.assert_allclose(
        A.similarities_to(pts[None], model.ref_shape)[0], umeyama(pts, model.ref_shape), atol=1e-9
    )


def test_delta_is_the_linear_part_of_decode(synthetic: dict) -> None:
    model = synthetic["fit"].model
    y = synthetic["fit"].codes[0]
    dy = np.linspace(-0.3, 0.3, model.K).astype(np.float32)
    s0, t0 = A.decode(model, y)
    s1, t1 = A.decode(model, y + dy)
    dx, dg = A.delta_to_shape_texture(model, dy)
    np.testing.assert_allclose(s1 - s0, dx, atol=1e-3)
    np.testing.assert_allclose(t1 - t0, dg, atol=1e-2)
    bs = dy[: model.Ks] / model.ws
    np.testing.assert_allclose(dx.ravel(), model.Ps @ bs, rtol=1e-5, atol=1e-5)


def test_texture_residual_matches_the_fit_and_flags_strangers(synthetic: dict) -> None:
    fit, v = synthetic["fit"], synthetic["valid"]
    rms = A.texture_residual(fit.model, synthetic["tex"][v])
    # The training textures lie in the model: both are ~0 (float32 rounding aside).
    np.testing.assert_allclose(rms, fit.texture_rms[v], atol=3e-3)
    model = fit.model
    noisy = synthetic["tex"][0] + np.random.default_rng(4).normal(scale=2.0, size=(1, 3))
    noisy = noisy + np.random.default_rng(5).normal(scale=3.0, size=noisy.shape)
    d = noisy.astype(np.float64) * A.texture_gain(model, noisy) - model.g0
    for c in range(3):
        pg = model.Pg[c].astype(np.float64)
        d[:, c] -= pg @ (pg.T @ d[:, c])
    assert A.texture_residual(model, noisy) == pytest.approx(np.sqrt(np.mean(d**2)), rel=1e-4)
    stranger = np.random.default_rng(9).uniform(0, 255, synthetic["tex"][0].shape)
    assert A.texture_residual(fit.model, stranger) > 10 * float(np.max(rms)) + 1


def test_fit_refuses_too_few_frames_and_no_faces(synthetic: dict) -> None:
    shapes, tex = synthetic["shapes"][:5], synthetic["tex"][:5]
    with pytest.raises(UsageError, match="at least"):
        A.fit_appearance(shapes, tex, shape_modes=8, texture_modes=2)
    with pytest.raises(InputError, match="no frame"):
        A.reference_frame(np.full((4, len(mesh.SUBSET), 2), np.nan))
    with pytest.raises(InputError, match="pixels"):
        A.fit_appearance(
            synthetic["shapes"], synthetic["tex"][:, :100], shape_modes=2, texture_modes=2
        )


def test_image_sources_sample_like_arrays() -> None:
    """A callable and an iterator of photos give the same model as pre-sampled textures."""
    rng = np.random.default_rng(3)
    photo = skdata.astronaut()
    ref = mesh.reference_shape()
    frames, shapes = [], []
    for i in range(12):
        m = similarity_matrix(rng.uniform(0.9, 1.1), rng.uniform(-0.1, 0.1), rng.uniform(-8, 8, 2))
        frames.append(cv2.warpAffine(photo, m.astype(np.float32), (512, 512)))
        jitter = rng.normal(scale=0.4, size=ref.shape)
        shapes.append(apply_similarity(m, ref.astype(np.float64) + jitter))
        if i == 4:
            shapes[-1][:] = np.nan
    pts = np.stack(shapes)
    ref_shape, size = A.reference_frame(pts)
    sampler = build_sampler(ref_shape, mesh.triangles(), size=size)
    tex = np.zeros((len(frames), sampler.n_pixels, 3), np.float32)
    for i in range(len(frames)):
        if i != 4:
            sample_texture(sampler, frames[i], pts[i].astype(np.float32), out=tex[i])
    from_array = A.fit_appearance(pts, tex, shape_modes=3, texture_modes=3)
    from_call = A.fit_appearance(pts, lambda i: frames[i], shape_modes=3, texture_modes=3)
    from_iter = A.fit_appearance(pts, iter(frames), shape_modes=3, texture_modes=3)
    for fitted in (from_call, from_iter):
        np.testing.assert_array_equal(fitted.g0, from_array.g0)
        np.testing.assert_allclose(np.abs(fitted.Pg), np.abs(from_array.Pg), atol=1e-5)
    assert from_array.n_pixels == sampler.n_pixels and from_array.n_frames == 11
    # The same photo under small moves: the mean texture is the photo's face.
    photo_tex = sample_texture(sampler, photo, ref)
    assert np.sqrt(np.mean((from_array.g0 - photo_tex) ** 2)) < 12
    with pytest.raises(InputError, match="images"):
        A.fit_appearance(pts, iter(frames[:6]), shape_modes=3, texture_modes=3)


def test_codes_ignore_exposure(synthetic: dict) -> None:
    model = synthetic["fit"].model
    pts, tex = synthetic["shapes"][0], synthetic["tex"][0]
    y = A.encode(model, pts, tex)
    brighter = A.encode(model, pts, tex * 1.15)
    np.testing.assert_allclose(brighter, y, atol=1e-4 * float(np.abs(y).max()))
    assert A.texture_gain(model, tex * 2) == pytest.approx(A.texture_gain(model, tex) / 2)
