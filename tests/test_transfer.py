"""A new person from one neutral take: styles carried from donors (learn.transfer, train
--styles-from), end to end on synthetic actors the donor never saw."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import run_cli

from espace_live.bench import quality
from espace_live.face.mesh import SUBSET
from espace_live.face.warp import build_sampler
from espace_live.learn.donors import donor_from_model
from espace_live.learn.transfer import _mapped, _resampler, carry_styles
from espace_live.media.frames import Frame
from espace_live.model import load_model
from espace_live.restyle import STRANGER_MESSAGE, Restyler
from espace_live.synth.measure import decode_frames

TEXT = "Bob bought a big blue map."


@pytest.fixture(scope="module")
def person(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """hopper (whom no donor knows): a neutral take, and a held-out neutral clip with its happy
    truth."""
    pytest.importorskip("espeakng_loader")
    from espace_live.synth.clip import render_clip

    d = tmp_path_factory.mktemp("person")
    take = d / "neutral.mp4"
    render_clip(take, style="neutral", passage="piper", seed=31, actor="hopper")
    clip = d / "clip.mp4"
    render_clip(clip, style="neutral", text=TEXT, seed=32, actor="hopper", as_styles=["happy"])
    return {"take": take, "clip": clip, "truth": clip.with_name("clip.as_happy.mp4")}


@pytest.fixture(scope="module")
def neutral_model(person: dict[str, Path], cli_env: dict[str, str],
                  tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Any]:
    out = tmp_path_factory.mktemp("neutral") / "me"
    donor = load_model(None).path  # the shipped default: the astronaut, five styles
    r = run_cli(["train", "--take", f"neutral={person['take']}", "--styles-from", str(donor),
                 "-o", str(out)], env=cli_env, timeout=300)
    assert r.returncode == 0, r.stderr.decode()
    return out, r


def test_the_resampler_reads_a_frame_onto_itself_exactly() -> None:
    model = load_model(None)
    s = model.appearance.sampler
    index, weight = _resampler(s, s)
    values = np.random.default_rng(0).random((s.n_pixels, 3)).astype(np.float32)
    np.testing.assert_allclose(_mapped(values, index, weight), values, atol=1e-5)


def _width(p: np.ndarray) -> float:
    """Mean distance between the two mouth corners, (T, 2, 2) x, y."""
    return float(np.nanmean(np.abs(p[:, 1, 0] - p[:, 0, 0])))


def test_a_donor_carried_onto_its_own_face_moves_it_its_own_way(tmp_path: Path) -> None:
    # The astronaut's own neutral frames: carried by its own model, the happy take's mouth
    # corners rise and widen (x, y image pixels; y grows downwards).
    pytest.importorskip("espeakng_loader")
    from espace_live.synth.clip import render_clip
    from espace_live.train import Take, landmark_take

    m = load_model(None)
    donor = donor_from_model(m)
    render_clip(tmp_path / "n.mp4", style="neutral", text=TEXT, seed=3)
    data = landmark_take(Take("neutral", tmp_path / "n.mp4"))
    sampler = m.appearance.sampler
    tex = np.zeros((data.n_frames, sampler.n_pixels, 3), np.float32)
    carried = {c.style: c for c in carry_styles([donor], data.points, tex + 128, person=sampler)}
    assert set(carried) == {"happy", "angry", "sad", "surprised"}
    corners = [list(SUBSET).index(i) for i in (61, 291)]
    before = data.points[:, corners]
    after = carried["happy"].points[:, corners]
    assert np.nanmean(after[:, :, 1] - before[:, :, 1]) < -1.0  # up
    assert _width(after) > _width(before) + 1.0
    assert carried["happy"].donors == (donor.name,)


def test_one_neutral_take_trains_a_model_with_the_donors_styles(
        neutral_model: tuple[Path, Any], cli_env: dict[str, str]) -> None:
    out, r = neutral_model
    assert "carrying the donors' styles" in r.stderr.decode()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["styles"] == ["neutral", "happy", "angry", "sad", "surprised"]
    training = manifest["training"]
    assert training["alignment"] == "carried"
    assert training["donors"] == {s: ["default"] for s in manifest["styles"][1:]}
    report = (out / "report.html").read_text()
    assert "Styles carried from other people's models" in report and "happy from default" in report
    info = run_cli(["info", str(out)], env=cli_env)
    assert info.returncode == 0
    assert "carried    happy from default" in info.stdout.decode()


def _to_happy(model: Any, images: list[np.ndarray], *,
              warn: Callable[[str], None] = lambda _m: None) -> tuple[list[np.ndarray],
                                                                     np.ndarray]:
    """The Restyler's neutral → happy output of every frame, and which frames it changed."""
    r = Restyler(model, style="happy", source_style="neutral", warn=warn)
    frames = [Frame(im, i, None, i) for i, im in enumerate(images)]
    out: list[Frame] = []
    for f in frames:
        out += r.push(f)
    out += r.flush()
    assert len(out) == len(frames)
    return ([o.image for o in out],
            np.array([o is not f for o, f in zip(out, frames, strict=True)]))


def test_the_carried_style_moves_an_unseen_clip_towards_the_truth(
        neutral_model: tuple[Path, Any], person: dict[str, Path]) -> None:
    model = load_model(neutral_model[0])
    inputs = list(decode_frames(person["clip"]))
    truth = list(decode_frames(person["truth"]))
    side_in = np.load(person["clip"].with_suffix(".npz"))["landmarks"]
    side_t = np.load(person["truth"].with_suffix(".npz"))["landmarks"]
    out, changed = _to_happy(model, inputs)
    assert changed.sum() >= 0.9 * len(inputs)  # the person's own face, kept by the person check
    masks = [quality.face_mask(im.shape, a, b) for im, a, b in zip(inputs, side_in, side_t,
                                                                   strict=True)]
    ratio = quality.residual_ratio(out, inputs, truth, masks)
    assert ratio < 0.97, ratio


def test_a_neutral_only_model_keeps_its_persons_other_moods_and_cuts_a_hand(
        neutral_model: tuple[Path, Any], tmp_path: Path) -> None:
    """The person's angry face fits a one-take model worse for seconds at a time: it is still
    their face (restyled), while a hand over the mouth is still a lost track (cut)."""
    pytest.importorskip("espeakng_loader")
    from espace_live.synth.clip import render_clip

    model = load_model(neutral_model[0])
    render_clip(tmp_path / "angry.mp4", style="angry", passage="piper", seed=61, actor="hopper")
    images = list(decode_frames(tmp_path / "angry.mp4"))[:150]
    r = Restyler(model, style="neutral", source_style="angry", warn=lambda _m: None)
    frames = [Frame(im, i, None, i) for i, im in enumerate(images)]
    out = [o for f in frames for o in r.push(f)] + r.flush()
    changed = np.array([o is not f for o, f in zip(out, frames, strict=True)])
    assert changed.mean() >= 0.97, changed.mean()

    render_clip(tmp_path / "hand.mp4", style="neutral", passage="piper", seed=77,
                scenario="occlude", actor="hopper")
    images = list(decode_frames(tmp_path / "hand.mp4"))
    visible = np.load(tmp_path / "hand.npz")["visible"]
    _, changed = _to_happy(model, images)
    hidden = np.flatnonzero(~visible)
    first, last = int(hidden[0]), int(hidden[-1])
    # Cut within a few frames of the hand coming in, and until it is almost gone (as it leaves
    # the face fits again): when the landmarker finds the face again behind the hand, that
    # covered fit is not taken as the track's level (restyle.REACQUIRE_MEMORY).
    assert not changed[first + 3 : last - 2].any(), np.flatnonzero(changed & ~visible)
    assert changed[last + 10 :].mean() > 0.9  # and restyled again once it has


def test_a_neutral_only_model_refuses_another_face(neutral_model: tuple[Path, Any],
                                                   tmp_path: Path) -> None:
    pytest.importorskip("espeakng_loader")
    from espace_live.synth.clip import render_clip

    render_clip(tmp_path / "a.mp4", style="neutral", text=TEXT, seed=4)  # the astronaut
    model = load_model(neutral_model[0])
    said: list[str] = []
    _, changed = _to_happy(model, list(decode_frames(tmp_path / "a.mp4")), warn=said.append)
    assert not changed.any()
    assert said == [STRANGER_MESSAGE]


@pytest.mark.parametrize(("extra", "message"), [
    (["--take", "happy=X.mp4"], "--styles-from goes with one --take neutral=PATH"),
    (["--styles-from", "/no/such/folder"], "no such model folder or donor bank"),
])
def test_bad_donor_arguments_say_so_in_one_line(person: dict[str, Path], cli_env: dict[str, str],
                                               tmp_path: Path, extra: list[str],
                                               message: str) -> None:
    args = ["train", "--take", f"neutral={person['take']}", "-o", str(tmp_path / "o"), *extra]
    if "--styles-from" not in extra:
        args += ["--styles-from", "bank"]
    r = run_cli(args, env=cli_env)
    err = r.stderr.decode().strip()
    assert r.returncode != 0 and message in err and len(err.splitlines()) == 1, err


def test_a_take_in_another_style_is_refused(person: dict[str, Path], cli_env: dict[str, str],
                                            tmp_path: Path) -> None:
    r = run_cli(["train", "--take", f"happy={person['take']}", "--styles-from", "bank", "-o",
                 str(tmp_path / "o")], env=cli_env)
    err = r.stderr.decode().strip()
    assert r.returncode != 0 and "'neutral' style" in err and len(err.splitlines()) == 1, err


def test_the_sampler_of_another_face_reads_the_donor_through_the_mesh() -> None:
    # A person frame twice the size of the donor's: a donor value that varies linearly over its
    # reference frame is read back at the same mesh positions.
    m = load_model(None)
    donor = m.appearance.sampler
    big = build_sampler(m.appearance.ref_shape * 2, m.appearance.triangles,
                        size=(donor.size[0] * 2, donor.size[1] * 2))
    index, weight = _resampler(big, donor)
    x = donor.cols.astype(np.float32)[:, None]
    got = _mapped(x, index, weight)[:, 0]
    want = big.cols.astype(np.float32) / 2
    inside = np.abs(got - want) < 1.0
    assert inside.mean() > 0.97


def test_the_take_is_decoded_once_for_every_pass_of_the_training(
        person: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import espace_live.train as train_mod

    opened: list[str] = []
    real_open = train_mod.open_source

    def counting(spec: str, *args: Any, **kwargs: Any) -> Any:
        opened.append(spec)
        return real_open(spec, *args, **kwargs)

    monkeypatch.setattr(train_mod, "open_source", counting)
    train_mod.train_from_neutral(
        train_mod.Take("neutral", person["take"]), [load_model(None).path], tmp_path / "m")
    # Once for the frame rate, once for the frames every pass reads.
    assert opened.count(str(person["take"])) == 2, opened
