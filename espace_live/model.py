"""The model folder (DESIGN §3.2): writing it deterministically, loading and validating it.

A model folder is data: ``manifest.json``, four ONNX graphs and ``arrays.npz``, every one of
them named with its sha256 in the manifest. :func:`load_model` checks the schema version, that
every file is there with the right hash, that every array is a plain numeric array (loaded with
``allow_pickle=False``) of the shape the manifest's dimensions imply, and that every graph's
inputs and outputs are named and shaped as ``docs/model-format.md`` documents. Anything else is
a one-line :class:`~espace_live.errors.ModelError`. Nothing in a folder is ever executed
(no pickle); the graphs run in onnxruntime only when a session is asked for.

Two writes of the same inputs give byte-identical files: JSON with sorted keys, graphs built in
a fixed order, and ``arrays.npz`` written by :mod:`zipfile` with a fixed date and key order.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from espace_live.errors import EspaceError, ModelError, UsageError
from espace_live.face import mesh as face_mesh
from espace_live.learn import export
from espace_live.learn.appearance import AppearanceModel
from espace_live.learn.bilinear import AsymmetricModel, SymmetricModel
from espace_live.learn.mouth import PATCH_SIZE as MOUTH_PATCH_SIZE
from espace_live.learn.mouth import MouthBank
from espace_live.learn.posture import POSTURE_DIMS, PostureFrame
from espace_live.prepared import memoised

__all__ = [
    "ARRAYS_FILE",
    "GRAPH_FILES",
    "MANIFEST_FILE",
    "SCHEMA_VERSION",
    "AutoStyle",
    "Model",
    "fit_auto_style",
    "load_model",
    "seal_manifest",
    "write_model_folder",
]

SCHEMA_VERSION = 1
#: The manifest's own sha256 (:func:`seal_manifest`).
SEAL_KEY = "manifest_sha256"
MANIFEST_FILE = "manifest.json"
ARRAYS_FILE = "arrays.npz"
#: The person check's embedder (models/face/identity.onnx) and its embedding length: a
#: template made by another embedder is not comparable, so such a folder reads as one without.
IDENTITY_EMBEDDER = "sface-2021dec-int8bq"
IDENTITY_DIM = 128
#: Graph name → file.
GRAPH_FILES: dict[str, str] = {
    "encode": "encode.onnx",
    "decode": "decode.onnx",
    "restyle": "restyle.onnx",
    "style_residuals": "style_residuals.onnx",
}
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


# --------------------------------------------------------------------------------------------
# The auto-style classifier


@dataclass(frozen=True, eq=False)
class AutoStyle:
    """Per-style affine subspaces of training bundles, for ``--from auto`` (DESIGN §1).

    Attributes
    ----------
    mu : (S, M·K) float32 ndarray
        Mean training bundle of each style.
    Q : (S, M·K, J) float32 ndarray
        Orthonormal basis of each style's top-J centred directions.
    window : int
        Frames per decision window (sum of per-bundle residuals over the window).
    margin : float
        A style other than the current one takes over when its window residual is at most
        ``(1 − margin)`` times the current style's, in two windows in a row.
    """

    mu: np.ndarray
    Q: np.ndarray
    window: int = 15
    margin: float = 0.1


def fit_auto_style(y3: np.ndarray, *, dim: int, window: int = 15, margin: float = 0.1) -> AutoStyle:
    """Fit each style's affine subspace: mean bundle and top-``dim`` centred directions.

    Parameters
    ----------
    y3 : (S, C, M·K) ndarray
        Training bundles per style (the layout of :mod:`espace_live.learn.bilinear`).
    dim : int
        J, directions per style (at most C − 1 carry information).
    window, margin : int, float
        Stored for the live decision rule (see :class:`AutoStyle`).

    Returns
    -------
    AutoStyle
    """
    y = np.asarray(y3, dtype=np.float64)
    if y.ndim != 3 or not np.isfinite(y).all():
        raise UsageError(f"training bundles must be a finite (S, C, MK) array, got {y.shape}")
    s, c, mk = y.shape
    j = int(dim)
    if not 1 <= j <= min(c, mk):
        raise UsageError(f"auto-style dimension must be in 1..{min(c, mk)}, got {j}")
    if window < 1 or not 0.0 <= margin < 1.0:
        raise UsageError(f"window must be ≥ 1 and margin in [0, 1), got {window}, {margin}")
    mu = y.mean(axis=1)
    q = np.empty((s, mk, j))
    for i in range(s):
        vt = np.linalg.svd(y[i] - mu[i], full_matrices=False)[2][:j]
        basis = vt.T
        # A deterministic sign: each direction's largest entry positive.
        idx = np.argmax(np.abs(basis), axis=0)
        sign = np.sign(basis[idx, np.arange(j)])
        q[i] = basis * np.where(sign == 0, 1.0, sign)
    return AutoStyle(
        mu=mu.astype(np.float32), Q=q.astype(np.float32), window=int(window), margin=float(margin)
    )


# --------------------------------------------------------------------------------------------
# Writing


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _jsonable(value: Any, where: str) -> Any:
    """Plain JSON values (numpy scalars and arrays converted); NaN and inf refused."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist(), where)
    if isinstance(value, list | tuple):
        return [_jsonable(v, where) for v in value]
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        f = float(value)
        if not math.isfinite(f):
            raise UsageError(f"{where} is not finite ({f}): the manifest holds finite numbers")
        return f
    if value is None or isinstance(value, str):
        return value
    raise UsageError(f"{where} has a type the manifest cannot hold: {type(value).__name__}")


def _manifest_bytes(manifest: Mapping[str, Any], *, allow_nan: bool = False) -> bytes:
    text = json.dumps(manifest, sort_keys=True, indent=1, ensure_ascii=True,
                      allow_nan=allow_nan)
    return (text + "\n").encode("ascii")


def _manifest_digest(manifest: Mapping[str, Any]) -> str:
    body = {k: v for k, v in manifest.items() if k != SEAL_KEY}
    # The writer's own form, but a hand-edited Infinity must hash (and be refused), not raise.
    return hashlib.sha256(_manifest_bytes(body, allow_nan=True)).hexdigest()


def seal_manifest(manifest: dict[str, Any]) -> dict[str, Any]:
    """Set the manifest's own sha256 (``manifest_sha256``) after a deliberate edit.

    The files' hashes are in the manifest; this hash covers the manifest itself, so that a
    changed number (a threshold, a statistic) is a corrupt folder and not a different model.
    Returns ``manifest``, changed in place.
    """
    manifest[SEAL_KEY] = _manifest_digest(manifest)
    return manifest


def _npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for key in sorted(arrays):
            arr = np.ascontiguousarray(arrays[key])
            if arr.dtype.kind not in "biuf":
                raise UsageError(f"array {key} has dtype {arr.dtype}: only numbers are stored")
            data = io.BytesIO()
            np.lib.format.write_array(data, arr, allow_pickle=False)
            info = zipfile.ZipInfo(key + ".npy", date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.create_system = 3
            info.external_attr = 0o644 << 16
            zf.writestr(info, data.getvalue(), compresslevel=6)
    return buf.getvalue()


def _write_file(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _f32_list(a: np.ndarray) -> list[Any]:
    # float() of a float32 is exact and repr() round-trips it: the manifest's numbers equal
    # the arrays' bit for bit.
    return [_f32_list(v) if np.ndim(v) else float(v) for v in np.asarray(a, np.float32)]


def write_model_folder(
    out_dir: str | os.PathLike[str],
    *,
    appearance: AppearanceModel,
    asymmetric: AsymmetricModel,
    symmetric: SymmetricModel,
    styles: Sequence[str],
    bundle: int,
    auto_style: AutoStyle,
    residual_threshold: float,
    stats: Mapping[str, Any],
    report_html: str | None = None,
    report_assets: Mapping[str, bytes] | None = None,
    style_mean_y: np.ndarray | None = None,
    soft_mask_feather_px: float = 6.0,
    basis_dtype: export.BasisDType = "float32",
    residual_measure: str = "tracker_residual",
    restyle: Mapping[str, float] | None = None,
    posture: Mapping[str, Any] | None = None,
    identity: Mapping[str, Any] | None = None,
    style_pose: np.ndarray | None = None,
    mouth_bank: MouthBank | None = None,
) -> dict[str, Any]:
    """Write a model folder: four graphs, ``arrays.npz`` and, last, ``manifest.json``.

    Parameters
    ----------
    out_dir : path
        Created if missing; files of an earlier model there are replaced.
    appearance : AppearanceModel
    asymmetric : AsymmetricModel
        Fitted on bundles of M frames: ``W`` is (S, M·K, J).
    symmetric : SymmetricModel
        Fitted on the same bundles (same J).
    styles : sequence of str
        Style names, in the order of the models' style axis.
    bundle : int
        M, frames per bundle.
    auto_style : AutoStyle
        From :func:`fit_auto_style` on the same bundles.
    residual_threshold : float
        The fit residual (of ``residual_measure``) above which a tracked face is "not this
        person".
    stats : mapping
        Training statistics for the manifest (JSON values; no timings).
    report_html : str, optional
        Written as ``report.html``.
    report_assets : mapping of file name → bytes, optional
        Files the report refers to (PNG plots), written beside it.
    style_mean_y : (S, K) ndarray, optional
        Mean y of each style's training take (the constant-offset baseline); by default the
        mean over the M slices of ``auto_style.mu``.
    soft_mask_feather_px : float
        The reference soft mask's feather width, in reference pixels.
    basis_dtype : {"float32", "float16"}
        How the graphs and ``arrays.npz`` store the texture and shape bases; with float16 every
        copy holds the same float16 values, so all paths agree.
    residual_measure : str
        What ``residual_threshold`` thresholds: ``"tracker_residual"`` (the eigen-tracker's
        ``Fit.residual``, RMS grey level after projecting out the texture modes, a bias and a
        gain) or ``"texture_rms"`` (:func:`~espace_live.learn.appearance.texture_residual`).
    restyle : mapping, optional
        ``shape_gain`` and ``texture_gain``: how far the live restyle carries the predicted
        change of each block at strength 1 (learnt by cross-validation; default 1 each).
    posture : mapping, optional
        The posture block y carries after the appearance code (``learn.posture``): ``weight``,
        ``point`` (reference-frame x, y) and ``iod``; None: y carries no posture.
    identity : mapping, optional
        The person check's identity (``espace_live.person``): ``template`` (128,) unit
        embedding, ``accept`` and ``keep`` cosine similarities, ``calibration`` (JSON figures).
        Without it the folder has no template and the residual check stands alone.

    Returns
    -------
    dict
        The manifest written.
    """
    out = Path(out_dir)
    names = [str(s) for s in styles]
    s_count, mk, j = asymmetric.W.shape
    m = int(bundle)
    k = appearance.K + (POSTURE_DIMS if posture else 0)
    if len(names) != s_count or len(set(names)) != len(names) or not all(names):
        raise UsageError(f"need {s_count} distinct, non-empty style names, got {names}")
    if m < 1 or mk != m * k:
        raise UsageError(f"column length {mk} is not bundle {m} × K {k}")
    if auto_style.mu.shape != (s_count, mk) or auto_style.Q.shape[:2] != (s_count, mk):
        raise UsageError(
            f"auto-style arrays {auto_style.mu.shape}, {auto_style.Q.shape} do not fit "
            f"(S, MK) = {(s_count, mk)}"
        )
    if symmetric.column_length != mk or symmetric.A.shape[1] != s_count:
        raise UsageError("the symmetric model was fitted on other data (column length or S)")
    if symmetric.W.shape[1] != j or symmetric.B.shape != asymmetric.B.shape:
        raise UsageError("the symmetric and asymmetric models must share J and the columns")
    if not (math.isfinite(residual_threshold) and residual_threshold > 0):
        raise UsageError(f"residual threshold must be positive, got {residual_threshold}")
    if identity is not None:
        template = np.asarray(identity["template"], np.float32)
        accept, keep = float(identity["accept"]), float(identity["keep"])
        if template.shape != (IDENTITY_DIM,) or not np.isfinite(template).all():
            raise UsageError(f"identity template must be ({IDENTITY_DIM},) finite numbers")
        if not (-1 < keep <= accept <= 1):
            raise UsageError(f"identity thresholds need -1 < keep <= accept <= 1, got "
                             f"{keep}, {accept}")
    if style_mean_y is None:
        mean_y = auto_style.mu.reshape(s_count, m, k).mean(axis=1)
    else:
        mean_y = np.asarray(style_mean_y, dtype=np.float32)
        if mean_y.shape != (s_count, k):
            raise UsageError(f"style_mean_y must be {(s_count, k)}, got {mean_y.shape}")

    # One set of basis values everywhere (graphs, arrays, the loaded AppearanceModel).
    app = _with_bases(
        appearance,
        export.round_basis(appearance.Ps, basis_dtype),
        export.round_basis(appearance.Pg, basis_dtype),
    )
    basis_store = np.float16 if basis_dtype == "float16" else np.float32
    arrays: dict[str, np.ndarray] = {
        "subset": np.asarray(app.subset, np.int64),
        "triangles": np.asarray(app.triangles, np.int32),
        "ref_shape": np.asarray(app.ref_shape, np.float32),
        "x0": np.asarray(app.x0, np.float32),
        "Ps": app.Ps.astype(basis_store),
        "shape_var": np.asarray(app.shape_var, np.float32),
        "g0": np.asarray(app.g0, np.float32),
        "Pg": app.Pg.astype(basis_store),
        "tex_var": np.asarray(app.tex_var, np.float32),
        "style_mean_y": mean_y.astype(np.float32),
        "auto_mu": np.asarray(auto_style.mu, np.float32),
        "auto_Q": np.asarray(auto_style.Q, np.float32),
        "asym_W": np.asarray(asymmetric.W, np.float32),
        "asym_W_pinv": np.asarray(asymmetric.W_pinv, np.float32),
        "asym_B": np.asarray(asymmetric.B, np.float32),
        "asym_singular_values": np.asarray(asymmetric.singular_values, np.float32),
        "sym_A": np.asarray(symmetric.A, np.float32),
        "sym_B": np.asarray(symmetric.B, np.float32),
        "sym_W": np.asarray(symmetric.W, np.float32),
    }
    if identity is not None:
        arrays["identity_template"] = np.asarray(identity["template"], np.float32)
    if app.shape_pose is not None:
        arrays["shape_pose"] = np.asarray(app.shape_pose, np.float32)
    if style_pose is not None:
        sp = np.asarray(style_pose, np.float32)
        if sp.shape != (s_count, app.Ks, 4) or not np.isfinite(sp).all():
            raise UsageError(f"style_pose must be {(s_count, app.Ks, 4)} finite numbers, got "
                             f"{sp.shape}")
        arrays["shape_pose_style"] = sp
    if mouth_bank is not None:
        if mouth_bank.styles.size and int(mouth_bank.styles.max()) >= s_count:
            raise UsageError("mouth_bank names a style the model does not have")
        arrays["mouth_patches"] = np.asarray(mouth_bank.patches, np.uint8)
        arrays["mouth_shapes"] = np.asarray(mouth_bank.shapes, np.float32)
        arrays["mouth_styles"] = np.asarray(mouth_bank.styles, np.int16)
    graphs = {
        "encode": export.build_encode_graph(app, basis_dtype=basis_dtype),
        "decode": export.build_decode_graph(app, basis_dtype=basis_dtype),
        "restyle": export.build_restyle_graph(asymmetric.W, asymmetric.W_pinv, bundle=m),
        "style_residuals": export.build_style_residuals_graph(auto_style.mu, auto_style.Q),
    }
    out.mkdir(parents=True, exist_ok=True)
    # No valid manifest while the other files are being replaced.
    (out / MANIFEST_FILE).unlink(missing_ok=True)
    files: dict[str, dict[str, Any]] = {}
    for name, graph in graphs.items():
        data = export.graph_bytes(graph)
        _write_file(out / GRAPH_FILES[name], data)
        files[GRAPH_FILES[name]] = {"sha256": _sha256(data), "bytes": len(data)}
    npz = _npz_bytes(arrays)
    _write_file(out / ARRAYS_FILE, npz)
    files[ARRAYS_FILE] = {"sha256": _sha256(npz), "bytes": len(npz)}
    if report_html is not None:
        _write_file(out / "report.html", report_html.encode("utf-8"))
    for fname, data in sorted((report_assets or {}).items()):
        if Path(fname).name != fname or fname in files or fname == MANIFEST_FILE:
            raise UsageError(f"report asset {fname!r} must be a plain, unused file name")
        _write_file(out / fname, bytes(data))

    manifest: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "format": "espace-live model",
        "styles": names,
        "S": s_count,
        "K": appearance.K,
        "Ks": app.Ks,
        "Kg": app.Kg,
        "J": j,
        "I": int(symmetric.A.shape[0]),
        "C": int(asymmetric.B.shape[1]),
        "bundle": m,
        "ws": float(app.ws),
        "wg": float(app.wg),
        "n_points": app.n_points,
        "n_pixels": app.n_pixels,
        "basis_dtype": basis_dtype,
        "mesh": {
            "subset": [int(v) for v in app.subset],
            "triangles": [[int(v) for v in t] for t in app.triangles],
            "ref_shape": _f32_list(app.ref_shape),
            "ref_size": [int(app.ref_size[0]), int(app.ref_size[1])],
            "soft_mask": {"feather_px": float(soft_mask_feather_px)},
            "pose_points": [int(v) for v in app.pose_points],
        },
        "colour": {"order": "RGB", "range": [0, 255]},
        "appearance": {
            "shape_explained": float(app.shape_explained),
            "texture_explained": [float(v) for v in app.texture_explained],
            "n_frames": int(app.n_frames),
        },
        "auto_style": {
            "window": int(auto_style.window),
            "margin": float(auto_style.margin),
            "dim": int(auto_style.Q.shape[2]),
        },
        "residual_threshold": float(residual_threshold),
        "residual_measure": str(residual_measure),
        "restyle": {k: float(v) for k, v in (restyle or {"shape_gain": 1.0,
                                                          "texture_gain": 1.0}).items()},
        **({"posture": {"dims": POSTURE_DIMS, "weight": float(posture["weight"]),
                        "point": [float(v) for v in posture["point"]],
                        "iod": float(posture["iod"])}} if posture else {}),
        "training": _jsonable(dict(stats), "stats"),
        "files": files,
    }
    if identity is not None:
        manifest["identity"] = {
            "embedder": IDENTITY_EMBEDDER,
            "accept": float(identity["accept"]),
            "keep": float(identity["keep"]),
            "calibration": _jsonable(dict(identity.get("calibration", {})), "calibration"),
        }
    manifest = seal_manifest(_jsonable(manifest, "manifest"))
    _write_file(out / MANIFEST_FILE, _manifest_bytes(manifest))
    return manifest


def _with_bases(app: AppearanceModel, ps: np.ndarray, pg: np.ndarray) -> AppearanceModel:
    return replace(app, Ps=ps, Pg=pg)


# --------------------------------------------------------------------------------------------
# Loading


@dataclass(frozen=True, eq=False)
class Model:
    """A loaded, validated model folder.

    Attributes
    ----------
    path : Path
    manifest : dict
        ``manifest.json`` as parsed.
    arrays : mapping of str → ndarray
        ``arrays.npz`` (read-only arrays; bases as stored, float16 or float32).
    appearance : AppearanceModel
        The appearance model as float32 arrays (the contract's view of the same data).
    styles : tuple of str
    """

    path: Path
    manifest: dict[str, Any]
    arrays: Mapping[str, np.ndarray]
    appearance: AppearanceModel
    styles: tuple[str, ...]
    _graphs: dict[str, bytes] = field(repr=False)
    _sessions: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def K(self) -> int:
        """Length of y: the appearance code, then the posture block if the model carries one."""
        return int(self.manifest["K"]) + (POSTURE_DIMS if self.posture is not None else 0)

    @property
    def posture(self) -> PostureFrame | None:
        """Where the model measures postures (None: y carries no posture)."""
        p = self.manifest.get("posture")
        if not p:
            return None
        return PostureFrame(point=(float(p["point"][0]), float(p["point"][1])),
                            iod=float(p["iod"]))

    @property
    def style_pose(self) -> np.ndarray | None:
        """(S, Ks, 4) float32: each style's own share of the pose a shape change brings
        (``learn.shape_pose.fit_shape_pose_across``), or None (older folders, one take)."""
        sp = self.arrays.get("shape_pose_style")
        return None if sp is None else np.asarray(sp, np.float32)

    @cached_property
    def mouth_bank(self) -> MouthBank | None:
        """The person's mouth interiors from the training takes (``learn.mouth``), or None
        (folders written before them, or takes that never open the mouth)."""
        if "mouth_patches" not in self.arrays:
            return None
        return MouthBank(self.arrays["mouth_patches"], self.arrays["mouth_shapes"],
                         self.arrays["mouth_styles"])

    @property
    def posture_weight(self) -> float:
        p = self.manifest.get("posture")
        return float(p["weight"]) if p else 0.0

    @property
    def J(self) -> int:
        return int(self.manifest["J"])

    @property
    def bundle(self) -> int:
        return int(self.manifest["bundle"])

    @property
    def residual_threshold(self) -> float:
        return float(self.manifest["residual_threshold"])

    @cached_property
    def tracker_model(self) -> Any:
        """The eigen-tracker's prepared model (``face.tracker.TrackerModel``), built once."""
        from espace_live.face.tracker import build_tracker_model

        app = self.appearance
        return memoised(
            build_tracker_model,
            ref_shape=app.ref_shape,
            ref_size=app.ref_size,
            triangles=app.triangles,
            shape_modes=app.Ps,
            shape_var=app.shape_var,
            tex_mean=app.g0,
            tex_modes=app.Pg,
            ws=app.ws,
            wg=app.wg,
        )

    def style_index(self, name: str) -> int:
        """Position of a style name on the style axis."""
        try:
            return self.styles.index(name)
        except ValueError:
            raise UsageError(
                f"unknown style {name!r}; this model has {', '.join(self.styles)}"
            ) from None

    def session(self, name: str) -> Any:
        """The onnxruntime session of a graph (``encode``, ``decode``, ``restyle``,
        ``style_residuals``), created on first use with one thread."""
        if name not in GRAPH_FILES:
            raise UsageError(f"no graph {name!r}; graphs are {', '.join(GRAPH_FILES)}")
        sess = self._sessions.get(name)
        if sess is None:
            sess = export.make_session(self._graphs[name])
            self._sessions[name] = sess
        return sess

    def restyle(
        self, bundle: np.ndarray, source_weights: np.ndarray, target_weights: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Run the restyle graph: ``(delta (M, K), absolute (M, K))`` float32."""
        out = self.session("restyle").run(
            None,
            {
                "bundle": np.ascontiguousarray(bundle, np.float32),
                "source_weights": np.ascontiguousarray(source_weights, np.float32),
                "target_weights": np.ascontiguousarray(target_weights, np.float32),
            },
        )
        return out[0], out[1]

    def style_residuals(self, bundle: np.ndarray) -> np.ndarray:
        """Run the style-residual graph: ``(S,)`` float32."""
        feed = {"bundle": np.ascontiguousarray(bundle, np.float32)}
        return np.asarray(self.session("style_residuals").run(None, feed)[0])


def _check_mouth_bank(arrays: Mapping[str, np.ndarray], n_styles: int) -> None:
    keys = ("mouth_patches", "mouth_shapes", "mouth_styles")
    have = [k in arrays for k in keys]
    if not any(have):
        return
    if not all(have):
        raise _fail(f"{ARRAYS_FILE}: the mouth bank needs {', '.join(keys)} together")
    p, sh, st = (arrays[k] for k in keys)
    n = len(p)
    w, h = MOUTH_PATCH_SIZE
    if (p.shape != (n, h, w, 3) or p.dtype != np.uint8 or sh.shape != (n, 3)
            or st.shape != (n,) or (n and not 0 <= int(st.min()) <= int(st.max()) < n_styles)):
        raise _fail(f"{ARRAYS_FILE}: the mouth bank's arrays disagree ({p.shape}, {sh.shape}, "
                    f"{st.shape}) or name a style the model does not have")


def _fail(msg: str) -> ModelError:
    return ModelError(msg.replace("\n", " "))


def _read_manifest(folder: Path) -> dict[str, Any]:
    path = folder / MANIFEST_FILE
    if not folder.is_dir():
        raise _fail(f"model folder {folder} does not exist")
    if not path.is_file():
        raise _fail(f"{folder} is not a model folder: {MANIFEST_FILE} is missing")
    try:
        manifest = json.loads(path.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _fail(f"{path} is not valid JSON ({exc.__class__.__name__})") from None
    if not isinstance(manifest, dict):
        raise _fail(f"{path} does not hold a JSON object")
    version = manifest.get("schema_version")
    if not isinstance(version, int) or isinstance(version, bool):
        raise _fail(f"{path} has no integer schema_version")
    if version > SCHEMA_VERSION:
        raise _fail(
            f"{folder} was made by a newer espace-live (schema {version}; this one reads "
            f"{SCHEMA_VERSION}): upgrade espace-live"
        )
    if version < 1:
        raise _fail(f"{path} has an unknown schema_version {version}")
    # Folders written before the seal have none: they are checked by their files' hashes only.
    if SEAL_KEY in manifest and manifest[SEAL_KEY] != _manifest_digest(manifest):
        raise _fail(f"{path} was modified after it was written (its sha256 does not match)")
    return manifest


#: The keys the writer puts in the manifest and in its fixed-form objects. An unknown key is a
#: corrupt or hand-edited manifest: a misspelt optional key must not load as its default.
_MANIFEST_KEYS = {
    "": {"C", "I", "J", "K", "Kg", "Ks", "S", "appearance", "auto_style", "basis_dtype",
         "bundle", "colour", "files", "format", SEAL_KEY, "mesh", "n_pixels", "n_points",
         "identity", "posture", "residual_measure", "residual_threshold", "restyle",
         "schema_version", "styles", "training", "wg", "ws"},
    "restyle": {"shape_gain", "texture_gain"},
    "posture": {"dims", "iod", "point", "weight"},
    "mesh": {"pose_points", "ref_shape", "ref_size", "soft_mask", "subset", "triangles"},
    "appearance": {"n_frames", "shape_explained", "texture_explained"},
    "auto_style": {"dim", "margin", "window"},
    "colour": {"order", "range"},
    "identity": {"accept", "calibration", "embedder", "keep"},
}


def _known_keys(manifest: Mapping[str, Any]) -> None:
    for where, known in _MANIFEST_KEYS.items():
        obj = manifest.get(where) if where else manifest
        if not isinstance(obj, dict):
            continue  # a missing or mistyped object is refused where it is read
        unknown = sorted(set(obj) - known)
        if unknown:
            place = f"{where}." if where else ""
            raise _fail(f"{MANIFEST_FILE}: unknown key {place}{unknown[0]!r}")


def _need(manifest: Mapping[str, Any], key: str, kind: type | tuple[type, ...]) -> Any:
    value = manifest.get(key)
    if not isinstance(value, kind) or isinstance(value, bool):
        raise _fail(f"{MANIFEST_FILE}: {key} is missing or not a {getattr(kind, '__name__', kind)}")
    return value


def _read_checked(folder: Path, name: str, files: Mapping[str, Any]) -> bytes:
    entry = files.get(name)
    if not isinstance(entry, dict) or not isinstance(entry.get("sha256"), str):
        raise _fail(f"{MANIFEST_FILE} lists no sha256 for {name}")
    path = folder / name
    if not path.is_file():
        raise _fail(f"{folder}: {name} is missing")
    data = path.read_bytes()
    if _sha256(data) != entry["sha256"]:
        raise _fail(f"{folder}: {name} does not match its sha256 (corrupt or modified)")
    return data


def _load_arrays(data: bytes) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            for key in sorted(z.files):
                try:
                    arr = z[key]
                except ValueError as exc:
                    if "allow_pickle" in str(exc):
                        raise _fail(
                            f"{ARRAYS_FILE}: {key} is an object array (pickled data is refused)"
                        ) from None
                    raise _fail(f"{ARRAYS_FILE}: {key} cannot be read ({exc})") from None
                if arr.dtype.kind not in "biuf":
                    raise _fail(f"{ARRAYS_FILE}: {key} has dtype {arr.dtype}, not a number type")
                if arr.dtype.kind == "f" and not np.isfinite(arr).all():
                    raise _fail(f"{ARRAYS_FILE}: {key} holds NaN or inf")
                arr.setflags(write=False)
                out[key] = arr
    except ModelError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise _fail(f"{ARRAYS_FILE} cannot be read ({exc.__class__.__name__})") from None
    return out


def _expected_arrays(d: Mapping[str, int]) -> dict[str, tuple[int, ...]]:
    n, p, ks, kg, k = d["n"], d["P"], d["Ks"], d["Kg"], d["K"] + d["Y"]
    s, mk, j, i, c = d["S"], d["M"] * k, d["J"], d["I"], d["C"]
    return {
        "subset": (n,),
        "triangles": (d["T"], 3),
        "ref_shape": (n, 2),
        "x0": (2 * n,),
        "Ps": (2 * n, ks),
        "shape_var": (ks,),
        "g0": (p, 3),
        "Pg": (3, p, kg),
        "tex_var": (3, kg),
        "style_mean_y": (s, k),
        "auto_mu": (s, mk),
        "auto_Q": (s, mk, d["Ja"]),
        "asym_W": (s, mk, j),
        "asym_W_pinv": (s, j, mk),
        "asym_B": (j, c),
        "asym_singular_values": (min(s * mk, c),),
        "sym_A": (i, s),
        "sym_B": (j, c),
        "sym_W": (i * mk, j),
    }


def _expected_graphs(
    d: Mapping[str, int],
) -> dict[str, tuple[dict[str, tuple[int, ...]], dict[str, tuple[int, ...]]]]:
    n, p, k, s, m = d["n"], d["P"], d["K"], d["S"], d["M"]
    ky = k + d["Y"]  # y with its posture block, if any
    return {
        "encode": ({"shape": (n, 2), "texture": (p, 3)}, {"y": (k,)}),
        "decode": (
            {"y": (k,)},
            {"shape": (n, 2), "texture": (p, 3), "shape_delta": (n, 2), "texture_delta": (p, 3)},
        ),
        "restyle": (
            {"bundle": (m * ky,), "source_weights": (s,), "target_weights": (s,)},
            {"delta": (m, ky), "absolute": (m, ky)},
        ),
        "style_residuals": ({"bundle": (m * ky,)}, {"residual": (s,)}),
    }


def _check_graph(
    name: str,
    data: bytes,
    want_in: Mapping[str, tuple[int, ...]],
    want_out: Mapping[str, tuple[int, ...]],
) -> Any:
    """The graph's onnxruntime session, once its inputs and outputs are the documented ones.

    Read by onnxruntime, not the ``onnx`` package: importing that costs ≈ 0.8 s, and the
    sessions are needed anyway (they are kept for :meth:`Model.session`).
    """
    fname = GRAPH_FILES[name]
    try:
        sess = export.make_session(data)
    except Exception:
        raise _fail(f"{fname} is not an ONNX model") from None

    def io_of(values: Any) -> dict[str, tuple[str, tuple[Any, ...]]]:
        return {v.name: (v.type, tuple(v.shape)) for v in values}

    for what, got, want in (
        ("inputs", io_of(sess.get_inputs()), want_in),
        ("outputs", io_of(sess.get_outputs()), want_out),
    ):
        if set(got) != set(want):
            raise _fail(f"{fname}: {what} are {sorted(got)}, expected {sorted(want)}")
        for key, shape in want.items():
            elem, dims = got[key]
            if elem != "tensor(float)" or dims != shape:
                raise _fail(
                    f"{fname}: {what[:-1]} {key} is {dims} of type {elem}, expected {shape} float32"
                )
    return sess


def _check_identity(manifest: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> None:
    ident = manifest.get("identity")
    has_template = "identity_template" in arrays
    if ident is None:
        if has_template:
            raise _fail(f"{ARRAYS_FILE} has identity_template but {MANIFEST_FILE} no identity")
        return
    if not isinstance(ident, dict):
        raise _fail(f"{MANIFEST_FILE}: identity must be an object")
    if not has_template or arrays["identity_template"].shape != (IDENTITY_DIM,):
        raise _fail(f"{ARRAYS_FILE}: identity_template is missing or not ({IDENTITY_DIM},)")
    if not isinstance(ident.get("embedder"), str):
        raise _fail(f"{MANIFEST_FILE}: identity.embedder is missing")
    accept, keep = ident.get("accept"), ident.get("keep")
    if not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
               for v in (accept, keep)) or not -1 < keep <= accept <= 1:  # type: ignore[operator]
        raise _fail(f"{MANIFEST_FILE}: identity needs numbers -1 < keep <= accept <= 1")


def load_model(path: str | os.PathLike[str] | None = None) -> Model:
    """Load and validate a model folder.

    Parameters
    ----------
    path : path or None
        The folder; None for the shipped default (``models/default``).

    Returns
    -------
    Model

    Raises
    ------
    ModelError
        A missing, corrupt or modified file, a newer schema, arrays or graphs of the wrong
        shape, or pickled data — one line naming what is wrong.
    """
    if path is None:
        from espace_live.resources import model_path

        folder = model_path("default")
    else:
        folder = Path(path)
    manifest = _read_manifest(folder)
    _known_keys(manifest)
    files = manifest.get("files")
    if not isinstance(files, dict):
        raise _fail(f"{MANIFEST_FILE} has no files table")
    styles = manifest.get("styles")
    if not isinstance(styles, list) or not styles or not all(isinstance(s, str) for s in styles):
        raise _fail(f"{MANIFEST_FILE}: styles must be a non-empty list of names")
    mesh = _need(manifest, "mesh", dict)
    dims = {key: _need(manifest, key, int) for key in ("S", "K", "Ks", "Kg", "J", "I", "C")}
    dims["M"] = _need(manifest, "bundle", int)
    dims["n"] = _need(manifest, "n_points", int)
    dims["P"] = _need(manifest, "n_pixels", int)
    dims["Ja"] = _need(_need(manifest, "auto_style", dict), "dim", int)
    posture = manifest.get("posture")
    if posture is not None and not (
        isinstance(posture, dict) and posture.get("dims") == POSTURE_DIMS
        and isinstance(posture.get("weight"), int | float) and posture["weight"] > 0
        and isinstance(posture.get("iod"), int | float) and posture["iod"] > 0
        and isinstance(posture.get("point"), list) and len(posture["point"]) == 2
    ):
        raise _fail(f"{MANIFEST_FILE}: posture needs dims {POSTURE_DIMS}, a positive weight "
                    "and iod, and a point")
    dims["Y"] = POSTURE_DIMS if posture else 0
    tris = mesh.get("triangles")
    dims["T"] = len(tris) if isinstance(tris, list) else -1
    if dims["S"] != len(styles) or dims["K"] != dims["Ks"] + 3 * dims["Kg"]:
        raise _fail(f"{MANIFEST_FILE}: S, K, Ks, Kg and the style list disagree")
    for key in ("ws", "wg", "residual_threshold"):
        value = _need(manifest, key, (int, float))
        if not (math.isfinite(value) and value > 0):
            raise _fail(f"{MANIFEST_FILE}: {key} must be a positive number, got {value}")

    auto = manifest["auto_style"]
    window, margin = auto.get("window"), auto.get("margin")
    if not (isinstance(window, int) and window > 0 and isinstance(margin, int | float)
            and math.isfinite(margin)):
        raise _fail(f"{MANIFEST_FILE}: auto_style needs a positive window and a margin")
    training = manifest.get("training", {})
    fitted = manifest.get("residual_measure") == "tracker_fit"
    if fitted and isinstance(training, dict) and "tracker_residual_median" not in training:
        raise _fail(f"{MANIFEST_FILE}: a tracker_fit model needs training.tracker_residual_median")
    median = training.get("tracker_residual_median", 1.0) if isinstance(training, dict) else None
    if not (isinstance(median, int | float) and math.isfinite(median) and median > 0):
        raise _fail(f"{MANIFEST_FILE}: training.tracker_residual_median must be a positive "
                    "number")

    graphs = {name: _read_checked(folder, f, files) for name, f in GRAPH_FILES.items()}
    arrays = _load_arrays(_read_checked(folder, ARRAYS_FILE, files))
    for key, shape in _expected_arrays(dims).items():
        if key not in arrays:
            raise _fail(f"{ARRAYS_FILE} has no array {key}")
        if arrays[key].shape != shape:
            raise _fail(f"{ARRAYS_FILE}: {key} is {arrays[key].shape}, expected {shape}")
    sessions = {name: _check_graph(name, graphs[name], want_in, want_out)
                for name, (want_in, want_out) in _expected_graphs(dims).items()}
    _check_identity(manifest, arrays)
    if "shape_pose" in arrays and arrays["shape_pose"].shape != (dims["Ks"], 4):
        raise _fail(f"{ARRAYS_FILE}: shape_pose is {arrays['shape_pose'].shape}, expected "
                    f"({dims['Ks']}, 4)")
    want = (dims["S"], dims["Ks"], 4)
    if "shape_pose_style" in arrays and arrays["shape_pose_style"].shape != want:
        raise _fail(f"{ARRAYS_FILE}: shape_pose_style is {arrays['shape_pose_style'].shape}, "
                    f"expected {want}")

    _check_mouth_bank(arrays, dims["S"])
    appearance = _appearance_view(manifest, mesh, arrays)
    return Model(
        path=folder,
        manifest=manifest,
        arrays=arrays,
        appearance=appearance,
        styles=tuple(styles),
        _graphs=graphs,
        _sessions=sessions,
    )


def _pose_points(mesh: Mapping[str, Any], subset: np.ndarray) -> tuple[int, ...]:
    """The manifest's pose points (models trained before they were recorded: the legacy set)."""
    raw = mesh.get("pose_points", list(face_mesh.LEGACY_RIGID_468))
    ok = isinstance(raw, list) and all(isinstance(v, int) and not isinstance(v, bool)
                                       for v in raw)
    points = tuple(raw) if ok else ()
    if len(set(points) & {int(v) for v in subset}) < 3:
        raise _fail(f"{MANIFEST_FILE}: mesh.pose_points must list at least 3 of the model's "
                    "points (indices into the 468)")
    return points


def _appearance_view(
    manifest: Mapping[str, Any], mesh: Mapping[str, Any], arrays: Mapping[str, np.ndarray]
) -> AppearanceModel:
    try:
        size = tuple(int(v) for v in mesh["ref_size"])
        same = (
            np.array_equal(np.asarray(mesh["subset"], np.int64), arrays["subset"])
            and np.array_equal(np.asarray(mesh["triangles"], np.int32), arrays["triangles"])
            and np.array_equal(np.asarray(mesh["ref_shape"], np.float32), arrays["ref_shape"])
        )
    except (KeyError, TypeError, ValueError):
        raise _fail(f"{MANIFEST_FILE}: mesh needs subset, triangles, ref_shape, ref_size") from None
    if not same or len(size) != 2:
        raise _fail(f"{MANIFEST_FILE}: the mesh disagrees with {ARRAYS_FILE}")
    pose_points = _pose_points(mesh, arrays["subset"])
    if not np.array_equal(arrays["x0"], arrays["ref_shape"].ravel()):
        raise _fail(f"{ARRAYS_FILE}: x0 is not ref_shape flattened")
    try:
        app_stats = dict(manifest.get("appearance", {}))
        shape_expl = float(app_stats.get("shape_explained", math.nan))
        tex_expl = tuple(float(v) for v in app_stats.get("texture_explained", [math.nan] * 3))
        n_frames = int(app_stats.get("n_frames", 0))
    except (TypeError, ValueError, OverflowError):
        raise _fail(f"{MANIFEST_FILE}: appearance statistics are malformed") from None
    if len(tex_expl) != 3:
        raise _fail(f"{MANIFEST_FILE}: appearance.texture_explained needs three values")

    def f32(key: str) -> np.ndarray:
        a = np.asarray(arrays[key], dtype=np.float32)
        a.setflags(write=False)
        return a

    app = AppearanceModel(
        subset=arrays["subset"],
        triangles=arrays["triangles"],
        ref_shape=arrays["ref_shape"],
        ref_size=(size[0], size[1]),
        x0=f32("x0"),
        Ps=f32("Ps"),
        shape_var=f32("shape_var"),
        g0=f32("g0"),
        Pg=f32("Pg"),
        tex_var=f32("tex_var"),
        ws=float(manifest["ws"]),
        wg=float(manifest["wg"]),
        shape_explained=shape_expl,
        texture_explained=(tex_expl[0], tex_expl[1], tex_expl[2]),
        n_frames=n_frames,
        pose_points=pose_points,
        shape_pose=f32("shape_pose") if "shape_pose" in arrays else None,
    )
    try:
        _ = app.sampler
    except EspaceError as exc:
        raise _fail(
            f"{MANIFEST_FILE}: the reference mesh does not match the model: {exc}"
        ) from None
    return app
