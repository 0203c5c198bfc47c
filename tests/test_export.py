"""ONNX graphs of the model (espace_live.learn.export) against float32 numpy references."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import numpy as np
import onnx
import pytest

from espace_live.errors import UsageError
from espace_live.face import mesh
from espace_live.face.warp import build_sampler
from espace_live.learn import appearance as A
from espace_live.learn import bilinear as BL
from espace_live.learn import export as E
from espace_live.model import fit_auto_style

S, C, M, J = 3, 40, 3, 6


@pytest.fixture(scope="module")
def app() -> A.AppearanceModel:
    rng = np.random.default_rng(2)
    ref = mesh.reference_shape().astype(np.float64)
    f, n = 40, len(ref)
    shapes = ref[None] + rng.normal(scale=1.5, size=(f, n, 2))
    ref_shape, size = A.reference_frame(shapes)
    p = build_sampler(ref_shape, mesh.triangles(), size=size).n_pixels
    tex = rng.uniform(0, 255, size=(f, p, 3)).astype(np.float32)
    return A.fit_appearance(shapes, tex, shape_modes=8, texture_modes=5)


@pytest.fixture(scope="module")
def asym(app: A.AppearanceModel) -> BL.AsymmetricModel:
    rng = np.random.default_rng(3)
    return BL.fit_asymmetric(rng.normal(size=(S, C, M * app.K)), content_dim=J)


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(np.asarray(a) - b).max() / max(np.abs(b).max(), 1e-30))


def _codes(app: A.AppearanceModel, rng: np.random.Generator) -> tuple:
    x = (app.x0 + app.Ps @ rng.normal(scale=3, size=app.Ks)).astype(np.float32)
    tex = rng.uniform(0, 255, size=(app.n_pixels, 3)).astype(np.float32)
    return x, tex


@pytest.mark.parametrize("basis_dtype", ["float32", "float16"])
def test_encode_graph_matches_numpy(app: A.AppearanceModel, basis_dtype: str) -> None:
    sess = E.make_session(E.build_encode_graph(app, basis_dtype=basis_dtype))  # type: ignore[arg-type]
    ref_app = _rounded(app, basis_dtype)
    rng = np.random.default_rng(4)
    for _ in range(3):
        x, tex = _codes(app, rng)
        (y,) = sess.run(None, {"shape": x.reshape(-1, 2), "texture": tex})
        want = A.encode_normalised(ref_app, x, tex)
        assert y.shape == (app.K,) and y.dtype == np.float32
        assert _rel(y, want) < 1e-4


@pytest.mark.parametrize("shape_pose", [False, True])
@pytest.mark.parametrize("basis_dtype", ["float32", "float16"])
def test_decode_graph_matches_numpy(app: A.AppearanceModel, basis_dtype: str,
                                    shape_pose: bool) -> None:
    if shape_pose:  # the pose change a shape change brings (learn.shape_pose)
        lp = np.random.default_rng(6).normal(scale=0.2, size=(app.Ks, 4)).astype(np.float32)
        app = replace(app, shape_pose=lp)
    sess = E.make_session(E.build_decode_graph(app, basis_dtype=basis_dtype))  # type: ignore[arg-type]
    ref_app = _rounded(app, basis_dtype)
    y = np.random.default_rng(5).normal(size=app.K).astype(np.float32)
    shape, tex, dshape, dtex = sess.run(None, {"y": y})
    want_s, want_t = A.decode(ref_app, y)
    want_ds, want_dt = A.delta_to_shape_texture(ref_app, y)
    assert shape.shape == (app.n_points, 2) and tex.shape == (app.n_pixels, 3)
    assert _rel(shape, want_s) < 1e-4 and _rel(tex, want_t) < 1e-4
    assert _rel(dshape, want_ds) < 1e-4 and _rel(dtex, want_dt) < 1e-4
    if shape_pose:
        assert _rel(dshape, shape - ref_app.ref_shape) > 1e-2  # the pose change is in it


def _rounded(app: A.AppearanceModel, basis_dtype: str) -> A.AppearanceModel:
    from espace_live.model import _with_bases

    return _with_bases(
        app,
        E.round_basis(app.Ps, basis_dtype),  # type: ignore[arg-type]
        E.round_basis(app.Pg, basis_dtype),  # type: ignore[arg-type]
    )


def test_float16_bases_halve_the_files(app: A.AppearanceModel) -> None:
    full = len(E.graph_bytes(E.build_decode_graph(app)))
    half = len(E.graph_bytes(E.build_decode_graph(app, basis_dtype="float16")))
    assert half < 0.6 * full


def test_restyle_graph_matches_numpy(app: A.AppearanceModel, asym: BL.AsymmetricModel) -> None:
    sess = E.make_session(E.build_restyle_graph(asym.W, asym.W_pinv, bundle=M))
    rng = np.random.default_rng(6)
    y = rng.normal(size=M * app.K).astype(np.float32)
    for w, v in [
        (np.eye(S)[0], np.eye(S)[2]),
        (np.array([0.2, 0.5, 0.3]), np.array([0.6, 0.1, 0.3])),
    ]:
        delta, absolute = sess.run(
            None,
            {
                "bundle": y,
                "source_weights": w.astype(np.float32),
                "target_weights": v.astype(np.float32),
            },
        )
        assert delta.shape == absolute.shape == (M, app.K)
        ref_delta = BL.restyle_delta(asym, y, source_weights=w, target_weights=v)
        ref_abs = BL.absolute(asym, y, source_weights=w, target_weights=v)
        assert _rel(delta.ravel(), ref_delta) < 1e-4
        assert _rel(absolute.ravel(), ref_abs) < 1e-4


def test_restyle_to_the_same_mix_is_exactly_zero(
    app: A.AppearanceModel, asym: BL.AsymmetricModel
) -> None:
    sess = E.make_session(E.build_restyle_graph(asym.W, asym.W_pinv, bundle=M))
    y = np.random.default_rng(7).normal(size=M * app.K).astype(np.float32) * 100
    for w in (np.eye(S, dtype=np.float32)[1], np.array([0.25, 0.25, 0.5], np.float32)):
        delta, absolute = sess.run(None, {"bundle": y, "source_weights": w, "target_weights": w})
        assert np.all(delta == 0.0)
        assert np.abs(absolute).max() > 0


def _style_subspaces(k: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Per-style affine subspaces: an offset (S, MK) and an orthonormal basis (S, MK, J)."""
    mk = M * k
    offsets = rng.normal(scale=2.0, size=(S, mk))
    bases = np.stack([np.linalg.qr(rng.normal(size=(mk, J)))[0] for _ in range(S)])
    return offsets, bases


def _draw(offsets: np.ndarray, bases: np.ndarray, count: int, rng: np.random.Generator):
    coef = rng.normal(scale=3.0, size=(S, count, J))
    y3 = offsets[:, None] + np.einsum("skj,scj->sck", bases, coef)
    return y3 + rng.normal(scale=0.05, size=y3.shape)


def test_style_residuals_match_numpy_and_pick_the_style(app: A.AppearanceModel) -> None:
    rng = np.random.default_rng(8)
    offsets, bases = _style_subspaces(app.K, rng)
    auto = fit_auto_style(_draw(offsets, bases, C, rng), dim=J)
    sess = E.make_session(E.build_style_residuals_graph(auto.mu, auto.Q))
    q = auto.Q.astype(np.float64)
    test = _draw(offsets, bases, 10, rng)
    right = 0
    for s in range(S):
        for bundle in test[s]:
            (res,) = sess.run(None, {"bundle": bundle.astype(np.float32)})
            d = bundle - auto.mu
            want = np.array([np.sum((d[i] - q[i] @ (q[i].T @ d[i])) ** 2) for i in range(S)])
            assert res.shape == (S,)
            assert _rel(res, want) < 1e-4
            right += int(np.argmin(res) == s)
    assert right == 10 * S


def test_graphs_are_deterministic_and_documented(
    app: A.AppearanceModel, asym: BL.AsymmetricModel
) -> None:
    a = E.graph_bytes(E.build_restyle_graph(asym.W, asym.W_pinv, bundle=M))
    b = E.graph_bytes(E.build_restyle_graph(asym.W, asym.W_pinv, bundle=M))
    assert a == b
    enc = E.build_encode_graph(app)
    assert enc.opset_import[0].version == E.OPSET == 17
    assert [i.name for i in enc.graph.input] == ["shape", "texture"]
    assert [o.name for o in enc.graph.output] == ["y"]
    onnx.checker.check_model(enc)
    assert E.graph_bytes(E.build_encode_graph(app)) == E.graph_bytes(enc)


def test_sessions_use_one_thread(app: A.AppearanceModel, tmp_path) -> None:
    path = tmp_path / "enc.onnx"
    data = E.save_graph(E.build_encode_graph(app), path)
    assert path.read_bytes() == data
    sess = E.make_session(path)
    opts = sess.get_session_options()
    assert opts.intra_op_num_threads == 1 and opts.inter_op_num_threads == 1


def test_bad_shapes_are_refused(asym: BL.AsymmetricModel) -> None:
    with pytest.raises(UsageError, match="multiple"):
        E.build_restyle_graph(asym.W, asym.W_pinv, bundle=7)
    with pytest.raises(UsageError, match="disagree"):
        E.build_restyle_graph(asym.W, asym.W, bundle=M)
    with pytest.raises(UsageError, match="basis_dtype"):
        E.round_basis(np.zeros(3), "int8")  # type: ignore[arg-type]


def test_the_run_path_does_not_import_onnx() -> None:
    # onnx (with ml_dtypes) takes ≈ 0.8 s to import; a restyle needs only onnxruntime.
    code = ("import sys; import espace_live.commands.run, espace_live.restyle, espace_live.model;"
            "from espace_live.model import load_model; m = load_model(None);"
            "m.session('restyle'); print('onnx' in sys.modules)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert res.stdout.strip() == "False", res.stderr
