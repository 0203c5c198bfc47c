"""The eigen-tracker on synthetic frames of a known appearance model (the astronaut photo)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from espace_live.bench.bench_tracker import SyntheticFace, face_pose, sequence, synthetic_face
from espace_live.errors import InputError, ModelError, UsageError
from espace_live.face import _tracker_kernels as K
from espace_live.face.geometry import apply_similarity, similarity_matrix, umeyama
from espace_live.face.mesh import SUBSET
from espace_live.face.tracker import EigenTracker, Fit, TrackerModel, build_tracker_model


@pytest.fixture(scope="module")
def face() -> SyntheticFace:
    return synthetic_face(scale=1.0)


@pytest.fixture(scope="module")
def model(face: SyntheticFace) -> TrackerModel:
    return build_tracker_model(**face.arrays)


def _perturb(pts: np.ndarray, dx: float, dy: float, angle_deg: float, scale: float) -> np.ndarray:
    """A similarity about the points' centroid, then a shift."""
    c = pts.mean(axis=0).astype(np.float64)
    m = similarity_matrix(scale, math.radians(angle_deg), (0.0, 0.0))
    m[:, 2] = c - m[:, :2] @ c + [dx, dy]
    return apply_similarity(m, pts.astype(np.float64))


def _error(fit: Fit, truth: np.ndarray) -> float:
    return float(np.mean(np.linalg.norm(fit.points - truth, axis=1)))


def _scene(
    face: SyntheticFace,
    seed: int,
    noise: float,
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.random.Generator]:
    rng = np.random.default_rng(seed)
    pose = face_pose(
        rng.uniform(170, 230),
        (320 + rng.uniform(-60, 60), 240 + rng.uniform(-40, 40)),
        rng.uniform(-15, 15),
        face,
    )
    bs = face.shape_sd * rng.uniform(-1.5, 1.5, 4)
    bs[0] = abs(bs[0])  # the mouth only opens (closing further would fold the lips)
    frame, pts = face.render(pose, bs, noise=noise, rng=rng, offset=offset)
    return frame, pts, bs, rng


# ------------------------------------------------------------------------------------------
# Convergence (both update rules)
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("update", ["compositional", "additive"])
@pytest.mark.parametrize(("noise", "tol_px"), [(0.0, 0.5), (2.0, 1.0)])
def test_converges_from_perturbed_start(
    face: SyntheticFace, model: TrackerModel, update: str, noise: float, tol_px: float
) -> None:
    for seed in range(3):
        frame, pts, _, rng = _scene(face, seed, noise, offset=(6.0, -4.0, 2.0))
        sx, sy, sa = rng.choice([-1.0, 1.0], 3)
        start = _perturb(pts, 4 * sx, 3 * sy, 4 * sa, 1.05 if seed % 2 else 0.95)
        assert np.mean(np.linalg.norm(start - pts, axis=1)) > 4.0
        fit = EigenTracker(model, update=update).start(frame, start)  # type: ignore[arg-type]
        assert _error(fit, pts) < tol_px, (update, seed)
        assert fit.converged


@pytest.mark.parametrize("update", ["compositional", "additive"])
def test_converges_from_mean_shape(face: SyntheticFace, model: TrackerModel, update: str) -> None:
    """The start knows only a perturbed pose; the shape must be found too."""
    frame, pts, _, _ = _scene(face, 7, 2.0)
    pose = umeyama(face.arrays["ref_shape"], pts)  # the true similarity, shape unknown
    start = _perturb(apply_similarity(pose, face.arrays["ref_shape"]), 3, -3, 3, 1.04)
    fit = EigenTracker(model, update=update).start(frame, start)  # type: ignore[arg-type]
    assert _error(fit, pts) < 1.0


def _compose(model: TrackerModel, pts: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, ...]:
    aff = np.zeros((len(model.triangles), 2, 3))
    aff32 = np.zeros((len(model.triangles), 6), np.float32)
    K.triangle_affines(pts, model.triangles, model.sampler.tri_inv, aff, aff32)
    new = pts.copy()
    bs = np.zeros(model.n_shape)
    K.update_compositional(
        new,
        delta.astype(np.float32),
        model.basis,
        aff,
        model.vt_ptr,
        model.vt_idx,
        model.ref_shape.astype(np.float64),
        model.shape_modes,
        model.shape_limit,
        bs,
        np.zeros_like(new),
    )
    return new, bs


def test_compositional_update_matches_known_warps(face: SyntheticFace, model: TrackerModel) -> None:
    """Known increments in the reference frame move the image mesh as composition says."""
    x0 = model.ref_shape.astype(np.float64)
    pose = similarity_matrix(1.7, math.radians(20.0), (300.0, 150.0))
    pts = apply_similarity(pose, x0)
    # Any similarity increment δ(q): W ∘ δ⁻¹ maps x0 to N(x0 − S*·q) exactly (first-order
    # inverse), since the warp is the similarity N itself.
    dq = np.array([0.8, -0.5, 1.2, 0.3])
    new, bs = _compose(model, pts, np.concatenate([dq, np.zeros(model.n_shape)]))
    want = apply_similarity(pose, x0 - (model.sim_basis @ dq).reshape(-1, 2))
    np.testing.assert_allclose(new, want, atol=1e-5)
    np.testing.assert_allclose(bs, 0.0, atol=1e-6)
    # A pure translation t moves every vertex by −L·t, L the pose's linear part.
    t = np.array([1.5, -0.8])
    delta = np.linalg.lstsq(model.basis, np.tile(t, model.n_points), rcond=None)[0]
    new, _ = _compose(model, pts, delta)
    np.testing.assert_allclose(new, pts - pose[:, :2] @ t, atol=1e-5)
    # A shape increment Δb: the composed shape has bs − Δb, exactly with no deformation yet…
    db = np.array([3.0, 0.0, -2.0, 1.0])
    new, bs = _compose(model, pts, np.concatenate([np.zeros(4), db]))
    np.testing.assert_allclose(bs, -db, atol=1e-5)
    np.testing.assert_allclose(new, face.points(pose, -db), atol=1e-4)
    # …and to first order on a deformed face (the triangles' affines differ from the pose).
    bs_true = face.shape_sd * np.array([0.5, -0.3, 0.2, 0.4])
    pts = face.points(pose, bs_true).astype(np.float64)
    new, bs = _compose(model, pts, np.concatenate([np.zeros(4), db]))
    np.testing.assert_allclose(bs, bs_true - db, atol=0.1 * float(np.abs(db).max()))
    new, bs = _compose(model, pts, np.concatenate([np.zeros(4), np.zeros(model.n_shape)]))
    np.testing.assert_allclose(new, pts, atol=1e-4)  # a zero increment is the identity


def _stepwise_fit(tracker: EigenTracker, img: np.ndarray, start: np.ndarray,
                  iterations: tuple[int, ...]) -> tuple[np.ndarray, int, list[float], int]:
    """The compositional fit one Gauss–Newton step per call, as a plain reference: the steps,
    the residual history and how often the mesh left its grey box."""
    m = tracker.model
    tracker._pts[:] = start
    K.fit_model(tracker._pts, tracker._x0, m.shape_modes, m.shape_limit, tracker._bs,
                tracker._pts)
    roi = tracker._grey_roi(img)
    it, history, regrey = 0, [], 0
    for li, (level, n_it) in enumerate(zip(m.levels, iterations, strict=True)):
        src = tracker._level_grey(level, roi)
        for _ in range(n_it):
            sse = K.iterate(*src, tracker._pts, m.triangles, m.sampler.tri_inv, tracker._aff,
                            tracker._aff32, level.tri_idx, level.cols, level.rows,
                            level.template, level.update, level.prior, tracker._bs,
                            tracker._err[li], tracker._delta)
            history.append(math.sqrt(sse / level.n_pixels))
            move = K.update_compositional(tracker._pts, tracker._delta, m.basis, tracker._aff,
                                          m.vt_ptr, m.vt_idx, tracker._x0, m.shape_modes,
                                          m.shape_limit, tracker._bs, tracker._tmp)
            it += 1
            if not tracker._inside(roi, img.shape):
                roi = tracker._grey_roi(img)
                src = tracker._level_grey(level, roi)
                regrey += 1
            if move < (tracker.coarse_tol if level.sigma > 0 else tracker.tol):
                break
    return tracker._pts.copy(), it, history, regrey


@pytest.mark.parametrize("margin", [0.08, 0.0])
def test_a_level_run_in_one_call_is_the_step_by_step_fit(
    face: SyntheticFace, model: TrackerModel, margin: float
) -> None:
    """K.fit_level runs a level's steps in one call; with no margin on the grey box the start
    lies far enough off for the mesh to leave its box, which is converted again."""
    frame, pts, _, _ = _scene(face, 3, 2.0)
    start = _perturb(pts, 20.0, -16.0, 3.0, 1.04)
    its = (15, 10, 5)
    want, n_want, hist_want, regrey = _stepwise_fit(
        EigenTracker(model, roi_margin=margin), frame, start, its)
    fit = EigenTracker(model, roi_margin=margin, start_iterations=its).start(frame, start)
    np.testing.assert_array_equal(fit.points, want.astype(np.float32))
    assert fit.iterations == n_want
    np.testing.assert_allclose(fit.history, hist_want, rtol=1e-12)
    if margin == 0.0:
        assert regrey > 0  # the case the call hands back to convert a new box


def test_a_schedule_set_after_init_gets_room_for_its_steps(
    face: SyntheticFace, model: TrackerModel
) -> None:
    """The step history is a buffer the kernel writes unchecked: a longer schedule set on the
    tracker after it was made must get a buffer that holds it."""
    frame, pts, _, _ = _scene(face, 3, 2.0)
    tracker = EigenTracker(model, iterations=(1, 1, 1), start_iterations=(1, 1, 1))
    tracker.start_iterations = (15, 10, 5)
    fit = tracker.start(frame, _perturb(pts, 20.0, -16.0, 3.0, 1.04))
    assert tracker._history.size >= 30
    assert fit.iterations > 3 and len(fit.history) == fit.iterations


def test_additive_update_matches_known_parameters(face: SyntheticFace, model: TrackerModel) -> None:
    """The additive rule subtracts the increment from (q, bs) themselves."""
    pose = similarity_matrix(1.3, math.radians(-10.0), (250.0, 200.0))
    bs_true = face.shape_sd * np.array([0.7, 0.2, -0.5, 0.1])
    tracker = EigenTracker(model, update="additive")
    tracker._pts[:] = face.points(pose, bs_true)
    q = tracker._q_from_points()
    a, b, tx, ty = model.sim_coef @ q
    np.testing.assert_allclose([[1 + a, -b, tx], [b, 1 + a, ty]], pose, atol=1e-4)
    np.testing.assert_allclose(tracker._bs, bs_true, atol=1e-3)
    tracker._delta[:] = np.concatenate([[0.0, 0.0, 0.0, 0.0], [1.0, -2.0, 0.5, 0.0]])
    tracker._update_additive(q)
    np.testing.assert_allclose(tracker._bs, bs_true - [1.0, -2.0, 0.5, 0.0], atol=1e-3)
    np.testing.assert_allclose(
        tracker._pts, face.points(pose, bs_true - [1.0, -2.0, 0.5, 0.0]), atol=1e-3
    )


# ------------------------------------------------------------------------------------------
# Tracking, residual, y
# ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def clip(face: SyntheticFace) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    return sequence(face, 40, noise=2.0, seed=5)


def test_tracks_smooth_sequence(model: TrackerModel, clip: list) -> None:
    tracker = EigenTracker(model)
    frame, pts, _ = clip[0]
    tracker.start(frame, pts + 2.0)
    errors, converged = [], []
    for frame, pts, _ in clip[1:]:
        fit = tracker.track(frame)
        errors.append(_error(fit, pts))
        converged.append(fit.converged)
    assert max(errors) < 1.0
    assert np.mean(errors) < 0.3
    assert np.mean(converged) > 0.9


def test_y_matches_render_parameters(face: SyntheticFace, model: TrackerModel) -> None:
    offset = (10.0, -6.0, 3.0)
    frame, pts, bs, _ = _scene(face, 11, 1.0, offset=offset)
    fit = EigenTracker(model).start(frame, _perturb(pts, 2, -2, 2, 1.02))
    ks = model.n_shape
    assert fit.y.shape == (model.n_y,) and fit.y.dtype == np.float32
    np.testing.assert_allclose(fit.y[:ks] / model.ws, bs, atol=0.02 * float(face.shape_sd.max()))
    np.testing.assert_allclose(fit.bs, bs, atol=0.02 * float(face.shape_sd.max()))
    # Texture: the per-channel brightness offset lands on the constant mode (± ramps ≈ 0).
    bg = fit.y[ks:].reshape(3, -1) / model.wg
    const = model.tex_modes_t[:, 0].mean(axis=1)  # the constant mode's value, ±1/√P
    np.testing.assert_allclose(bg[:, 0] * const, offset, atol=1.5)
    # The pose maps the fitted normalised shape onto the face.
    shape = model.ref_shape + (model.shape_modes @ fit.bs).reshape(-1, 2)
    assert np.abs(apply_similarity(fit.pose, shape) - pts).max() < 1.0


def test_residual_separates_own_face_from_others(face: SyntheticFace, model: TrackerModel) -> None:
    from skimage import data

    camera = np.ascontiguousarray(np.repeat(data.camera()[:, :, None], 3, axis=2))
    shuffled = face.photo.copy()
    np.random.default_rng(0).shuffle(shuffled.reshape(-1, 3))
    own, other = [], []
    for seed in range(3):
        frame, pts, bs, rng = _scene(face, 20 + seed, 2.0)
        start = _perturb(pts, 2, 2, 2, 1.02)
        own.append(EigenTracker(model).start(frame, start).residual)
        pose = umeyama(face.arrays["ref_shape"], pts)
        for photo in (camera, shuffled):
            img, _ = face.render(pose, bs, noise=2.0, rng=rng, photo=photo)
            other.append(EigenTracker(model).start(img, start).residual)
    assert max(own) < 5.0
    assert min(other) > 3 * max(own)


def test_lost_track_raises_residual(model: TrackerModel, clip: list) -> None:
    tracker = EigenTracker(model)
    tracker.start(clip[0][0], clip[0][1])
    locked = [tracker.track(frame).residual for frame, _, _ in clip[1:6]]
    frame = clip[6][0].copy()
    x0, y0 = np.floor(clip[6][1].min(axis=0)).astype(int) - 10
    x1, y1 = np.ceil(clip[6][1].max(axis=0)).astype(int) + 10
    rng = np.random.default_rng(1)
    frame[y0:y1, x0:x1] = rng.integers(0, 256, (y1 - y0, x1 - x0, 3), dtype=np.uint8)
    lost = tracker.track(frame)
    assert lost.residual > 4 * max(locked)


# ------------------------------------------------------------------------------------------
# API
# ------------------------------------------------------------------------------------------


def test_fit_fields_and_start_from_468(face: SyntheticFace, model: TrackerModel) -> None:
    frame, pts, _, _ = _scene(face, 30, 0.0)
    full = np.zeros((468, 2), np.float32)
    full[SUBSET] = _perturb(pts, 1.0, -1.0, 1.0, 1.01)
    tracker = EigenTracker(model, iterations=(2, 4))
    fit = tracker.start(frame, full)
    assert fit.points.shape == (model.n_points, 2) and fit.points.dtype == np.float32
    assert fit.pose.shape == (2, 3) and fit.bs.shape == (model.n_shape,)
    assert 0 < fit.iterations <= 20 and isinstance(fit.residual, float)
    assert tracker.last is fit
    again = tracker.track(frame)
    assert again.iterations <= 6
    assert _error(again, pts) < 0.5
    tracker.reset()
    assert tracker.last is None
    with pytest.raises(UsageError):
        tracker.track(frame)


def test_bad_inputs(face: SyntheticFace, model: TrackerModel) -> None:
    tracker = EigenTracker(model)
    frame, pts, _, _ = _scene(face, 31, 0.0)
    with pytest.raises(UsageError):
        tracker.track(frame)
    with pytest.raises(InputError):
        tracker.start(frame, pts[:10])
    with pytest.raises(InputError):
        tracker.start(frame.astype(np.float32), pts)
    with pytest.raises(UsageError):
        EigenTracker(model, update="sideways")  # type: ignore[arg-type]
    bad = dict(face.arrays)
    bad["tex_mean"] = bad["tex_mean"][:-1]
    with pytest.raises(ModelError):
        build_tracker_model(**bad)


def test_model_bases(model: TrackerModel) -> None:
    eye = np.eye(4)
    np.testing.assert_allclose(model.sim_basis.T @ model.sim_basis, eye, atol=1e-9)
    # The shape modes are similarity-free, as the contract requires.
    assert np.abs(model.sim_basis.T @ model.shape_modes).max() < 1e-9
    a = model.app_t.astype(np.float64)
    np.testing.assert_allclose(a @ a.T, np.eye(len(a)), atol=1e-4)
    # Projected out: the update ignores any change inside the appearance span.
    np.testing.assert_allclose(model.fine.update.astype(np.float64) @ a.T, 0.0, atol=1e-4)
    assert model.coarse.n_pixels < model.fine.n_pixels / 3


def test_start_from_noisy_landmarks(face: SyntheticFace, model: TrackerModel) -> None:
    """A generic landmarker's points: each off by ≈ 2 px, the whole set shifted by 3 px."""
    frame, pts, _, rng = _scene(face, 40, 2.0)
    start = pts + rng.normal(0.0, 2.0, pts.shape) + [3.0, -2.0]
    fit = EigenTracker(model).start(frame, start)
    assert _error(fit, pts) < 0.5


def test_blurred_coarse_level_widens_the_basin(face: SyntheticFace) -> None:
    """A 20-px jump of a 200-px face between frames is caught with the blurred coarse level
    and lost without it."""
    bs = face.shape_sd * np.array([0.5, 0.3, -0.4, 0.2])
    f0, p0 = face.render(face_pose(200, (320, 240), 0, face), bs, noise=2.0)
    f1, p1 = face.render(face_pose(200, (340, 250), 3, face), bs, noise=2.0)
    errors = {}
    for sigma in (0.0, 2.5):
        tracker = EigenTracker(build_tracker_model(**face.arrays, coarse_sigma=sigma))
        tracker.start(f0, p0)
        errors[sigma] = _error(tracker.track(f1), p1)
    assert errors[2.5] < 0.5 < 3.0 < errors[0.0]


def test_residual_is_large_off_the_frame(face: SyntheticFace, model: TrackerModel) -> None:
    """Points outside the frame sample a clamped, flat border: the gain limit keeps a flat
    patch from passing for a perfect fit."""
    frame, pts, _, _ = _scene(face, 41, 2.0)
    fit = EigenTracker(model).start(frame, pts + np.array([900.0, 0.0]))
    assert fit.residual > 10.0


def test_compositional_handles_large_roll(face: SyntheticFace, model: TrackerModel) -> None:
    """Vertex composition maps the increment through the pose, so any roll converges."""
    bs = face.shape_sd * np.array([0.5, 0.3, -0.4, 0.2])
    frame, pts = face.render(face_pose(200, (320, 240), 80, face), bs, noise=1.0)
    fit = EigenTracker(model).start(frame, _perturb(pts, 2, -2, 3, 1.03))
    assert _error(fit, pts) < 0.5


def test_levels_and_schedule(face: SyntheticFace, model: TrackerModel) -> None:
    assert len(model.levels) == 3
    assert model.coarse.sigma > 0 and model.levels[1].sigma == 0 == model.fine.sigma
    assert model.levels[1].n_pixels < model.fine.n_pixels / 3
    assert EigenTracker(model, iterations=(2, 4)).iterations == (2, 0, 4)
    with pytest.raises(UsageError):
        EigenTracker(model, iterations=(1, 2, 3, 4))
    with pytest.raises(UsageError):
        EigenTracker(model, iterations=(0, 0, 0))
    # The blurred level fits only the largest-variance modes: no increment for the others.
    small = build_tracker_model(**face.arrays, coarse_modes=2)
    top2 = 4 + np.argsort(-face.shape_sd)[:2]
    rest = [k for k in range(4, 8) if k not in top2]
    assert np.all(small.coarse.update[rest] == 0) and np.all(small.coarse.prior[rest] == 0)
    assert np.all(small.coarse.update[top2] != 0)
    frame, pts, _, _ = _scene(face, 50, 2.0)
    fit = EigenTracker(small).start(frame, _perturb(pts, 3, 3, 3, 1.04))
    assert _error(fit, pts) < 0.5


def test_shape_prior_pulls_to_the_mean(face: SyntheticFace) -> None:
    """A strong MAP prior shrinks the fitted shape towards the mean; none leaves it alone."""
    frame, pts, bs, _ = _scene(face, 51, 1.0)
    start = _perturb(pts, 1, 1, 1, 1.01)
    free = EigenTracker(build_tracker_model(**face.arrays)).start(frame, start)
    tight = EigenTracker(build_tracker_model(**face.arrays, prior_noise=400.0)).start(frame, start)
    assert np.linalg.norm(tight.bs) < 0.9 * np.linalg.norm(free.bs)
    np.testing.assert_allclose(free.bs, bs, atol=0.02 * float(face.shape_sd.max()))


def test_measure_matches_a_fit_at_the_same_points(face: SyntheticFace, model: TrackerModel) -> None:
    frame, pts, _, _ = _scene(face, 52, 2.0, offset=(5.0, 0.0, -5.0))
    tracker = EigenTracker(model)
    fit = tracker.start(frame, _perturb(pts, 2, 2, 2, 1.02))
    again = tracker.measure(frame, fit.points)
    assert again.residual == pytest.approx(fit.residual, rel=1e-5)
    np.testing.assert_allclose(again.y, fit.y, atol=1e-5)
    assert tracker.last is fit  # measuring does not disturb the track
    np.testing.assert_allclose(tracker.track(frame).points, fit.points, atol=0.1)


def test_a_fit_that_changes_the_face_size_too_much_is_reported_unfit(
    face: SyntheticFace, model: TrackerModel
) -> None:
    # A fit that shrinks the mesh by more than a face can within a frame is unfit, whatever
    # its residual: on a dim, textured face a mesh collapsed onto a flat patch fits the template
    # better than the face does (measured on the `canon` actor: scale 3.0 → 0.05, residual 8
    # against 10–16 on the face), so the residual alone cannot catch it.
    frame, pts, _, _ = _scene(face, 3, 1.0)
    near = EigenTracker(model).start(frame, _perturb(pts, 0.0, 0.0, 0.0, 1.1))
    assert np.isfinite(near.residual) and _error(near, pts) < 1.0
    far = EigenTracker(model).start(frame, _perturb(pts, 0.0, 0.0, 0.0, 1.4))
    assert far.residual == float("inf") and not far.converged
