"""The Restyler's behaviour: frame accounting, identity short-cuts, background, strangers."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from espace_live.errors import UsageError
from espace_live.face.mesh import SUBSET
from espace_live.media.frames import Frame
from espace_live.model import load_model
from espace_live.restyle import REACQUIRE_MEMORY, STRANGER_MESSAGE, Restyler
from espace_live.synth.measure import decode_frames


@pytest.fixture(scope="module")
def model(trained_model: tuple[Path, dict[str, Any]]) -> Any:
    return load_model(trained_model[0])


@pytest.fixture(scope="module")
def frames(test_clip: Path) -> list[Frame]:
    return [Frame(img, i, None, i) for i, img in enumerate(decode_frames(test_clip))]


def _near(model: Any, points: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """(H, W) bool: where the restyle may change pixels: the hull of ``points`` (x, y) and
    30 px round it (DESIGN §3.5's mask, 5 + 25 px), and for a model that moves the head the
    synthesis's head ring besides (``synthesis.HEAD_MARGIN`` of the face's size)."""
    from espace_live.face import mesh as face_mesh
    from espace_live.synthesis import HEAD_MARGIN

    mask = np.zeros(shape[:2], np.uint8)
    cv2.fillConvexPoly(mask, cv2.convexHull(points.astype(np.float32)).astype(np.int32), 1)
    radius = 30
    if model.posture is not None:
        oval = points[-468:][face_mesh.REGIONS["face_oval"]]
        radius += int(np.ceil(HEAD_MARGIN * float(np.ptp(oval, axis=0).max())))
    return cv2.dilate(mask, np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)) > 0


def _run(r: Restyler, frames: list[Frame]) -> list[Frame]:
    out: list[Frame] = []
    for f in frames:
        out += r.push(f)
    return out + r.flush()


@pytest.mark.parametrize("lookahead", [0, 1, 2])
def test_every_frame_comes_out_once_in_order(model: Any, frames: list[Frame],
                                             lookahead: int) -> None:
    r = Restyler(model, style="neutral", source_style="happy", lookahead=lookahead)
    out: list[Frame] = []
    for i, f in enumerate(frames[:20]):
        got = r.push(f)
        out += got
        assert len(out) == max(0, i + 1 - lookahead)
    out += r.flush()
    assert [f.pts for f in out] == [f.pts for f in frames[:20]]
    assert r.stats.restyled > 0


def test_identity_cases_return_the_input_arrays(model: Any, frames: list[Frame]) -> None:
    for r in (Restyler(model, style="neutral", source_style="happy", strength=0.0),
              Restyler(model, style="happy", source_style="happy")):
        out = _run(r, frames[:10])
        assert all(o.image is f.image for o, f in zip(out, frames[:10], strict=True))


def test_in_place_writes_the_same_pixels_into_the_frames_own_arrays(
    model: Any, frames: list[Frame]
) -> None:
    clip = frames[:24]
    copies = [Frame(f.image.copy(), f.pts, f.time_base, f.index) for f in clip]
    safe = _run(Restyler(model, style="neutral", source_style="happy"), clip)
    assert all(o.image is not f.image for o, f in zip(safe, clip, strict=True))
    assert all(np.array_equal(f.image, c.image)  # the pushed frames are left as they were
               for f, c in zip(clip, copies, strict=True))
    inplace = _run(Restyler(model, style="neutral", source_style="happy", inplace=True), copies)
    assert all(o.image is c.image for o, c in zip(inplace, copies, strict=True))
    assert all(np.array_equal(a.image, b.image) for a, b in zip(safe, inplace, strict=True))
    assert sum(not np.array_equal(a.image, f.image) for a, f in zip(safe, clip, strict=True)) > 12


def test_background_is_untouched(model: Any, frames: list[Frame], test_clip: Path) -> None:
    # DESIGN §3.5: the face mask is the hull of the source's and the truth's landmarks.
    source = np.load(test_clip.with_suffix(".npz"))["landmarks"]
    truth = np.load(test_clip.with_name("happy.as_neutral.npz"))["landmarks"]
    out = _run(Restyler(model, style="neutral", source_style="happy"), frames)
    changed = 0
    for i, (o, f) in enumerate(zip(out, frames, strict=True)):
        near = _near(model, np.vstack([truth[i], source[i]]), f.image.shape)
        assert np.array_equal(o.image[~near], f.image[~near]), i
        changed += int(not np.array_equal(o.image, f.image))
    assert changed > len(frames) // 2


def test_the_change_moves_towards_the_truth(model: Any, frames: list[Frame],
                                            test_clip: Path) -> None:
    truth = list(decode_frames(test_clip.with_name("happy.as_neutral.mp4")))
    out = _run(Restyler(model, style="neutral", source_style="happy"), frames)
    lm = np.load(test_clip.with_suffix(".npz"))["landmarks"]
    num = den = 0.0
    for i, o in enumerate(out):
        mask = np.zeros(o.image.shape[:2], np.uint8)
        cv2.fillConvexPoly(mask, cv2.convexHull(lm[i].astype(np.float32)).astype(np.int32), 1)
        m = mask > 0
        num += float(((o.image.astype(float) - truth[i]) ** 2)[m].sum())
        den += float(((frames[i].image.astype(float) - truth[i]) ** 2)[m].sum())
    assert num / den < 1.05  # measured in docs/benchmarks.md; here: not worse than the input


def test_a_stranger_is_left_alone_and_warned_once(model: Any) -> None:
    pytest.importorskip("espeakng_loader")
    from espace_live.synth.clip import render_clip

    warnings: list[str] = []
    path = Path(model.path).parent / "stranger.mp4"
    render_clip(path, style="neutral", text="Hello there.", seed=2, scenario="stranger")
    frames = [Frame(img, i, None, i) for i, img in enumerate(decode_frames(path))]
    out = _run(Restyler(model, style="happy", source_style="neutral", warn=warnings.append),
               frames)
    assert all(np.array_equal(o.image, f.image) for o, f in zip(out, frames, strict=True))
    assert warnings == [STRANGER_MESSAGE]


def test_constant_offset_baseline_changes_faces_by_the_style_means(
    model: Any, frames: list[Frame]
) -> None:
    out = _run(Restyler(model, style="neutral", source_style="happy", baseline="constant"),
               frames[:20])
    assert sum(not np.array_equal(o.image, f.image) for o, f in zip(out, frames, strict=False)) > 5


def test_bad_options(model: Any) -> None:
    with pytest.raises(UsageError):
        Restyler(model, baseline="median")
    with pytest.raises(UsageError):
        Restyler(model, style="sleepy")
    with pytest.raises(UsageError):
        Restyler(model, lookahead=3)
    with pytest.raises(UsageError):
        Restyler(model, strength=-1)


def _scenario(model: Any, tmp: Path, scenario: str) -> tuple[list[Frame], list[Frame], Any]:
    pytest.importorskip("espeakng_loader")
    from espace_live.synth.clip import render_clip

    path = tmp / f"{scenario}.mp4"
    if not path.exists():
        render_clip(path, style="happy", passage="piper", seed=4, scenario=scenario)
    frames = [Frame(img, i, None, i) for i, img in enumerate(decode_frames(path))]
    out = _run(Restyler(model, style="neutral", source_style="happy", warn=lambda _m: None),
               frames)
    return frames, out, np.load(path.with_suffix(".npz"))


@pytest.mark.parametrize("scenario", ["leave-return", "occlude"])
def test_the_effect_is_cut_while_the_face_is_hidden_and_fades_back_in(
    model: Any, tmp_path_factory: pytest.TempPathFactory, scenario: str
) -> None:
    frames, out, side = _scenario(model, tmp_path_factory.mktemp(scenario), scenario)
    assert len(out) == len(frames)
    visible = side["visible"]
    changed = np.array([not np.array_equal(o.image, f.image) for o, f in zip(out, frames,
                                                                             strict=True)])
    assert (changed & ~visible).sum() <= 2  # at most the frames where the hand comes in
    rises = np.flatnonzero(np.diff(visible.astype(int)) == 1) + 1
    assert len(rises) >= 1
    for start in rises:
        after = np.flatnonzero(changed[start:])
        assert after.size and after[0] <= 5, (scenario, start, after[:3])


def test_a_face_found_again_soon_is_judged_by_its_tracks_level_for_a_while(
        model: Any, frames: list[Frame]) -> None:
    r = Restyler(model, style="neutral", source_style="happy", warn=lambda _m: None)
    for f in frames[:20]:
        r.push(Frame(f.image.copy(), f.pts, f.time_base, f.index))
    assert r._state == "track" and r.stats.state == "track"
    # The track is lost, and it had been far clearer than this face will fit now (as if a hand
    # still covered it): it is not taken up again at once ...
    r._lose()
    r._recent.clear()
    r._recent.extend([1e-3] * 30)
    r._typical_residual = 1e-3
    lost_at = r.stats.frames
    taken = None
    for i in range(REACQUIRE_MEMORY + 10):
        f = frames[i % len(frames)]
        r.push(Frame(f.image.copy(), f.pts, f.time_base, f.index))
        if r._state != "search":
            taken = r.stats.frames - lost_at
            break
        assert r.stats.state == "search"  # what the caller sees while the face is not taken
    # ... and once that track is long past, the face as it fits now is.
    assert taken is not None and REACQUIRE_MEMORY < taken <= REACQUIRE_MEMORY + 2, taken
    r.close()


def test_with_two_faces_the_other_person_is_untouched(
    model: Any, tmp_path_factory: pytest.TempPathFactory
) -> None:
    frames, out, side = _scenario(model, tmp_path_factory.mktemp("two"), "two-faces")
    actor = side["landmarks"]
    restyled = 0
    for i, (o, f) in enumerate(zip(out, frames, strict=True)):
        near_actor = _near(model, actor[i], f.image.shape)
        assert np.array_equal(o.image[~near_actor], f.image[~near_actor]), i
        restyled += int(not np.array_equal(o.image, f.image))
    assert restyled > len(frames) // 2  # the actor, not the cameraman, was restyled


def test_diagnostic_seams_inject_points_and_the_change(model: Any, frames: list[Frame],
                                                       test_clip: Path) -> None:
    lm = np.load(test_clip.with_suffix(".npz"))["landmarks"]
    seen: list[int] = []

    def nothing(i: int, y: np.ndarray, dy: np.ndarray) -> np.ndarray:
        assert y.shape == dy.shape == (model.K,)
        seen.append(i)
        return np.zeros_like(dy)

    r = Restyler(model, style="neutral", source_style="happy", delta_hook=nothing)
    # The styles' own pose share moves a face even for a zero Δy (the pose each style holds
    # with this expression: learn.shape_pose.style_pose_change); the seam's no-op is without it.
    r._style_pose = None
    out = []
    for f, p in zip(frames[:12], lm, strict=False):
        out += r.push(f, points=p)
        assert r.last_fit is not None
        np.testing.assert_allclose(r.last_fit.points, p[SUBSET], atol=1e-3)
    out += r.flush()
    assert seen == list(range(12))  # every frame restyled at once, no fade-in
    # A zero change leaves the face as it was, up to the warp's rounding.
    diff = [np.abs(o.image.astype(int) - f.image).max() for o, f in zip(out, frames, strict=False)]
    assert max(diff) <= 3
    moved = _run(Restyler(model, style="neutral", source_style="happy"), frames[:12])
    assert any(not np.array_equal(a.image, b.image) for a, b in zip(moved, out, strict=True))


def test_the_eigen_tracker_follows_alone_between_the_landmarkers_checks(
    model: Any, frames: list[Frame], test_clip: Path
) -> None:
    from espace_live.face import mesh
    from espace_live.restyle import CHECK_PERIOD

    lm = np.load(test_clip.with_suffix(".npz"))["landmarks"]
    runs: dict[str, tuple[int, list[float]]] = {}
    for mode in ("eigen", "landmarks"):
        r = Restyler(model, style="neutral", source_style="happy", tracking=mode)
        r.prepare()
        calls = 0
        real = r._landmarker.process  # type: ignore[union-attr]

        def counted(image: np.ndarray, real: Any = real) -> Any:
            nonlocal calls
            calls += 1
            return real(image)

        r._landmarker.process = counted  # type: ignore[union-attr,method-assign]
        errs = []
        for f, truth in zip(frames, lm, strict=False):
            r.push(f)
            if r.last_fit is None:
                continue  # a frame judged lost (this small model's residual jumps on a few)
            d = np.linalg.norm(r.last_fit.points - truth[SUBSET], axis=-1)
            errs.append(float(np.median(d)) / float(mesh.iod(truth)))
        runs[mode] = (calls, errs)
    n = len(frames)
    calls, errs = runs["eigen"]
    assert len(errs) >= 0.95 * n and len(errs) >= len(runs["landmarks"][1]) - 1
    # One landmarker pass per check (the first frames acquire the face), none in between.
    assert calls <= n // CHECK_PERIOD + 6 and runs["landmarks"][0] == n
    # Following alone, the tracker stays on the face: as close to the truth as the landmarker.
    assert np.median(errs) <= 1.1 * np.median(runs["landmarks"][1])
    assert max(errs) < 0.06


def test_each_change_averages_the_two_bundles_that_saw_its_frame(
    model: Any, frames: list[Frame]
) -> None:
    from espace_live.restyle import PREVIOUS_BUNDLE_WEIGHT as W

    assert 0 < W < 1

    deltas: list[np.ndarray] = []
    real = type(model).restyle

    def recording(bundle: np.ndarray, source: np.ndarray, target: np.ndarray) -> Any:
        delta, absolute = real(model, bundle, source, target)
        deltas.append(np.array(delta))
        return delta, absolute

    got: dict[int, np.ndarray] = {}

    def seen(i: int, y: np.ndarray, dy: np.ndarray) -> np.ndarray:
        got[i] = dy.copy()
        return dy

    r = Restyler(model, style="neutral", source_style="happy", strength=0.8, delta_hook=seen)
    object.__setattr__(model, "restyle", recording)
    try:
        out = _run(r, frames[:20])
    finally:
        object.__delattr__(model, "restyle")
    assert len(out) == 20
    order = sorted(got)
    assert len(order) == len(deltas) >= 10
    slot = r.bundle - 1 - r.lookahead
    for k, i in enumerate(order):
        own = 0.8 * deltas[k][slot]
        if k and order[k - 1] == i - 1:
            want = (1 - W) * own + W * 0.8 * deltas[k - 1][slot + 1]
        else:
            want = own  # the first restyled frame: no earlier bundle saw it
        # The model's learnt gains (manifest "restyle") scale the change per block.
        np.testing.assert_allclose(got[i], want * r._gain, rtol=1e-4, atol=1e-5)
    # Causal (no look-ahead): no bundle but the frame's own predicts it, as it is.
    deltas.clear()
    got.clear()
    r0 = Restyler(model, style="neutral", source_style="happy", lookahead=0, delta_hook=seen)
    object.__setattr__(model, "restyle", recording)
    try:
        _run(r0, frames[:12])
    finally:
        object.__delattr__(model, "restyle")
    for k, i in enumerate(sorted(got)):
        want = deltas[k][r0.bundle - 1]
        np.testing.assert_allclose(got[i], want * r0._gain, rtol=1e-4, atol=1e-5)


def test_each_styles_own_pose_change_moves_the_face(model: Any, frames: list[Frame]) -> None:
    # The trained model (three takes) carries each style's own share of the pose a shape
    # change brings; the Restyler adds it to the shared one, and a zero share changes nothing.
    assert model.style_pose is not None
    assert model.style_pose.shape == (len(model.styles), model.appearance.Ks, 4)

    def outputs(style_pose: np.ndarray | None) -> list[np.ndarray]:
        r = Restyler(model, style="neutral", source_style="happy")
        r._style_pose = style_pose
        return [f.image for f in _run(r, frames[:30])]

    with_share = outputs(model.style_pose)
    without = outputs(None)
    zero = outputs(np.zeros_like(model.style_pose))
    assert all(np.array_equal(a, b) for a, b in zip(zero, without, strict=True))
    moved = sum(int(np.abs(a.astype(np.int16) - b).max() > 0)
                for a, b in zip(with_share, without, strict=True))
    assert moved >= 20
