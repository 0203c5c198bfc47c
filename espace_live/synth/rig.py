"""The synthetic actor's rig: the astronaut photo, its landmarks, and a linear deformation model.

The rig data (``data/astronaut_rig.npz``, made by ``tools/make_rig.py``) is our landmarker's 468
points on the undeformed ``skimage.data.astronaut()``, a ring of anchors around the head and on
the border of a padded canvas, and a fixed triangulation over all of them with the inner-lip gap
left open.

Deformations are displacement fields on those points (landmarks and anchors), one per
anatomical control, built once from smooth weights in a face frame (origin at the mouth centre,
x along the eye line, units of IOD). A shape is ``rest + Σ c_k · basis_k`` (see :func:`deform`).
The photo smiles with its teeth showing; ``rest`` already has the lips closed (the inner-lip
contours meet on the mouth line) and the controls are relative to that, with ``smile = 0`` the
photo's own smile (styles un-smile it with a negative value).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from espace_live.face import mesh

from .actors import actor_photo, get_actor

__all__ = ["CONTROLS", "JAW_DROP", "POSTURE_WEIGHT", "Rig", "deform", "load_rig", "photo"]

#: How much of the head's posture each kind of rig point follows: landmarks and the ring round
#: the head (hair, ears) fully, the outer ring partly, the canvas border not at all, so a
#: posture change fades out into the background (DESIGN §1, "Head posture belongs to the style").
POSTURE_WEIGHT = {0: 1.0, 1: 1.0, 2: 0.35, 3: 0.0}

#: Shape controls, the columns of a control vector (see :func:`deform`).
CONTROLS: tuple[str, ...] = (
    "jaw",  # lower lip and chin down (1 = wide open)
    "lip_close",  # lower lip back up to the mouth line while the chin stays (closures)
    "lip_width",  # corners out (+) / in (−)
    "rounding",  # corners in, lips rounder
    "protrusion",  # lips forward: the mouth grows a little
    "press",  # lips pressed thin
    "lip_teeth",  # f/v: upper lip up, lower lip up to the upper teeth
    "smile",  # corners up and out, cheeks up, lower lids up (0 = the photo's smile)
    "upper_lip_raise",  # upper lip up: teeth shown
    "brow_raise",
    "brow_furrow",  # inner brows down and together
    "brow_inner_raise",  # the sad brow
    "eye_close",  # upper lid down (1 closed, negative wider)
    "lower_lid_raise",  # squint
    "cheek_raise",  # cheeks and the nasolabial region up and out (zygomaticus, without the corners)
    "chin_raise",  # the chin boss up and the lower lip pushed up a little (mentalis: pout, doubt)
    "nostril_flare",  # nose wings out
    "head_pitch",  # chin up (+) / down (−) by ≈ 0.1 rad: the face's relief seen from a new angle
)

#: Lower-lip drop at ``jaw = 1``, in IOD.
JAW_DROP = 0.30

UPPER_INNER = (78, 191, 80, 81, 82, 13, 312, 311, 310, 415, 308)
LOWER_INNER = (78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308)
UPPER_OUTER = (61, 185, 40, 39, 37, 0, 267, 269, 270, 409, 291)
LOWER_OUTER = (61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291)
# Eyes in the image's left-to-right order: (upper lid, lower lid), corners included.
EYES = (
    ((33, 246, 161, 160, 159, 158, 157, 173, 133), (33, 7, 163, 144, 145, 153, 154, 155, 133)),
    ((362, 398, 384, 385, 386, 387, 388, 466, 263), (362, 382, 381, 380, 374, 373, 390, 249, 263)),
)
INNER_BROWS = (107, 66, 55, 65, 336, 296, 285, 295)


@dataclass(frozen=True, eq=False)
class Rig:
    """The actor: rest shape, anchors, triangles and deformation bases, in photo pixels.

    Attributes
    ----------
    photo_rest : (468, 2) float32 ndarray
        Landmarks of the undeformed photo (x, y pixels), as our landmarker found them.
    rest : (N, 2) float32 ndarray
        Rest shape with the lips closed: 468 landmarks then the anchors (photo pixels).
    src : (N, 2) float32 ndarray
        Where each point is in the photo (the warp's source): landmarks then anchors.
    triangles : (M, 3) int32 ndarray
        Over the N points; none spans the inner-lip gap.
    bases : (K, N, 2) float32 ndarray
        Displacement per unit of each control in :data:`CONTROLS`, photo pixels.
    pad : int
        Canvas padding on each side of the photo.
    origin : (2,) float64 ndarray
        Face frame origin (the mouth centre) in photo pixels.
    axes : (2, 2) float64 ndarray
        Columns: the face frame's x and y axes in photo pixels per IOD.
    iod : float
        Inter-ocular distance of the photo, pixels.
    actor : str
        The actor's name (:mod:`.actors`).
    posture_weight : (N,) float32 ndarray
        How much of a head posture change each point follows (:data:`POSTURE_WEIGHT`).
    """

    photo_rest: np.ndarray
    rest: np.ndarray
    src: np.ndarray
    triangles: np.ndarray
    bases: np.ndarray
    pad: int
    origin: np.ndarray
    axes: np.ndarray
    iod: float
    actor: str = "astronaut"
    posture_weight: np.ndarray | None = None

    def to_local(self, points: np.ndarray) -> np.ndarray:
        """Photo pixels (..., 2) → face frame (IOD units, y down)."""
        return (np.asarray(points, np.float64) - self.origin) @ np.linalg.inv(self.axes).T

    def to_photo(self, local: np.ndarray) -> np.ndarray:
        """Face frame (..., 2) → photo pixels."""
        return np.asarray(local, np.float64) @ self.axes.T + self.origin


def deform(rig: Rig, controls: np.ndarray, *, out: np.ndarray | None = None) -> np.ndarray:
    """Shape for control values.

    Parameters
    ----------
    controls : (K,) ndarray
        Values in :data:`CONTROLS` order.
    out : (N, 2) float32 ndarray, optional

    Returns
    -------
    (N, 2) float32 ndarray
        Landmarks then anchors, photo pixels.
    """
    c = np.asarray(controls, np.float32)
    flat = rig.bases.reshape(len(CONTROLS), -1)
    res = (rig.rest.reshape(-1) + c @ flat).reshape(-1, 2)
    if out is None:
        return res.astype(np.float32)
    out[...] = res
    return out


def photo(actor: str | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB, read-only: the actor's photograph (default the astronaut)."""
    return actor_photo(get_actor(actor).name)


# -- building the fields ---------------------------------------------------------------------


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(z, -40, 40)))


def _curve(local: np.ndarray, idx: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    pts = local[list(idx)]
    order = np.argsort(pts[:, 0])
    return pts[order, 0], pts[order, 1]


def _gauss_set(p: np.ndarray, centres: np.ndarray, sigma: float) -> np.ndarray:
    d2 = ((p[:, None, :] - centres[None, :, :]) ** 2).sum(-1).min(axis=1)
    return np.exp(-0.5 * d2 / sigma**2)


def _build(
    lm: np.ndarray, anchors: np.ndarray, kinds: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    iod = float(mesh.iod(lm))
    ex = lm[263] - lm[33]
    ex = ex / np.linalg.norm(ex)
    axes = np.stack([ex, np.array([-ex[1], ex[0]])], axis=1) * iod
    origin = lm[list(UPPER_INNER + LOWER_INNER)].mean(axis=0)
    inv = np.linalg.inv(axes)
    loc = (lm - origin) @ inv.T
    pts = np.concatenate([lm, anchors])
    p = (pts - origin) @ inv.T  # every point in the face frame
    x, y = p[:, 0], p[:, 1]
    n = len(p)
    # Mouth geometry.
    uix, uiy = _curve(loc, UPPER_INNER)
    lix, liy = _curve(loc, LOWER_INNER)
    uox, uoy = _curve(loc, UPPER_OUTER)
    lox, loy = _curve(loc, LOWER_OUTER)
    c_in = 0.5 * (uix[-1] - uix[0])
    c_out = 0.5 * (uox[-1] - uox[0])
    xc = np.clip(x, uix[0], uix[-1])
    yu, yl = np.interp(xc, uix, uiy), np.interp(xc, lix, liy)
    ymid = 0.5 * (yu + yl)
    gap = np.maximum(yl - yu, 0.0)
    xo = np.clip(x, uox[0], uox[-1])
    thick_u = np.maximum(np.interp(xo, uix, uiy) - np.interp(xo, uox, uoy), 0.03)
    thick_l = np.maximum(np.interp(xo, lox, loy) - np.interp(xo, lix, liy), 0.03)
    beyond = np.maximum(np.abs(x) - c_in, 0.0)
    low = _sigmoid((y - ymid) / (0.006 + 0.25 * beyond))
    up = 1.0 - low
    lat_lip = np.exp(-0.5 * (beyond / 0.08) ** 2)
    above_u = np.maximum(yu - y, 0.0)  # distance above the upper inner contour
    below_l = np.maximum(y - yl, 0.0)
    band_u = np.exp(-np.maximum(above_u - thick_u, 0.0) / 0.07) * up * lat_lip
    band_l = np.exp(-np.maximum(below_l - thick_l, 0.0) / 0.07) * low * lat_lip
    # Depth within the lip: 0 on the inner contour, 1 on the outer one.
    depth_u = np.clip(above_u / thick_u, 0, 1)
    depth_l = np.clip(below_l / thick_l, 0, 1)
    outer_poly = np.concatenate([np.stack([uox, uoy], 1), np.stack([lox, loy], 1)[::-1]])
    d_mouth = np.sqrt(((p[:, None] - outer_poly[None]) ** 2).sum(-1).min(1))
    inside = (np.abs(x) < c_out) & (y > np.interp(xo, uox, uoy)) & (y < np.interp(xo, lox, loy))
    d_mouth[inside] = 0.0
    w_mouth = np.exp(-0.5 * (d_mouth / 0.11) ** 2)
    attn = np.ones(n)
    attn[len(lm) :] = np.where(kinds == 1, 0.45, 0.0)

    bases = {k: np.zeros((n, 2)) for k in CONTROLS}
    rest_d = np.zeros((n, 2))
    # The photo's lips meet on the mouth line.
    rest_d[:, 1] = 0.5 * gap * (band_u - band_l)
    # Jaw: everything below the mouth line drops, the chin a little more; fades toward the ears.
    lat_j = np.clip(1.0 - np.maximum(np.abs(x) - 0.45, 0.0) / 0.6, 0.2, 1.0)
    drop = JAW_DROP * low * lat_j * (1.0 + 0.08 * np.clip((y - ymid) / 0.6, 0, 1))
    bases["jaw"][:, 1] = drop - 0.04 * JAW_DROP * band_u
    bases["jaw"][:, 0] = -0.08 * JAW_DROP * np.clip(x / c_out, -1.5, 1.5) * low * w_mouth
    bases["lip_close"][:, 1] = -JAW_DROP * band_l
    # Width, rounding, protrusion, press.
    xs = np.clip(x / c_out, -1.3, 1.3)
    bases["lip_width"][:, 0] = 0.12 * xs * w_mouth
    bases["rounding"][:, 0] = -0.1 * xs * w_mouth
    bases["rounding"][:, 1] = 0.02 * (depth_l * band_l - depth_u * band_u)
    mc = np.array([0.0, 0.0])
    bases["protrusion"] = 0.08 * (p - mc) * w_mouth[:, None]
    # Pressing thins each lip by a share of its own thickness, so no lip folds over.
    bases["press"][:, 1] = 0.4 * (thick_u * depth_u * band_u - thick_l * depth_l * band_l)
    bases["press"][:, 0] = -0.02 * xs * w_mouth
    bases["lip_teeth"][:, 1] = -0.04 * band_u - 0.045 * band_l * (1 - 0.5 * depth_l)
    # Smile: corners up and out, cheeks and nasolabial region up, lower lids up.
    corners = loc[[61, 291, 78, 308]]
    w_c = _gauss_set(p, corners, 0.17)
    sx = np.tanh(x / 0.08)  # a smooth sign: no fold along the midline
    bases["smile"][:, 0] = 0.035 * sx * w_c
    bases["smile"][:, 1] = -0.08 * w_c
    for cx, cy, sig, dx, dy in (
        (0.55, -0.6, 0.25, 0.012, -0.06),
        (0.42, -0.28, 0.12, 0.012, -0.025),
    ):
        w = np.exp(-0.5 * (((np.abs(x) - cx) ** 2 + (y - cy) ** 2) / sig**2))
        bases["smile"][:, 0] += dx * sx * w
        bases["smile"][:, 1] += dy * w
    bases["upper_lip_raise"][:, 1] = -0.06 * band_u * (1 - 0.6 * (np.abs(xc) / c_in) ** 2)
    # Brows.
    brows = loc[np.concatenate([mesh.REGIONS["right_brow"], mesh.REGIONS["left_brow"]])]
    w_b = _gauss_set(p, brows, 0.09)
    # The forehead skin goes up with the brows, fading toward the hairline.
    top = float(loc[10, 1])  # the hairline: the forehead skin is anchored there
    w_f = _gauss_set(p, brows, 0.22) * (y < brows[:, 1].max()) * np.clip((y - top) / 0.3, 0, 1)
    bases["brow_raise"][:, 1] = -0.12 * np.maximum(w_b * np.clip((y - top) / 0.3, 0, 1), 0.6 * w_f)
    w_bi = _gauss_set(p, loc[list(INNER_BROWS)], 0.14)
    bases["brow_furrow"][:, 0] = -0.05 * sx * w_bi
    bases["brow_furrow"][:, 1] = 0.075 * w_bi + 0.025 * w_b
    bases["brow_inner_raise"][:, 1] = -0.1 * w_bi
    bases["brow_inner_raise"][:, 0] = -0.01 * sx * w_bi
    # Eyelids: each eye's upper lid comes down over its gap, the lower lid rises a little.
    for upper, lower in EYES:
        ux, uy = _curve(loc, upper)
        lx, ly = _curve(loc, lower)
        ecx, half = 0.5 * (ux[0] + ux[-1]), 0.5 * (ux[-1] - ux[0])
        xe = np.clip(x, ux[0], ux[-1])
        eu, el = np.interp(xe, ux, uy), np.interp(xe, lx, ly)
        emid, egap = 0.5 * (eu + el), np.maximum(el - eu, 0.0)
        lat = np.exp(-0.5 * (np.maximum(np.abs(x - ecx) - half, 0.0) / 0.05) ** 2)
        near = (np.abs(x - ecx) < 2 * half) & (np.abs(y - emid) < 0.4)
        e_up = _sigmoid((emid - y) / 0.004) * lat * near
        e_lo = (1 - _sigmoid((emid - y) / 0.004)) * lat * near
        fall_u = np.exp(-np.maximum(eu - y, 0.0) / 0.06)
        fall_l = np.exp(-np.maximum(y - el, 0.0) / 0.05)
        bases["eye_close"][:, 1] += 0.85 * egap * e_up * fall_u - 0.15 * egap * e_lo * fall_l
        bases["lower_lid_raise"][:, 1] += -0.3 * egap * e_lo * fall_l
        bases["smile"][:, 1] += -0.12 * egap * e_lo * fall_l
    # Cheeks: a broad lift of the cheek skin, most along the nasolabial fold (nose wing to the
    # mouth corner), fading before the lower lids and the lips.
    w_ck = np.exp(-0.5 * (((np.abs(x) - 0.45) ** 2) / 0.16**2 + ((y + 0.3) ** 2) / 0.2**2))
    w_nl = np.exp(-0.5 * (((np.abs(x) - 0.32) ** 2) / 0.08**2 + ((y + 0.14) ** 2) / 0.12**2))
    bases["cheek_raise"][:, 1] = (-0.06 * w_ck - 0.03 * w_nl) * (1 - 0.7 * lat_lip * w_mouth)
    bases["cheek_raise"][:, 0] = 0.015 * sx * (w_ck + w_nl)
    # Mentalis: the chin boss rises and pushes both lips up as one block (the pout), so no lip
    # is squeezed against a press; the skin above the lip and below the chin takes it up.
    lat_m = np.exp(-0.5 * (np.maximum(np.abs(x) - 0.25, 0.0) / 0.12) ** 2)
    vert_m = np.exp(-0.5 * (np.maximum(-0.12 - y, 0.0) / 0.08) ** 2) * np.exp(
        -0.5 * (np.maximum(y - 0.3, 0.0) / 0.15) ** 2
    )
    w_boss = np.exp(-0.5 * ((x / 0.2) ** 2 + ((y - 0.3) / 0.1) ** 2))
    bases["chin_raise"][:, 1] = -0.035 * lat_m * vert_m - 0.02 * w_boss
    bases["chin_raise"][:, 0] = -0.008 * np.tanh(x / 0.2) * w_boss
    # Nostrils: the alae move out and a little up.
    w_ala = np.exp(-0.5 * (((np.abs(x) - 0.2) ** 2 + (y + 0.24) ** 2) / 0.07**2))
    bases["nostril_flare"][:, 0] = 0.035 * sx * w_ala
    bases["nostril_flare"][:, 1] = -0.008 * w_ala
    # Head pitch as a face-local deformation: the camera similarity already moves the head as
    # a whole, so a pitch shows as the relief shifting against the outline (nose and cheeks
    # move with their depth). Depth: a dome over the face oval, the nose on it, the eye
    # sockets in it (IOD units; 0 on the outline, where the anchors are).
    # The dome reaches past the hairline (the skull goes on) so the forehead does not fold
    # under a brow raise.
    a_x, y_c = 0.78, -0.32
    b_y = np.where(y < y_c, 1.35, 0.88)
    dome = np.sqrt(np.clip(1 - (x / a_x) ** 2 - ((y - y_c) / b_y) ** 2, 0, 1))
    nose = 0.28 * np.exp(-0.5 * ((x / 0.1) ** 2 + ((y + 0.24) / 0.12) ** 2)) + 0.12 * np.exp(
        -0.5 * ((x / 0.07) ** 2 + ((y + 0.45) / 0.2) ** 2)
    )
    sockets = sum(
        0.1 * np.exp(-0.5 * (((x - ex_) ** 2 + (y + 0.66) ** 2) / 0.14**2)) for ex_ in (-0.5, 0.5)
    )
    depth = (0.45 * dome + nose - sockets) * np.clip(dome * 4, 0, 1)
    bases["head_pitch"][:, 1] = -0.1 * depth
    stack = np.stack([bases[k] for k in CONTROLS]) * attn[None, :, None]
    rest_d *= attn[:, None]
    # Fields are in the face frame (IOD units): back to photo pixels.
    stack = stack @ axes.T
    rest = pts + rest_d @ axes.T
    return rest, stack, origin, axes, iod


#: The head's pivot for posture changes: below the mouth centre, on the neck (IOD units).
NECK_PIVOT = (0.0, 1.3)


def pose_head(rig: Rig, shape: np.ndarray, posture: np.ndarray) -> np.ndarray:
    """Move the head of a deformed shape by a posture change, fading into the background.

    Parameters
    ----------
    shape : (N, 2) float32 ndarray
        From :func:`deform`, photo pixels (modified in place and returned).
    posture : (4,) ndarray
        log scale, rotation (radians, clockwise on screen), and translation x, y (IOD), in the
        face frame, about :data:`NECK_PIVOT`.

    Returns
    -------
    (N, 2) float32 ndarray
    """
    ls, rot, tx, ty = (float(v) for v in posture)
    if ls == 0.0 and rot == 0.0 and tx == 0.0 and ty == 0.0:
        return shape
    s = np.exp(ls)
    c, si = s * np.cos(rot), s * np.sin(rot)
    loc = rig.to_local(shape) - NECK_PIVOT
    moved = np.empty_like(loc)
    moved[:, 0] = c * loc[:, 0] - si * loc[:, 1] + tx
    moved[:, 1] = si * loc[:, 0] + c * loc[:, 1] + ty
    w = rig.posture_weight if rig.posture_weight is not None else np.ones(len(shape), np.float32)
    new = rig.to_photo(moved + NECK_PIVOT)
    shape += (w[:, None] * (new - shape)).astype(np.float32)
    return shape


@lru_cache(maxsize=8)
def load_rig(actor: str | None = None) -> Rig:
    """The rig of ``actor`` (default the astronaut; cached)."""
    act = get_actor(actor)
    with np.load(act.rig_path, allow_pickle=False) as z:
        lm = z["landmarks"].astype(np.float64)
        anchors = z["anchors"].astype(np.float64)
        kinds = z["anchor_kind"].astype(np.int64)
        tri = z["triangles"].astype(np.int32)
        pad = int(z["pad"])
    rest, bases, origin, axes, iod = _build(lm, anchors, kinds)
    src = np.concatenate([lm, anchors]).astype(np.float32)
    kind = np.concatenate([np.zeros(len(lm), np.int64), kinds])
    weight = np.array([POSTURE_WEIGHT[int(k)] for k in kind], np.float32)
    arrays = [rest.astype(np.float32), src, tri, bases.astype(np.float32), weight]
    for a in arrays:
        a.setflags(write=False)
    return Rig(
        photo_rest=lm.astype(np.float32),
        rest=arrays[0],
        src=arrays[1],
        triangles=arrays[2],
        bases=arrays[3],
        pad=pad,
        origin=origin,
        axes=axes,
        iod=float(iod),
        actor=act.name,
        posture_weight=arrays[4],
    )
