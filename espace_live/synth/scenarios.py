"""Scenarios of DESIGN §3.3: how a clip departs from a plain talking head.

- ``talk``: the actor talking, with the smooth head and camera motion of :mod:`.camera`;
- ``leave-return``: the face leaves the frame sideways (from 30 % of the clip) and comes back
  (by 70 %);
- ``two-faces``: a second, different person (the cameraman of ``skimage.data.camera()``)
  beside the actor;
- ``stranger``: that second person alone (the actor is not in the frame);
- ``occlude``: a hand-like shape over the mouth from 35 % to 65 % of the clip;
- ``light-jump``: sudden exposure changes (× 1.5 at 45 %, × 0.65 at 75 %);
- ``small``: the face ≈ 80 px wide.

A :class:`Plan` holds the camera path and gain and an optional overlay drawn into each frame
before gain and noise, and says per frame whether the actor is ``visible``: at least 90 % of
the face hull inside the frame and unoccluded.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
from skimage import data as skdata

from espace_live.errors import UsageError

from .camera import base_placement, brightness_drift, camera_path
from .rig import Rig

__all__ = ["SCENARIOS", "Plan", "plan_scenario", "visible_fraction"]

SCENARIOS: tuple[str, ...] = (
    "talk",
    "leave-return",
    "two-faces",
    "stranger",
    "occlude",
    "light-jump",
    "small",
)

Overlay = Callable[[np.ndarray, np.ndarray, int], "np.ndarray | None"]


@dataclass
class Plan:
    """What a scenario does to a clip.

    Attributes
    ----------
    camera : (T, 2, 3) float64 ndarray
        Photo pixels → output pixels.
    gain : (T,) float64 ndarray
        Brightness gain.
    overlay : callable or None
        ``overlay(frame, landmarks, index)`` draws into the frame in place and returns the
        (H, W) uint8 mask of pixels it covered over the actor (occluders), or None.
    actor_shown : bool
        False when the actor is not in the clip at all (``stranger``).
    """

    camera: np.ndarray
    gain: np.ndarray
    overlay: Overlay | None = None
    actor_shown: bool = True
    notes: dict[str, float] = field(default_factory=dict)


def _ease(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _cameraman(scale: float) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """The cameraman's head and shoulders, RGB with a soft alpha, and his face centre in it."""
    img = skdata.camera()
    crop = img[30:250, 140:310]
    rgb = np.repeat(crop[..., None], 3, axis=2)
    rgb = cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    h, w = rgb.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    r = ((xx - 0.5 * w) / (0.5 * w)) ** 2 + ((yy - 0.5 * h) / (0.5 * h)) ** 2
    alpha = np.clip((1.0 - r) / 0.25, 0, 1).astype(np.float32)
    return rgb, alpha, ((226 - 140) * scale, (160 - 30) * scale)


def _paste(frame: np.ndarray, rgb: np.ndarray, alpha: np.ndarray, x: int, y: int) -> None:
    h, w = rgb.shape[:2]
    fh, fw = frame.shape[:2]
    x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + w, fw), min(y + h, fh)
    if x1 <= x0 or y1 <= y0:
        return
    a = alpha[y0 - y : y1 - y, x0 - x : x1 - x, None]
    src = rgb[y0 - y : y1 - y, x0 - x : x1 - x]
    region = frame[y0:y1, x0:x1]
    region[...] = (region * (1 - a) + src * a + 0.5).astype(np.uint8)


def _hand_polygons(lm: np.ndarray) -> list[np.ndarray]:
    """Palm and fingers over the mouth, in frame pixels, from the frame's landmarks."""
    iod = float(np.linalg.norm(lm[263] - lm[33]))
    ex = (lm[263] - lm[33]) / iod
    ey = np.array([-ex[1], ex[0]])
    centre = 0.5 * (lm[13] + lm[14]) + 0.35 * iod * ey
    polys = []
    t = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    palm = centre + 0.55 * iod * np.cos(t)[:, None] * ex + 0.42 * iod * np.sin(t)[:, None] * ey
    polys.append(palm)
    for k, (dx, length) in enumerate(((-0.42, 0.55), (-0.14, 0.72), (0.14, 0.75), (0.42, 0.62))):
        base = centre + dx * iod * ex - 0.2 * iod * ey
        tip = base - length * iod * ey + (0.05 * (k - 1.5)) * iod * ex
        half = 0.13 * iod
        cap = np.concatenate(
            [
                base + half * ex,
                tip + half * ex,
                tip - half * 0.7 * ey,
                tip - half * ex,
                base - half * ex,
            ]
        ).reshape(-1, 2)
        polys.append(cap)
    return polys


def _occluder(n: int, fps: float) -> Overlay:
    a, b = int(0.35 * n), int(0.65 * n)
    ramp = max(int(0.3 * fps), 1)

    def draw(frame: np.ndarray, lm: np.ndarray, i: int) -> np.ndarray | None:
        if not a - ramp <= i < b + ramp:
            return None
        # The hand slides up from below the chin, stays, then drops away.
        k = min(1.0, (i - (a - ramp)) / ramp, (b + ramp - i) / ramp)
        iod = float(np.linalg.norm(lm[263] - lm[33]))
        shift = np.array([0.0, (1.0 - _ease(np.array(k))) * 2.5 * iod])
        mask = np.zeros(frame.shape[:2], np.uint8)
        for poly in _hand_polygons(lm):
            cv2.fillPoly(mask, [np.round((poly + shift) * 4).astype(np.int32)], 255, cv2.LINE_AA, 2)
        alpha = cv2.GaussianBlur(mask, (0, 0), 0.8).astype(np.float32)[..., None] / 255.0
        h = frame.shape[0]
        shade = np.linspace(1.05, 0.85, h, dtype=np.float32)[:, None, None]
        skin = np.array([214.0, 164.0, 140.0], np.float32) * shade
        frame[...] = (frame * (1 - alpha) + skin * alpha + 0.5).astype(np.uint8)
        return mask

    return draw


def plan_scenario(
    name: str, rig: Rig, n: int, *, fps: float, size: tuple[int, int], seed: int,
    face_height: float = 0.40, centre: tuple[float, float] = (0.5, 0.48),
) -> Plan:
    """The :class:`Plan` of scenario ``name`` for a clip of ``n`` frames; ``face_height`` and
    ``centre`` frame the actor (:func:`~.camera.base_placement`) where the scenario does not
    set its own framing."""
    if name not in SCENARIOS:
        raise UsageError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    w, h = size
    gain = brightness_drift(n, fps=fps, seed=seed)
    if name == "small":
        base = base_placement(rig, size, face_width_px=80.0)
        return Plan(camera_path(rig, n, fps=fps, size=size, seed=seed, base=base), gain)
    if name == "two-faces":
        base = base_placement(rig, size, face_height=0.3, centre=(0.72, 0.5))
        cam = camera_path(rig, n, fps=fps, size=size, seed=seed, base=base, max_shift=0.02)
        face_w = base[0, 0] * float(rig.photo_rest[454, 0] - rig.photo_rest[234, 0])
        rgb, alpha, (fx, fy) = _cameraman(face_w / 71.0)
        x, y = round(0.26 * w - fx), round(0.5 * h - fy)
        rng = np.random.default_rng([int(seed), 0x2F])
        wob = rng.uniform(0.1, 0.3)

        def second(frame: np.ndarray, lm: np.ndarray, i: int) -> None:
            dx = round(0.02 * w * float(np.sin(2 * np.pi * wob * i / fps)))
            _paste(frame, rgb, alpha, x + dx, y)
            return None

        return Plan(cam, gain, overlay=second)
    own = base_placement(rig, size, face_height=face_height, centre=centre)
    cam = camera_path(rig, n, fps=fps, size=size, seed=seed, base=own)
    if name == "stranger":
        base = own
        face_w = base[0, 0] * float(rig.photo_rest[454, 0] - rig.photo_rest[234, 0])
        s = face_w / 71.0
        img = np.repeat(skdata.camera()[..., None], 3, axis=2)
        m = np.array([[s, 0, 0.5 * w - s * 226], [0, s, 0.48 * h - s * 160]])
        scene = cv2.warpAffine(
            img, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
        )

        def alone(frame: np.ndarray, lm: np.ndarray, i: int) -> None:
            frame[...] = scene
            return None

        return Plan(cam, gain, overlay=alone, actor_shown=False)
    if name == "leave-return":
        t = np.arange(n) / max(n - 1, 1)
        out = _ease((t - 0.3) / 0.12) - _ease((t - 0.58) / 0.12)
        cam = cam.copy()
        cam[:, 0, 2] += out * 1.0 * w
        return Plan(cam, gain)
    if name == "occlude":
        return Plan(cam, gain, overlay=_occluder(n, fps))
    if name == "light-jump":
        gain = gain.copy()
        gain[int(0.45 * n) :] *= 1.5
        gain[int(0.75 * n) :] *= 0.65 / 1.5
        return Plan(cam, gain)
    return Plan(cam, gain)


def visible_fraction(
    landmarks: np.ndarray, size: tuple[int, int], occluder: np.ndarray | None = None
) -> float:
    """Share of the face hull (of (468, 2) landmarks) inside the frame and not occluded."""
    w, h = size
    hull = cv2.convexHull(np.asarray(landmarks, np.float32)).reshape(-1, 2)
    area = float(cv2.contourArea(hull))
    if area <= 1.0:
        return 0.0
    x0, y0 = np.floor(hull.min(0)).astype(int)
    x1, y1 = np.ceil(hull.max(0)).astype(int) + 1
    bw, bh = x1 - x0, y1 - y0
    mask = np.zeros((bh, bw), np.uint8)
    cv2.fillConvexPoly(mask, np.round((hull - [x0, y0]) * 4).astype(np.int32), 1, cv2.LINE_8, 2)
    total = max(int(mask.sum()), 1)
    cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if cx1 <= cx0 or cy1 <= cy0:
        return 0.0
    sub = mask[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0]
    inside = int(sub.sum())
    if occluder is not None:
        occ = occluder[cy0:cy1, cx0:cx1] > 127
        inside -= int(sub[occ].sum())
    return inside / total
