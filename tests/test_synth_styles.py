"""Facial styles and their interplay with speech; blinks; scenarios' plans."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

pytest.importorskip("skimage")
pytest.importorskip("espeakng_loader")

from espace_live.errors import UsageError
from espace_live.synth import measure
from espace_live.synth.clip import make_take, take_style_tracks
from espace_live.synth.rig import CONTROLS, load_rig
from espace_live.synth.styles import PHOTO_SMILE, face_style


def _tracks(take, style):
    return take_style_tracks(take, style)


@pytest.fixture(scope="module")
def alice():
    return {s: make_take(style=s, passage="alice", seed=0) for s in ("neutral", "happy", "angry")}


def test_unknown_style() -> None:
    with pytest.raises(UsageError, match="known"):
        face_style("joyful")


def test_smile_narrows_on_rounding_and_widens_between_words(alice) -> None:
    take = alice["happy"]
    c, _, _ = _tracks(take, "happy")
    smile = c[:, CONTROLS.index("smile")] + PHOTO_SMILE
    rnd = take.speech_rig[:, take.speech_names.index("rounding")]
    speaking = take.between < 0.2
    assert smile[speaking & (rnd > 0.6)].mean() < 0.7 * smile[speaking & (rnd < 0.1)].mean()
    assert smile[take.between > 0.8].mean() > smile[speaking].mean()


def test_anger_compresses_the_jaw_and_presses_closures(alice) -> None:
    take = alice["angry"]
    n, _, _ = _tracks(take, "neutral")
    a, _, _ = _tracks(take, "angry")
    jaw, press = CONTROLS.index("jaw"), CONTROLS.index("press")
    assert a[:, jaw].max() < 0.9 * n[:, jaw].max()
    clo = take.speech_rig[:, take.speech_names.index("closure")] > 0.9
    assert a[clo, press].mean() > 1.5 * n[clo, press].mean()


def test_style_is_not_a_constant_offset(alice) -> None:
    from espace_live.bench.bench_synth import _shapes

    rig = load_rig()
    shapes = {s: _shapes(t, s) for s, t in alice.items()}
    for a, b in itertools.combinations(alice, 2):
        r = measure.offset_share(
            shapes[a],
            alice[a].plan.camera,
            alice[a].content_time,
            shapes[b],
            alice[b].plan.camera,
            alice[b].content_time,
            iod=rig.iod,
        )
        assert r["mean_energy_share"] <= 0.6, (a, b, r)
        assert r["rms_iod"] >= 0.05, (a, b, r)


def test_blinks_are_shared_and_expressions_vary(alice) -> None:
    take = alice["neutral"]
    h, _, _ = _tracks(take, "happy")
    n, _, _ = _tracks(take, "neutral")
    eye = CONTROLS.index("eye_close")
    blink = take.blinks > 0.9
    assert blink.any() and (h[blink, eye] > 0.85).all() and (n[blink, eye] > 0.85).all()
    smile = h[:, CONTROLS.index("smile")]
    assert smile.std() > 0.2  # expressions come and go


@pytest.fixture(scope="module")
def alice_all(alice):
    extra = {s: make_take(style=s, passage="alice", seed=0) for s in ("sad", "surprised")}
    return {**alice, **extra}


def test_every_style_pair_differs_in_time_and_tempo(alice_all) -> None:
    from espace_live.bench.bench_synth import _shapes

    rig = load_rig()
    shapes = {s: _shapes(t, s) for s, t in alice_all.items()}
    for a, b in itertools.combinations(alice_all, 2):
        ta, tb = alice_all[a], alice_all[b]
        r = measure.offset_share(
            shapes[a], ta.plan.camera, ta.content_time,
            shapes[b], tb.plan.camera, tb.content_time, iod=rig.iod,
        )  # fmt: skip
        assert r["mean_energy_share"] <= 0.6, (a, b, r)
        assert r["rms_iod"] >= 0.05, (a, b, r)
        # Tempo differs in more than scale (issue 4 asks for 3 frames).
        err = measure.linear_stretch_error(ta.content_time, tb.content_time, ta.fps)
        assert err >= 3.0, (a, b, err)


def test_word_gestures_move_the_corners_of_a_frowning_style(alice_all) -> None:
    take = alice_all["sad"]
    c, _, _ = _tracks(take, "sad")
    smile = c[:, CONTROLS.index("smile")] + PHOTO_SMILE
    assert smile.max() <= 1e-6  # sadness never smiles
    speaking = take.between < 0.2
    assert smile[speaking].std() > 0.12  # but its corners move word by word


def test_word_latents_belong_to_the_passage_not_the_style_or_seed(alice_all) -> None:
    from espace_live.synth.styles import word_values

    vals = [word_values(take.speech.words) for take in alice_all.values()]
    for other in vals[1:]:
        np.testing.assert_array_equal(other, vals[0])
    again = make_take(style="angry", passage="alice", seed=9)
    np.testing.assert_array_equal(word_values(again.speech.words), vals[0])
    e = vals[0][:, 0]
    assert 0.7 < e.mean() < 1.3 and e.std() > 0.3  # words are acted with different strength
    assert abs(vals[0][:, 1:].mean()) < 0.4 and (vals[0][:, 1:].std(0) > 0.6).all()


def test_the_style_difference_follows_the_content_not_the_seed() -> None:
    """Two takes of one passage in one style, different seeds (their own prosody, camera and
    blinks), differ far less at equal content time than two styles do: what a style does with
    a passage is a function of the passage, which a model can learn."""
    from espace_live.bench.bench_synth import _shapes

    rig = load_rig()
    a = make_take(style="sad", passage="alice", seed=0)
    b = make_take(style="sad", passage="alice", seed=5)
    n = make_take(style="neutral", passage="alice", seed=5)
    sa, sb, sn = _shapes(a, "sad"), _shapes(b, "sad"), _shapes(n, "neutral")
    same = measure.offset_share(sa, a.plan.camera, a.content_time, sb, b.plan.camera,
                                b.content_time, iod=rig.iod)["rms_iod"]
    other = measure.offset_share(sa, a.plan.camera, a.content_time, sn, n.plan.camera,
                                 n.content_time, iod=rig.iod)["rms_iod"]
    assert same < 0.4 * other, (same, other)


def test_anger_raises_the_chin_on_closures_and_sadness_hangs_the_head_in_pauses(alice_all) -> None:
    take = alice_all["sad"]
    clo = take.speech_rig[:, take.speech_names.index("closure")] > 0.9
    a, _, _ = _tracks(take, "angry")
    chin = CONTROLS.index("chin_raise")
    assert a[clo, chin].mean() > 1.5 * a[~clo, chin].mean()
    s, _, _ = _tracks(take, "sad")
    pitch = CONTROLS.index("head_pitch")
    assert s[take.between > 0.8, pitch].mean() < s[take.between < 0.2, pitch].mean() - 0.2
