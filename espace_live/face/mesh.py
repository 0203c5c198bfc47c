"""The appearance model's mesh: a subset of MediaPipe's 468 face-mesh points and its triangles.

The subset keeps the points that outline the face and its features (contour, brows, eyes, nose,
outer and inner lips, plus a few skin points between them; 161 points), in the order of
:data:`REGION_NAMES`, each region in order along its outline. Index lists follow the face-mesh
topology of MediaPipe (Apache-2.0; its ``face_mesh_connections``). "Right" and "left" are the
subject's: the subject's right eye is on the image's left.

The triangulation is fixed data (``mesh_triangles.npz`` beside this module), made once by
:func:`compute_triangulation` from the landmarks of ``skimage.data.astronaut()`` (stored in the
same file) with the mouth opened a little first, so no triangle bridges the lips. Triangles index
positions in :data:`SUBSET`, not the 468.

See ``docs/mesh.md`` for the index tables.
"""

from __future__ import annotations

from collections.abc import Iterable
from functools import lru_cache
from pathlib import Path

import numpy as np

#: Outer eye corners whose distance is the inter-ocular distance (IOD).
RIGHT_EYE_OUTER = 33
LEFT_EYE_OUTER = 263
#: Inner-lip midpoints (upper, lower): their distance is the mouth opening.
UPPER_LIP_INNER = 13
LOWER_LIP_INNER = 14

#: Each region's indices into the 468, in order along its outline (closed loops except the
#: nose, which lists its ridge top to bottom, then the arc round the tip and nostrils from the
#: subject's right to the left).
REGIONS_468: dict[str, tuple[int, ...]] = {
    "face_oval": (
        10, 338, 297, 332, 284, 251, 389, 356, 454, 323, 361, 288, 397, 365, 379, 378, 400, 377,
        152, 148, 176, 149, 150, 136, 172, 58, 132, 93, 234, 127, 162, 21, 54, 103, 67, 109,
    ),
    "right_brow": (70, 63, 105, 66, 107, 55, 65, 52, 53, 46),
    "left_brow": (300, 293, 334, 296, 336, 285, 295, 282, 283, 276),
    "right_eye": (
        33, 246, 161, 160, 159, 158, 157, 173, 133, 155, 154, 153, 145, 144, 163, 7,
    ),
    "left_eye": (
        263, 466, 388, 387, 386, 385, 384, 398, 362, 382, 381, 380, 374, 373, 390, 249,
    ),
    "nose": (
        168, 6, 197, 195, 5, 4, 1, 19, 94, 2,
        45, 220, 115, 48, 64, 98, 97, 326, 327, 294, 278, 344, 440, 275,
    ),
    "outer_lips": (
        61, 185, 40, 39, 37, 0, 267, 269, 270, 409, 291, 375, 321, 405, 314, 17, 84, 181, 91, 146,
    ),
    "inner_lips": (
        78, 191, 80, 81, 82, 13, 312, 311, 310, 415, 308, 324, 318, 402, 317, 14, 87, 178, 88, 95,
    ),
    # Skin points between the features (forehead, glabella, cheeks, chin): without them the
    # triangulation fans long slivers from the eye corners to the mouth.
    "interior": (151, 9, 118, 50, 207, 347, 280, 427, 200),
}
REGION_NAMES: tuple[str, ...] = tuple(REGIONS_468)

#: (n,) int64: the subset's indices into the 468 points, regions concatenated.
SUBSET: np.ndarray = np.concatenate([np.array(v, np.int64) for v in REGIONS_468.values()])
SUBSET.setflags(write=False)

#: Region name -> (k,) int64 indices into the 468 points.
REGIONS: dict[str, np.ndarray] = {k: np.array(v, np.int64) for k, v in REGIONS_468.items()}


def _positions() -> dict[str, np.ndarray]:
    out, start = {}, 0
    for name, idx in REGIONS_468.items():
        out[name] = np.arange(start, start + len(idx), dtype=np.int64)
        start += len(idx)
    return out


#: Region name -> (k,) int64 positions in :data:`SUBSET` (rows of a subset shape).
REGION_POSITIONS: dict[str, np.ndarray] = _positions()

#: Points that expressions barely move, by index into the 468: the upper forehead (10, 109,
#: 338, 67, 297, 103, 332) and the face's outline at the cheeks (132, 361, 58, 288). The pose of
#: a face is the similarity that fits these, so that a raised brow, a smile or an open jaw is a
#: change of shape and not a shift of the whole face. The outline is also where the synthesis
#: pins its ring, so a pose taken there keeps the restyled face on the input's head. The nose
#: ridge is left out: a nod moves it against the outline by its depth (docs/method.md).
RIGID_468: tuple[int, ...] = (10, 109, 338, 67, 297, 103, 332, 132, 361, 58, 288)
#: The pose points of models whose manifest does not list its own (trained before
#: ``mesh.pose_points`` was recorded): the upper forehead and the nose ridge.
LEGACY_RIGID_468: tuple[int, ...] = (10, 338, 109, 297, 67, 6, 197, 195, 5)


@lru_cache(maxsize=8)
def pose_weights(points: tuple[int, ...] = RIGID_468) -> np.ndarray:
    """(n,) float64 weights of the subset's points in the pose (similarity) fit (read-only).

    Parameters
    ----------
    points : tuple of int
        The pose points, as indices into the 468 (weight 1); every other point has weight 0.
        Any weight lets the ~150 other points pull the pose: 0.05 left half the style
        displacement in the pose (docs/method.md).
    """
    w = np.where(np.isin(SUBSET, points), 1.0, 0.0)
    w.setflags(write=False)
    return w


_DATA = Path(__file__).with_name("mesh_triangles.npz")


def iod(landmarks: np.ndarray) -> np.ndarray | float:
    """Inter-ocular distance ‖p33 − p263‖ (outer eye corners).

    Parameters
    ----------
    landmarks : (468, 2) or (..., 468, 2) ndarray
        x, y (or any 2-D coordinates) of the full face mesh.

    Returns
    -------
    float or (...) ndarray
        The distance per shape, in the landmarks' units.
    """
    pts = np.asarray(landmarks)
    d = np.linalg.norm(pts[..., RIGHT_EYE_OUTER, :] - pts[..., LEFT_EYE_OUTER, :], axis=-1)
    return float(d) if d.ndim == 0 else d


def mouth_opening(landmarks: np.ndarray) -> np.ndarray | float:
    """Inner-lip opening ‖p13 − p14‖ of (..., 468, 2) landmarks, in their units."""
    pts = np.asarray(landmarks)
    d = np.linalg.norm(pts[..., UPPER_LIP_INNER, :] - pts[..., LOWER_LIP_INNER, :], axis=-1)
    return float(d) if d.ndim == 0 else d


_SUBSET_ROW: dict[int, int] = {int(v): i for i, v in enumerate(SUBSET)}


def subset_positions(indices: Iterable[int]) -> np.ndarray:
    """(k,) int64 rows of a subset shape (:data:`SUBSET` order) that hold these 468 indices.

    Raises
    ------
    KeyError
        An index that is not one of the subset's points.
    """
    return np.array([_SUBSET_ROW[int(i)] for i in indices], np.int64)


def subset(landmarks: np.ndarray) -> np.ndarray:
    """The appearance-model points of (..., 468, D) landmarks: (..., n, D), in SUBSET order."""
    return np.asarray(landmarks)[..., SUBSET, :]


def compute_triangulation(shape: np.ndarray, *, mouth_gap: float = 0.08) -> np.ndarray:
    """Triangulate a subset shape (Delaunay), as the stored triangulation was made.

    The lower lips and jaw are moved down by ``mouth_gap`` · IOD first so that no triangle joins
    the upper to the lower lip across the mouth line; triangles whose centroid lies outside the
    face oval are dropped; all are ordered counter-clockwise on screen (y down) and sorted.

    Parameters
    ----------
    shape : (n, 2) ndarray
        The subset points (x, y), rows in :data:`SUBSET` order, of a frontal face.
    mouth_gap : float
        Opening added between the lips, in units of IOD.

    Returns
    -------
    (T, 3) int64 ndarray
        Positions in :data:`SUBSET`.
    """
    from scipy.spatial import Delaunay

    pts = np.asarray(shape, np.float64).copy()
    pos = REGION_POSITIONS
    gap = mouth_gap * float(np.linalg.norm(pts[pos["right_eye"][0]] - pts[pos["left_eye"][0]]))
    # Points below the inner mouth line (lower lips, the oval's jaw side) move down.
    mouth_y = float(pts[pos["inner_lips"], 1].mean())
    lower = np.zeros(len(pts), bool)
    for name in ("outer_lips", "inner_lips", "face_oval"):
        p = pos[name]
        lower[p] = pts[p, 1] > mouth_y
    pts[lower, 1] += gap
    tri = Delaunay(pts).simplices.astype(np.int64)
    oval = pos["face_oval"]
    tri = tri[point_in_polygon(pts[tri].mean(axis=1), pts[oval])]
    # Counter-clockwise on screen (y down) means a negative cross product in image coordinates.
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    flip = cross > 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    # Canonical order: each triangle starts at its smallest index, rows sorted.
    first = np.argmin(tri, axis=1)
    tri = np.stack([np.roll(t, -r) for t, r in zip(tri, first, strict=True)])
    return tri[np.lexsort(tri.T[::-1])]


def point_in_polygon(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule: which of (N, 2) points lie inside the closed polygon (M, 2)."""
    x, y = points[:, 0:1], points[:, 1:2]
    x0, y0 = poly[:, 0][None], poly[:, 1][None]
    x1, y1 = np.roll(poly[:, 0], -1)[None], np.roll(poly[:, 1], -1)[None]
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return (crosses & (x < xi)).sum(axis=1) % 2 == 1


@lru_cache(maxsize=1)
def _load() -> tuple[np.ndarray, np.ndarray]:
    with np.load(_DATA, allow_pickle=False) as z:
        tri = z["triangles"].astype(np.int64)
        ref = z["reference_shape"].astype(np.float32)
    tri.setflags(write=False)
    ref.setflags(write=False)
    return tri, ref


def triangles() -> np.ndarray:
    """The fixed triangulation: (T, 3) int64 positions in :data:`SUBSET`, counter-clockwise."""
    return _load()[0]


def triangles_468() -> np.ndarray:
    """The fixed triangulation as (T, 3) int64 indices into the 468 points."""
    return SUBSET[_load()[0]]


def reference_shape() -> np.ndarray:
    """(n, 2) float32 subset points (x, y pixels) of the astronaut the triangles were made on."""
    return _load()[1]
