"""Face identity embeddings: SFace (OpenCV Zoo) run by onnxruntime on the aligned face.

The person check (DESIGN §1) compares a face with the model's person by the cosine similarity
of two 128-number embeddings. The embedding model is OpenCV Zoo's SFace
(``models/face/identity.onnx``, prepared by ``tools/convert_identity_model.py``; Apache-2.0,
see ``models/face/NOTICE``). Its pre-processing is OpenCV's ``FaceRecognizerSF``:

- five points (the eye centres, the nose tip, the mouth corners, image-left first) are mapped
  onto the ArcFace template of a 112×112 crop by the least-squares similarity (Umeyama), and the
  frame is warped there bilinearly with a black border (``alignCrop``);
- the crop goes in as RGB values 0..255, NCHW (``blobFromImage`` with ``swapRB`` of OpenCV's
  BGR image; the graph scales the values itself);
- embeddings are compared after L2 normalisation (``match`` with ``FR_COSINE``).

Our five points come from the 468-point mesh (or the appearance model's subset of it): the mean
of each eye's 16 contour points, point 1 (nose tip) and points 61 and 291 (mouth corners).

    e = FaceEmbedder()
    v = e.embed(image, landmarks)        # (128,) float32, unit length
    cosine(v, template)
"""

from __future__ import annotations

import threading
from typing import Any

import cv2
import numpy as np

from espace_live.errors import MissingDependencyError, ModelError
from espace_live.face.mesh import REGIONS, SUBSET, subset_positions
from espace_live.face.sessions import shared
from espace_live.resources import model_path

CROP = 112
DIM = 128
MODEL_FILE = "identity.onnx"
#: The ArcFace five-point template of a 112×112 crop (OpenCV's FaceRecognizerSF), x, y:
#: the image-left eye (the subject's right), the other eye, the nose tip, the image-left mouth
#: corner, the other one.
TEMPLATE = np.array(
    [[38.2946, 51.6963], [73.5318, 51.5014], [56.0252, 71.7366],
     [41.5493, 92.3655], [70.7299, 92.2041]], np.float64,
)
NOSE_TIP = 1
MOUTH_CORNERS = (61, 291)


def _positions_in_subset() -> tuple[np.ndarray, np.ndarray, int, int, int]:
    nose, corner_a, corner_b = (int(v) for v in subset_positions((NOSE_TIP, *MOUTH_CORNERS)))
    return (subset_positions(REGIONS["right_eye"]), subset_positions(REGIONS["left_eye"]),
            nose, corner_a, corner_b)


_SUBSET_POS = _positions_in_subset()
_FULL_POS = (REGIONS["right_eye"], REGIONS["left_eye"], NOSE_TIP, *MOUTH_CORNERS)


def five_points(points: np.ndarray) -> np.ndarray:
    """The five alignment points of a face.

    Parameters
    ----------
    points : (468, 2) or (n, 2) ndarray
        The 468 mesh points, or the appearance model's subset (``mesh.SUBSET`` order), x, y.

    Returns
    -------
    (5, 2) float64 ndarray
        In :data:`TEMPLATE` order.
    """
    p = np.asarray(points, np.float64)
    if p.shape == (468, 2):
        right, left, nose, m0, m1 = _FULL_POS
    elif p.shape == (len(SUBSET), 2):
        right, left, nose, m0, m1 = _SUBSET_POS
    else:
        raise ValueError(f"points must be (468, 2) or ({len(SUBSET)}, 2), got {p.shape}")
    return np.stack([p[right].mean(axis=0), p[left].mean(axis=0), p[nose], p[m0], p[m1]])


def alignment(five: np.ndarray, *, size: int = CROP) -> np.ndarray:
    """The least-squares similarity (rotation, uniform scale, shift) of five points onto the
    template of a ``size``-pixel crop.

    Parameters
    ----------
    five : (5, 2) ndarray
    size : int
        Crop side; the template is scaled by ``size / 112``.

    Returns
    -------
    (2, 3) float64 ndarray
        Image → crop.
    """
    src = np.asarray(five, np.float64)
    dst = TEMPLATE * (size / CROP)
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    cov = b.T @ a / len(src)
    u, s, vt = np.linalg.svd(cov)
    d = np.ones(2)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[1] = -1.0  # a reflection would fit better: keep a proper rotation
    rot = u @ np.diag(d) @ vt
    var = float((a**2).sum() / len(src))
    scale = float((s * d).sum() / var) if var > 1e-12 else 1.0
    out = np.empty((2, 3))
    out[:, :2] = scale * rot
    out[:, 2] = md - scale * rot @ ms
    return out


def aligned_crop(image: np.ndarray, points: np.ndarray, *, size: int = CROP) -> np.ndarray:
    """The face warped onto the template (bilinear, black border), as the embedder wants it.

    Parameters
    ----------
    image : (H, W, 3) uint8 ndarray
        RGB.
    points : (468, 2) or (n, 2) ndarray
        See :func:`five_points`.
    size : int

    Returns
    -------
    (size, size, 3) uint8 ndarray
    """
    m = alignment(five_points(points), size=size)
    return cv2.warpAffine(image, m, (size, size), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    """Cosine similarity of two embeddings (either need not be normalised)."""
    a = np.asarray(a, np.float64).ravel()
    b = np.asarray(b, np.float64).ravel()
    den = float(np.linalg.norm(a) * np.linalg.norm(b))
    return float(a @ b / den) if den > 0 else 0.0


def normalised(v: np.ndarray) -> np.ndarray:
    """``v / ‖v‖`` as float32 (rows of a 2-D array each)."""
    v = np.asarray(v, np.float32)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return (v / np.maximum(n, 1e-12)).astype(np.float32)


def session() -> Any:
    """The identity model's session (shared by the process)."""
    return shared(("identity", MODEL_FILE), _make_session)


def _make_session() -> Any:
    try:
        import onnxruntime as ort
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise MissingDependencyError("onnxruntime is not installed") from exc
    path = model_path("face", MODEL_FILE)
    if not path.is_file():
        raise ModelError(f"face identity model missing: {path}")
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.log_severity_level = 3
    # Fold the int8 weights into float32 once, at session start: measured here, 20 ms a call
    # against 41 ms when every call dequantises them again.
    opts.add_session_config_entry("session.disable_quant_qdq", "1")
    try:
        return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    except Exception as exc:
        raise ModelError(f"cannot load face identity model {path.name}: {exc}") from exc


class FaceEmbedder:
    """SFace embeddings of faces given by their landmarks.

    The onnxruntime session is made on first use. ``embed_crop`` may be called from one worker
    thread while the caller's thread does other work (onnxruntime releases the GIL); a lock
    keeps calls from several threads one at a time.
    """

    def __init__(self) -> None:
        self._session: Any = None
        self._lock = threading.Lock()

    def prepare(self) -> None:
        """Make the session now (≈ 0.1 s) rather than on the first face."""
        with self._lock:
            if self._session is None:
                self._session = session()

    def embed_crop(self, crop: np.ndarray) -> np.ndarray:
        """Embedding of an aligned crop.

        Parameters
        ----------
        crop : (112, 112, 3) uint8 ndarray
            RGB, from :func:`aligned_crop`.

        Returns
        -------
        (128,) float32 ndarray
            Unit length.
        """
        x = np.ascontiguousarray(np.asarray(crop, np.float32).transpose(2, 0, 1)[None])
        with self._lock:
            if self._session is None:
                self._session = session()
            out = self._session.run(None, {"data": x})[0]
        return normalised(np.asarray(out, np.float32).ravel())

    def embed(self, image: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Embedding of the face at ``points`` in ``image`` (RGB uint8): (128,) float32, unit."""
        return self.embed_crop(aligned_crop(image, points))
