"""The person check (person.py, DESIGN §1): a model restyles its own person and nobody else.

Real faces come from ``../shared/realclips`` (recorded clips of real people, test data only);
the tests that need them skip when that folder is absent.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from conftest import ROOT, run_cli

from espace_live.bench.bench_person import rolled, turned
from espace_live.face.identity import alignment, five_points
from espace_live.face.landmarker import FaceLandmarker
from espace_live.media.frames import Frame
from espace_live.model import ARRAYS_FILE, MANIFEST_FILE, _npz_bytes, load_model, seal_manifest
from espace_live.person import (
    NO_TEMPLATE_NOTICE,
    PersonCheck,
    PersonIdentity,
    calibrate,
    identity_from_frames,
    shared_embedder,
)
from espace_live.restyle import STRANGER_MESSAGE, Restyler
from espace_live.synth.measure import decode_frames

REALCLIPS = ROOT.parent / "shared" / "realclips"
#: Frames of each real clip run through the Restyler: enough for the first decision and a
#: look again after it (the Restyler looks again every 30 frames while a stranger is in view).
REAL_FRAMES = 40


def _real_clips() -> list[Path]:
    if not REALCLIPS.is_dir():
        return []
    return sorted(REALCLIPS.glob("*.mp4")) + sorted(REALCLIPS.glob("*/*.mp4"))


needs_realclips = pytest.mark.skipif(
    not _real_clips(), reason=f"no recorded clips of real people at {REALCLIPS}")


def _decode(path: Path, limit: int | None = None) -> list[np.ndarray]:
    return list(itertools.islice(decode_frames(path), limit))


def _restyle(model: Any, images: Sequence[np.ndarray],
             warn: Callable[[str], None] | None = None) -> np.ndarray:
    """Which frames the Restyler changed (happy → neutral)."""
    frames = [Frame(im, i, None, i) for i, im in enumerate(images)]
    r = Restyler(model, style="neutral", source_style="happy", warn=warn or (lambda _m: None))
    out: list[Frame] = []
    for f in frames:
        out += r.push(f)
    out += r.flush()
    assert len(out) == len(frames)
    return np.array([o is not f for o, f in zip(out, frames, strict=True)])


@pytest.fixture(scope="module")
def default_model() -> Any:
    return load_model(None)


@pytest.fixture(scope="module")
def own_model(trained_model: tuple[Path, dict[str, Any]]) -> Any:
    return load_model(trained_model[0])


@pytest.fixture(scope="module")
def own_clip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The synthetic actor (the person of both models) talking, 139 frames at 640×480."""
    pytest.importorskip("espeakng_loader")
    from espace_live.synth.clip import render_clip

    path = tmp_path_factory.mktemp("own") / "talk.mp4"
    render_clip(path, style="happy", passage="piper", seed=21)
    return path


@pytest.fixture(scope="module")
def own_frames(own_clip: Path) -> list[np.ndarray]:
    return _decode(own_clip)


def _placed(faces: Sequence[np.ndarray], onto: np.ndarray, *, scale: float = 1.0,
            shift: tuple[float, float] = (0.0, 0.0)) -> list[np.ndarray]:
    """Frames of another face, moved by one similarity so that its face lands where the face
    of ``onto`` is (scaled about it, then shifted), on a canvas of ``onto``'s size."""
    lm = FaceLandmarker(tracking=False)
    src = five_points(lm.process(faces[0])[0].landmarks)
    dst = five_points(lm.process(onto)[0].landmarks)
    centre = dst.mean(axis=0)
    dst = (dst - centre) * scale + centre + np.asarray(shift)
    a = np.vstack([alignment(src), [0, 0, 1]])
    b = np.vstack([alignment(dst), [0, 0, 1]])
    m = (np.linalg.inv(b) @ a)[:2]
    h, w = onto.shape[:2]
    return [cv2.warpAffine(f, m, (w, h), borderMode=cv2.BORDER_REPLICATE) for f in faces]


def _cameraman(n: int) -> list[np.ndarray]:
    skdata = pytest.importorskip("skimage.data")
    rng = np.random.default_rng(3)
    cam = np.repeat(skdata.camera()[..., None], 3, axis=2).astype(np.int16)
    return [np.clip(cam + rng.normal(0, 2, cam.shape), 0, 255).astype(np.uint8)
            for _ in range(n)]


# --------------------------------------------------------------------------------------------
# Calibration and the model folder


def test_calibration_puts_the_thresholds_between_the_person_and_the_strangers() -> None:
    rng = np.random.default_rng(0)
    centre = rng.normal(size=128)
    own = centre + 0.5 * rng.normal(size=(50, 128))
    strangers = rng.normal(size=(40, 128))
    ident, stats = calibrate(own, own[:10] + 0.8 * rng.normal(size=(10, 128)), strangers)
    assert ident.template.shape == (128,) and abs(np.linalg.norm(ident.template) - 1) < 1e-5
    worst = max(ident.similarity(s) for s in strangers)
    assert stats["stranger_similarity_max"] == pytest.approx(worst, abs=1e-3)
    assert ident.accept >= max(0.40, worst + 0.1) and worst < ident.keep <= ident.accept
    assert np.mean([ident.similarity(e) >= ident.accept for e in own]) > 0.99


def test_trained_model_carries_the_template_and_refuses_nobody_of_its_own(
    own_model: Any, own_frames: list[np.ndarray]
) -> None:
    ident = PersonIdentity.from_model(own_model)
    assert ident is not None
    cal = own_model.manifest["identity"]["calibration"]
    assert cal["own_frames"] > 20 and cal["strangers"] >= 90
    assert cal["stranger_similarity_max"] < ident.keep <= ident.accept
    lm = FaceLandmarker(tracking=False)
    sims = [ident.similarity(shared_embedder().embed(im, lm.process(im)[0].landmarks))
            for im in own_frames[::20]]
    assert min(sims) > ident.accept + 0.2


def _without_identity(src: Path, dst: Path) -> Path:
    """A copy of a model folder as an older trainer wrote it: no template."""
    shutil.copytree(src, dst)
    manifest = json.loads((dst / MANIFEST_FILE).read_text())
    del manifest["identity"]
    with np.load(dst / ARRAYS_FILE) as z:
        arrays = {k: z[k] for k in z.files if k != "identity_template"}
    data = _npz_bytes(arrays)
    (dst / ARRAYS_FILE).write_bytes(data)
    manifest["files"][ARRAYS_FILE] = {"sha256": hashlib.sha256(data).hexdigest(),
                                      "bytes": len(data)}
    manifest = seal_manifest(manifest)
    (dst / MANIFEST_FILE).write_text(json.dumps(manifest, sort_keys=True))
    return dst


def test_a_folder_without_a_template_keeps_the_residual_check_with_a_notice(
    trained_model: tuple[Path, dict[str, Any]], own_frames: list[np.ndarray], tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from espace_live.cli import main

    old = load_model(_without_identity(trained_model[0], tmp_path / "old"))
    assert "identity" not in old.manifest and PersonIdentity.from_model(old) is None
    assert main(["info", str(old.path)]) == 0 and main(["info", str(trained_model[0])]) == 0
    printed = capsys.readouterr().out
    assert "identity     none" in printed and "accept 0." in printed
    said: list[str] = []
    changed = _restyle(old, own_frames[:40], warn=said.append)
    assert said == [NO_TEMPLATE_NOTICE]
    assert changed.sum() >= 35


def test_a_broken_identity_is_refused(trained_model: tuple[Path, dict[str, Any]],
                                      tmp_path: Path) -> None:
    from espace_live.errors import ModelError

    dst = tmp_path / "m"
    shutil.copytree(trained_model[0], dst)
    manifest = json.loads((dst / MANIFEST_FILE).read_text())
    manifest["identity"]["keep"] = manifest["identity"]["accept"] + 0.1
    (dst / MANIFEST_FILE).write_text(json.dumps(seal_manifest(manifest), sort_keys=True))
    with pytest.raises(ModelError, match="keep <= accept"):
        load_model(dst)
    manifest["identity"]["keep"] = 0.3
    manifest["identity"]["typo"] = 1
    (dst / MANIFEST_FILE).write_text(json.dumps(seal_manifest(manifest), sort_keys=True))
    with pytest.raises(ModelError, match=r"unknown key identity\.'typo'"):
        load_model(dst)


# --------------------------------------------------------------------------------------------
# Strangers: never restyled, not one frame


@needs_realclips
@pytest.mark.parametrize("which", ["default", "trained"])
def test_every_real_person_is_left_untouched_with_one_message(
    which: str, default_model: Any, own_model: Any
) -> None:
    model = default_model if which == "default" else own_model
    for path in _real_clips():
        said: list[str] = []
        changed = _restyle(model, _decode(path, REAL_FRAMES), warn=said.append)
        assert changed.sum() == 0, (path.name, np.flatnonzero(changed)[:5])
        assert said == [STRANGER_MESSAGE], (path.name, said)


@needs_realclips
def test_the_command_line_leaves_a_real_person_as_passthrough_does(
    tmp_path: Path, cli_env: dict[str, str]
) -> None:
    src = REALCLIPS / "mead-W009" / "W009_front_happy_level3_001.mp4"
    outs = {}
    for mode in ("restyle", "passthrough"):
        out = tmp_path / f"{mode}.mp4"
        args = ["run", str(src), "-o", str(out), "--from", "happy", "--style", "angry"]
        res = run_cli([*args, "--passthrough"] if mode == "passthrough" else args, env=cli_env)
        assert res.returncode == 0, res.stderr.decode()
        outs[mode] = (_decode(out), res.stderr.decode())
    (restyled, said), (passed, _) = outs["restyle"], outs["passthrough"]
    assert len(restyled) == len(passed) > 50
    assert all(np.array_equal(a, b) for a, b in zip(restyled, passed, strict=True))
    assert said.count("trained on another face") == 1


def test_a_synthetic_stranger_is_refused(default_model: Any, own_frames: list[np.ndarray],
                                         own_model: Any) -> None:
    stranger = _placed(_cameraman(40), own_frames[0])
    for model in (default_model, own_model):
        said: list[str] = []
        assert _restyle(model, stranger, warn=said.append).sum() == 0
        assert said == [STRANGER_MESSAGE]


@pytest.mark.parametrize("actor", ["hopper", "photographer", "canon", "dahlgren"])
def test_every_other_actor_is_refused(default_model: Any, own_model: Any, tmp_path: Path,
                                      actor: str) -> None:
    # Both models are trained on the astronaut: every other actor is a stranger.
    pytest.importorskip("espeakng_loader")
    from espace_live.synth.clip import render_clip

    path = tmp_path / f"{actor}.mp4"
    render_clip(path, style="happy", text="Hello there. How are you today?", seed=7,
                actor=actor)
    frames = _decode(path)
    for model in (default_model, own_model):
        said: list[str] = []
        assert _restyle(model, frames, warn=said.append).sum() == 0, actor
        assert said == [STRANGER_MESSAGE]


def _actor_faces(actor: str, text: str, seed: int, tmp: Path) -> list[tuple[np.ndarray,
                                                                         np.ndarray]]:
    """Every 3rd frame of a short clip of ``actor`` and its face's points (the landmarker's)."""
    from espace_live.synth.clip import render_clip

    path = tmp / f"{actor}_{seed}.mp4"
    render_clip(path, style="happy", text=text, seed=seed, actor=actor)
    lm = FaceLandmarker(tracking=True)
    out = []
    for im in _decode(path)[::3]:
        faces = lm.process(im)
        if faces:
            out.append((im, faces[0].landmarks))
    return out


def test_each_actors_identity_refuses_every_other_actor(tmp_path: Path) -> None:
    """A person's template and thresholds, calibrated on one actor's take, accept that actor in
    another take and refuse every other actor on every frame (the identity half of "a model
    trained on one actor refuses every other")."""
    pytest.importorskip("espeakng_loader")
    from espace_live.synth.actors import ACTORS

    train_faces = {a: _actor_faces(a, "We walked along the shore at dawn.", 3, tmp_path)
                   for a in ACTORS}
    test_faces = {a: _actor_faces(a, "Hello there. How are you today?", 8, tmp_path)
                  for a in ACTORS}
    emb = shared_embedder()
    test_emb = {a: [emb.embed(im, pts) for im, pts in f] for a, f in test_faces.items()}
    lm = FaceLandmarker(tracking=False)
    for actor in ACTORS:
        ident, _ = identity_from_frames(train_faces[actor], landmarker=lm, embedder=emb)
        own = [ident.similarity(e) for e in test_emb[actor]]
        assert np.mean(np.array(own) >= ident.accept) >= 0.99, (actor, min(own))
        for other in ACTORS:
            if other != actor:
                worst = max(ident.similarity(e) for e in test_emb[other])
                assert worst < ident.keep, (actor, other, worst, ident.keep)


# --------------------------------------------------------------------------------------------
# The own person: kept through what a real call does


def _gain(k: Any) -> Callable[[np.ndarray], np.ndarray]:
    return lambda im: np.clip(im * np.float32(k), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("case", ["exposure-40", "exposure+40", "warm", "cool", "turn-30",
                                  "yaw-30"])
def test_the_own_person_is_kept_through_light_and_turns(
    default_model: Any, own_frames: list[np.ndarray], case: str
) -> None:
    alter = {"exposure-40": _gain(0.6), "exposure+40": _gain(1.4),
             "warm": _gain((1.15, 1.0, 0.8)), "cool": _gain((0.8, 1.0, 1.2))}
    if case in alter:
        frames = [alter[case](im) for im in own_frames]
    else:
        frames = rolled(own_frames, 22.0) if case == "turn-30" else turned(own_frames, 30.0)
    said: list[str] = []
    changed = _restyle(default_model, frames, warn=said.append)
    assert changed.mean() >= 0.99, (case, np.flatnonzero(~changed))
    assert said == []


@pytest.mark.parametrize("kind", ["small", "crf35"])
def test_the_own_person_is_kept_small_and_compressed(
    default_model: Any, own_model: Any, tmp_path: Path, kind: str
) -> None:
    pytest.importorskip("espeakng_loader")
    from espace_live.synth.clip import render_clip

    path = tmp_path / f"{kind}.mp4"
    options: dict[str, Any] = {"scenario": "small"} if kind == "small" else {"crf": 35}
    render_clip(path, style="happy", passage="piper", seed=21, **options)
    visible = np.load(path.with_suffix(".npz"))["visible"]
    frames = _decode(path)
    changed = _restyle(default_model if kind == "small" else own_model, frames)
    assert (changed & visible).sum() >= 0.99 * visible.sum(), kind


# --------------------------------------------------------------------------------------------
# Swaps and several faces


SWAP_AT = 60


def _strangers_in_place(own_frames: list[np.ndarray]) -> dict[str, list[np.ndarray]]:
    onto = own_frames[SWAP_AT - 1]
    out = {"cameraman": _placed(_cameraman(45), onto)}
    if _real_clips():
        for name in ("Obama_clip1.mp4", "expressions/style_clips_happyenglish_clip1.mp4"):
            out[name] = _placed(_decode(REALCLIPS / name, 45), onto)
    return out


def test_a_swap_of_person_stops_the_effect_within_15_frames(
    default_model: Any, own_frames: list[np.ndarray]
) -> None:
    for name, stranger in _strangers_in_place(own_frames).items():
        changed = _restyle(default_model, own_frames[:SWAP_AT] + stranger)
        assert changed[:SWAP_AT].mean() >= 0.98, name
        late = np.flatnonzero(changed[SWAP_AT:])
        assert late.size == 0 or late.max() < 15, (name, late)


def test_the_identity_alone_catches_a_swap_within_15_frames(
    default_model: Any, own_frames: list[np.ndarray]
) -> None:
    # The check on its own (as when a stranger's face also fits the appearance model).
    ident = PersonIdentity.from_model(default_model)
    assert ident is not None
    lm = FaceLandmarker(tracking=True)
    for name, stranger in _strangers_in_place(own_frames).items():
        check = PersonCheck(ident, embedder=shared_embedder())
        lm.reset()
        verdicts = []
        for i, im in enumerate(own_frames[:SWAP_AT] + stranger[:20]):
            check.tick()
            faces = lm.process(im)
            if i == 0:
                assert check.pick(im, faces) == faces
            elif i % 5 == 0:  # as the Restyler: on the landmarker's frames
                verdicts.append((i, check.still(im, faces[0].landmarks)))
        check.close()
        own = [ok for i, ok in verdicts if i < SWAP_AT]
        swapped = [ok for i, ok in verdicts if i >= SWAP_AT]
        assert all(own), name
        assert not swapped[0] or not swapped[1], (name, swapped)


def _beside(stranger: list[np.ndarray], own: list[np.ndarray], *,
            left: bool) -> tuple[list[np.ndarray], np.ndarray]:
    """Side-by-side frames: a stranger (bigger) and the actor; the actor's half as a mask."""
    h = own[0].shape[0]
    out = []
    for s, o in zip(stranger, own, strict=False):
        s = cv2.resize(s, (h, h))
        actor = o[:, 80:560]
        out.append(np.ascontiguousarray(np.hstack([s, actor] if left else [actor, s])))
    mask = np.zeros(out[0].shape[:2], bool)
    if left:
        mask[:, h:] = True
    else:
        mask[:, : own[0].shape[1] - 160] = True
    return out, mask


def _frames_of(path: Path, n: int) -> list[np.ndarray]:
    frames = _decode(path, n)
    return (frames * (n // len(frames) + 1))[:n]


@pytest.mark.parametrize(("stranger", "left"), [("cameraman", True), ("real", False)])
def test_with_several_faces_only_this_person_is_restyled(
    default_model: Any, own_frames: list[np.ndarray], stranger: str, left: bool
) -> None:
    n = 50
    if stranger == "real":
        if not _real_clips():
            pytest.skip(f"no recorded clips of real people at {REALCLIPS}")
        other = _frames_of(REALCLIPS / "feifeili_clip1.mp4", n)
    else:
        cam = _cameraman(1)[0][40:360, 120:440]  # his face large in the frame
        other = [cam] * n
    # The stranger's face is the larger one, first (left) or second in the frame.
    frames, actor_side = _beside(other, own_frames[:n], left=left)
    out_changed = []
    r = Restyler(default_model, style="neutral", source_style="happy", warn=lambda _m: None)
    fr = [Frame(im, i, None, i) for i, im in enumerate(frames)]
    out: list[Frame] = []
    for f in fr:
        out += r.push(f)
    out += r.flush()
    for o, f in zip(out, fr, strict=True):
        assert np.array_equal(o.image[~actor_side], f.image[~actor_side])
        out_changed.append(o is not f)
    assert np.mean(out_changed) >= 0.97, stranger


def test_the_shipped_stranger_bank_is_what_the_embedder_makes_of_the_strangers() -> None:
    pytest.importorskip("skimage")
    from espace_live.face.identity import FaceEmbedder
    from espace_live.person import shipped_stranger_bank, stranger_bank

    shipped = shipped_stranger_bank()
    assert shipped is not None, "models/face/strangers.npz is missing or from another embedder"
    fresh = stranger_bank(FaceLandmarker(tracking=True, max_faces=1), FaceEmbedder())
    assert shipped.shape == fresh.shape
    cos = np.sum(shipped * fresh, axis=1)
    assert cos.min() > 0.999
