"""The model folder (espace_live.model): deterministic writes, validated loads, clear refusals."""

from __future__ import annotations

import hashlib
import io
import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from espace_live.errors import ModelError, UsageError
from espace_live.face import mesh
from espace_live.face.warp import build_sampler
from espace_live.learn import appearance as A
from espace_live.learn import bilinear as BL
from espace_live.model import (
    GRAPH_FILES,
    SCHEMA_VERSION,
    fit_auto_style,
    load_model,
    seal_manifest,
    write_model_folder,
)

STYLES = ("neutral", "happy", "sad")
S, C, M, J = 3, 30, 3, 5


def _inputs() -> dict:
    rng = np.random.default_rng(11)
    ref = mesh.reference_shape().astype(np.float64)
    f = 30
    shapes = ref[None] + rng.normal(scale=1.5, size=(f, len(ref), 2))
    ref_shape, size = A.reference_frame(shapes)
    p = build_sampler(ref_shape, mesh.triangles(), size=size).n_pixels
    tex = rng.uniform(0, 255, size=(f, p, 3)).astype(np.float32)
    app = A.fit_appearance(shapes, tex, shape_modes=6, texture_modes=4)
    y3 = rng.normal(size=(S, C, M * app.K))
    return {
        "appearance": app,
        "asymmetric": BL.fit_asymmetric(y3, content_dim=J),
        "symmetric": BL.fit_symmetric(y3, style_dim=S, content_dim=J),
        "styles": STYLES,
        "bundle": M,
        "auto_style": fit_auto_style(y3, dim=J, window=15, margin=0.2),
        "residual_threshold": 25.0,
        "stats": {
            "frames": np.int64(f),
            "takes": {"neutral": 10, "happy": 10, "sad": 10},
            "dtw_cost": np.float32(1.5),
        },
        "report_html": "<html><body><img src='plot.png'></body></html>",
        "report_assets": {"plot.png": b"\x89PNG fake"},
    }


@pytest.fixture(scope="module")
def inputs() -> dict:
    return _inputs()


@pytest.fixture(scope="module")
def folder(inputs: dict, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("model") / "m"
    write_model_folder(out, **inputs)
    return out


@pytest.fixture()
def copy(folder: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "m"
    shutil.copytree(folder, dst)
    return dst


def _refused(path: Path, match: str) -> str:
    with pytest.raises(ModelError, match=match) as info:
        load_model(path)
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def _rehash(folder: Path, name: str) -> None:
    man = json.loads((folder / "manifest.json").read_text())
    man["files"][name]["sha256"] = hashlib.sha256((folder / name).read_bytes()).hexdigest()
    (folder / "manifest.json").write_text(json.dumps(seal_manifest(man)))


def test_write_then_load_round_trips(folder: Path, inputs: dict) -> None:
    model = load_model(folder)
    app, loaded = inputs["appearance"], model.appearance
    assert model.styles == STYLES and model.K == app.K and model.J == J and model.bundle == M
    for key in ("x0", "Ps", "shape_var", "g0", "Pg", "tex_var", "ref_shape"):
        np.testing.assert_array_equal(getattr(loaded, key), getattr(app, key))
    np.testing.assert_array_equal(loaded.triangles, app.triangles)
    assert loaded.ref_size == app.ref_size and loaded.ws == app.ws and loaded.wg == app.wg
    assert loaded.sampler.n_pixels == app.n_pixels
    np.testing.assert_allclose(model.arrays["asym_W"], inputs["asymmetric"].W, rtol=1e-6)
    np.testing.assert_allclose(model.arrays["sym_A"], inputs["symmetric"].A, rtol=1e-6)
    assert model.arrays["style_mean_y"].shape == (S, app.K)
    man = model.manifest
    assert man["schema_version"] == SCHEMA_VERSION
    assert man["colour"] == {"order": "RGB", "range": [0, 255]}
    assert man["auto_style"] == {"window": 15, "margin": 0.2, "dim": J}
    assert man["training"]["frames"] == 30 and man["residual_threshold"] == 25.0
    assert man["mesh"]["subset"] == [int(v) for v in mesh.SUBSET]
    assert (folder / "report.html").is_file() and (folder / "plot.png").is_file()


def test_loaded_graphs_run_like_numpy(folder: Path, inputs: dict) -> None:
    model = load_model(folder)
    asym = inputs["asymmetric"]
    y = np.random.default_rng(1).normal(size=M * model.K)
    w, v = np.eye(S)[0], np.array([0.0, 0.3, 0.7])
    delta, _ = model.restyle(y, w, v)
    want = BL.restyle_delta(asym, y, source_weights=w, target_weights=v).reshape(M, -1)
    assert np.abs(delta - want).max() < 1e-4 * np.abs(want).max()
    same, _ = model.restyle(y, v, v)
    assert np.all(same == 0)
    assert model.style_residuals(y).shape == (S,)
    app = model.appearance
    (y1,) = model.session("encode").run(
        None, {"shape": app.ref_shape, "texture": np.asarray(app.g0)}
    )
    assert np.abs(y1).max() < 1e-3  # the mean face codes to 0
    with pytest.raises(UsageError, match="unknown style"):
        model.style_index("angry")


def test_two_writes_are_byte_identical(folder: Path, inputs: dict, tmp_path: Path) -> None:
    again = tmp_path / "again"
    write_model_folder(again, **_inputs())
    names = sorted(p.name for p in folder.iterdir())
    assert names == sorted(p.name for p in again.iterdir())
    for name in names:
        assert (folder / name).read_bytes() == (again / name).read_bytes(), name


def test_a_tampered_graph_is_refused(copy: Path) -> None:
    path = copy / GRAPH_FILES["restyle"]
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    assert "restyle.onnx" in _refused(copy, "sha256")


def test_a_truncated_graph_is_refused(copy: Path) -> None:
    path = copy / GRAPH_FILES["decode"]
    path.write_bytes(path.read_bytes()[:1000])
    assert "decode.onnx" in _refused(copy, "sha256")


def test_a_missing_graph_is_refused(copy: Path) -> None:
    (copy / GRAPH_FILES["encode"]).unlink()
    assert "encode.onnx" in _refused(copy, "missing")


def test_a_newer_schema_is_refused(copy: Path) -> None:
    man = json.loads((copy / "manifest.json").read_text())
    man["schema_version"] = SCHEMA_VERSION + 1
    (copy / "manifest.json").write_text(json.dumps(seal_manifest(man)))
    _refused(copy, "made by a newer espace-live")


def test_the_pose_points_round_trip_and_old_models_keep_theirs(folder: Path, copy: Path) -> None:
    model = load_model(folder)
    assert model.manifest["mesh"]["pose_points"] == list(mesh.RIGID_468)
    assert model.appearance.pose_points == mesh.RIGID_468
    man = json.loads((copy / "manifest.json").read_text())
    del man["mesh"]["pose_points"]
    (copy / "manifest.json").write_text(json.dumps(seal_manifest(man)))
    old = load_model(copy)
    assert old.appearance.pose_points == mesh.LEGACY_RIGID_468
    # The pose points decide every frame's normalisation: the same face, two different codes.
    pts = mesh.reference_shape().astype(np.float64) * 1.5 + 40.0
    pts[np.isin(mesh.SUBSET, (132, 361, 58, 288))] += 2.0  # the outline moves
    x_new, _ = A.normalise(model.appearance, pts)
    x_old, _ = A.normalise(old.appearance, pts)
    assert np.abs(x_new - x_old).max() > 0.1
    for bad in ([], [10, 109], "10,109,338", [10, 109, True], [10, 109, 338.0], [1000, 1001, 1002]):
        man["mesh"]["pose_points"] = bad
        (copy / "manifest.json").write_text(json.dumps(seal_manifest(man)))
        _refused(copy, "pose_points")


def test_a_changed_number_in_the_manifest_is_refused(copy: Path) -> None:
    text = (copy / "manifest.json").read_text()
    man = json.loads(text)
    assert man["manifest_sha256"] == seal_manifest(dict(man))["manifest_sha256"]
    man["residual_threshold"] = man["residual_threshold"] + 1.0
    (copy / "manifest.json").write_text(json.dumps(man))
    _refused(copy, "modified after it was written")
    man["residual_threshold"] = float("inf")  # written as Infinity: refused, not a traceback
    (copy / "manifest.json").write_text(json.dumps(man))
    _refused(copy, "modified after it was written")
    man["residual_threshold"] = json.loads(text)["residual_threshold"] + 1.0
    # A folder written before the seal is still read (its files' hashes are checked).
    del man["manifest_sha256"]
    (copy / "manifest.json").write_text(json.dumps(man))
    assert load_model(copy).manifest["residual_threshold"] == man["residual_threshold"]


def test_a_misspelt_key_is_refused_not_read_as_its_default(copy: Path) -> None:
    original = (copy / "manifest.json").read_text()
    for where, key in (("mesh", "pose_points"), ("appearance", "shape_explained"), ("", "ws")):
        man = json.loads(original)
        obj = man[where] if where else man
        obj[" " + key[1:]] = obj.pop(key)
        (copy / "manifest.json").write_text(json.dumps(seal_manifest(man)))
        _refused(copy, "unknown key")
    man = json.loads(original)
    man["residual_measure"] = "tracker_fit"
    man["training"].pop("tracker_residual_median", None)
    (copy / "manifest.json").write_text(json.dumps(seal_manifest(man)))
    _refused(copy, "tracker_residual_median")


def test_an_object_array_is_refused(copy: Path) -> None:
    buf = io.BytesIO()
    with np.load(copy / "arrays.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["g0"] = np.array([{"evil": 1}, None], dtype=object)
    np.savez(buf, **arrays)
    (copy / "arrays.npz").write_bytes(buf.getvalue())
    _rehash(copy, "arrays.npz")
    assert "g0" in _refused(copy, "object array")


def test_inconsistent_shapes_are_refused(copy: Path) -> None:
    with np.load(copy / "arrays.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["auto_Q"] = arrays["auto_Q"][:, :, :-1]
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    (copy / "arrays.npz").write_bytes(buf.getvalue())
    _rehash(copy, "arrays.npz")
    assert "auto_Q" in _refused(copy, "expected")


def test_a_graph_with_other_inputs_is_refused(copy: Path, folder: Path) -> None:
    # A valid graph under the wrong name: hashes fine, but its inputs are not the documented ones.
    shutil.copy(folder / GRAPH_FILES["encode"], copy / GRAPH_FILES["decode"])
    _rehash(copy, GRAPH_FILES["decode"])
    assert "decode.onnx" in _refused(copy, "inputs")


def test_other_broken_folders_are_refused(copy: Path, tmp_path: Path) -> None:
    _refused(tmp_path / "nowhere", "does not exist")
    (copy / "manifest.json").write_text("{not json")
    _refused(copy, "not valid JSON")
    (copy / "manifest.json").unlink()
    _refused(copy, "manifest.json is missing")


def test_npz_has_fixed_timestamps_and_no_pickle(folder: Path) -> None:
    with zipfile.ZipFile(folder / "arrays.npz") as zf:
        infos = zf.infolist()
    assert [i.filename for i in infos] == sorted(i.filename for i in infos)
    assert all(i.date_time == (1980, 1, 1, 0, 0, 0) for i in infos)
    with np.load(folder / "arrays.npz", allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)


def test_float16_bases_are_shared_by_every_path(inputs: dict, tmp_path: Path) -> None:
    man = write_model_folder(tmp_path / "h", **{**inputs, "basis_dtype": "float16"})
    model = load_model(tmp_path / "h")
    assert model.arrays["Pg"].dtype == np.float16
    pg16 = inputs["appearance"].Pg.astype(np.float16).astype(np.float32)
    np.testing.assert_array_equal(model.appearance.Pg, pg16)
    assert man["basis_dtype"] == "float16"


def test_bad_inputs_to_the_writer_are_usage_errors(inputs: dict, tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="style names"):
        write_model_folder(tmp_path / "x", **{**inputs, "styles": ("a", "a", "b")})
    with pytest.raises(UsageError, match="bundle"):
        write_model_folder(tmp_path / "x", **{**inputs, "bundle": 2})
    with pytest.raises(UsageError, match="not finite"):
        write_model_folder(tmp_path / "x", **{**inputs, "stats": {"bad": float("nan")}})


def test_the_tracker_model_is_built_from_the_loaded_arrays(folder: Path) -> None:
    model = load_model(folder)
    tm = model.tracker_model
    assert tm is model.tracker_model
    assert tm.sampler.n_pixels == model.appearance.n_pixels
    assert model.manifest["residual_measure"] == "tracker_residual"


def test_the_cli_refuses_a_bad_folder_with_one_line(copy: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    from espace_live.cli import main

    data = bytearray((copy / "restyle.onnx").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (copy / "restyle.onnx").write_bytes(bytes(data))
    assert main(["info", str(copy)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "restyle.onnx" in err[0]
    assert main(["--model", str(copy), "missing.mp4", "-o", "null"]) == 1
