"""Aligning takes without sound by the lips (DESIGN §1, "Takes without sound").

Speech drives the mouth in every style: the lips open on vowels, close on p/b/m, round on
"oo". A take's mouth measures over time — the inner and outer lip openings and the mouth's
width, each in units of the inter-ocular distance, and how fast the openings change — follow
what is said, whatever the mood; the mood adds an offset (a smile widens the mouth throughout)
and a gain (an angry mouth opens less), which a per-take robust standardisation takes out. DTW
of these features onto the reference take's gives the frame pairs the audio path gives when
there is sound.

Whether the lips can be trusted is tested across the takes (:func:`align_takes_by_lips`): a
take mapped onto the reference directly and by way of another take must land on the same
frames. When the two ways disagree by more than the lips' path moves away from a linear
stretch, the lips' evidence is weaker than the correction it would make (a moustache hides the
lips, a mouth barely moves), and the take is stretched linearly instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from espace_live.errors import InputError
from espace_live.face.mesh import SUBSET, subset_positions
from espace_live.learn.align import dtw, identity_map, linear_stretch_map

#: Pairs of points (indices into the 468) whose distance is an opening of the lips: the inner
#: and the outer contour, each at its middle and a third of the way to either corner (the
#: opening's profile tells an "ee" from an "oh" of the same height).
OPENINGS_468 = ((81, 178), (13, 14), (311, 402), (37, 84), (0, 17), (267, 314))
#: The mouth's width, outer and inner corners.
WIDTHS_468 = ((61, 291), (78, 308))
#: The outer eye corners: the unit of every measure (the IOD).
EYES_468 = (33, 263)
#: How much each kind of feature weighs in the DTW distance (shared out over its members): the
#: openings, the widths, the openings' velocities. Chosen on the tuning actors
#: (docs/method.md, "Takes without sound").
WEIGHTS = {"openings": 1.0, "widths": 1.0, "velocities": 1.0}
#: The DTW path is smoothed over this long (a centred moving average of the reference frame
#: each take frame maps to): a tempo changes over words, not frames, and a still mouth leaves
#: the raw path free to wander between frames that look alike.
PATH_SMOOTH_S = 0.5
#: Ways onto the reference that agree within this long (seconds) agree as well as two paths
#: each smoothed over :data:`PATH_SMOOTH_S` can be told apart on a short take; the
#: reliability test only rejects a take whose ways disagree by more.
AGREE_S = 0.1


@dataclass(frozen=True)
class LipsAlignment:
    """How one take was matched onto the reference by :func:`align_takes_by_lips`.

    Attributes
    ----------
    pairs : (P, 2) int64 ndarray
        Unique (reference frame, take frame) pairs.
    by : str
        ``"reference"`` (the reference take itself), ``"lips"``, or ``"linear"`` where the lips
        were not reliable enough.
    disagreement : float
        Mean distance, in reference frames, between the take's path onto the reference and its
        path by way of another take (the least over the other takes); NaN with no other take to
        go by (two takes: the lips are then used untested).
    correction : float
        Mean distance, in reference frames, between the lips' path and a linear stretch.
    """

    pairs: np.ndarray
    by: str
    disagreement: float
    correction: float


def lip_features(points: np.ndarray, *, fps: float) -> np.ndarray:
    """Per-frame mouth features of one take, standardised over the take.

    Parameters
    ----------
    points : (T, n, 2) ndarray
        The take's landmarks in :data:`~espace_live.face.mesh.SUBSET` order, x, y pixels; NaN
        rows where no face was found (filled from the nearest frames with a face).
    fps : float
        The take's frame rate (the velocities are per second).

    Returns
    -------
    (T, 14) float64 ndarray
        The :data:`OPENINGS_468` and :data:`WIDTHS_468` in IOD, then the openings'
        velocities, each with the take's median taken out and divided by its spread (MAD),
        weighted by :data:`WEIGHTS`.
    """
    pts = np.asarray(points, np.float64)
    if pts.ndim != 3 or pts.shape[1:] != (len(SUBSET), 2):
        raise InputError(f"points must be (T, {len(SUBSET)}, 2), got {pts.shape}")
    if len(pts) < 2:
        raise InputError("a take needs at least two frames to align by the lips")

    def dist(pairs: tuple[tuple[int, int], ...]) -> np.ndarray:
        a, b = subset_positions([a for a, _ in pairs]), subset_positions([b for _, b in pairs])
        d = pts[:, a] - pts[:, b]
        return np.asarray(np.hypot(d[..., 0], d[..., 1]))

    iod = dist((EYES_468,))
    measures = _fill_gaps(np.concatenate([dist(OPENINGS_468), dist(WIDTHS_468)], axis=1) / iod)
    k = len(OPENINGS_468)
    velocity = np.gradient(measures[:, :k], axis=0) * float(fps)
    feats = np.concatenate([measures, velocity], axis=1)
    med = np.median(feats, axis=0)
    spread = 1.4826 * np.median(np.abs(feats - med), axis=0)
    spread = np.where(spread > 1e-9, spread, 1.0)
    weights = np.concatenate([
        np.full(k, WEIGHTS["openings"] / np.sqrt(k)),
        np.full(len(WIDTHS_468), WEIGHTS["widths"] / np.sqrt(len(WIDTHS_468))),
        np.full(k, WEIGHTS["velocities"] / np.sqrt(k)),
    ])
    return np.asarray((feats - med) / spread * weights)


def align_by_lips(ref_points: np.ndarray, take_points: np.ndarray, *, fps_ref: float,
                  fps_take: float, band: float | None = 0.15) -> np.ndarray:
    """Frame pairs of a take mapped onto the reference take by DTW of :func:`lip_features`.

    Parameters
    ----------
    ref_points, take_points : (T, n, 2) ndarray
        The two takes' landmarks (SUBSET order, x, y).
    fps_ref, fps_take : float
    band : float or None
        The DTW band (:func:`~espace_live.learn.align.dtw`).

    Returns
    -------
    (P, 2) int64 ndarray
        Unique (reference frame, take frame) pairs, as
        :func:`~espace_live.learn.align.frame_map` gives for sound: each take frame with the
        reference frame its smoothed path reaches, and each reference frame no take frame
        reached with the take frame nearest to it.
    """
    where = _lips_path(lip_features(ref_points, fps=fps_ref),
                       lip_features(take_points, fps=fps_take), fps_take=fps_take, band=band)
    return _pairs(where, len(ref_points))


def align_takes_by_lips(points: Sequence[np.ndarray], fps: Sequence[float], *,
                        reference: int = 0, band: float | None = 0.15) -> list[LipsAlignment]:
    """Every take mapped onto the reference by its lips, with the lips' reliability tested.

    Each take's path onto the reference is compared with its path by way of every other take
    (onto that take, then along that take's own path). Where even the closest of these
    disagrees with the direct path by at least as much as the direct path departs from a linear
    stretch (and by more than :data:`AGREE_S`), the take is matched by the linear stretch
    (:func:`~espace_live.learn.align.linear_stretch_map`) instead.

    Parameters
    ----------
    points : sequence of (T_k, n, 2) ndarray
        Every take's landmarks (SUBSET order, x, y pixels).
    fps : sequence of float
        Every take's frame rate.
    reference : int
        The index of the reference take.
    band : float or None
        The DTW band (:func:`~espace_live.learn.align.dtw`).

    Returns
    -------
    list of LipsAlignment
        One per take, in the takes' order.
    """
    if len(points) != len(fps) or not 0 <= reference < len(points):
        raise InputError("align_takes_by_lips needs one fps per take and a reference among them")
    feats = [lip_features(p, fps=f) for p, f in zip(points, fps, strict=True)]
    n_ref = len(points[reference])
    others = [k for k in range(len(points)) if k != reference]
    direct = {k: _lips_path(feats[reference], feats[k], fps_take=fps[k], band=band)
              for k in others}
    out = []
    for k in range(len(points)):
        if k == reference:
            out.append(LipsAlignment(identity_map(n_ref), "reference",
                                     0.0, 0.0))
            continue
        n_take = len(points[k])
        linear = np.arange(n_take) * (n_ref - 1) / max(n_take - 1, 1)
        correction = float(np.mean(np.abs(direct[k] - linear)))
        ways = []
        for u in others:
            if u != k:
                onto_u = _lips_path(feats[u], feats[k], fps_take=fps[k], band=band)
                via = np.interp(onto_u, np.arange(len(points[u])), direct[u])
                ways.append(float(np.mean(np.abs(via - direct[k]))))
        disagreement = min(ways) if ways else float("nan")
        if ways and disagreement >= max(correction, AGREE_S * fps[reference]):
            out.append(LipsAlignment(linear_stretch_map(n_take, n_ref), "linear", disagreement,
                                     correction))
        else:
            out.append(LipsAlignment(_pairs(direct[k], n_ref), "lips", disagreement, correction))
    return out


def _lips_path(ref_feats: np.ndarray, take_feats: np.ndarray, *, fps_take: float,
               band: float | None) -> np.ndarray:
    """(T_take,) float: the reference frame each take frame maps to, by DTW of the two takes'
    :func:`lip_features`, the path smoothed over :data:`PATH_SMOOTH_S`."""
    n_take = len(take_feats)
    path, _ = dtw(ref_feats, take_feats, band=band)
    sums = np.bincount(path[:, 1], weights=path[:, 0], minlength=n_take)
    where = sums / np.bincount(path[:, 1], minlength=n_take)
    win = max(1, round(PATH_SMOOTH_S * fps_take) | 1)
    padded = np.pad(where, win // 2, mode="edge")
    return np.asarray(np.convolve(padded, np.ones(win) / win, mode="valid"))


def _pairs(where: np.ndarray, n_ref: int) -> np.ndarray:
    """(P, 2) unique (reference, take) pairs of a map take frame → reference frame, with every
    reference frame no take frame reaches paired with the take frame nearest to it."""
    n_take = len(where)
    ref = np.clip(np.floor(where + 0.5).astype(np.int64), 0, n_ref - 1)
    pairs = [np.stack([ref, np.arange(n_take)], axis=1)]
    unreached = np.setdiff1d(np.arange(n_ref), ref)
    if unreached.size:
        nearest = np.abs(where[None, :] - unreached[:, None]).argmin(axis=1)
        pairs.append(np.stack([unreached, nearest], axis=1))
    return np.unique(np.concatenate(pairs), axis=0)


def _fill_gaps(x: np.ndarray) -> np.ndarray:
    """Rows with a NaN take the linear interpolation of the nearest finite rows."""
    ok = np.isfinite(x).all(axis=1)
    if ok.all():
        return x
    if not ok.any():
        raise InputError("no frame of the take shows a face to align by the lips")
    t = np.arange(len(x))
    return np.stack([np.interp(t, t[ok], x[ok, j]) for j in range(x.shape[1])], axis=1)
