"""Checks of synthetic clips against their ground truth (used by tests and ``bench synth``).

- :func:`landmark_agreement`: our landmarker on decoded frames against the sidecar, on the mesh
  subset, in units of the truth's IOD; and the detection rate.
- :func:`mouth_sync`: the detected inner-lip opening (p13–p14) against the jaw parameter, and
  the share of p/b/m phonemes at which the detected lips close.
- :func:`offset_share`: how much of the landmark difference between two styles at equal
  content time is a constant offset (camera similarity removed).
- :func:`linear_stretch_error`: DESIGN §3.5's alignment error of a uniform time scale between
  two takes.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from espace_live.face import mesh

__all__ = [
    "decode_frames",
    "detect_landmarks",
    "landmark_agreement",
    "linear_stretch_error",
    "mouth_sync",
    "offset_share",
    "pbm_frames",
    "to_rest",
]

#: Detected lips count as closed below this share of IOD (p13–p14). Our landmarker reads
#: 1.5–3 % on this actor's closed lips and 8–15 % on open vowels.
CLOSED_IOD = 0.035


def decode_frames(path: str | Path) -> Iterator[np.ndarray]:
    """Decoded RGB frames (H, W, 3) uint8 of a video file."""
    import av

    with av.open(str(path)) as c:
        for f in c.decode(video=0):
            yield f.to_ndarray(format="rgb24")


def detect_landmarks(
    frames: Iterator[np.ndarray], *, tracking: bool = True, truth: np.ndarray | None = None
) -> np.ndarray:
    """(T, 468, 2) float32 landmarks per frame, NaN where no face is found.

    The largest face, or with ``truth`` ((T, 468, 2)) the face whose centre is nearest the
    truth's (so a second person in the frame is not taken for the actor).
    """
    from espace_live.face.landmarker import FaceLandmarker

    lm = FaceLandmarker(tracking=tracking)
    out = []
    for i, f in enumerate(frames):
        faces = lm.process(f)
        if not faces:
            out.append(np.full((468, 2), np.nan, np.float32))
            continue
        pick = faces[0]
        if truth is not None and len(faces) > 1:
            c = truth[i].mean(axis=0)
            pick = min(faces, key=lambda fc: float(np.linalg.norm(fc.landmarks.mean(0) - c)))
        out.append(pick.landmarks)
    return np.asarray(out, np.float32).reshape(-1, 468, 2)


def landmark_agreement(detected: np.ndarray, truth: np.ndarray, visible: np.ndarray) -> dict:
    """Error of detected landmarks on the mesh subset, per frame, in units of the truth's IOD.

    Returns
    -------
    dict
        ``frame_error`` (T,) mean point error per frame (NaN where nothing was detected);
        ``median``, ``p99`` of all point errors over visible detected frames (share of IOD);
        ``detection_rate`` over visible frames; ``false_rate`` over frames not visible.
    """
    found = ~np.isnan(detected[:, 0, 0])
    iod = np.asarray(mesh.iod(truth))
    err = np.linalg.norm(mesh.subset(detected) - mesh.subset(truth), axis=-1) / iod[:, None]
    use = found & visible
    pts = err[use].ravel()
    return {
        "frame_error": np.where(found, np.nanmean(np.where(found[:, None], err, 0.0), 1), np.nan),
        "median": float(np.median(pts)) if pts.size else float("nan"),
        "p99": float(np.percentile(pts, 99)) if pts.size else float("nan"),
        "detection_rate": float(found[visible].mean()) if visible.any() else float("nan"),
        "false_rate": float(found[~visible].mean()) if (~visible).any() else 0.0,
    }


def pbm_frames(phonemes: np.ndarray, times: np.ndarray, fps: float, n: int) -> list[np.ndarray]:
    """Frame indices within each p/b/m phoneme (at least the nearest frame)."""
    out = []
    for sym, (a, b) in zip(phonemes, times, strict=True):
        if sym.strip("'Ëˌ,:") not in ("p", "b", "m"):
            continue
        lo, hi = int(np.ceil(a * fps)), int(np.floor(b * fps))
        idx = np.arange(lo, hi + 1) if hi >= lo else np.array([round(0.5 * (a + b) * fps)])
        out.append(idx[(idx >= 0) & (idx < n)])
    return [i for i in out if i.size]


def mouth_sync(detected: np.ndarray, sidecar: dict) -> dict:
    """Jaw correlation and p/b/m closure rate measured on detected landmarks.

    ``sidecar`` is the loaded ``.npz`` (a mapping). Frames with no detection are skipped.
    """
    found = ~np.isnan(detected[:, 0, 0]) & sidecar["visible"]
    names = list(sidecar["rig_names"])
    jaw = sidecar["rig"][:, names.index("jaw")]
    opening = np.asarray(mesh.mouth_opening(detected)) / np.asarray(mesh.iod(detected))
    corr = float(np.corrcoef(opening[found], jaw[found])[0, 1])
    fps = float(sidecar["fps"])
    closed = []
    for idx in pbm_frames(sidecar["phonemes"], sidecar["phoneme_times"], fps, len(jaw)):
        idx = idx[found[idx]]
        if idx.size:
            closed.append(bool(opening[idx].min() < CLOSED_IOD))
    return {
        "jaw_correlation": corr,
        "pbm_closure_rate": float(np.mean(closed)) if closed else float("nan"),
        "pbm_count": len(closed),
    }


def to_rest(landmarks: np.ndarray, camera: np.ndarray) -> np.ndarray:
    """(T, 468, 2) output pixels → photo pixels through the inverse of each frame's camera."""
    a = camera[:, :, :2].astype(np.float64)
    inv = np.linalg.inv(a)
    d = landmarks.astype(np.float64) - camera[:, None, :, 2]
    return np.einsum("tij,tnj->tni", inv, d)


def offset_share(
    lm_a: np.ndarray,
    cam_a: np.ndarray,
    ct_a: np.ndarray,
    lm_b: np.ndarray,
    cam_b: np.ndarray,
    ct_b: np.ndarray,
    *,
    iod: float,
) -> dict:
    """Constant-offset share of a style difference.

    Frames of take A are matched to frames of take B at equal content time (nearest frame; only
    frames where content time moves, i.e. outside pauses); the camera similarity is removed
    from both; ``d_t`` is the (468, 2) difference in units of the rest IOD.

    Returns
    -------
    dict
        ``mean_energy_share`` = T‖mean d‖² / Σ‖d_t‖²; ``rms_iod`` = sqrt(Σ‖d_t‖² / (T·468)).
    """
    ra, rb = to_rest(lm_a, cam_a), to_rest(lm_b, cam_b)
    moving = np.r_[np.diff(ct_a) > 1e-9, False]
    ia = np.nonzero(moving)[0]
    ib = np.clip(np.searchsorted(ct_b, ct_a[ia]), 0, len(ct_b) - 1)
    d = (ra[ia] - rb[ib]) / iod
    total = float((d**2).sum())
    mean = d.mean(axis=0)
    return {
        "mean_energy_share": float(len(d) * (mean**2).sum() / max(total, 1e-12)),
        "rms_iod": float(np.sqrt(total / (len(d) * d.shape[1]))),
        "frames": len(d),
    }


def linear_stretch_error(ct: np.ndarray, ct_ref: np.ndarray, fps: float) -> float:
    """Mean alignment error (frames) of mapping a take onto a reference by one time scale.

    The scale maps the take's speech (first to last frame where content time moves) onto the
    reference's; the error is ``fps · |ct_ref[path(i)] − ct[i]|`` over frames outside pauses.
    """

    def span(c: np.ndarray) -> tuple[int, int]:
        mv = np.nonzero(np.diff(c) > 1e-9)[0]
        return int(mv[0]), int(mv[-1] + 1)

    a0, a1 = span(ct)
    b0, b1 = span(ct_ref)
    moving = np.r_[np.diff(ct) > 1e-9, False]
    i = np.nonzero(moving)[0]
    j = np.clip(
        np.round(b0 + (i - a0) * (b1 - b0) / max(a1 - a0, 1)).astype(int), 0, len(ct_ref) - 1
    )
    return float(np.mean(fps * np.abs(ct_ref[j] - ct[i])))
