"""The trainer end to end on synthetic takes: alignment, sidecar independence, closures, CLI."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from espace_live.cli import main
from espace_live.errors import InputError, UsageError
from espace_live.face.mesh import LOWER_LIP_INNER, SUBSET, UPPER_LIP_INNER, subset_positions
from espace_live.learn.report import alignment_error
from espace_live.model import load_model
from espace_live.train import Take, TrainOptions, bundles, landmark_take, parse_takes, train

STYLES = ("neutral", "happy", "angry")


@pytest.fixture(scope="module")
def takes(synthetic_takes: list[Take]) -> list[Take]:
    return synthetic_takes


@pytest.fixture(scope="module")
def trained(trained_model: tuple[Path, dict]) -> tuple[Path, dict]:
    return trained_model


def test_alignment_beats_a_linear_stretch(takes: list[Take], trained: tuple[Path, dict]) -> None:
    _, result = trained
    ct_ref = np.load(takes[0].path.with_suffix(".npz"))["content_time"]
    for take in takes[1:]:
        ct = np.load(take.path.with_suffix(".npz"))["content_time"]
        pairs = result["frame_pairs"][take.style]
        err = alignment_error(pairs, ct_ref, ct, 30.0)
        n = len(ct)
        lin = np.stack([np.round(np.arange(n) * (len(ct_ref) - 1) / (n - 1)).astype(int),
                        np.arange(n)], axis=1)
        err_lin = alignment_error(lin, ct_ref, ct, 30.0)
        assert err <= 1.0, take.style
        assert err <= 0.5 * err_lin, (take.style, err, err_lin)
        per = 30.0 * np.abs(ct_ref[pairs[:, 0]] - ct[pairs[:, 1]])
        assert np.percentile(per, 95) <= 3.0


def test_model_folder_loads_and_info_prints(trained: tuple[Path, dict],
                                            capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = trained
    model = load_model(path)
    assert model.styles == STYLES and model.bundle == 3 and model.J == 8
    for name in ("report.html", "alignment.png", "spectra.png", "styles.png",
                 "reconstruction.png"):
        assert (path / name).stat().st_size > 1000, name
    assert "linear stretch" in (path / "report.html").read_text()  # sidecars were beside
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "neutral, happy, angry" in out and "J=8" in out


def test_training_ignores_sidecars(takes: list[Take], trained: tuple[Path, dict],
                                   tmp_path: Path) -> None:
    bare = []
    for take in takes:
        dst = tmp_path / take.path.name
        shutil.copy(take.path, dst)
        bare.append(Take(take.style, dst))
    assert not any(t.path.with_suffix(".npz").exists() for t in bare)
    out = tmp_path / "bare_model"
    train(bare, out, options=TrainOptions(content_dim=8))
    ref, _ = trained
    for name in ("encode.onnx", "decode.onnx", "restyle.onnx", "style_residuals.onnx",
                 "arrays.npz", "manifest.json"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name


def test_brief_lip_closures_survive_landmarking(takes: list[Take]) -> None:
    take = takes[1]
    data = landmark_take(take)
    side = np.load(take.path.with_suffix(".npz"))
    truth = side["landmarks"]
    pos_up = int(np.flatnonzero(SUBSET == UPPER_LIP_INNER)[0])
    pos_lo = int(np.flatnonzero(SUBSET == LOWER_LIP_INNER)[0])
    opening = np.linalg.norm(data.points[:, pos_up] - data.points[:, pos_lo], axis=1)
    true_open = np.linalg.norm(truth[:, UPPER_LIP_INNER] - truth[:, LOWER_LIP_INNER], axis=1)
    closed = true_open < 1.0
    # Runs of closed frames in the truth: each must dip in the trainer's landmarks too (no
    # smoothing may fill a brief closure in), to well under the open mouth's opening.
    edges = np.flatnonzero(np.diff(np.r_[0, closed.astype(int), 0]))
    runs = list(zip(edges[::2], edges[1::2], strict=True))
    assert len(runs) >= 3
    open_median = float(np.median(opening[true_open > 8]))
    for a, b in runs:
        assert opening[a:b].min() < 0.4 * open_median, (a, b, opening[a:b].min(), open_median)


def test_bundles_leave_out_faceless_frames_in_every_style() -> None:
    cols = np.arange(2 * 10 * 4, dtype=float).reshape(2, 10, 4)
    cols[1, 4] = np.nan
    y3, starts = bundles(cols, 3)
    assert y3.shape == (2, 5, 12)
    assert list(starts) == [0, 1, 5, 6, 7]
    np.testing.assert_array_equal(y3[0, 2], cols[0, 5:8].ravel())


def test_bad_takes_are_refused(tmp_path: Path) -> None:
    with pytest.raises(UsageError):
        parse_takes(["neutral"])
    with pytest.raises(UsageError):
        parse_takes([f"neutral={tmp_path}", f"neutral={tmp_path}"])
    assert main(["train", "--take", "neutral=x.mp4", "-o", str(tmp_path / "m")]) == 2
    assert main(["train", "--take", "a=missing.mp4", "--take", "b=missing2.mp4",
                 "-o", str(tmp_path / "m")]) == 1


def test_refined_training_points_follow_the_face_more_closely(takes: list[Take]) -> None:
    from espace_live.face import mesh
    from espace_live.learn.appearance import fit_appearance_codes, normalise
    from espace_live.train import _frames, _refining_model, refine_points

    data = [landmark_take(t) for t in takes]
    truth = [np.load(t.path.with_suffix(".npz"))["landmarks"][:, SUBSET] for t in takes]
    app = fit_appearance_codes(np.concatenate([d.points for d in data]),
                               (f.image for d in data for f in _frames(d.take.path))).model
    refined = refine_points(app, data, [d.points for d in data])

    def moving_error(points: list[np.ndarray]) -> float:
        # Against the truth, in the face's own frame, each point's constant offset removed
        # (the landmarker's convention, which no person-specific fit can know): what is left
        # is how the points follow the face from frame to frame.
        sq = 0.0
        for p, t in zip(points, truth, strict=True):
            ok = np.isfinite(p).all(axis=(1, 2))
            xp, _ = normalise(app, p[ok])
            xt, _ = normalise(app, t[ok])
            d = (xp - xt).reshape(int(ok.sum()), -1, 2)
            sq += float(((d - d.mean(axis=0)) ** 2).sum() / ok.sum())
        return sq

    before = moving_error([d.points for d in data])
    after = moving_error(refined)
    assert after < 0.9 * before
    assert mesh.SUBSET.size == refined[0].shape[1]
    # The trainer's refining fit, in the leading modes only, follows the face too, if less
    # closely (docs/method.md, "Refining in the leading modes": it restyles better).
    leading = _refining_model(app, TrainOptions())
    assert leading.Ks == TrainOptions().refine_shape_modes < app.Ks
    assert after < moving_error(refine_points(leading, data, [d.points for d in data])) \
        < 0.95 * before


def test_the_model_records_its_validated_capacity_and_gains(trained: tuple[Path, dict]) -> None:
    path, result = trained
    model = load_model(path)
    cap = result["training"]["capacity"]
    assert cap["validated"] and cap["candidates"] >= 12 and cap["curve"]
    best = cap["curve"][0]
    # J was given (8): the validation chose the rest, and the model is the one it chose.
    assert best["content_dim"] == 8 == model.J
    assert (best["shape_modes"], best["texture_modes"]) == (model.appearance.Ks,
                                                            model.appearance.Kg)
    assert [r["error"] for r in cap["curve"]] == sorted(r["error"] for r in cap["curve"])
    gains = model.manifest["restyle"]
    assert 0.0 <= gains["shape_gain"] <= 2.0 and 0.0 <= gains["texture_gain"] <= 2.0
    assert model.posture is None and model.K == model.appearance.K  # posture is off by default
    assert result["training"]["refine_shape_modes"] == TrainOptions().refine_shape_modes
    # The pose change each shape mode brings was learnt (learn.shape_pose) and stored.
    lp = model.appearance.shape_pose
    assert lp is not None and lp.shape == (model.appearance.Ks, 4) and np.isfinite(lp).all()
    assert np.abs(lp).max() > 0


def test_the_oracle_trains_on_the_truth_and_aligns_by_content_time(
    takes: list[Take], tmp_path: Path
) -> None:
    from espace_live.face import mesh
    from espace_live.train import TakeTruth

    truth = []
    for t in takes:
        with np.load(t.path.with_suffix(".npz")) as z:
            truth.append(TakeTruth(mesh.subset(z["landmarks"]).astype(np.float32),
                                   z["content_time"].astype(np.float64)))
    result = train(takes, tmp_path / "oracle", options=TrainOptions(content_dim=8),
                   truth=truth)
    ct_ref = truth[0].content_time
    for take, tr in zip(takes[1:], truth[1:], strict=True):
        pairs = result["frame_pairs"][take.style]
        assert alignment_error(pairs, ct_ref, tr.content_time, 30.0) <= 0.5
    assert result["training"]["refine_rounds"] == 0  # ground-truth points need no refining
    with pytest.raises(UsageError, match="one entry per take"):
        train(takes, tmp_path / "bad", truth=truth[:1])


def _silent_copy(src: Path, dst: Path) -> Path:
    """The take's video stream alone (a webcam without a microphone)."""
    import av

    with av.open(str(src)) as inp, av.open(str(dst), "w") as out:
        stream = out.add_stream_from_template(inp.streams.video[0])
        for pkt in inp.demux(inp.streams.video[0]):
            if pkt.dts is None:
                continue
            pkt.stream = stream
            out.mux(pkt)
    return dst


def test_silent_takes_train_aligned_by_the_lips(takes: list[Take], tmp_path: Path) -> None:
    silent = [Take(t.style, _silent_copy(t.path, tmp_path / t.path.name)) for t in takes]
    said: list[str] = []
    opts = TrainOptions(content_dim=8, shape_modes=12, texture_modes=4)
    result = train(silent, tmp_path / "m", options=opts, progress=said.append)
    notices = [m for m in said if "aligned by the lips" in m]
    assert len(notices) == 1 and "without usable sound" in notices[0]
    assert result["training"]["alignment"] == "lips"
    assert result["training"]["alignment_per_take"] == {"neutral": "reference", "happy": "lips",
                                                        "angry": "lips"}
    assert "by DTW of the lips" in (tmp_path / "m" / "report.html").read_text()
    ct_ref = np.load(takes[0].path.with_suffix(".npz"))["content_time"]
    for take in takes[1:]:
        ct = np.load(take.path.with_suffix(".npz"))["content_time"]
        assert alignment_error(result["frame_pairs"][take.style], ct_ref, ct, 30.0) <= 2.0
    assert tuple(load_model(tmp_path / "m").styles) == STYLES
    with pytest.raises(InputError, match="no audio track"):
        train(silent, tmp_path / "m2", options=TrainOptions(align="audio"))
    with pytest.raises(UsageError):
        train(takes, tmp_path / "m3", options=TrainOptions(align="mouth"))


def test_lips_can_be_asked_for_when_the_takes_have_sound(takes: list[Take],
                                                         tmp_path: Path) -> None:
    code = main(["train", *[f"--take={t.style}={t.path}" for t in takes], "--align", "lips",
                 "--content-dim", "8", "--shape-modes", "12", "--texture-modes", "4",
                 "-o", str(tmp_path / "m")])
    assert code == 0
    assert load_model(tmp_path / "m").manifest["training"]["alignment"] == "lips"


def test_takes_whose_lips_do_not_agree_are_stretched_linearly_and_said(
        takes: list[Take], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # The landmarker's own points with each take's mouth moved along by a third of the take:
    # lips that move, but not with what the take says (a moustache, a mouth the landmarker
    # misreads).
    import espace_live.train as train_module
    from espace_live.learn.lips import OPENINGS_468, WIDTHS_468

    mouth = subset_positions(sorted({i for pair in (*OPENINGS_468, *WIDTHS_468) for i in pair}))
    real = train_module.landmark_take

    def out_of_step(take: Take, **kw: object) -> object:
        d = real(take, **kw)  # type: ignore[arg-type]
        k = [t.style for t in takes].index(take.style)
        order = np.roll(np.arange(d.n_frames), k * d.n_frames // 3)
        centre = d.points[:, mouth].mean(axis=1, keepdims=True)
        d.points[:, mouth] = centre + (d.points[order][:, mouth] - centre[order])
        return d

    monkeypatch.setattr(train_module, "landmark_take", out_of_step)
    silent = [Take(t.style, _silent_copy(t.path, tmp_path / t.path.name)) for t in takes]
    said: list[str] = []
    result = train(silent, tmp_path / "m", progress=said.append,
                   options=TrainOptions(content_dim=8, shape_modes=12, texture_modes=4))
    stretched = [m for m in said if "stretched linearly" in m]
    assert len(stretched) == 2 and all("record with sound" in m for m in stretched)
    assert result["training"]["alignment_per_take"] == {"neutral": "reference",
                                                        "happy": "linear", "angry": "linear"}
    report = (tmp_path / "m" / "report.html").read_text()
    assert report.count("<td>linear</td>") == 2
