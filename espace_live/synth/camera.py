"""Head and camera motion and brightness drift of a synthetic clip.

Motion is a 2-D similarity per frame from the photo's pixels to the output frame: a base
placement (the face centred, its height a set share of the frame height, or a set width for
small faces) composed with smooth random rotation (within ±8°), translation and scale (within
±5 %). Each is a sum of a few slow sinusoids with seeded frequencies and phases, so motion is
smooth and the same seed gives the same path in every ``--as`` rendering.
"""

from __future__ import annotations

import numpy as np

from espace_live.face import mesh

from .rig import Rig

__all__ = ["base_placement", "brightness_drift", "camera_path", "smooth_signal"]


def smooth_signal(n: int, fps: float, rng: np.random.Generator, *, fmax: float = 0.4) -> np.ndarray:
    """(n,) smooth zero-mean signal in [-1, 1]: three sinusoids of 0.05–fmax Hz."""
    t = np.arange(n) / fps
    f = rng.uniform(0.05, fmax, 3)
    ph = rng.uniform(0, 2 * np.pi, 3)
    a = rng.uniform(0.5, 1.0, 3)
    z = (a[:, None] * np.sin(2 * np.pi * f[:, None] * t[None] + ph[:, None])).sum(0)
    return z / a.sum()


def base_placement(
    rig: Rig,
    size: tuple[int, int],
    *,
    face_height: float = 0.40,
    face_width_px: float | None = None,
    centre: tuple[float, float] = (0.5, 0.48),
) -> np.ndarray:
    """(2, 3) similarity placing the rest face in a frame of ``size`` (W, H).

    ``face_height`` is the share of the frame height from p10 to p152; ``face_width_px``, when
    given, sets the face width (p234 to p454) in pixels instead.
    """
    lm = rig.photo_rest.astype(np.float64)
    w, h = size
    if face_width_px is not None:
        s = face_width_px / float(lm[454, 0] - lm[234, 0])
    else:
        s = face_height * h / float(lm[152, 1] - lm[10, 1])
    c = lm[mesh.REGIONS["face_oval"]].mean(axis=0)
    return np.array([[s, 0.0, centre[0] * w - s * c[0]], [0.0, s, centre[1] * h - s * c[1]]])


def camera_path(
    rig: Rig,
    n: int,
    *,
    fps: float,
    size: tuple[int, int],
    seed: int,
    base: np.ndarray | None = None,
    max_rotation_deg: float = 8.0,
    max_scale: float = 0.05,
    max_shift: float = 0.04,
) -> np.ndarray:
    """(n, 2, 3) float64 similarities, photo pixels → output pixels.

    Rotation and scale act about the face centre; shifts are a share of the frame height.
    """
    rng = np.random.default_rng([int(seed), 0xCA3])
    m0 = base_placement(rig, size) if base is None else np.asarray(base, np.float64)
    lm = rig.photo_rest.astype(np.float64)
    c = lm[mesh.REGIONS["face_oval"]].mean(axis=0)
    pc = m0[:, :2] @ c + m0[:, 2]  # face centre in the frame
    ang = np.deg2rad(max_rotation_deg) * 0.95 * smooth_signal(n, fps, rng, fmax=0.35)
    sc = 1.0 + max_scale * 0.95 * smooth_signal(n, fps, rng, fmax=0.2)
    h = size[1]
    tx = max_shift * h * smooth_signal(n, fps, rng, fmax=0.3)
    ty = 0.6 * max_shift * h * smooth_signal(n, fps, rng, fmax=0.3)
    cos, sin = np.cos(ang) * sc, np.sin(ang) * sc
    a = np.empty((n, 2, 2))
    a[:, 0, 0], a[:, 0, 1], a[:, 1, 0], a[:, 1, 1] = cos, -sin, sin, cos
    out = np.empty((n, 2, 3))
    out[:, :, :2] = a @ m0[:, :2]
    # Rotate and scale about the face centre pc, then shift.
    out[:, :, 2] = (a @ (m0[:, 2] - pc)) + pc + np.stack([tx, ty], 1)
    return out


def brightness_drift(n: int, *, fps: float, seed: int, amount: float = 0.06) -> np.ndarray:
    """(n,) brightness gain around 1, slowly drifting by up to ±``amount``."""
    rng = np.random.default_rng([int(seed), 0xB81])
    return 1.0 + amount * smooth_signal(n, fps, rng, fmax=0.15)
