"""Generic face detection and 468-point landmarks: MediaPipe's face models run by onnxruntime.

The two graphs in ``models/face/`` are MediaPipe 0.10.21's short-range BlazeFace detector and its
face-mesh landmarker, converted by ``tools/convert_face_models.py``. This module reproduces
mediapipe's own pre- and post-processing around them (its legacy ``face_mesh`` solution):

- detection: the frame letterboxed into 128×128 (zero border) by the perspective warp of the
  padded ROI, values in [-1, 1]; 896 SSD anchors; boxes and 6 keypoints decoded relative to the
  anchors; sigmoid scores ≥ ``min_score``; weighted non-maximum suppression at IoU 0.3;
- ROI: the box centre, rotated so the eyes (keypoints 0 and 1) are level, long side × 1.5, square;
- landmarks: the rotated ROI warped to 192×192 (replicated border), values in [0, 1]; 468 points
  mapped back through the ROI; presence = sigmoid of the second output ≥ ``min_score``;
- tracking: the next ROI comes from the previous landmarks (eye corners 33 and 263 set the angle).

The short-range detector only sees faces that fill a good part of its 128×128 input, so
:meth:`FaceLandmarker.detect` also searches overlapping square tiles of the frame when the frame
is large compared with the smallest face sought (``min_face``, 80 px by default): a face of
80 px is found in a 1280×720 frame. Tile detections only add faces the whole-frame pass missed
(or replace its loose guess at a face below its resolution), so a face the whole frame finds is
located exactly as mediapipe locates it.

Crops are made by :class:`CropWarper`, a replica of the classic fixed-point OpenCV warp inside
mediapipe, so the points match mediapipe's to about 0.001 px whatever OpenCV is installed.

Coordinates are image pixels, x then y, in OpenCV's convention (pixel centres at integer
coordinates), which is the one mediapipe's warps use: ``landmarks = mediapipe_normalised · (W, H)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from espace_live.errors import InputError, MissingDependencyError, ModelError
from espace_live.face.sessions import shared
from espace_live.kernels import kernel
from espace_live.resources import model_path

DETECTOR_SIZE = 128
LANDMARK_SIZE = 192
NUM_LANDMARKS = 468
NMS_IOU = 0.3
ROI_SCALE = 1.5
#: Landmarks whose line sets the tracking ROI's angle (outer eye corners, image left first).
EYE_CORNERS = (33, 263)


# --------------------------------------------------------------------------------------------
# Data types
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Roi:
    """A rotated rectangle of the image: the landmark model's crop.

    Parameters
    ----------
    cx, cy : float
        Centre in image pixels (x, y).
    width, height : float
        Side lengths in pixels (equal for the square ROIs used here).
    rotation : float
        Radians; positive turns the crop's x axis from the image x axis towards +y (clockwise on
        screen), as mediapipe's ``NormalizedRect.rotation``.
    """

    cx: float
    cy: float
    width: float
    height: float
    rotation: float = 0.0


@dataclass(frozen=True)
class Face:
    """One face: its 468 landmarks and where they came from.

    Parameters
    ----------
    landmarks : (468, 2) float32 ndarray
        Image pixels, x then y, pixel centres at integer coordinates.
    z : (468,) float32 ndarray
        Depth in the same pixel scale (mediapipe's z times image width; smaller is nearer).
    box : (4,) float32 ndarray
        x0, y0, x1, y1 in pixels: the detector's box for a detected face, the landmarks'
        bounding box for a tracked one.
    score : float
        Detection score, or the presence score when the face was tracked.
    presence : float
        The landmark model's face presence score.
    roi : Roi or None
        The crop the landmarks were computed in.
    """

    landmarks: np.ndarray
    z: np.ndarray
    box: np.ndarray
    score: float
    presence: float
    roi: Roi | None = field(default=None, compare=False)


@dataclass(frozen=True)
class Detection:
    """One detector output after NMS, in image pixels.

    Parameters
    ----------
    box : (4,) float32 ndarray
        x0, y0, x1, y1.
    keypoints : (6, 2) float32 ndarray
        x, y of right eye, left eye, nose tip, mouth, right ear tragion, left ear tragion
        (the subject's right is image left).
    score : float
        Sigmoid score.
    """

    box: np.ndarray
    keypoints: np.ndarray
    score: float


# --------------------------------------------------------------------------------------------
# Geometry: anchors, decoding, NMS, ROIs, crops
# --------------------------------------------------------------------------------------------


def ssd_anchors() -> np.ndarray:
    """The short-range detector's 896 anchor centres.

    Returns
    -------
    (896, 2) float32 ndarray
        x, y in [0, 1] of the 128×128 input; anchor sizes are fixed at 1 (mediapipe's
        ``fixed_anchor_size``). Order: the 16×16 grid (2 anchors per cell), then the 8×8 grid
        (6 per cell: three layers of stride 16 share one grid), row-major.
    """
    out = []
    for stride, per_cell in ((8, 2), (16, 6)):
        n = DETECTOR_SIZE // stride
        ys, xs = np.meshgrid((np.arange(n) + 0.5) / n, (np.arange(n) + 0.5) / n, indexing="ij")
        grid = np.stack([xs.ravel(), ys.ravel()], axis=1)
        out.append(np.repeat(grid, per_cell, axis=0))
    return np.concatenate(out).astype(np.float32)


_ANCHORS = ssd_anchors()


def decode_detections(
    regressors: np.ndarray, logits: np.ndarray, *, min_score: float = 0.5
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decode the detector's raw outputs into boxes, keypoints and scores above ``min_score``.

    Parameters
    ----------
    regressors : (896, 16) float32 ndarray
        Per anchor: x-centre, y-centre, width, height, then 6 keypoints (x, y), in input pixels
        relative to the anchor.
    logits : (896,) float32 ndarray
        Raw scores.
    min_score : float
        Threshold on the sigmoid score.

    Returns
    -------
    boxes : (N, 4) float32 ndarray
        x0, y0, x1, y1 in [0, 1] of the detector input.
    keypoints : (N, 6, 2) float32 ndarray
        x, y in [0, 1] of the detector input.
    scores : (N,) float32 ndarray
    """
    scores = 1.0 / (1.0 + np.exp(-np.clip(logits.astype(np.float64), -100.0, 100.0)))
    keep = np.flatnonzero(scores >= min_score)
    raw = regressors[keep] / DETECTOR_SIZE
    anchors = _ANCHORS[keep]
    centre = raw[:, 0:2] + anchors
    half = raw[:, 2:4] / 2
    boxes = np.concatenate([centre - half, centre + half], axis=1)
    keypoints = raw[:, 4:16].reshape(-1, 6, 2) + anchors[:, None, :]
    return boxes.astype(np.float32), keypoints.astype(np.float32), scores[keep].astype(np.float32)


def box_iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one (4,) x0, y0, x1, y1 box with each of (N, 4) boxes: (N,) ndarray."""
    x0 = np.maximum(box[0], boxes[:, 0])
    y0 = np.maximum(box[1], boxes[:, 1])
    x1 = np.minimum(box[2], boxes[:, 2])
    y1 = np.minimum(box[3], boxes[:, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area = (box[2] - box[0]) * (box[3] - box[1])
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    union = area + areas - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def weighted_nms(
    boxes: np.ndarray, keypoints: np.ndarray, scores: np.ndarray, *, iou: float = NMS_IOU
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mediapipe's weighted non-maximum suppression.

    The best remaining detection absorbs every detection overlapping it by IoU > ``iou``; its
    box and keypoints become the score-weighted mean of the absorbed ones, its score stays.

    Parameters
    ----------
    boxes : (N, 4) ndarray
        x0, y0, x1, y1.
    keypoints : (N, K, 2) ndarray
    scores : (N,) ndarray

    Returns
    -------
    boxes, keypoints, scores
        The merged detections, best first.
    """
    order = np.argsort(-scores, kind="stable")
    out_b, out_k, out_s = [], [], []
    while order.size:
        top = order[0]
        sim = box_iou(boxes[top], boxes[order])
        cand = order[sim > iou]
        if cand.size == 0:  # a degenerate box overlaps nothing, not even itself
            cand = order[:1]
        w = scores[cand][:, None]
        total = float(w.sum())
        out_b.append((boxes[cand] * w).sum(axis=0) / total)
        out_k.append((keypoints[cand] * w[:, :, None]).sum(axis=0) / total)
        out_s.append(scores[top])
        order = order[~np.isin(order, cand)]
    k = keypoints.shape[1] if keypoints.ndim == 3 else 0
    if not out_s:
        return (
            np.zeros((0, 4), np.float32),
            np.zeros((0, k, 2), np.float32),
            np.zeros(0, np.float32),
        )
    return (
        np.array(out_b, np.float32),
        np.array(out_k, np.float32),
        np.array(out_s, np.float32),
    )


def _normalize_radians(a: float) -> float:
    return a - 2 * math.pi * math.floor((a + math.pi) / (2 * math.pi))


def _square_roi(cx: float, cy: float, w: float, h: float, p0: np.ndarray, p1: np.ndarray) -> Roi:
    rotation = _normalize_radians(-math.atan2(-(float(p1[1]) - float(p0[1])), float(p1[0] - p0[0])))
    side = max(w, h) * ROI_SCALE
    return Roi(cx, cy, side, side, rotation)


def roi_from_detection(detection: Detection) -> Roi:
    """The landmark crop for a detection (mediapipe's detection-to-ROI).

    Parameters
    ----------
    detection : Detection

    Returns
    -------
    Roi
        Centred on the box, level with the eyes (keypoints 0 → 1), long side × 1.5, square.
    """
    x0, y0, x1, y1 = (float(v) for v in detection.box)
    kp = detection.keypoints
    return _square_roi((x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0, kp[0], kp[1])


def roi_from_landmarks(landmarks: np.ndarray) -> Roi:
    """The landmark crop for the next frame from this frame's points (mediapipe's tracking ROI).

    Parameters
    ----------
    landmarks : (468, 2) ndarray
        Image pixels, x then y.

    Returns
    -------
    Roi
        Centred on the points' bounding box, level with the eye corners 33 → 263, long side of
        the box × 1.5, square.
    """
    lo = landmarks.min(axis=0)
    hi = landmarks.max(axis=0)
    c = (lo + hi) / 2
    size = hi - lo
    p0, p1 = landmarks[EYE_CORNERS[0]], landmarks[EYE_CORNERS[1]]
    return _square_roi(float(c[0]), float(c[1]), float(size[0]), float(size[1]), p0, p1)


def crop_matrix(roi: Roi, size: int) -> np.ndarray:
    """The perspective matrix taking the ROI's corners to a ``size``×``size`` crop's corners.

    Mediapipe's OpenCV path maps the rotated rectangle's four corner points onto (0, size) etc.
    with ``getPerspectiveTransform``; doing the same keeps its half-pixel conventions.

    Returns
    -------
    (3, 3) float64 ndarray
        Image pixels → crop pixels (as given to ``cv2.warpPerspective``).
    """
    src = cv2.boxPoints(((roi.cx, roi.cy), (roi.width, roi.height), math.degrees(roi.rotation)))
    s = float(size)
    dst = np.array([[0, s], [0, 0], [s, 0], [s, s]], np.float32)
    return cv2.getPerspectiveTransform(src.astype(np.float32), dst)


def project_landmarks(points: np.ndarray, roi: Roi, *, size: int = LANDMARK_SIZE) -> np.ndarray:
    """Map the landmark model's (x, y, z) in crop pixels back to image pixels.

    Parameters
    ----------
    points : (N, 3) ndarray
        x, y, z in pixels of the ``size``×``size`` crop.
    roi : Roi

    Returns
    -------
    (N, 3) float32 ndarray
        x, y in image pixels; z scaled as x.
    """
    u = points[:, 0] / size - 0.5
    v = points[:, 1] / size - 0.5
    c, s = math.cos(roi.rotation), math.sin(roi.rotation)
    out = np.empty((points.shape[0], 3), np.float32)
    out[:, 0] = (c * u - s * v) * roi.width + roi.cx
    out[:, 1] = (s * u + c * v) * roi.height + roi.cy
    out[:, 2] = points[:, 2] / size * roi.width
    return out


@kernel()
def _fixed_point_map(inv: np.ndarray, xy: np.ndarray, alpha: np.ndarray) -> None:
    """OpenCV's classic warpPerspective maps: integer source pixel and 1/32-pixel phase."""
    h, w = alpha.shape
    xs = np.empty(w, np.int32)
    ys = np.empty(w, np.int32)
    a00, a10, a20 = inv[0, 0], inv[1, 0], inv[2, 0]
    for y in range(h):
        bx = inv[0, 1] * y + inv[0, 2]
        by = inv[1, 1] * y + inv[1, 2]
        bw = inv[2, 1] * y + inv[2, 2]
        # Branch-free so it vectorises; crops never put the horizon (W = 0) in view.
        for x in range(w):
            ww = 32.0 / (a20 * x + bw)
            fx = min(max((a00 * x + bx) * ww, -1073741824.0), 1073741824.0)
            fy = min(max((a10 * x + by) * ww, -1073741824.0), 1073741824.0)
            xs[x] = np.int32(np.rint(fx))
            ys[x] = np.int32(np.rint(fy))
        for x in range(w):
            xi, yi = xs[x], ys[x]
            xy[y, x, 0] = min(max(xi >> 5, -32768), 32767)
            xy[y, x, 1] = min(max(yi >> 5, -32768), 32767)
            alpha[y, x] = (yi & 31) * 32 + (xi & 31)


def load_kernels() -> None:
    """Load this module's numba kernel now (and numba's own one-off set-up, ≈ 1 s on the first
    kernel a process calls), with the argument types :class:`CropWarper` passes."""
    _fixed_point_map(np.eye(3), np.empty((1, 1, 2), np.int16), np.empty((1, 1), np.uint16))


class CropWarper:
    """Perspective-warps RGB frames into one model input size, as mediapipe's OpenCV path does.

    This is OpenCV's classic ``warpPerspective``: source positions computed in double precision
    and rounded to 1/32 pixel, then bilinear interpolation with 15-bit fixed-point weights,
    rounded to uint8 — what the OpenCV inside mediapipe does. OpenCV 4.11 and later warp
    differently, which alone moves the landmarks by up to a few tenths of a pixel; the
    fixed-point maps are computed here and ``cv2.remap`` (unchanged) applies them. The uint8
    result is then mapped into the model's value range.

    Parameters
    ----------
    size : int
        Output side in pixels.
    replicate : bool
        Border: replicate the edge pixels (True) or black (False).
    scale, offset : float
        Model input = uint8 value · scale + offset.
    """

    def __init__(self, size: int, *, replicate: bool, scale: float, offset: float = 0.0) -> None:
        self.size = size
        self.border = cv2.BORDER_REPLICATE if replicate else cv2.BORDER_CONSTANT
        self._xy = np.empty((size, size, 2), np.int16)
        self._alpha = np.empty((size, size), np.uint16)
        self._u8 = np.empty((size, size, 3), np.uint8)
        self._scale = np.float32(scale)
        self._offset = np.float32(offset)

    def __call__(self, image: np.ndarray, matrix: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Warp ``image`` (H, W, 3) uint8 by ``matrix`` (image → output pixels) into ``out``.

        ``out`` is a (size, size, 3) float32 array, written in place and returned.
        """
        inv = np.linalg.inv(np.asarray(matrix, np.float64))
        _fixed_point_map(inv, self._xy, self._alpha)
        cv2.remap(
            image, self._xy, self._alpha, cv2.INTER_LINEAR, dst=self._u8,
            borderMode=self.border, borderValue=(0, 0, 0),
        )
        np.multiply(self._u8, self._scale, out=out)
        if self._offset:
            out += self._offset
        return out


#: The short-range detector finds faces down to about 1/8 of its input's side (16 of 128 px);
#: tiles are sized so the smallest face sought fills 1/6 of them, for a margin.
TILE_FACE_FRACTION = 1.0 / 6.0


def detection_tiles(width: int, height: int, *, min_face: float) -> list[Roi]:
    """Square regions the detector searches besides the whole frame, for small faces.

    A pass over a square of side T finds faces of about T/6 and up; tiles of side T stepped by
    T/2 hold every face up to T/2 wide wholly inside one of them. Levels T = 6·min_face,
    18·min_face, … are added until the whole frame (long side L, faces from L/6) takes over.

    Parameters
    ----------
    width, height : int
        Frame size in pixels.
    min_face : float
        Smallest face width sought, in pixels.

    Returns
    -------
    list of Roi
        Axis-aligned squares in image pixels, coarse to fine (empty when the whole frame
        suffices).
    """
    tiles: list[Roi] = []
    if min_face <= 0:
        return tiles
    whole_min = max(width, height) * TILE_FACE_FRACTION
    smallest = float(min_face)
    levels = []
    while whole_min > smallest:
        side = smallest / TILE_FACE_FRACTION
        levels.append(side)
        smallest = side / 2
    for side in reversed(levels):
        centres = []
        for size in (width, height):
            if size <= side:
                centres.append(np.array([size / 2]))
            else:
                n = math.ceil((size - side) / (side / 2)) + 1
                centres.append(np.linspace(side / 2, size - side / 2, n))
        for y in centres[1]:
            for x in centres[0]:
                tiles.append(Roi(float(x), float(y), side, side, 0.0))
    return tiles


# --------------------------------------------------------------------------------------------
# The landmarker
# --------------------------------------------------------------------------------------------


def sessions(threads: int = 1) -> tuple[Any, Any]:
    """The detector's and the landmark model's sessions (shared by the process)."""
    return _session("detector.onnx", threads), _session("landmarks.onnx", threads)


def _session(name: str, threads: int) -> Any:
    return shared(("landmarker", name, threads), lambda: _make_session(name, threads))


def _make_session(name: str, threads: int) -> Any:
    try:
        import onnxruntime as ort
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise MissingDependencyError("onnxruntime is not installed") from exc
    path = model_path("face", name)
    if not path.is_file():
        raise ModelError(f"face model missing: {path}")
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    except Exception as exc:
        raise ModelError(f"cannot load face model {path.name}: {exc}") from exc


def _check_image(image: np.ndarray) -> np.ndarray:
    if not (isinstance(image, np.ndarray) and image.ndim == 3 and image.shape[2] == 3):
        raise InputError(f"expected an (H, W, 3) RGB image, got shape {np.shape(image)}")
    if image.dtype != np.uint8:
        raise InputError(f"expected a uint8 image, got {image.dtype}")
    return image


class FaceLandmarker:
    """Face detection and 468 landmarks on RGB frames, with an optional tracking mode.

    Parameters
    ----------
    threads : int
        onnxruntime intra-op threads per session.
    min_score : float
        Threshold on detection and presence scores.
    tracking : bool
        Whether :meth:`process` tracks (next crop from the previous landmarks) or detects
        every frame.
    max_faces : int
        At most this many faces are returned (the largest).
    min_face : float
        Smallest face width in pixels that :meth:`detect` searches tiles for; 0 searches the
        whole frame only (as mediapipe does).
    """

    def __init__(
        self,
        *,
        threads: int = 1,
        min_score: float = 0.5,
        tracking: bool = False,
        max_faces: int = 4,
        min_face: float = 80.0,
    ) -> None:
        self.min_score = float(min_score)
        self.tracking = bool(tracking)
        self.max_faces = int(max_faces)
        self.min_face = float(min_face)
        self._det, self._lmk = sessions(threads)
        self._det_in = self._det.get_inputs()[0].name
        self._lmk_in = self._lmk.get_inputs()[0].name
        # Preallocated crops and model inputs: the hot path allocates little per frame.
        self._det_f = np.empty((1, DETECTOR_SIZE, DETECTOR_SIZE, 3), np.float32)
        self._det_warp = CropWarper(DETECTOR_SIZE, replicate=False, scale=2 / 255, offset=-1.0)
        self._lmk_warp = CropWarper(LANDMARK_SIZE, replicate=True, scale=1 / 255)
        self._lmk_f = np.empty((1, LANDMARK_SIZE, LANDMARK_SIZE, 3), np.float32)
        self._tracked: list[Face] = []

    # -- detector -------------------------------------------------------------------------
    def detect_in_roi(self, image: np.ndarray, roi: Roi) -> list[Detection]:
        """Run the detector on one axis-aligned region, letterboxed as mediapipe does.

        Parameters
        ----------
        image : (H, W, 3) uint8 ndarray
            RGB.
        roi : Roi
            The region; it is padded to a square (its long side) first; its rotation is
            ignored (the detector's keypoints give a face's angle).

        Returns
        -------
        list of Detection
            After weighted NMS, best first, in image pixels.
        """
        side = max(roi.width, roi.height)
        sq = Roi(roi.cx, roi.cy, side, side, 0.0)
        m = crop_matrix(sq, DETECTOR_SIZE)
        self._det_warp(image, m, self._det_f[0])
        reg, cls = self._det.run(None, {self._det_in: self._det_f})
        boxes, kps, scores = decode_detections(reg[0], cls[0, :, 0], min_score=self.min_score)
        if not scores.size:
            return []
        boxes, kps, scores = weighted_nms(boxes, kps, scores)
        # Tensor-normalised -> image pixels (axis-aligned square region).
        x0, y0 = sq.cx - side / 2, sq.cy - side / 2
        boxes = boxes * side + np.array([x0, y0, x0, y0], np.float32)
        kps = kps * side + np.array([x0, y0], np.float32)
        return [Detection(b, k, float(s)) for b, k, s in zip(boxes, kps, scores, strict=True)]

    def detect_faces(self, image: np.ndarray) -> list[Detection]:
        """All face detections in a frame: the whole frame, then tiles for small faces.

        Returns
        -------
        list of Detection
            The whole frame's first (exactly mediapipe's), then the tiles' best first; a
            tile's detection is kept only where it overlaps no detection kept before it, or
            where it replaces the whole frame's loose guess at a small face.
        """
        h, w = _check_image(image).shape[:2]
        found = self.detect_in_roi(image, Roi(w / 2, h / 2, float(w), float(h)))
        extra: list[Detection] = []
        for tile in detection_tiles(w, h, min_face=self.min_face):
            extra.extend(self.detect_in_roi(image, tile))
        # Best first, so a face cut by a tile's edge loses to the tile that holds it whole.
        for d in sorted(extra, key=lambda d: -d.score):
            boxes = np.array([f.box for f in found]).reshape(-1, 4)
            hit = np.flatnonzero(_overlap(d.box, boxes) > NMS_IOU) if found else np.zeros(0, int)
            if hit.size == 0:
                found.append(d)
            elif hit.size == 1 and _loose(found[hit[0]], d):
                found[hit[0]] = d
        return found

    # -- landmarks ------------------------------------------------------------------------
    def landmarks_in_roi(self, image: np.ndarray, roi: Roi) -> tuple[np.ndarray, float]:
        """Run only the landmark model on a rotated ROI.

        Parameters
        ----------
        image : (H, W, 3) uint8 ndarray
            RGB.
        roi : Roi

        Returns
        -------
        points : (468, 3) float32 ndarray
            x, y in image pixels and z in the same scale.
        presence : float
            Face presence score in [0, 1].
        """
        m = crop_matrix(roi, LANDMARK_SIZE)
        self._lmk_warp(image, m, self._lmk_f[0])
        raw, flag = self._lmk.run(None, {self._lmk_in: self._lmk_f})
        presence = 1.0 / (1.0 + math.exp(-float(np.clip(flag.ravel()[0], -100.0, 100.0))))
        return project_landmarks(raw.reshape(NUM_LANDMARKS, 3), roi), presence

    def face_in_roi(
        self, image: np.ndarray, roi: Roi, *, score: float | None = None,
        box: np.ndarray | None = None,
    ) -> Face | None:
        """Landmarks in a ROI as a :class:`Face`, or None if presence is below ``min_score``."""
        pts, presence = self.landmarks_in_roi(image, roi)
        if presence < self.min_score:
            return None
        lm = np.ascontiguousarray(pts[:, :2])
        if box is None:
            box = np.concatenate([lm.min(axis=0), lm.max(axis=0)]).astype(np.float32)
        return Face(
            landmarks=lm,
            z=np.ascontiguousarray(pts[:, 2]),
            box=np.asarray(box, np.float32),
            score=presence if score is None else float(score),
            presence=presence,
            roi=roi,
        )

    # -- public API -----------------------------------------------------------------------
    def detect(self, image: np.ndarray) -> list[Face]:
        """Detect every face and compute its landmarks; keeps no state.

        Parameters
        ----------
        image : (H, W, 3) uint8 ndarray
            RGB.

        Returns
        -------
        list of Face
            Faces with presence ≥ ``min_score``, largest box first, at most ``max_faces``.
        """
        faces = []
        for det in self.detect_faces(image):
            face = self.face_in_roi(image, roi_from_detection(det), score=det.score, box=det.box)
            if face is not None:
                faces.append(face)
        return _largest_first(faces, self.max_faces)

    def process(self, image: np.ndarray) -> list[Face]:
        """The faces of the next frame of a stream.

        In tracking mode each face's crop comes from its landmarks in the previous frame and the
        detector runs only when no face is tracked or a tracked face was lost (presence below
        ``min_score``). Without tracking this is :meth:`detect`.

        Parameters
        ----------
        image : (H, W, 3) uint8 ndarray
            RGB.

        Returns
        -------
        list of Face
            Largest first, at most ``max_faces``.
        """
        if not self.tracking:
            return self.detect(image)
        _check_image(image)
        faces: list[Face] = []
        lost = not self._tracked
        for prev in self._tracked:
            face = self.face_in_roi(image, roi_from_landmarks(prev.landmarks))
            if face is None:
                lost = True
            else:
                faces.append(face)
        faces = _dedupe(faces)
        if lost:
            for new in self.detect(image):
                boxes = np.array([f.box for f in faces]).reshape(-1, 4)
                if not faces or float(_overlap(new.box, boxes).max()) <= 0.5:
                    faces.append(new)
        faces = _largest_first(faces, self.max_faces)
        self._tracked = faces
        return faces

    def reset(self) -> None:
        """Forget the tracked faces: the next :meth:`process` detects afresh."""
        self._tracked = []


def _overlap(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one box with many, or 1 where either box holds the other's centre."""
    iou = box_iou(box, boxes)
    c = (box[:2] + box[2:]) / 2
    cs = (boxes[:, :2] + boxes[:, 2:]) / 2
    inside = np.all((cs >= box[:2]) & (cs <= box[2:]), axis=1) | np.all(
        (c >= boxes[:, :2]) & (c <= boxes[:, 2:]), axis=1
    )
    return np.where(inside, 1.0, iou)


def _loose(whole: Detection, tile: Detection) -> bool:
    """Whether a whole-frame detection is a loose guess at a face a tile saw properly.

    The whole-frame pass sees a face below its resolution at a few pixels: it then returns a box
    1.5–3 times too wide with a score near the threshold. Elsewhere the whole frame's detection
    stands, which is what mediapipe would use.
    """
    ww = float(whole.box[2] - whole.box[0])
    tw = float(tile.box[2] - tile.box[0])
    return ww > 1.5 * tw and tile.score > whole.score


def _dedupe(faces: list[Face]) -> list[Face]:
    """Drop tracked faces that converged onto the same person (keep the larger)."""
    kept: list[Face] = []
    for f in _largest_first(faces, len(faces)):
        boxes = np.array([k.box for k in kept]).reshape(-1, 4)
        if not kept or float(box_iou(f.box, boxes).max()) <= 0.5:
            kept.append(f)
    return kept


def _largest_first(faces: list[Face], limit: int) -> list[Face]:
    faces = sorted(faces, key=lambda f: -float(f.box[2] - f.box[0]))
    return faces[:limit]
