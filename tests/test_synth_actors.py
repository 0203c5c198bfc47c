"""The actor registry: every actor renders its own face, framing, look and style behaviour."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("skimage")
pytest.importorskip("espeakng_loader")

from espace_live.errors import UsageError
from espace_live.face import mesh
from espace_live.face.landmarker import FaceLandmarker
from espace_live.synth.actors import ACTORS, actor_photo, get_actor
from espace_live.synth.clip import frames_for, make_take, take_posture
from espace_live.synth.rig import load_rig

TEXT = "We will never go back there again."


def test_unknown_actor_names_the_known_ones() -> None:
    with pytest.raises(UsageError, match="astronaut"):
        get_actor("nobody")


def test_the_registry_covers_what_the_measurements_need() -> None:
    roles = [a.role for a in ACTORS.values()]
    assert roles.count("report") == 1 and len(ACTORS) >= 4
    assert any(a.grey for a in ACTORS.values()) and any(a.soften > 0 for a in ACTORS.values())
    assert any(a.posture > 0 for a in ACTORS.values())
    assert any(a.posture == 0 for a in ACTORS.values())
    assert all(a.source for a in ACTORS.values())


@pytest.mark.parametrize("name", sorted(ACTORS))
def test_each_actor_is_one_face_our_landmarker_finds_where_its_truth_says(name: str) -> None:
    take = make_take(style="neutral", text=TEXT, seed=1, actor=name)
    frame, lm, visible, _ = next(iter(frames_for(take, "neutral")))
    assert visible
    faces = FaceLandmarker(min_face=0).detect(frame)
    assert len(faces) == 1
    err = np.linalg.norm(mesh.subset(faces[0].landmarks) - mesh.subset(lm), axis=-1)
    assert float(np.median(err)) / float(mesh.iod(lm)) < 0.05
    if get_actor(name).grey:
        assert np.array_equal(frame[..., 0], frame[..., 1])
        assert np.array_equal(frame[..., 1], frame[..., 2])


def test_actors_span_face_sizes_from_small_to_large() -> None:
    iods = []
    for name in ACTORS:
        take = make_take(style="neutral", text=TEXT, seed=1, actor=name)
        _, lm, _, _ = next(iter(frames_for(take, "neutral")))
        iods.append(float(mesh.iod(lm)))
    assert min(iods) < 70 and max(iods) > 160


def test_photos_are_read_only_and_rigs_are_their_own() -> None:
    rigs = {n: load_rig(n) for n in ACTORS}
    for name, rig in rigs.items():
        photo = actor_photo(name)
        assert not photo.flags.writeable and photo.dtype == np.uint8
        assert rig.actor == name
    a, b = rigs["astronaut"], rigs["hopper"]
    assert not np.allclose(a.photo_rest, b.photo_rest)


def test_posture_moves_the_head_not_the_border_and_only_where_the_actor_does() -> None:
    moving = next(n for n, a in ACTORS.items() if a.posture > 0)
    still = next(n for n, a in ACTORS.items() if a.posture == 0)
    take = make_take(style="happy", passage="piper", seed=2, actor=moving)
    post = take_posture(take, "happy")
    assert post.shape == (take.n_frames, 4)
    assert np.abs(post.mean(axis=0)).max() < 1e-5  # motion about the take's rest, no offset
    assert np.abs(post[:, 3]).max() > 0.01  # the head rises and falls with the stress
    assert not np.any(take_posture(make_take(style="happy", passage="piper", seed=2,
                                             actor=still), "happy"))
    from espace_live.synth.rig import deform, pose_head

    rig = load_rig(moving)
    shape = deform(rig, np.zeros(rig.bases.shape[0]))
    moved = pose_head(rig, shape.copy(), np.array([0.0, 0.05, 0.0, 0.1]))
    shift = np.linalg.norm(moved - shape, axis=1)
    assert shift[:468].min() > 0.5  # every landmark moves with the head
    assert shift[rig.posture_weight == 0].max() == 0  # the canvas border stays


def test_style_gain_scales_how_strongly_a_style_shows() -> None:
    from espace_live.synth.clip import take_style_tracks
    from espace_live.synth.rig import CONTROLS

    strong = next(n for n, a in ACTORS.items() if a.gain("angry") > 1)
    base = make_take(style="angry", passage="piper", seed=3)
    other = make_take(style="angry", passage="piper", seed=3, actor=strong)
    furrow = CONTROLS.index("brow_furrow")
    a = take_style_tracks(base, "angry")[0][:, furrow]
    b = take_style_tracks(other, "angry")[0][:, furrow]
    assert b.mean() > 1.05 * a.mean()
