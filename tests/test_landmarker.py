"""Tests of espace_live.face.landmarker: parity with mediapipe, recall, small faces, tracking."""

from __future__ import annotations

import hashlib
import importlib.util
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest

from espace_live.errors import InputError
from espace_live.face import landmarker as lmk
from espace_live.face.landmarker import Face, FaceLandmarker, Roi

data = pytest.importorskip("skimage.data")

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = ROOT / "tests" / "data" / "face_mesh_reference.npz"


def _tool():
    """The converter module, for ``build_image`` (numpy only at import)."""
    spec = importlib.util.spec_from_file_location(
        "convert_face_models", ROOT / "tools" / "convert_face_models.py"
    )
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def landmarker() -> FaceLandmarker:
    return FaceLandmarker()


@pytest.fixture(scope="module")
def astronaut() -> np.ndarray:
    return data.astronaut()


def _paste_face(astronaut: np.ndarray, face_width: float, centre: tuple[int, int],
                size: tuple[int, int] = (1280, 720), seed: int = 0) -> tuple[np.ndarray, tuple]:
    """The astronaut's head scaled so her face box is ``face_width`` px, on a noisy canvas."""
    s = face_width / 95.3  # her detector box is 95.3 px wide in the original
    crop = astronaut[20:300, 85:365]
    c = cv2.resize(crop, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    w, h = size
    rng = np.random.default_rng(seed)
    img = (rng.integers(100, 130, (h, w, 3))).astype(np.uint8)
    x0, y0 = centre[0] - c.shape[1] // 2, centre[1] - c.shape[0] // 2
    img[y0 : y0 + c.shape[0], x0 : x0 + c.shape[1]] = c
    face_centre = (x0 + (225 - 85) * s, y0 + (130 - 20) * s)
    return img, face_centre


# -- mediapipe parity --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def reference():
    with np.load(REFERENCE, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def test_reference_covers_scaled_letterboxed_rotated(reference) -> None:
    names = [str(n) for n in reference["names"]]
    assert len(names) >= 6
    assert any(n.startswith("scaled") for n in names)
    assert any(n.startswith("letterbox") for n in names)
    assert any(n.startswith("rotated") for n in names)
    assert reference["landmarks"].shape == (len(names), 468, 2)


@pytest.mark.parametrize("min_face", [80.0, 0.0])
def test_landmarks_match_mediapipe_face_mesh(reference, astronaut, min_face: float) -> None:
    tool = _tool()
    lm = FaceLandmarker(min_face=min_face)
    for i, name in enumerate(reference["names"]):
        w, h = (int(v) for v in reference["sizes"][i])
        img = tool.build_image(astronaut, w, h, reference["transforms"][i])
        # The image is rebuilt bit for bit, or the comparison would be meaningless.
        assert hashlib.sha256(img.tobytes()).hexdigest() == str(reference["image_sha256"][i])
        faces = lm.detect(img)
        assert len(faces) == 1, name
        err = np.linalg.norm(faces[0].landmarks - reference["landmarks"][i], axis=1)
        assert np.median(err) <= 0.1, (name, float(np.median(err)))
        assert err.max() <= 0.5, (name, float(err.max()))
        dz = np.abs(faces[0].z - reference["z"][i])
        assert np.median(dz) <= 0.2, name


def test_tracking_mode_matches_mediapipe_tracking(reference, astronaut) -> None:
    tool = _tool()
    tw, th = (int(v) for v in reference["track_size"])
    tracker = FaceLandmarker(tracking=True)
    static = FaceLandmarker()
    moved = []
    for k, m in enumerate(reference["track_transforms"]):
        img = tool.build_image(astronaut, tw, th, m)
        faces = tracker.process(img)
        assert len(faces) == 1
        err = np.linalg.norm(faces[0].landmarks - reference["track_landmarks"][k], axis=1)
        assert np.median(err) <= 0.1 and err.max() <= 0.5, (k, float(np.median(err)))
        # Tracking crops differ from detection crops, so this checks the tracking path itself.
        moved.append(np.median(np.linalg.norm(
            static.detect(img)[0].landmarks - reference["track_landmarks"][k], axis=1)))
    assert max(moved[1:]) > 0.2


def test_detections_match_mediapipe_face_detection(reference, astronaut, landmarker) -> None:
    tool = _tool()
    for i, _name in enumerate(reference["names"]):
        w, h = (int(v) for v in reference["sizes"][i])
        img = tool.build_image(astronaut, w, h, reference["transforms"][i])
        det = landmarker.detect_faces(img)[0]
        assert np.abs(det.box - reference["detection_boxes"][i]).max() < 0.5
        assert np.abs(det.keypoints - reference["detection_keypoints"][i]).max() < 0.5


def test_face_fields(landmarker, astronaut) -> None:
    (face,) = landmarker.detect(astronaut)
    assert isinstance(face, Face)
    assert face.landmarks.shape == (468, 2) and face.landmarks.dtype == np.float32
    assert face.z.shape == (468,) and face.z.dtype == np.float32
    assert face.box.shape == (4,) and face.box.dtype == np.float32
    assert 0.5 <= face.score <= 1.0 and 0.5 <= face.presence <= 1.0
    x0, y0, x1, y1 = face.box
    inside = (face.landmarks >= [x0 - 20, y0 - 40]) & (face.landmarks <= [x1 + 20, y1 + 20])
    assert inside.all()
    # The subject's right eye corner (33) is on the image's left, the chin (152) below the nose.
    assert face.landmarks[33, 0] < face.landmarks[263, 0]
    assert face.landmarks[152, 1] > face.landmarks[1, 1]


def test_landmarks_in_roi_reproduces_detect(landmarker, astronaut) -> None:
    (face,) = landmarker.detect(astronaut)
    assert face.roi is not None
    pts, presence = landmarker.landmarks_in_roi(astronaut, face.roi)
    np.testing.assert_allclose(pts[:, :2], face.landmarks, atol=1e-4)
    assert presence == pytest.approx(face.presence)


def test_roi_from_landmarks_follows_rotation(landmarker, astronaut) -> None:
    (face,) = landmarker.detect(astronaut)
    roi0 = lmk.roi_from_landmarks(face.landmarks)
    m = cv2.getRotationMatrix2D((255.5, 255.5), 30.0, 1.0)  # 30° counter-clockwise on screen
    pts = face.landmarks @ m[:, :2].T + m[:, 2]
    roi = lmk.roi_from_landmarks(pts)
    assert math.degrees(roi.rotation - roi0.rotation) == pytest.approx(-30.0, abs=1e-3)
    assert roi.width == roi.height
    box = face.landmarks.max(axis=0) - face.landmarks.min(axis=0)
    assert roi0.width == pytest.approx(1.5 * box.max(), rel=1e-5)


# -- recall and false positives ------------------------------------------------------------------


def _lfw_image(gray: np.ndarray) -> np.ndarray:
    u8 = np.clip(gray * 255 + 0.5, 0, 255).astype(np.uint8)
    u8 = cv2.resize(u8, (150, 150), interpolation=cv2.INTER_CUBIC)
    canvas = np.zeros((256, 256), np.uint8)
    canvas[53:203, 53:203] = u8
    return np.repeat(canvas[:, :, None], 3, axis=2)


def test_lfw_subset_faces_and_non_faces(landmarker) -> None:
    images = data.lfw_subset()
    found = np.array([len(landmarker.detect(_lfw_image(g))) for g in images])
    assert (found[:100] > 0).sum() >= 90
    assert (found[100:] > 0).sum() == 0


def test_blank_and_noise_frames_have_no_face(landmarker) -> None:
    rng = np.random.default_rng(3)
    assert landmarker.detect(np.zeros((480, 640, 3), np.uint8)) == []
    assert landmarker.detect(rng.integers(0, 256, (720, 1280, 3), dtype=np.uint8)) == []


@pytest.mark.parametrize(
    ("width", "centre"),
    [(80, (640, 360)), (80, (250, 600)), (90, (1100, 150)), (100, (360, 360)), (100, (960, 240))],
)
def test_small_face_in_720p_frame(landmarker, astronaut, width, centre) -> None:
    img, (fx, fy) = _paste_face(astronaut, width, centre)
    faces = landmarker.detect(img)
    assert len(faces) == 1
    face = faces[0]
    assert abs((face.box[0] + face.box[2]) / 2 - fx) < width / 4
    assert abs((face.box[1] + face.box[3]) / 2 - fy) < width / 3
    assert 0.7 * width < face.box[2] - face.box[0] < 1.4 * width
    # Mediapipe alone (the whole frame only) misses such a face.
    assert FaceLandmarker(min_face=0).detect(img) == [] or width >= 100


def test_detection_tiles_cover_small_faces() -> None:
    tiles = lmk.detection_tiles(1280, 720, min_face=80)
    assert tiles and all(t.width == t.height for t in tiles)
    side = tiles[0].width
    # Every 80–side/2 px square in the frame lies inside one tile.
    f = side / 2
    for x in np.linspace(0, 1280 - f, 23):
        for y in np.linspace(0, 720 - f, 13):
            assert any(
                t.cx - side / 2 <= x and x + f <= t.cx + side / 2 + 1e-6
                and max(0.0, t.cy - side / 2) <= y and y + f <= min(720.0, t.cy + side / 2) + 1e-6
                for t in tiles
            )
    assert lmk.detection_tiles(256, 256, min_face=80) == []
    assert lmk.detection_tiles(1280, 720, min_face=0) == []


def test_several_faces_largest_first(astronaut) -> None:
    big = astronaut[20:460, 40:470]  # face ≈ 95 px
    small = cv2.resize(astronaut, None, fx=0.85, fy=0.85, interpolation=cv2.INTER_AREA)[:400]
    canvas = np.full((480, 900, 3), 90, np.uint8)
    canvas[20:460, 10:440] = big
    canvas[60:460, 460:895] = small  # face ≈ 81 px
    faces = FaceLandmarker().detect(canvas)
    assert len(faces) == 2
    widths = [f.box[2] - f.box[0] for f in faces]
    assert widths[0] > widths[1]
    assert faces[0].landmarks[:, 0].mean() < 450 < faces[1].landmarks[:, 0].mean()
    assert len(FaceLandmarker(max_faces=1).detect(canvas)) == 1


# -- tracking mode -------------------------------------------------------------------------------


def _shifted(astronaut: np.ndarray, dx: float, dy: float) -> np.ndarray:
    m = np.array([[0.9, 0.0, 100.0 + dx], [0.0, 0.9, 10.0 + dy]])
    return cv2.warpAffine(astronaut, m, (640, 480), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=(120, 120, 120))


def test_tracking_follows_shifted_frames(astronaut) -> None:
    tracker = FaceLandmarker(tracking=True)
    calls = []
    detect_faces = tracker.detect_faces

    def spy(image: np.ndarray) -> list:
        calls.append(1)
        return detect_faces(image)

    tracker.detect_faces = spy  # type: ignore[method-assign]
    shifts = [(0.3 * k * 7 % 9.0, 0.5 * k) for k in range(12)]
    first = None
    for dx, dy in shifts:
        faces = tracker.process(_shifted(astronaut, dx, dy))
        assert len(faces) == 1
        pts = faces[0].landmarks - [dx, dy]
        if first is None:
            first = pts
        err = np.linalg.norm(pts - first, axis=1)
        assert np.median(err) < 1.0 and err.max() < 3.0
        assert faces[0].score == faces[0].presence or len(calls) == 1
    assert len(calls) == 1  # detected once, then tracked


def test_tracking_redetects_after_loss(astronaut) -> None:
    tracker = FaceLandmarker(tracking=True)
    assert len(tracker.process(_shifted(astronaut, 0, 0))) == 1
    assert tracker.process(np.full((480, 640, 3), 120, np.uint8)) == []
    back = tracker.process(_shifted(astronaut, 40, 5))
    assert len(back) == 1
    ref = FaceLandmarker().detect(_shifted(astronaut, 40, 5))[0]
    assert np.median(np.linalg.norm(back[0].landmarks - ref.landmarks, axis=1)) < 0.01
    tracker.reset()
    assert len(tracker.process(_shifted(astronaut, 0, 0))) == 1


def test_process_without_tracking_is_detect(astronaut) -> None:
    lm = FaceLandmarker(tracking=False)
    a = lm.process(astronaut)[0]
    b = lm.detect(astronaut)[0]
    np.testing.assert_array_equal(a.landmarks, b.landmarks)


# -- pieces --------------------------------------------------------------------------------------


def test_anchor_layout() -> None:
    a = lmk.ssd_anchors()
    assert a.shape == (896, 2)
    np.testing.assert_allclose(a[0], [0.5 / 16, 0.5 / 16])
    np.testing.assert_allclose(a[1], a[0])
    np.testing.assert_allclose(a[2], [1.5 / 16, 0.5 / 16])
    np.testing.assert_allclose(a[512:518], np.tile([[0.5 / 8, 0.5 / 8]], (6, 1)))
    np.testing.assert_allclose(a[-1], [7.5 / 8, 7.5 / 8])


def test_weighted_nms_merges_overlaps() -> None:
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [50, 50, 60, 60]], np.float32)
    kps = np.zeros((3, 6, 2), np.float32)
    kps[1] += 1.0
    scores = np.array([0.9, 0.6, 0.8], np.float32)
    b, k, s = lmk.weighted_nms(boxes, kps, scores)
    assert s.tolist() == pytest.approx([0.9, 0.8])
    np.testing.assert_allclose(b[0], [0.4, 0, 10.4, 10], atol=1e-5)
    np.testing.assert_allclose(k[0], 0.4, atol=1e-5)
    np.testing.assert_allclose(b[1], boxes[2])


def test_decode_keeps_only_confident() -> None:
    reg = np.zeros((896, 16), np.float32)
    reg[5, 2:4] = 12.8  # a box 0.1 wide at anchor 5
    logits = np.full(896, -5.0, np.float32)
    logits[5] = 2.0
    boxes, kps, scores = lmk.decode_detections(reg, logits, min_score=0.5)
    assert boxes.shape == (1, 4) and kps.shape == (1, 6, 2)
    a = lmk.ssd_anchors()[5]
    np.testing.assert_allclose(boxes[0], [a[0] - 0.05, a[1] - 0.05, a[0] + 0.05, a[1] + 0.05],
                               atol=1e-6)
    assert scores[0] == pytest.approx(1 / (1 + math.exp(-2.0)))


def test_crop_matrix_maps_corners() -> None:
    roi = Roi(100.0, 80.0, 60.0, 60.0, math.radians(30))
    m = lmk.crop_matrix(roi, 192)
    centre = m @ [100.0, 80.0, 1.0]
    np.testing.assert_allclose(centre[:2] / centre[2], [96, 96], atol=1e-6)
    # The crop's +x axis is the image direction (cos r, sin r).
    p = m @ [100 + 30 * math.cos(roi.rotation), 80 + 30 * math.sin(roi.rotation), 1.0]
    np.testing.assert_allclose(p[:2] / p[2], [192, 96], atol=1e-6)
    back = lmk.project_landmarks(np.array([[192.0, 96.0, 0.0], [96.0, 96.0, 192.0]]), roi)
    np.testing.assert_allclose(back[0, :2], [100 + 30 * math.cos(roi.rotation),
                                              80 + 30 * math.sin(roi.rotation)], atol=1e-4)
    assert back[1, 2] == pytest.approx(60.0)


def test_bad_inputs_raise(landmarker) -> None:
    with pytest.raises(InputError):
        landmarker.detect(np.zeros((10, 10), np.uint8))
    with pytest.raises(InputError):
        landmarker.detect(np.zeros((10, 10, 3), np.float32))


def test_no_mediapipe_at_run_time() -> None:
    code = textwrap.dedent(
        """
        import importlib.abc, sys
        import numpy as np
        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in {"mediapipe", "tflite", "ai_edge_litert", "tensorflow",
                                          "skimage"}:
                    raise ImportError("blocked " + name)
        sys.meta_path.insert(0, Block())
        from espace_live.face.landmarker import FaceLandmarker
        from espace_live.face import mesh
        lm = FaceLandmarker(tracking=True)
        img = np.zeros((480, 640, 3), np.uint8)
        assert lm.process(img) == [] and lm.detect(img) == []
        assert mesh.triangles().shape[1] == 3
        assert "mediapipe" not in sys.modules
        print("ok")
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
