"""Styles carried from donor models onto a new face (DESIGN §1, "A new person from one neutral
take").

A donor (:mod:`espace_live.learn.donors`: a model folder, or an entry of a donor bank) is
another person's model, trained on their takes in several styles. The person gives one take in
the neutral style. Every frame of it is carried into the donor's reference frame, restyled
there by the donor's own bilinear model, and the change is carried back:

- **shape**: the person's pose-normalised points, as a displacement from the person's own mean,
  scaled per axis by the ratio of the two faces' proportions and added to the donor's neutral
  mean shape; the donor reads the content from that shape alone. Its change (its shape modes
  and the pose its styles hold with them, ``learn.shape_pose``) comes back through the inverse
  scale and the person's pose;
- **texture**: the donor's texture change, relative to the donor's neutral texture, read
  through the shared mesh at the person's texels and laid on the person's own texture (so the
  person's light and skin stay theirs).

What comes back is each style's frames *of this person*: points and textures frame for frame
with the neutral take, aligned exactly, so the ordinary trainer learns the person's own
asymmetric model from them (``train.train`` with ``carried``). The content is still read from
the person's own mouth at run time. Several donors average their changes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from espace_live.errors import ModelError, UsageError
from espace_live.face.warp import TextureSampler
from espace_live.learn.appearance import decode, normalise
from espace_live.learn.bilinear import ridge_pinv
from espace_live.learn.donors import Donor
from espace_live.learn.shape_pose import style_pose_change

#: The style the person's take is read in, and that every donor must know.
NEUTRAL = "neutral"
#: Relative texture changes are kept within this factor either way (a donor's dark crease on a
#: texel the person's mean barely lights would otherwise multiply without bound).
RATIO_LIMIT = 2.0
#: Share of the previous and next bundles in a frame's change (the Restyler averages the two
#: bundles that end on a frame; offline all three that hold it are known).
_NEIGHBOUR_WEIGHT = 0.5


@dataclass(frozen=True, eq=False)
class CarriedTake:
    """One style carried onto the person's neutral frames.

    Attributes
    ----------
    style : str
    points : (T, n, 2) float32 ndarray
        Mesh-subset image points (x, y) of each frame in this style; NaN where the neutral take
        has no face.
    textures : (T, P, 3) float32 ndarray
        Each frame's texture in this style, in the person's reference frame (RGB 0..255).
    donors : tuple of str
        The donors whose changes were averaged.
    """

    style: str
    points: np.ndarray
    textures: np.ndarray
    donors: tuple[str, ...]


def _check_donor(d: Donor) -> None:
    if NEUTRAL not in d.styles:
        raise ModelError(f"{d.name}: a donor needs a {NEUTRAL!r} style, it has "
                         + ", ".join(d.styles))
    if len(d.styles) < 2:
        raise ModelError(f"{d.name}: a donor needs at least one style besides {NEUTRAL!r}")


def _nearest_valid(ok: np.ndarray) -> np.ndarray:
    """For every frame, the nearest frame with a face (bundles need every slot filled)."""
    idx = np.flatnonzero(ok)
    t = np.arange(len(ok))
    after = idx[np.clip(np.searchsorted(idx, t), 0, len(idx) - 1)]
    before = idx[np.clip(np.searchsorted(idx, t) - 1, 0, len(idx) - 1)]
    return np.where(np.abs(before - t) < np.abs(after - t), before, after)


def _resampler(person: TextureSampler, donor: TextureSampler) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear reads of donor texels for every person texel, through the shared mesh.

    Returns
    -------
    index : (P, 4) int64 ndarray
        Donor texels (via the donor raster's ``fill``, so reads at the border stay on texels).
    weight : (P, 4) float32 ndarray
    """
    tri = person.triangles[person.tri_index]  # (P, 3) corners
    pos = np.einsum("pk,pkd->pd", person.bary.astype(np.float64),
                    donor.ref_points.astype(np.float64)[tri])  # donor reference pixels, x, y
    w, h = donor.size
    x = np.clip(pos[:, 0], 0, w - 1)
    y = np.clip(pos[:, 1], 0, h - 1)
    x0 = np.minimum(np.floor(x).astype(np.int64), w - 2)
    y0 = np.minimum(np.floor(y).astype(np.int64), h - 2)
    fx, fy = x - x0, y - y0
    rows = np.stack([y0, y0, y0 + 1, y0 + 1], axis=1)
    cols = np.stack([x0, x0 + 1, x0, x0 + 1], axis=1)
    weight = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], axis=1)
    return donor.fill[rows, cols].astype(np.int64), weight.astype(np.float32)


def bundle_deltas(d: Donor, y: np.ndarray, source: int, target: int) -> np.ndarray:
    """(T, K) change of every frame from style ``source`` to ``target``, content read from the
    shape rows alone.

    A frame's change is its centred bundle's, averaged with the neighbouring bundles' (the
    Restyler averages the two that end on a frame; offline all that hold it are known). The
    content is read from the shape: another face's textures differ from the donor's in light
    and skin, and read too they misled the content estimate (docs/method.md).
    """
    t_count, k = y.shape
    mb = d.bundle
    w = np.asarray(d.W, np.float64)  # (S, M·K, J)
    shape_rows = np.tile(np.arange(k) < d.appearance.Ks, mb)
    pinv = ridge_pinv(w[source], ridge=d.ridge, observed=shape_rows)
    pad = np.concatenate([np.repeat(y[:1], mb - 1, 0), y, np.repeat(y[-1:], mb - 1, 0)])
    starts = np.arange(t_count + mb - 1)
    cols = np.stack([pad[starts + i] for i in range(mb)], axis=1).reshape(len(starts), -1)
    delta = ((cols @ pinv.T) @ (w[target] - w[source]).T).reshape(len(starts), mb, k)
    total = np.zeros((t_count, k))
    weight = np.zeros(t_count)
    centre = (mb - 1) // 2
    for slot in range(mb):
        frames = starts + slot - (mb - 1)
        keep = (frames >= 0) & (frames < t_count)
        total[frames[keep]] += (1.0 if slot == centre else _NEIGHBOUR_WEIGHT) * delta[keep, slot]
        weight[frames[keep]] += 1.0 if slot == centre else _NEIGHBOUR_WEIGHT
    return (total / weight[:, None]).astype(np.float32)


def _held_codes(b: np.ndarray, bundle: int) -> np.ndarray:
    """Each frame's shape parameters averaged over its centred bundle (edges repeated): the
    expression a style's pose is held with, as in the Restyler."""
    pad = np.pad(b, ((bundle // 2, bundle - 1 - bundle // 2), (0, 0)), mode="edge")
    return np.mean([pad[i : i + len(b)] for i in range(bundle)], axis=0)


def _mapped(values: np.ndarray, index: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Donor texel values (P_d, ...) read at the person's texels (P, ...)."""
    w = weight.reshape(weight.shape + (1,) * (values.ndim - 1))
    return np.asarray(np.sum(values[index] * w, axis=1, dtype=np.float32))


def carry_donor(donor: Donor, points: np.ndarray, textures: np.ndarray, *,
                person: TextureSampler) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """One donor's styles carried onto the person's neutral frames.

    Parameters
    ----------
    donor : Donor
    points : (T, n, 2) ndarray
        The person's mesh-subset image points (x, y) on each frame, NaN without a face.
    textures : (T, P, 3) ndarray
        The person's neutral textures in its own reference frame (RGB 0..255).
    person : TextureSampler
        The person's reference frame.

    Returns
    -------
    dict
        Style → ``(displacement (T, n, 2) image pixels, ratio (T, P, 3) in the person's
        reference frame)``, for every donor style but neutral; NaN displacement without a face.
    """
    _check_donor(donor)
    app = donor.appearance
    pts = np.asarray(points, np.float32)
    ok = np.asarray(np.isfinite(pts).all(axis=(1, 2)))
    if not ok.any():
        raise UsageError("the neutral take has no frame with a face")
    filled = pts[_nearest_valid(ok)]
    x, pose = normalise(app, filled)
    x = x.reshape(len(x), -1, 2).astype(np.float64)

    styles = list(donor.styles)
    ns = styles.index(NEUTRAL)
    d_shape, d_tex = decode(app, donor.style_mean_y[ns])
    own_mean = x[ok].mean(axis=0)
    # The face's own proportions: each axis's spread (the similarity matched the overall size).
    scale = d_shape.std(axis=0) / np.maximum(own_mean.std(axis=0), 1e-6)
    u = d_shape[None] + (x - own_mean[None]) * scale
    # The content is read from the shape alone (bundle_deltas): the texture rows stay at zero.
    y = np.zeros((len(u), app.K), np.float32)
    y[:, : app.Ks] = app.ws * ((u.reshape(len(u), -1) - app.x0) @ app.Ps)

    # The texture change comes back relative: the donor's change over the donor's neutral
    # texture, read through the mesh at the person's texels and laid on the person's own
    # texture (relative to its mean, so the person's light and skin stay theirs).
    index, weight = _resampler(person, app.sampler)
    tex = np.asarray(textures, np.float32)
    rel = tex / np.maximum(tex[ok].mean(axis=0), 1.0)
    base = _mapped(np.asarray(d_tex, np.float32), index, weight)[None] * rel  # (T, P, 3)
    level = np.maximum(base.reshape(len(base), -1).mean(axis=1), 1e-3)
    face_gain = (float(np.mean(app.g0, dtype=np.float64)) / level).astype(np.float32)
    modes = np.stack([_mapped(app.Pg[c], index, weight) for c in range(3)])  # (3, P, Kg)

    gain = np.full(app.K, donor.gains[1], np.float32)
    gain[: app.Ks] = donor.gains[0]
    b_held = _held_codes(y[:, : app.Ks] / np.float32(app.ws), donor.bundle)
    eye = np.eye(len(styles), dtype=np.float32)
    linear = pose[:, :, :2]
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for s, name in enumerate(styles):
        if s == ns:
            continue
        dy = bundle_deltas(donor, y, ns, s) * gain
        bs = dy[:, : app.Ks] / np.float32(app.ws)
        dx = (bs @ app.delta_shape.T).reshape(len(dy), -1, 2)
        if donor.style_pose is not None:
            a = style_pose_change(donor.style_pose, b_held, bs, eye[ns], eye[s])  # (T, 4)
            dx = dx + (a.astype(np.float32) @ app.pose_generators.T).reshape(dx.shape)
        move = np.einsum("tij,tnj->tni", linear, dx / scale.astype(np.float32)).astype(np.float32)
        move[~ok] = np.nan
        bg = dy[:, app.Ks :].reshape(len(dy), 3, app.Kg) / np.float32(app.wg)
        ratio = np.empty_like(base)
        for c in range(3):
            ratio[:, :, c] = bg[:, c] @ modes[c].T
        ratio /= face_gain[:, None, None] * np.maximum(base, 1.0)
        ratio += 1.0
        np.clip(ratio, 1 / RATIO_LIMIT, RATIO_LIMIT, out=ratio)
        out[name] = (move, ratio)
    return out


def carry_styles(donors: Sequence[Donor], points: np.ndarray, textures: np.ndarray, *,
                 person: TextureSampler) -> list[CarriedTake]:
    """Every donor style carried onto the person's neutral take, donors averaged.

    Parameters
    ----------
    donors : sequence of Donor
        Each with a neutral style (:data:`NEUTRAL`).
    points : (T, n, 2) ndarray
        The person's mesh-subset image points on the neutral take (x, y; NaN without a face).
    textures : (T, P, 3) float32 ndarray
        The person's neutral textures in its own reference frame (``person``).
    person : TextureSampler

    Returns
    -------
    list of CarriedTake
        In the order the styles first appear among the donors.
    """
    if not donors:
        raise UsageError("give at least one donor (--styles-from)")
    sums: dict[str, list[np.ndarray]] = {}
    names: dict[str, list[str]] = {}
    for donor in donors:
        for style, (move, ratio) in carry_donor(donor, points, textures, person=person).items():
            acc = sums.setdefault(style, [np.zeros_like(move), np.zeros_like(ratio)])
            acc[0] += move
            acc[1] += ratio
            names.setdefault(style, []).append(donor.name)
    pts = np.asarray(points, np.float32)
    out = []
    for style, (move, ratio) in sums.items():
        k = len(names[style])
        out.append(CarriedTake(style=style, points=pts + move / k,
                               textures=(textures * (ratio / k)).astype(np.float32),
                               donors=tuple(names[style])))
    return out
