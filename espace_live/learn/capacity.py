"""Choosing a model's capacity per person by cross-validation on its own takes (DESIGN §1,
"Capacity is chosen per person, by validation").

The shape and texture modes, the content dimension J and the ridge decide how much of the
tracking noise the bilinear model learns, and the best values differ by face. The takes
themselves tell: hold out contiguous stretches of the aligned content (in every style alike),
fit on the rest, restyle each style's held-out bundles into every other style and compare with
what that style really did there. The PCA bases are nested, so every (Ks, Kg) candidate is a
truncation of one appearance fit: the whole search is a few hundred small SVDs.

The error is measured as the live restyle works — the input's own full code plus the
predicted change — in the appearance model's natural units (reference-frame pixels for shape,
intensities for texture), each block relative to leaving the face untouched (1 = untouched,
0 = the truth), and the two blocks averaged. Each candidate also gets the least-squares gain of
its shape and texture change on the held-out data (how far the change should go: a ridge
shrinks it), clipped to :data:`GAIN_RANGE`; the chosen gains are stored with the model.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from espace_live.errors import UsageError
from espace_live.learn.bilinear import read_rows, ridge_pinv

__all__ = ["GAIN_RANGE", "Capacity", "CapacityChoice", "choose_capacity", "default_grid",
           "posture_block_weight"]

#: The change's gain per block may be learnt within this range.
GAIN_RANGE = (0.0, 2.0)


@dataclass(frozen=True)
class Capacity:
    """One candidate: shape modes, texture modes per channel, content dimension, ridge, and the
    posture block's weight (0: y carries no posture)."""

    shape_modes: int
    texture_modes: int
    content_dim: int
    ridge: float
    posture_weight: float = 0.0


@dataclass(frozen=True)
class CapacityChoice:
    """The chosen capacity, its gains, and the validation curve.

    Attributes
    ----------
    best : Capacity
    shape_gain, texture_gain : float
        Least-squares gains of the held-out change for ``best``.
    error : float
        Its validation error (mean over the blocks, 1 = untouched).
    curve : list of dict
        Every candidate with its error, block errors and gains, best first.
    """

    best: Capacity
    shape_gain: float
    texture_gain: float
    error: float
    curve: list[dict[str, float]]


def default_grid(*, max_shape: int, max_texture: int, n_columns: int,
                 posture: bool = False, shape_modes: int | None = None,
                 texture_modes: int | None = None, content_dim: int | None = None,
                 ridge: float | None = None, posture_weight: float | None = None
                 ) -> list[Capacity]:
    """The candidates the trainer tries: modes and J on a doubling grid, three ridges, and
    (``posture``) three posture weights; a dimension given by keyword is fixed to it."""
    ks = [shape_modes] if shape_modes else [k for k in (16, 32, 64) if k <= max_shape]
    kg = [texture_modes] if texture_modes else [k for k in (8, 16) if k <= max_texture]
    js = [content_dim] if content_dim else [j for j in (6, 10, 14, 20) if j < n_columns]
    ridges = [ridge] if ridge is not None else [0.05, 0.15, 0.4]
    pws = ([posture_weight] if posture_weight is not None
           else [0.0, 0.5, 1.0] if posture else [0.0])
    return [Capacity(a, b, c, r, w) for a, b, c, r, w in itertools.product(
        ks or [max_shape], kg or [max_texture], js or [max(1, n_columns - 1)], ridges, pws)]


def posture_block_weight(bp: np.ndarray, weight: float) -> float:
    """The posture block's weight in y: ``weight`` times unit total variance over the (S, C, 4)
    aligned postures ``bp`` (NaN left out), as ``ws`` and ``wg`` give the other blocks."""
    return float(weight) / float(np.sqrt(max(float(np.nansum(np.nanvar(bp, axis=(0, 1)))),
                                             1e-30)))


def _folds(starts: np.ndarray, n_folds: int, bundle: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Contiguous held-out blocks of bundles and the training bundles that share no frame."""
    order = np.argsort(starts)
    edges = np.linspace(0, len(order), n_folds + 1).round().astype(int)
    out = []
    for a, b in itertools.pairwise(edges):
        test = order[a:b]
        if not len(test):
            continue
        lo, hi = starts[test].min(), starts[test].max()
        far = (starts + bundle - 1 < lo) | (starts > hi + bundle - 1)
        out.append((test, np.nonzero(far)[0]))
    return out


def choose_capacity(
    bs: np.ndarray,
    bg: np.ndarray,
    shape_var: np.ndarray,
    tex_var: np.ndarray,
    *,
    bundle: int,
    slot: int,
    candidates: Sequence[Capacity],
    bp: np.ndarray | None = None,
    n_folds: int = 4,
) -> CapacityChoice:
    """Cross-validate ``candidates`` on aligned columns of every style.

    Parameters
    ----------
    bs : (S, C, Ks_max) ndarray
        Shape parameters (unweighted) of every style's aligned column per reference frame; NaN
        where a frame had no face.
    bg : (S, C, 3, Kg_max) ndarray
        Texture parameters per channel, likewise.
    shape_var, tex_var : (Ks_max,) and (3, Kg_max) ndarray
        The appearance model's parameter variances (for the block weights of each truncation).
    bundle : int
        M, frames per bundle.
    slot : int
        The bundle frame whose change is scored (the frame the Restyler emits).
    candidates : sequence of Capacity
    bp : (S, C, 4) ndarray, optional
        Postures (``learn.posture``) of the same columns: scored as a third block, and carried
        in y by candidates with a posture weight.
    n_folds : int

    Returns
    -------
    CapacityChoice
    """
    bs = np.asarray(bs, np.float64)
    bg = np.asarray(bg, np.float64)
    s, c = bs.shape[:2]
    if s < 2:
        raise UsageError("cross-validation needs at least two styles")
    if not candidates:
        raise UsageError("no capacity candidates to validate")
    m = int(bundle)
    starts = np.arange(c - m + 1)
    ok = np.ones(len(starts), bool)
    for i in range(m):
        ok &= np.isfinite(bs[:, i : i + len(starts), 0]).all(axis=0)
        if bp is not None:
            ok &= np.isfinite(bp[:, i : i + len(starts)]).all(axis=(0, 2))
    starts = starts[ok]
    folds = _folds(starts, n_folds, m)
    if len(folds) < 2:
        raise UsageError("too few bundles to cross-validate the model's capacity")
    frame = starts + slot  # the scored frame of every bundle
    blocks = 3 if bp is not None else 2
    groups: dict[tuple[int, int, float], list[Capacity]] = {}
    for cand in candidates:
        key = (cand.shape_modes, cand.texture_modes, cand.posture_weight)
        groups.setdefault(key, []).append(cand)
    rows: list[dict[str, float]] = []
    for (ks, kg, pw), cands in groups.items():
        ws = 1.0 / np.sqrt(float(shape_var[:ks].sum()))
        wg = 1.0 / np.sqrt(float(tex_var[:, :kg].sum()))
        wp = posture_block_weight(bp, pw) if bp is not None else 0.0
        parts = [ws * bs[:, :, :ks], wg * bg[:, :, :, :kg].reshape(s, c, 3 * kg)]
        if pw > 0 and bp is not None:
            parts.append(wp * bp)
        y = np.concatenate(parts, axis=2)
        k = y.shape[2]
        kt = ks + 3 * kg
        yb = np.concatenate([y[:, starts + i] for i in range(m)], axis=2)  # (S, C', M·K)
        sums = {cand: np.zeros((4, blocks)) for cand in cands}  # cross, pred², den, usable
        usable = {cand: True for cand in cands}
        rows_sl = slice(slot * k, (slot + 1) * k)
        # The content is read from the shape and texture rows only: the posture is predicted.
        observed = read_rows(k, kt, m)
        j_max = max(cand.content_dim for cand in cands)
        for test, train in folds:
            ytr = yb[:, train].transpose(0, 2, 1).reshape(s * m * k, len(train))
            # W = (UΣ)[:, :J] = Y·V[:, :J]: the top right singular vectors from the small Gram
            # matrix (columns × columns) instead of a full SVD of the tall Y.
            _, vecs = np.linalg.eigh(ytr.T @ ytr)
            w_all = ytr @ vecs[:, ::-1][:, :j_max]
            f = frame[test]
            for cand in cands:
                j = cand.content_dim
                if len(train) <= j or not usable[cand]:
                    usable[cand] = False
                    continue
                w = w_all[:, :j].reshape(s, m * k, j)
                acc = sums[cand]
                for a in range(s):
                    content = ridge_pinv(w[a], ridge=cand.ridge,
                                         observed=observed) @ yb[a, test].T  # (J, N)
                    for b in range(s):
                        if a == b:
                            continue
                        dy = ((w[b, rows_sl] - w[a, rows_sl]) @ content).T  # (N, K)
                        # Both blocks are scored against the whole change, so a truncation
                        # pays for what its dropped modes lose.
                        got_s = np.zeros((len(f), bs.shape[2]))
                        got_s[:, :ks] = dy[:, :ks] / ws
                        got_g = np.zeros((len(f), 3, bg.shape[3]))
                        got_g[:, :, :kg] = (dy[:, ks:kt] / wg).reshape(len(f), 3, kg)
                        pairs = [(got_s, bs[b, f] - bs[a, f]),
                                 (got_g.reshape(len(f), -1), (bg[b, f] - bg[a, f]).reshape(
                                     len(f), -1))]
                        if bp is not None:
                            want_p = bp[b, f] - bp[a, f]
                            got_p = dy[:, kt:] / wp if k > kt else np.zeros_like(want_p)
                            pairs.append((got_p, want_p))
                        for blk, (got, want) in enumerate(pairs):
                            acc[0, blk] += float((got * want).sum())
                            acc[1, blk] += float((got * got).sum())
                            acc[2, blk] += float((want * want).sum())
        for cand in cands:
            if not usable[cand]:
                continue
            cross, pred_sq, den = sums[cand][0], sums[cand][1], np.maximum(sums[cand][2], 1e-30)
            # With gain α per block the error is Σ‖want − α·got‖² = den − 2α·cross + α²·pred².
            gains = np.clip(cross / np.maximum(pred_sq, 1e-30), *GAIN_RANGE)
            gains[pred_sq <= 1e-30] = 1.0
            unit = (den - 2 * cross + pred_sq) / den
            tuned = (den - 2 * gains * cross + gains ** 2 * pred_sq) / den
            rows.append({
                "shape_modes": ks, "texture_modes": kg, "content_dim": cand.content_dim,
                "ridge": cand.ridge, "posture_weight": pw, "error": float(tuned.mean()),
                "error_unit_gain": float(unit.mean()), "shape_error": float(tuned[0]),
                "texture_error": float(tuned[1]),
                "posture_error": float(tuned[2]) if blocks == 3 else float("nan"),
                "shape_gain": float(gains[0]), "texture_gain": float(gains[1]),
            })
    if not rows:
        raise UsageError("too few bundles to cross-validate any capacity candidate")
    rows.sort(key=lambda r: r["error"])
    top = rows[0]
    best = Capacity(int(top["shape_modes"]), int(top["texture_modes"]),
                    int(top["content_dim"]), float(top["ridge"]), float(top["posture_weight"]))
    return CapacityChoice(best=best, shape_gain=top["shape_gain"],
                          texture_gain=top["texture_gain"], error=top["error"], curve=rows)
