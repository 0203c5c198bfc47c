"""Synthetic clips end to end: sidecar, ground truth against pixels, --as, determinism."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("skimage")
pytest.importorskip("espeakng_loader")

from espace_live.synth import measure
from espace_live.synth.clip import frames_for, make_take, render_clip
from espace_live.synth.rig import load_rig
from espace_live.synth.scenarios import SCENARIOS, plan_scenario

KEYS = {
    "landmarks": ((468, 2), np.float32),
    "visible": ((), np.bool_),
    "pts": ((), np.int64),
    "content_time": ((), np.float64),
    "camera": ((2, 3), np.float32),
    "rig": (None, np.float32),
}


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "piper.mp4"
    paths = render_clip(out, style="happy", passage="piper", fps=15, as_styles=("neutral", "angry"))
    data = [dict(np.load(p.with_suffix(".npz"), allow_pickle=False)) for p in paths]
    return paths, data


@pytest.fixture(scope="module")
def detected(clips):
    paths, _ = clips
    return [measure.detect_landmarks(measure.decode_frames(p)) for p in paths]


def test_writes_three_clips_and_sidecars(clips) -> None:
    paths, data = clips
    assert [p.name for p in paths] == ["piper.mp4", "piper.as_neutral.mp4", "piper.as_angry.mp4"]
    for z, style in zip(data, ("happy", "neutral", "angry"), strict=True):
        t = len(z["landmarks"])
        assert str(z["style"]) == style and t > 50
        for key, (shape, dtype) in KEYS.items():
            assert z[key].dtype == dtype and len(z[key]) == t
            if shape is not None:
                assert z[key].shape[1:] == shape
        assert z["rig"].shape == (t, len(z["rig_names"]))
        assert list(z["rig_names"][:6]) == [
            "jaw",
            "lip_width",
            "rounding",
            "protrusion",
            "closure",
            "lower_lip_teeth",
        ]
        assert z["time_base"].shape == (2,) and float(z["fps"]) == 15.0
        assert z["phonemes"].shape[0] == z["phoneme_times"].shape[0] > 10
        assert "Peter Piper" in str(z["text"]) and float(z["audio_offset"]) == 0.0
        assert np.all(np.diff(z["content_time"]) >= 0)


def test_decoded_frames_match_the_sidecar(clips) -> None:
    paths, data = clips
    import av

    with av.open(str(paths[0])) as c:
        assert c.streams.video[0].width == 640 and c.streams.audio[0].codec_context.name == "aac"
        n = sum(1 for _ in c.decode(video=0))
    assert n == len(data[0]["landmarks"])


def test_as_clips_share_content_camera_timing_and_audio(clips) -> None:
    paths, data = clips
    import av

    def audio_bytes(p):
        with av.open(str(p)) as c:
            return b"".join(bytes(pk) for pk in c.demux(audio=0) if pk.size)

    ref = audio_bytes(paths[0])
    for z, p in zip(data[1:], paths[1:], strict=True):
        for key in ("content_time", "camera", "pts", "phoneme_times", "visible"):
            assert np.array_equal(z[key], data[0][key]), key
        assert np.array_equal(z["rig"][:, :6], data[0]["rig"][:, :6])
        assert audio_bytes(p) == ref
        assert not np.array_equal(z["landmarks"], data[0]["landmarks"])


def test_landmarker_agrees_with_the_ground_truth(clips, detected) -> None:
    _, data = clips
    for z, det in zip(data, detected, strict=True):
        a = measure.landmark_agreement(det, z["landmarks"], z["visible"])
        assert a["detection_rate"] >= 0.99
        assert a["median"] <= 0.03, (str(z["style"]), a["median"])


def test_speech_drives_the_mouth(clips, detected) -> None:
    _, data = clips
    for z, det in zip(data, detected, strict=True):
        s = measure.mouth_sync(det, z)
        assert s["pbm_count"] >= 8
        assert s["jaw_correlation"] >= 0.8, (str(z["style"]), s)
        assert s["pbm_closure_rate"] == 1.0, (str(z["style"]), s)


def test_same_seed_same_frames_and_as_shares_noise() -> None:
    take = make_take(style="neutral", text="Bob met Pam.", size=(160, 120), seed=4)
    a = [f.copy() for f, *_ in frames_for(take, "neutral")]
    b = [
        f.copy()
        for f, *_ in frames_for(
            make_take(style="neutral", text="Bob met Pam.", size=(160, 120), seed=4), "neutral"
        )
    ]
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    c = [f.copy() for f, *_ in frames_for(take, "angry")]
    # Far from the face the only differences would be noise: there are none.
    assert all(np.array_equal(x[:, :12], y[:, :12]) for x, y in zip(a, c, strict=True))


def test_scenario_plans() -> None:
    rig = load_rig()
    for name in SCENARIOS:
        plan = plan_scenario(name, rig, 90, fps=30.0, size=(640, 480), seed=1)
        assert plan.camera.shape == (90, 2, 3) and plan.gain.shape == (90,)
    jump = plan_scenario("light-jump", rig, 90, fps=30.0, size=(640, 480), seed=1).gain
    assert np.abs(np.diff(jump)).max() > 0.3
    small = plan_scenario("small", rig, 10, fps=30.0, size=(640, 480), seed=1).camera[0]
    width = np.hypot(*small[:, 0]) * float(rig.photo_rest[454, 0] - rig.photo_rest[234, 0])
    assert 70 < width < 90


def test_leave_return_and_stranger_visibility() -> None:
    lr = make_take(
        style="neutral", text="Mama made a map.", size=(320, 240), seed=2, scenario="leave-return"
    )
    vis = np.array([v for _, _, v, _ in frames_for(lr, "neutral")])
    assert vis[0] and vis[-1] and not vis.all()
    st = make_take(style="neutral", text="Mama made a map.", size=(320, 240), scenario="stranger")
    assert not any(v for _, _, v, _ in frames_for(st, "neutral"))
