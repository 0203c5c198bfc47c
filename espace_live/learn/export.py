"""ONNX graphs of the trained model: appearance encode/decode, restyle, style residuals.

Graphs are built node by node with ``onnx.helper`` (opset 17, float32 inputs and outputs) in a
fixed order with fixed names, so the same arrays always serialise to the same bytes. Bases may
be stored as float16 initialisers followed by a ``Cast`` to float32 (``basis_dtype="float16"``);
onnxruntime folds the cast once when the session is created, so it costs nothing per call. The
names, shapes and meanings of every input and output are listed in ``docs/model-format.md``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from espace_live.errors import UsageError

if TYPE_CHECKING:
    import onnx

    from espace_live.learn.appearance import AppearanceModel

# ``onnx`` is imported only where a graph is built (training, export): it costs ≈ 0.8 s to
# import (ml_dtypes), and the run path only needs onnxruntime.

__all__ = [
    "IR_VERSION",
    "OPSET",
    "build_decode_graph",
    "build_encode_graph",
    "build_restyle_graph",
    "build_style_residuals_graph",
    "graph_bytes",
    "make_session",
    "round_basis",
    "save_graph",
]

OPSET = 17
#: IR version 8 (the one that came with opset 17) so older runtimes read the files too.
IR_VERSION = 8

BasisDType = Literal["float32", "float16"]


def round_basis(a: np.ndarray, basis_dtype: BasisDType) -> np.ndarray:
    """The float32 values a basis has once stored as ``basis_dtype`` (for numpy references)."""
    if basis_dtype == "float16":
        return np.asarray(a, dtype=np.float16).astype(np.float32)
    if basis_dtype == "float32":
        return np.asarray(a, dtype=np.float32)
    raise UsageError(f"basis_dtype must be 'float32' or 'float16', got {basis_dtype!r}")


class _Graph:
    """A small builder: initialisers and nodes in insertion order, names made unique."""

    def __init__(self, name: str) -> None:
        import onnx
        from onnx import TensorProto, helper, numpy_helper

        self._onnx, self._tp, self._helper, self._nh = onnx, TensorProto, helper, numpy_helper
        self.name = name
        self.nodes: list[onnx.NodeProto] = []
        self.inits: list[onnx.TensorProto] = []
        self._count = 0

    def const(self, name: str, value: np.ndarray, dtype: BasisDType = "float32") -> str:
        arr = np.ascontiguousarray(value)
        if arr.dtype.kind == "f":
            if dtype == "float16":
                self.inits.append(self._nh.from_array(arr.astype(np.float16), name + "_f16"))
                return self.op("Cast", [name + "_f16"], name=name, to=self._tp.FLOAT)
            arr = arr.astype(np.float32)
        self.inits.append(self._nh.from_array(arr, name))
        return name

    def shape(self, name: str, dims: tuple[int, ...]) -> str:
        return self.const(name, np.array(dims, dtype=np.int64))

    def op(self, op_type: str, inputs: list[str], *, name: str | None = None, **attrs: Any) -> str:
        self._count += 1
        out = name or f"{op_type.lower()}_{self._count}"
        self.nodes.append(
            self._helper.make_node(op_type, inputs, [out], name=f"n{self._count}_{op_type}",
                                   **attrs)
        )
        return out

    def finish(
        self,
        inputs: list[tuple[str, tuple[int, ...]]],
        outputs: list[tuple[str, str, tuple[int, ...]]],
        doc: str,
    ) -> onnx.ModelProto:
        helper, tp = self._helper, self._tp
        # Outputs are renamed by an Identity so their names are exactly as documented.
        for src, dst, _ in outputs:
            self.nodes.append(helper.make_node("Identity", [src], [dst], name=f"out_{dst}"))
        graph = helper.make_graph(
            self.nodes,
            self.name,
            [helper.make_tensor_value_info(n, tp.FLOAT, list(d)) for n, d in inputs],
            [helper.make_tensor_value_info(n, tp.FLOAT, list(d)) for _, n, d in outputs],
            initializer=self.inits,
            doc_string=doc,
        )
        model = helper.make_model(
            graph,
            opset_imports=[helper.make_opsetid("", OPSET)],
            producer_name="espace-live",
            producer_version="1",
            ir_version=IR_VERSION,
        )
        self._onnx.checker.check_model(model)
        return model


# --------------------------------------------------------------------------------------------
# Appearance


def build_encode_graph(
    model: AppearanceModel, *, basis_dtype: BasisDType = "float32"
) -> onnx.ModelProto:
    """Appearance encode: normalised shape and sampled texture → y.

    Inputs ``shape`` (n, 2) (reference-frame x, y, i.e. already similarity-normalised) and
    ``texture`` (P, 3) (RGB 0..255, sampled at the image points); output ``y`` (K,):
    ``[ws·Psᵀ(x − x0); wg·Pg[c]ᵀ(γ·g[:, c] − g0[:, c]) for c in RGB]`` with the gain
    ``γ = mean(g0) / mean(g)`` (:func:`~espace_live.learn.appearance.texture_gain`).
    """
    n, p, ks, kg = model.n_points, model.n_pixels, model.Ks, model.Kg
    g = _Graph("espace_live_encode")
    x0 = g.const("x0", model.x0)
    ps = g.const("Ps", model.Ps, basis_dtype)
    g0 = g.const("g0", model.g0)
    pg = g.const("Pg", model.Pg, basis_dtype)
    ws = g.const("ws", np.array(model.ws, np.float32))
    wg = g.const("wg", np.array(model.wg, np.float32))
    flat = g.op("Reshape", ["shape", g.shape("shape_flat", (2 * n,))])
    bs = g.op("MatMul", [g.op("Sub", [flat, x0]), ps])
    ys = g.op("Mul", [bs, ws])
    # Gain normalisation (appearance.texture_gain): the face scaled to the mean texture's level.
    level = g.op("ReduceMean", ["texture"], keepdims=0)
    target = g.const("g0_level", np.array(float(model.g0.mean(dtype=np.float64)), np.float32))
    tex = g.op("Mul", ["texture", g.op("Div", [target, level])])
    dt = g.op("Transpose", [g.op("Sub", [tex, g0])], perm=[1, 0])
    dt3 = g.op("Reshape", [dt, g.shape("tex_rows", (3, 1, p))])
    bg = g.op("Reshape", [g.op("MatMul", [dt3, pg]), g.shape("bg_flat", (3 * kg,))])
    yg = g.op("Mul", [bg, wg])
    y = g.op("Concat", [ys, yg], axis=0)
    return g.finish(
        [("shape", (n, 2)), ("texture", (p, 3))],
        [(y, "y", (ks + 3 * kg,))],
        "espace-live appearance encode: (shape (n,2) reference frame, texture (P,3) RGB) -> y (K,)",
    )


def build_decode_graph(
    model: AppearanceModel, *, basis_dtype: BasisDType = "float32"
) -> onnx.ModelProto:
    """Appearance decode: y → shape and texture, and the linear parts alone.

    Input ``y`` (K,); outputs ``shape`` (n, 2) (reference frame, normalised), ``texture``
    (P, 3) (RGB, unclipped), and ``shape_delta`` (n, 2), ``texture_delta`` (P, 3): what a code
    change Δy does to a face's shape and to its own texture. ``shape_delta`` carries the pose
    change the shape change brings (``AppearanceModel.delta_shape``), so it equals
    ``shape − x0`` only for a model without ``shape_pose``.
    """
    n, p, ks, kg = model.n_points, model.n_pixels, model.Ks, model.Kg
    k = ks + 3 * kg
    g = _Graph("espace_live_decode")
    # Bases stored transposed so every product is vector × matrix (onnxruntime's fast path).
    ref = g.const("ref_shape", model.ref_shape)
    ps_t = g.const("Ps_T", np.ascontiguousarray(model.Ps.T), basis_dtype)
    g0 = g.const("g0", model.g0)
    pg_t = g.const("Pg_T", np.ascontiguousarray(model.Pg.transpose(0, 2, 1)), basis_dtype)
    ws = g.const("ws", np.array(model.ws, np.float32))
    wg = g.const("wg", np.array(model.wg, np.float32))
    axis0 = g.const("axis0", np.array([0], np.int64))
    ys = g.op("Slice", ["y", g.shape("s_lo", (0,)), g.shape("s_hi", (ks,)), axis0])
    yg = g.op("Slice", ["y", g.shape("g_lo", (ks,)), g.shape("g_hi", (k,)), axis0])
    bs = g.op("Div", [ys, ws])
    shape = g.op("Add", [g.op("Reshape", [g.op("MatMul", [bs, ps_t]), g.shape("pts", (n, 2))]),
                         ref])
    shape_delta = g.op("Sub", [shape, ref])
    if model.shape_pose is not None:
        # Plus the pose change: a = Lᵀ b, then its generators at the reference shape.
        lp = g.const("shape_pose", np.asarray(model.shape_pose, np.float32))
        gen = g.const("pose_generators", model.pose_generators.T)
        moved = g.op("MatMul", [g.op("MatMul", [bs, lp]), gen])
        shape_delta = g.op("Add", [shape_delta,
                                   g.op("Reshape", [moved, g.shape("pts_d", (n, 2))])])
    bg = g.op("Reshape", [g.op("Div", [yg, wg]), g.shape("bg_rows", (3, 1, kg))])
    dg = g.op("Reshape", [g.op("MatMul", [bg, pg_t]), g.shape("tex_rows", (3, p))])
    texture_delta = g.op("Transpose", [dg], perm=[1, 0])
    texture = g.op("Add", [texture_delta, g0])
    return g.finish(
        [("y", (k,))],
        [
            (shape, "shape", (n, 2)),
            (texture, "texture", (p, 3)),
            (shape_delta, "shape_delta", (n, 2)),
            (texture_delta, "texture_delta", (p, 3)),
        ],
        "espace-live appearance decode: y (K,) -> shape (n,2), texture (P,3), and their deltas",
    )


# --------------------------------------------------------------------------------------------
# Restyle and style residuals


def build_restyle_graph(W: np.ndarray, W_pinv: np.ndarray, *, bundle: int) -> onnx.ModelProto:
    """Restyle as a change (DESIGN §1) and the paper's eq. 13, for every slice of a bundle.

    ``b = Σₛ wₛ pinv(Wˢ) y``; ``delta = Σₜ vₜ Wᵗ b − Σₛ wₛ Wˢ b`` and ``absolute = Σₜ vₜ Wᵗ b``,
    both reshaped to (M, K), one row per frame of the bundle. The weighted sums are MatMuls of
    the weight vectors with the stacked bases; ``delta`` uses ``(v − w)`` so it is exactly 0
    when the two mixes are equal.

    Parameters
    ----------
    W : (S, M·K, J) ndarray
        Style bases.
    W_pinv : (S, J, M·K) ndarray
        Their pseudo-inverses.
    bundle : int
        M, frames per bundle.

    Returns
    -------
    onnx.ModelProto
        Inputs ``bundle`` (M·K,), ``source_weights`` (S,), ``target_weights`` (S,); outputs
        ``delta`` (M, K) and ``absolute`` (M, K).
    """
    w = np.asarray(W, dtype=np.float32)
    wp = np.asarray(W_pinv, dtype=np.float32)
    if w.ndim != 3 or wp.shape != (w.shape[0], w.shape[2], w.shape[1]):
        raise UsageError(f"W (S, MK, J) and W_pinv (S, J, MK) disagree: {w.shape}, {wp.shape}")
    s, mk, j = w.shape
    m = int(bundle)
    if m < 1 or mk % m:
        raise UsageError(f"column length {mk} is not a multiple of the bundle {m}")
    k = mk // m
    g = _Graph("espace_live_restyle")
    # Row-vector form throughout: onnxruntime's matrix × vector MatMul is several times slower
    # than vector × matrix here.
    wr = g.const("W_T_stack", np.ascontiguousarray(w.transpose(0, 2, 1)).reshape(s, j * mk))
    pr = g.const("W_pinv_T_stack", np.ascontiguousarray(wp.transpose(0, 2, 1)).reshape(s, mk * j))
    row = g.shape("weights_row", (1, s))
    src = g.op("Reshape", ["source_weights", row])
    tgt = g.op("Reshape", ["target_weights", row])
    proj_t = g.op("Reshape", [g.op("MatMul", [src, pr]), g.shape("proj_t", (mk, j))])
    y_row = g.op("Reshape", ["bundle", g.shape("bundle_row", (1, mk))])
    b = g.op("MatMul", [y_row, proj_t])
    basis_t = g.shape("basis_t", (j, mk))
    out = g.shape("slices", (m, k))
    w_diff = g.op("Reshape", [g.op("MatMul", [g.op("Sub", [tgt, src]), wr]), basis_t])
    delta = g.op("Reshape", [g.op("MatMul", [b, w_diff]), out])
    w_tgt = g.op("Reshape", [g.op("MatMul", [tgt, wr]), basis_t])
    absolute = g.op("Reshape", [g.op("MatMul", [b, w_tgt]), out])
    return g.finish(
        [("bundle", (mk,)), ("source_weights", (s,)), ("target_weights", (s,))],
        [(delta, "delta", (m, k)), (absolute, "absolute", (m, k))],
        "espace-live restyle: (bundle (MK,), source_weights (S,), target_weights (S,)) -> "
        "delta (M,K), absolute (M,K)",
    )


def build_style_residuals_graph(mu: np.ndarray, Q: np.ndarray) -> onnx.ModelProto:
    """Distance of a bundle from each style's affine subspace (DESIGN §1, ``--from auto``).

    ``residual[s] = ‖(I − QₛQₛᵀ)(y − μₛ)‖²``, computed as ``d − Qₛ(Qₛᵀd)`` (not
    ``‖d‖² − ‖Qₛᵀd‖²``, which cancels badly in float32).

    Parameters
    ----------
    mu : (S, M·K) ndarray
        Mean training bundle of each style.
    Q : (S, M·K, J) ndarray
        Orthonormal columns per style.

    Returns
    -------
    onnx.ModelProto
        Input ``bundle`` (M·K,); output ``residual`` (S,).
    """
    mu32 = np.asarray(mu, dtype=np.float32)
    q32 = np.asarray(Q, dtype=np.float32)
    if mu32.ndim != 2 or q32.ndim != 3 or q32.shape[:2] != mu32.shape:
        raise UsageError(f"mu (S, MK) and Q (S, MK, J) disagree: {mu32.shape}, {q32.shape}")
    s, mk = mu32.shape
    g = _Graph("espace_live_style_residuals")
    mu_c = g.const("mu", mu32)
    q = g.const("Q", q32)
    qt = g.const("Q_T", np.ascontiguousarray(q32.transpose(0, 2, 1)))
    d = g.op("Reshape", [g.op("Sub", ["bundle", mu_c]), g.shape("rows", (s, 1, mk))])
    coef = g.op("MatMul", [d, q])
    r = g.op("Sub", [d, g.op("MatMul", [coef, qt])])
    res = g.op("ReduceSum", [g.op("Mul", [r, r]), g.shape("axes", (1, 2))], keepdims=0)
    return g.finish(
        [("bundle", (mk,))],
        [(res, "residual", (s,))],
        "espace-live style residuals: bundle (MK,) -> residual (S,)",
    )


# --------------------------------------------------------------------------------------------
# Files and sessions


def graph_bytes(model: onnx.ModelProto) -> bytes:
    """The graph's serialised bytes (deterministic for a graph built the same way)."""
    return bytes(model.SerializeToString(deterministic=True))


def save_graph(model: onnx.ModelProto, path: str | os.PathLike[str]) -> bytes:
    """Write a graph to ``path`` (through a temporary file and a rename); return its bytes."""
    data = graph_bytes(model)
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, p)
    return data


def make_session(source: onnx.ModelProto | bytes | str | os.PathLike[str]) -> Any:
    """An onnxruntime CPU session with one intra-op and one inter-op thread.

    Parameters
    ----------
    source : onnx.ModelProto, bytes or path

    Returns
    -------
    onnxruntime.InferenceSession
    """
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.log_severity_level = 3
    if isinstance(source, bytes):
        data: bytes | str = source
    elif isinstance(source, (str, os.PathLike)):
        data = os.fspath(source)
    else:  # an onnx.ModelProto
        data = graph_bytes(source)
    return ort.InferenceSession(data, sess_options=opts, providers=["CPUExecutionProvider"])
