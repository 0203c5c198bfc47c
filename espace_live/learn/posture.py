"""The head's posture as part of y (DESIGN §1, "Head posture belongs to the style").

A frame's pose is the similarity that maps the appearance model's reference frame to the image
(:func:`~espace_live.learn.appearance.normalise`). Its *posture* is that pose relative to the
head's recent rest, in the face's frame: ``(log scale, rotation, x, y)`` with the translation of
the pose points' centre in IOD units along the rest's own axes. The rest is an exponential
running mean of the poses (:data:`REST_FRAMES`), the same causal filter over a training take as
over a live stream: the posture is the head's motion with what is said, never a constant offset
between takes (which a camera placed anew for each take would make meaningless) nor the slow
drift of a head or a hand-held camera.

A predicted change of posture moves the whole head: :func:`head_similarity` turns it into the
image similarity the synthesis applies about the pose points' centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from espace_live.learn.appearance import AppearanceModel
from espace_live.learn.shape_pose import high_pass, runs

__all__ = ["POSTURE_DIMS", "TRAINING_HIGH_PASS_S", "PostureFrame", "RunningRest", "head_similarity",
           "posture_codes", "posture_frame", "rest_of", "take_postures", "training_postures"]

#: log scale, rotation (radians), x and y (IOD).
POSTURE_DIMS = 4
#: The rest follows the poses with this time constant in frames (0.5 s at 30 fps): slow enough
#: to keep a nod on a stressed syllable or a drop in a pause, fast enough to let a drifting
#: camera or head go.
REST_FRAMES = 15


@dataclass(frozen=True)
class PostureFrame:
    """Where postures are measured: a reference-frame point (the pose points' centre) and the
    reference frame's IOD in pixels."""

    point: tuple[float, float]
    iod: float


def posture_frame(model: AppearanceModel) -> PostureFrame:
    """The frame a model's postures are measured in: the centre of its pose points and its IOD,
    in its reference frame."""
    ref = np.asarray(model.ref_shape, np.float64)
    pos = {int(v): i for i, v in enumerate(model.subset)}
    pts = ref[[pos[p] for p in model.pose_points if p in pos]]
    iod = float(np.linalg.norm(ref[pos[33]] - ref[pos[263]]))
    c = pts.mean(axis=0)
    return PostureFrame(point=(float(c[0]), float(c[1])), iod=iod)


def _parts(poses: np.ndarray, frame: PostureFrame) -> tuple[np.ndarray, np.ndarray,
                                                            np.ndarray]:
    """(T,) log scale, (T,) angle, (T, 2) image position of the frame's point."""
    p = np.asarray(poses, np.float64).reshape(-1, 2, 3)
    a = p[:, :, :2]
    scale = np.sqrt(np.abs(np.linalg.det(a)))
    angle = np.arctan2(a[:, 1, 0], a[:, 0, 0])
    centre = a @ np.asarray(frame.point, np.float64) + p[:, :, 2]
    return np.log(np.maximum(scale, 1e-12)), angle, centre


def rest_of(poses: np.ndarray, frame: PostureFrame) -> np.ndarray:
    """(4,) the mean posture of a take's (T, 2, 3) poses (NaN rows left out): log scale,
    angle, centre x, y in image pixels."""
    ls, ang, c = _parts(poses, frame)
    ok = np.isfinite(ls) & np.isfinite(ang) & np.isfinite(c).all(axis=1)
    if not ok.any():
        return np.full(4, np.nan)
    # Angles averaged as unit vectors (a head near ±π would otherwise average to 0).
    mean_angle = np.arctan2(np.sin(ang[ok]).mean(), np.cos(ang[ok]).mean())
    return np.array([ls[ok].mean(), mean_angle, *c[ok].mean(axis=0)])


def posture_codes(poses: np.ndarray, rest: np.ndarray, frame: PostureFrame) -> np.ndarray:
    """(T, 4) float64 postures of (T, 2, 3) poses about ``rest`` (from :func:`rest_of`)."""
    ls, ang, c = _parts(poses, frame)
    r_ls, r_ang, rx, ry = (float(v) for v in rest)
    s_rest = np.exp(r_ls) * frame.iod
    cos, sin = np.cos(r_ang), np.sin(r_ang)
    d = c - np.array([rx, ry])
    out = np.empty((len(ls), 4))
    out[:, 0] = ls - r_ls
    out[:, 1] = np.angle(np.exp(1j * (ang - r_ang)))
    out[:, 2] = (cos * d[:, 0] + sin * d[:, 1]) / s_rest  # along the rest's own axes
    out[:, 3] = (-sin * d[:, 0] + cos * d[:, 1]) / s_rest
    return out


def head_similarity(delta: np.ndarray, pose: np.ndarray, frame: PostureFrame) -> np.ndarray:
    """(2, 3) float64 image similarity that changes a face at ``pose`` by the posture ``delta``
    (4,): scale and rotation about the pose points' centre, then its shift (IOD along the face's
    own axes)."""
    ls, rot, tx, ty = (float(v) for v in delta)
    p = np.asarray(pose, np.float64)
    a = p[:, :2]
    scale = float(np.sqrt(abs(np.linalg.det(a))))
    angle = float(np.arctan2(a[1, 0], a[0, 0]))
    centre = a @ np.asarray(frame.point, np.float64) + p[:, 2]
    k = np.exp(ls)
    r = k * np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]])
    unit = scale * frame.iod
    shift = unit * np.array([np.cos(angle) * tx - np.sin(angle) * ty,
                             np.sin(angle) * tx + np.cos(angle) * ty])
    out = np.empty((2, 3))
    out[:, :2] = r
    out[:, 2] = centre + shift - r @ centre
    return out


#: The training postures' high-pass (seconds): a take's posture is its head pose about a centred
#: moving mean over this window. A camera (or a head) that drifts below ≈ 0.4 Hz leaves ≈ 4 %
#: of its motion in it, against ≈ 70 % in a causal 0.5 s running rest — which on the synthetic
#: takes left a camera's motion several times the style's own in every training posture.
TRAINING_HIGH_PASS_S = 0.5


def training_postures(poses: np.ndarray, frame: PostureFrame, *, fps: float,
                      high_pass_s: float = TRAINING_HIGH_PASS_S) -> np.ndarray:
    """(T, 4) postures of a take's (T, 2, 3) poses for training: about the take's mean, minus
    their centred moving mean over ``high_pass_s`` (NaN where a frame has no pose; each run of
    frames with a face on its own). Only predicted, never read at run time (the content
    estimate ignores the posture block), so it need not be causal."""
    p = np.asarray(poses, np.float64)
    out = np.full((len(p), POSTURE_DIMS), np.nan)
    valid = np.asarray(np.isfinite(p).all(axis=(1, 2)))
    window = max(3, round(high_pass_s * float(fps)))
    for lo, hi in runs(valid):
        codes = posture_codes(p[lo:hi], rest_of(p[lo:hi], frame), frame)
        out[lo:hi] = high_pass(codes, min(window, hi - lo))
    return out


def take_postures(poses: np.ndarray, frame: PostureFrame) -> np.ndarray:
    """(T, 4) postures of a take's (T, 2, 3) poses in order, as :class:`RunningRest` measures a
    live stream (NaN where a frame has no pose; the rest restarts after a gap)."""
    rest = RunningRest(frame)
    out = np.full((len(poses), POSTURE_DIMS), np.nan)
    for i, pose in enumerate(np.asarray(poses, np.float64)):
        if not np.isfinite(pose).all():
            rest.reset()
            continue
        out[i] = rest.update(pose)
    return out


class RunningRest:
    """A stream's rest posture: the running mean of its poses, exponentially weighted with
    :data:`REST_FRAMES` frames once that many have been seen."""

    def __init__(self, frame: PostureFrame) -> None:
        self.frame = frame
        self._n = 0
        self._sum = np.zeros(5)  # log scale, cos, sin, x, y

    def reset(self) -> None:
        self._n = 0
        self._sum[:] = 0.0

    def update(self, pose: np.ndarray) -> np.ndarray:
        """Take one (2, 3) pose in; the (4,) posture of it about the rest so far."""
        ls, ang, c = _parts(pose, self.frame)
        v = np.array([ls[0], np.cos(ang[0]), np.sin(ang[0]), c[0, 0], c[0, 1]])
        self._n = min(self._n + 1, REST_FRAMES)
        self._sum += (v - self._sum) / self._n
        m = self._sum
        rest = np.array([m[0], np.arctan2(m[2], m[1]), m[3], m[4]])
        return posture_codes(pose, rest, self.frame)[0]
