"""Donors: what carrying a person's styles onto another face needs of their model
(:mod:`espace_live.learn.transfer`), from a model folder or from a donor bank.

A donor bank is a folder holding ``donors.json`` (each donor's styles, dimensions and where it
comes from) and ``donors.npz`` (each donor's arrays under ``"<name>/<array>"``). It keeps what
the transfer reads: the appearance model, the asymmetric basis, the styles' mean codes and pose
shares — not the graphs, the person check or the report of a full model folder, so several
people's styles fit in a few megabytes (``models/donors``, built by ``tools/build_donors.py``).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from espace_live.errors import ModelError
from espace_live.learn.appearance import AppearanceModel
from espace_live.model import Model, load_model

BANK_MANIFEST = "donors.json"
BANK_ARRAYS = "donors.npz"
BANK_FORMAT = "espace-live donor bank"

_APPEARANCE = ("subset", "triangles", "ref_shape", "x0", "Ps", "shape_var", "g0", "Pg",
               "tex_var")
#: Stored as float16 in a bank (the model folders' bases are float16 too).
_HALF = ("Ps", "Pg")


@dataclass(frozen=True, eq=False)
class Donor:
    """One person's styles, as the transfer reads them.

    Attributes
    ----------
    name : str
        Where it comes from (a folder, or the bank entry's name).
    styles : tuple of str
    appearance : AppearanceModel
    W : (S, M·K, J) float32 ndarray
        The asymmetric model's style bases over a bundle of M frames of the appearance code
        (K = ``appearance.K``; a posture block, never read, is dropped).
    ridge : float
        The content estimate's ridge (relative, :func:`~espace_live.learn.bilinear.ridge_pinv`).
    bundle : int
    gains : (float, float)
        The change's learnt shape and texture gains.
    style_mean_y : (S, K) float32 ndarray
        Each style's mean code over its training take.
    style_pose : (S, Ks, 4) float32 ndarray or None
        Each style's own share of the pose its shape brings (``learn.shape_pose``).
    source : dict
        Provenance (recorded in the person's manifest).
    """

    name: str
    styles: tuple[str, ...]
    appearance: AppearanceModel
    W: np.ndarray
    ridge: float
    bundle: int
    gains: tuple[float, float]
    style_mean_y: np.ndarray
    style_pose: np.ndarray | None
    source: dict[str, Any] = field(default_factory=dict)


def donor_from_model(m: Model, *, name: str | None = None) -> Donor:
    """The donor view of a loaded model folder."""
    app = m.appearance
    s, _, j = m.arrays["asym_W"].shape
    w = np.asarray(m.arrays["asym_W"], np.float32).reshape(s, m.bundle, m.K, j)[:, :, : app.K]
    gains = m.manifest.get("restyle", {"shape_gain": 1.0, "texture_gain": 1.0})
    sp = m.style_pose
    return Donor(
        name=name or m.path.name, styles=tuple(m.styles), appearance=app,
        W=np.ascontiguousarray(w.reshape(s, m.bundle * app.K, j)),
        ridge=float(m.manifest.get("training", {}).get("ridge", 0.15)), bundle=m.bundle,
        gains=(float(gains["shape_gain"]), float(gains["texture_gain"])),
        style_mean_y=np.asarray(m.arrays["style_mean_y"], np.float32)[:, : app.K],
        style_pose=None if sp is None else np.asarray(sp, np.float32),
        source={"model": str(m.path), "styles": list(m.styles),
                "takes": m.manifest.get("training", {}).get("takes", {})})


def is_bank(path: str | os.PathLike[str]) -> bool:
    return (Path(path) / BANK_MANIFEST).is_file()


def load_donors(path: str | os.PathLike[str]) -> list[Donor]:
    """The donors of a bank folder, or the one donor of a model folder.

    Raises
    ------
    ModelError
        Not a model folder or a bank, or a bank that is malformed.
    """
    p = Path(path)
    if not is_bank(p):
        return [donor_from_model(load_model(p))]
    try:
        meta = json.loads((p / BANK_MANIFEST).read_text())
        if meta.get("format") != BANK_FORMAT:
            raise ValueError(f"format is not {BANK_FORMAT!r}")
        with np.load(p / BANK_ARRAYS) as z:
            arrays = {k: z[k] for k in z.files}
        return [_donor_from_entry(e, arrays) for e in meta["donors"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ModelError(f"{p}: not a readable donor bank ({exc})") from None


def _donor_from_entry(e: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> Donor:
    name = str(e["name"])

    def a(key: str) -> np.ndarray:
        v = np.asarray(arrays[f"{name}/{key}"])
        return v.astype(np.float32) if v.dtype == np.float16 else v

    app = AppearanceModel(
        subset=a("subset").astype(np.int64), triangles=a("triangles").astype(np.int32),
        ref_shape=a("ref_shape").astype(np.float32),
        ref_size=(int(e["ref_size"][0]), int(e["ref_size"][1])),
        x0=a("x0").astype(np.float32), Ps=a("Ps"), shape_var=a("shape_var"), g0=a("g0"),
        Pg=a("Pg"), tex_var=a("tex_var"), ws=float(e["ws"]), wg=float(e["wg"]),
        shape_explained=math.nan, texture_explained=(math.nan,) * 3, n_frames=0,
        pose_points=tuple(int(v) for v in e["pose_points"]),
        shape_pose=a("shape_pose") if f"{name}/shape_pose" in arrays else None)
    return Donor(
        name=name, styles=tuple(e["styles"]), appearance=app, W=a("W").astype(np.float32),
        ridge=float(e["ridge"]), bundle=int(e["bundle"]),
        gains=(float(e["gains"][0]), float(e["gains"][1])),
        style_mean_y=a("style_mean_y").astype(np.float32),
        style_pose=a("style_pose") if f"{name}/style_pose" in arrays else None,
        source=dict(e.get("source", {})))


def save_bank(donors: Sequence[Donor], out_dir: str | os.PathLike[str], *,
              about: Mapping[str, Any] | None = None) -> Path:
    """Write a donor bank folder (``donors.json``, ``donors.npz``); returns the folder."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {}
    entries = []
    for d in donors:
        app = d.appearance
        for key in _APPEARANCE:
            v = np.asarray(getattr(app, key))
            arrays[f"{d.name}/{key}"] = v.astype(np.float16) if key in _HALF else v
        if app.shape_pose is not None:
            arrays[f"{d.name}/shape_pose"] = np.asarray(app.shape_pose, np.float32)
        arrays[f"{d.name}/W"] = np.asarray(d.W, np.float32)
        arrays[f"{d.name}/style_mean_y"] = np.asarray(d.style_mean_y, np.float32)
        if d.style_pose is not None:
            arrays[f"{d.name}/style_pose"] = np.asarray(d.style_pose, np.float32)
        entries.append({"name": d.name, "styles": list(d.styles),
                        "ref_size": list(app.ref_size), "ws": app.ws, "wg": app.wg,
                        "pose_points": list(app.pose_points), "ridge": d.ridge,
                        "bundle": d.bundle, "gains": list(d.gains), "source": d.source})
    with open(out / BANK_ARRAYS, "wb") as fh:
        np.savez_compressed(fh, allow_pickle=False, **arrays)
    meta = {"format": BANK_FORMAT, **(dict(about) if about else {}), "donors": entries}
    (out / BANK_MANIFEST).write_text(json.dumps(meta, indent=1) + "\n")
    return out
