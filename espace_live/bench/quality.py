"""DESIGN §3.5's quality measurements of a restyle against its ``--as`` truth, on arrays.

Everything here takes decoded RGB frames ``(H, W, 3) uint8`` and landmark arrays
``(T, 468, 2)`` in x, y pixels (NaN rows where no face was found), so that the benchmarks, the
tests and ``tools/`` measure the same thing the same way.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from espace_live.face import mesh
from espace_live.synth.measure import CLOSED_IOD, pbm_frames, to_rest

#: DESIGN §3.5: the face mask is dilated by 5 px; background is farther than 25 px from it.
MASK_DILATE_PX = 5
BACKGROUND_PX = 25


def face_mask(shape: tuple[int, ...], *point_sets: np.ndarray) -> np.ndarray:
    """The face mask: the filled convex hull of the landmark sets, dilated by 5 px.

    Parameters
    ----------
    shape : tuple
        The frame's shape (H, W, ...).
    *point_sets : (N, 2) ndarray
        Landmarks, x, y pixels (the source's and the truth's ground truth).

    Returns
    -------
    (H, W) bool ndarray
    """
    mask = np.zeros(shape[:2], np.uint8)
    pts = np.vstack(point_sets).astype(np.float32)
    cv2.fillConvexPoly(mask, cv2.convexHull(pts).astype(np.int32), 1)
    k = 2 * MASK_DILATE_PX + 1
    return cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0


def background(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels farther than 25 px from the face mask."""
    outside = (~mask).astype(np.uint8)
    return cv2.distanceTransform(outside, cv2.DIST_L2, 5) > BACKGROUND_PX


def residual_ratio(outputs: Sequence[np.ndarray], inputs: Sequence[np.ndarray],
                   truths: Sequence[np.ndarray], masks: Sequence[np.ndarray]) -> float:
    """Σ (out − truth)² over face-mask pixels and frames, over the same for (in − truth)²."""
    num = den = 0.0
    for o, i, t, m in zip(outputs, inputs, truths, masks, strict=True):
        tt = t[m].astype(np.float64)
        num += float(((o[m].astype(np.float64) - tt) ** 2).sum())
        den += float(((i[m].astype(np.float64) - tt) ** 2).sum())
    return num / den if den > 0 else float("nan")


def background_change(outputs: Sequence[np.ndarray], inputs: Sequence[np.ndarray],
                      masks: Sequence[np.ndarray]) -> int:
    """The largest absolute difference between output and input over background pixels."""
    worst = 0
    for o, i, m in zip(outputs, inputs, masks, strict=True):
        bg = background(m)
        if bg.any():
            worst = max(worst, int(np.abs(o[bg].astype(np.int16) - i[bg]).max()))
    return worst


def landmark_error(detected: np.ndarray, truth: np.ndarray) -> float:
    """Median point error on the mesh subset in units of the truth's IOD (found frames only)."""
    found = ~np.isnan(detected[:, 0, 0])
    if not found.any():
        return float("nan")
    iod = np.asarray(mesh.iod(truth[found]))
    err = np.linalg.norm(mesh.subset(detected[found]) - mesh.subset(truth[found]), axis=-1)
    return float(np.median(err / iod[:, None]))


def subset_error(points: np.ndarray, truth: np.ndarray) -> float:
    """Median error of (T, n, 2) mesh-subset points against (T, 468, 2) truth, in IOD units."""
    ok = ~np.isnan(points[:, 0, 0])
    if not ok.any():
        return float("nan")
    iod = np.asarray(mesh.iod(truth[ok]))
    err = np.linalg.norm(points[ok] - mesh.subset(truth[ok]), axis=-1)
    return float(np.median(err / iod[:, None]))


def _second_difference_rms(landmarks: np.ndarray, camera: np.ndarray) -> float:
    rest = mesh.subset(to_rest(landmarks, camera))
    d2 = rest[2:] - 2 * rest[1:-1] + rest[:-2]
    ok = ~np.isnan(d2[:, 0, 0])
    return float(np.sqrt(np.mean(np.sum(d2[ok] ** 2, axis=-1)))) if ok.any() else float("nan")


def jitter_ratio(output_lm: np.ndarray, truth_lm: np.ndarray, camera: np.ndarray) -> float:
    """RMS second difference of the output's detected landmarks (camera removed) over the
    same for the landmarks detected on the truth clip."""
    return _second_difference_rms(output_lm, camera) / _second_difference_rms(truth_lm, camera)


def mouth_sync(output_lm: np.ndarray, truth_gt: np.ndarray, sidecar: Any) -> dict[str, float]:
    """Inner-lip opening (p13–p14) of the output against the truth, and p/b/m closures kept.

    Parameters
    ----------
    output_lm : (T, 468, 2) ndarray
        The landmarker on the output frames.
    truth_gt : (T, 468, 2) ndarray
        The truth clip's ground-truth landmarks.
    sidecar : mapping
        The truth's sidecar (phonemes, their times, fps).

    Returns
    -------
    dict
        ``corr``: correlation over frames where the output's face was found; ``pbm``: share of
        the truth's closed p/b/m phonemes at which the output's lips close too; ``pbm_count``.
    """
    found = ~np.isnan(output_lm[:, 0, 0])
    out_open = np.asarray(mesh.mouth_opening(output_lm)) / np.asarray(mesh.iod(output_lm))
    true_open = np.asarray(mesh.mouth_opening(truth_gt)) / np.asarray(mesh.iod(truth_gt))
    corr = float(np.corrcoef(out_open[found], true_open[found])[0, 1]) if found.sum() > 2 \
        else float("nan")
    kept = []
    for idx in pbm_frames(sidecar["phonemes"], sidecar["phoneme_times"], float(sidecar["fps"]),
                          len(truth_gt)):
        if true_open[idx].min() >= CLOSED_IOD:
            continue  # the truth itself does not close here
        idx = idx[found[idx]]
        if idx.size:
            kept.append(bool(out_open[idx].min() < CLOSED_IOD))
    return {"corr": corr, "pbm": float(np.mean(kept)) if kept else float("nan"),
            "pbm_count": len(kept)}


#: The expression features whose shift the restyle must reproduce (468-indices): the brows,
#: the eyelids (upper and lower, without the corners) and the mouth corners.
FEATURE_POINTS: dict[str, tuple[int, ...]] = {
    "brows": mesh.REGIONS_468["right_brow"] + mesh.REGIONS_468["left_brow"],
    "lids": (246, 161, 160, 159, 158, 157, 173, 7, 163, 144, 145, 153, 154, 155,
             466, 388, 387, 386, 385, 384, 398, 249, 390, 373, 374, 380, 381, 382),
    "mouth corners": (61, 291, 78, 308),
}


def _face_frame(landmarks: np.ndarray) -> np.ndarray:
    """(T, 468, 2) points in each frame's own face frame: origin at the outer eye corners'
    midpoint, x along the eye line, IOD units (so a head's motion in the image is out)."""
    lm = np.asarray(landmarks, np.float64)
    a, b = lm[:, 33], lm[:, 263]
    ex = b - a
    iod = np.linalg.norm(ex, axis=-1, keepdims=True)
    ex = ex / iod
    ey = np.stack([-ex[:, 1], ex[:, 0]], axis=-1)
    d = lm - 0.5 * (a + b)[:, None]
    return np.stack([(d * ex[:, None]).sum(-1), (d * ey[:, None]).sum(-1)], axis=-1) / iod[
        :, None]


def feature_shift(input_lm: np.ndarray, truth_lm: np.ndarray,
                  output_lm: np.ndarray) -> dict[str, dict[str, float]]:
    """How far the output's expression features move the way the truth's do.

    Each clip's landmarks (the landmarker on its pixels) are taken into each frame's face frame
    (:func:`_face_frame`); per feature (:data:`FEATURE_POINTS`) the mean displacement over
    frames of the truth from the input, ``d_t``, and of the output from the input, ``d_o``,
    give the share of the way, ``d_o·d_t / |d_t|²`` (1 = as far as the truth, 0 = no change,
    negative = the wrong way).

    Parameters
    ----------
    input_lm, truth_lm, output_lm : (T, 468, 2) ndarray
        NaN rows where no face was found (those frames are left out of all three).

    Returns
    -------
    dict
        Feature → ``{"truth": |d_t| in IOD (RMS over points), "output": |d_o|, "share": …}``.
    """
    sets = [np.asarray(x, np.float64) for x in (input_lm, truth_lm, output_lm)]
    ok = np.logical_and.reduce([~np.isnan(x[:, 0, 0]) for x in sets])
    out: dict[str, dict[str, float]] = {}
    if not ok.any():
        return {k: {"truth": float("nan"), "output": float("nan"), "share": float("nan")}
                for k in FEATURE_POINTS}
    fin, ftr, fout = (_face_frame(x[ok]) for x in sets)
    for name, idx in FEATURE_POINTS.items():
        i = list(idx)
        d_t = (ftr[:, i] - fin[:, i]).mean(axis=0)
        d_o = (fout[:, i] - fin[:, i]).mean(axis=0)
        den = float((d_t ** 2).sum())
        out[name] = {"truth": float(np.sqrt((d_t ** 2).sum(-1).mean())),
                     "output": float(np.sqrt((d_o ** 2).sum(-1).mean())),
                     "share": float((d_o * d_t).sum() / den) if den > 0 else float("nan")}
    return out


#: DESIGN §3.5's real-face features, in order.
EXPRESSION_FEATURES = ("mouth width", "mouth corners below the eye line",
                       "brows above the eye line", "inner-brow distance", "lip opening")
_BROWS = tuple(mesh.REGIONS["right_brow"]) + tuple(mesh.REGIONS["left_brow"])


def expression_features(landmarks: np.ndarray) -> np.ndarray:
    """DESIGN §3.5's five pose-free features of each frame, in IOD.

    Parameters
    ----------
    landmarks : (T, 468, 2) ndarray
        x, y pixels; NaN rows where no face was found.

    Returns
    -------
    (T, 5) float64 ndarray
        :data:`EXPRESSION_FEATURES`: the mouth's width (p61–p291), the corners' mean height
        below the eye line (the outer eye corners'), the brows' mean height above it, the
        distance between the inner brow ends (p107/p55 and p336/p285) and the inner lips'
        opening (p13–p14); NaN rows where the input's are.
    """
    f = _face_frame(landmarks)  # x along the eye line, y downwards, IOD units

    def dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.asarray(np.linalg.norm(a - b, axis=-1))

    inner_r = f[:, [107, 55]].mean(axis=1)
    inner_l = f[:, [336, 285]].mean(axis=1)
    return np.stack([
        dist(f[:, 61], f[:, 291]),
        f[:, [61, 291], 1].mean(axis=1),
        -f[:, list(_BROWS), 1].mean(axis=1),
        dist(inner_r, inner_l),
        dist(f[:, 13], f[:, 14]),
    ], axis=1)


def feature_ratio(input_lm: np.ndarray, output_lm: np.ndarray, real_lm: np.ndarray) -> float:
    """DESIGN §3.5's real-face feature ratio ``‖f(out) − f(real)‖ / ‖f(in) − f(real)‖``.

    Each clip's :func:`expression_features` are averaged over its frames with a face (the
    clips need not be aligned: the real recording is another take). 1 = no closer to the real
    recording than the input, 0 = its expression.
    """
    f_in, f_out, f_real = (np.nanmean(expression_features(x), axis=0)
                           for x in (input_lm, output_lm, real_lm))
    den = float(np.linalg.norm(f_in - f_real))
    return float(np.linalg.norm(f_out - f_real) / den) if den > 0 else float("nan")


def inner_lip_luma(frames: Sequence[np.ndarray], landmarks: np.ndarray, *,
                   min_pixels: int = 20) -> float:
    """Mean luma (Rec. 601, 0..255) inside the inner-lip contour, over the frames where it
    covers at least ``min_pixels``: what shows between the lips (teeth are bright, a shut or
    dark mouth is not).

    Parameters
    ----------
    frames : sequence of (H, W, 3) uint8 RGB ndarray
    landmarks : (T, 468, 2) ndarray
        x, y pixels; NaN rows where no face was found (skipped).
    """
    inner = list(mesh.REGIONS["inner_lips"])
    values = []
    for img, lm in zip(frames, np.asarray(landmarks), strict=False):
        if np.isnan(lm[0, 0]):
            continue
        mask = np.zeros(img.shape[:2], np.uint8)
        cv2.fillPoly(mask, [np.round(lm[inner]).astype(np.int32)], 1)
        sel = mask > 0
        if int(sel.sum()) < min_pixels:
            continue
        luma = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        values.append(float(luma[sel].mean()))
    return float(np.mean(values)) if values else float("nan")
