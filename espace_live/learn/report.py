"""The training report: ``report.html`` with PNG plots beside it.

It shows the PCA spectra, each take's DTW path (over the ground-truth path when a synthetic-clip
sidecar happens to sit beside the take), the style space, and the bilinear model's
reconstruction error per take (a table, and per bundle over time).
Sidecars are read here only, after training: nothing in them reaches the model.
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

import numpy as np

from espace_live.learn import plots
from espace_live.learn.align import linear_stretch_map
from espace_live.learn.appearance import AppearanceModel
from espace_live.learn.bilinear import AsymmetricModel


def _sidecar_content_time(path: Path) -> np.ndarray | None:
    side = path.with_suffix(".npz")
    if not side.exists():
        return None
    try:
        with np.load(side, allow_pickle=False) as z:
            return np.asarray(z["content_time"], np.float64) if "content_time" in z else None
    except (OSError, ValueError):
        return None


def ground_truth_pairs(ct_ref: np.ndarray, ct_take: np.ndarray) -> np.ndarray:
    """For each take frame, the reference frame at the same content time: (T, 2) (ref, take)."""
    ref_idx = np.clip(np.searchsorted(ct_ref, ct_take), 0, len(ct_ref) - 1)
    return np.stack([ref_idx, np.arange(len(ct_take))], axis=1)


def alignment_error(pairs: np.ndarray, ct_ref: np.ndarray, ct_take: np.ndarray,
                    fps: float) -> float:
    """Mean ``fps·|content_time_ref[path(i)] − content_time[i]|`` over the take's frames outside
    pauses (DESIGN §3.5), in frames."""
    take = pairs[:, 1]
    err = fps * np.abs(ct_ref[pairs[:, 0]] - ct_take[take])
    moving = np.ones(len(ct_take), bool)
    moving[1:] = np.diff(ct_take) > 0
    keep = moving[np.clip(take, 0, len(ct_take) - 1)]
    per_frame = np.full(len(ct_take), np.nan)
    for i in np.unique(take[keep]):
        per_frame[i] = err[keep][take[keep] == i].mean()
    return float(np.nanmean(per_frame))


_ALIGNED_BY = {
    "audio": "DTW of their audio (RASTA-PLP)",
    "lips": "DTW of the lips' openings and width (the takes have no usable sound); a take "
            "whose lips were not reliable enough was stretched linearly (the table says which)",
    "ground truth": "their ground-truth content time (the oracle)",
    "carried": "construction: the styles without a take of their own were carried from donor "
               "models onto the one take's frames (DESIGN §1, a new person from one neutral "
               "take), frame for frame",
}


def training_report(
    *,
    app: AppearanceModel,
    data: list[Any],
    columns: np.ndarray,
    y3: np.ndarray,
    asymmetric: AsymmetricModel,
    paths: dict[str, np.ndarray],
    ref: Any,
    residuals: np.ndarray,
    threshold: float,
    styles: list[str],
    alignment: str = "audio",
    aligned_how: dict[str, str] | None = None,
    donors: dict[str, list[str]] | None = None,
) -> tuple[str, dict[str, bytes]]:
    """Build the report HTML and its PNG files (name → bytes); ``aligned_how`` names, per
    style, how its take was matched (``"audio"``, ``"lips"``, ``"linear"``, ``"carried"``);
    ``donors``, per carried style, the donors it was carried from."""
    assets: dict[str, bytes] = {}
    ks = np.arange(1, len(app.shape_var) + 1)
    series = [("shape", ks, app.shape_var / app.shape_var.sum())]
    kg = np.arange(1, app.tex_var.shape[1] + 1)
    for c, name in enumerate("RGB"):
        series.append((f"texture {name}", kg, app.tex_var[c] / app.tex_var[c].sum()))
    assets["spectra.png"] = plots.plot(series, title="PCA spectra (share of variance per mode)",
                                       xlabel="mode", ylabel="share", logy=True)

    rows = []
    recon_series = []
    ct_ref = _sidecar_content_time(ref.take.path)
    path_series = []
    for i, d in enumerate(data):
        pairs = paths[d.take.style]
        path_series.append((f"{d.take.style} (DTW)", pairs[:, 1], pairs[:, 0]))
        ct = _sidecar_content_time(d.take.path)
        err_text = "–"
        carried = (aligned_how or {}).get(d.take.style) == "carried"
        if ct_ref is not None and ct is not None and d is not ref and not carried:
            gt = ground_truth_pairs(ct_ref, ct)
            path_series.append((f"{d.take.style} (truth)", gt[:, 1], gt[:, 0]))
            err = alignment_error(pairs, ct_ref, ct, d.fps)
            err_lin = alignment_error(linear_stretch_map(d.n_frames, ref.n_frames), ct_ref, ct,
                                      d.fps)
            err_text = f"{err:.2f} frames (linear stretch {err_lin:.2f})"
        block = y3[i]
        w = asymmetric.W[i]
        recon = (w @ asymmetric.B).T
        rel = float(np.linalg.norm(block - recon)) / max(float(np.linalg.norm(block)), 1e-12)
        per_bundle = np.linalg.norm(block - recon, axis=1) / max(
            float(np.sqrt(np.mean(np.sum(block**2, axis=1)))), 1e-12
        )
        recon_series.append((d.take.style, np.arange(len(per_bundle)), per_bundle))
        how = "reference" if d is ref else (aligned_how or {}).get(d.take.style, alignment)
        rows.append((d.take.style, d.n_frames, d.missing, how, err_text, f"{rel:.4f}"))
    assets["reconstruction.png"] = plots.plot(
        recon_series, title="bilinear reconstruction error per bundle (relative to RMS bundle)",
        xlabel="bundle (reference frame)", ylabel="relative error",
    )
    assets["alignment.png"] = plots.plot(path_series, title="DTW paths onto the reference",
                                         xlabel="take frame", ylabel="reference frame")
    u, s_vals, _ = np.linalg.svd(np.stack([b.mean(axis=0) for b in y3]) -
                                 y3.mean(axis=(0, 1)), full_matrices=False)
    coords = u[:, :2] * s_vals[:2]
    style_series = [(name, coords[j : j + 1, 0], coords[j : j + 1, 1] if coords.shape[1] > 1
                     else np.zeros(1)) for j, name in enumerate(styles)]
    assets["styles.png"] = plots.plot(style_series, title="style space (mean bundle, top 2 PCs)",
                                      xlabel="PC 1", ylabel="PC 2", points=True)
    carried_text = ""
    if donors:
        carried_text = ("<p>Styles carried from other people's models onto this person's take "
                        "(no take of their own): " + "; ".join(
                            f"{html.escape(st)} from {html.escape(', '.join(names))}"
                            for st, names in donors.items()) + ". The content is read from "
                        "this person's own face at run time.</p>")
    table = "\n".join(
        "<tr>" + "".join(f"<td>{html.escape(str(v))}</td>" for v in row) + "</tr>" for row in rows
    )
    doc = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>espace-live training report</title>
<style>body{{font-family:sans-serif;max-width:900px;margin:2em auto}}td,th{{padding:4px 10px;
border-bottom:1px solid #ddd}}</style></head><body>
<h1>Training report</h1>
<p>Styles: {html.escape(", ".join(styles))}; reference take: {html.escape(ref.take.style)};
{y3.shape[1]} bundles of {y3.shape[2] // app.K} frames;
K = {app.K}, J = {asymmetric.B.shape[0]}.</p>
<p>Shape modes explain {100 * app.shape_explained:.1f} % of the shape variance; texture modes
explain {", ".join(f"{100 * v:.1f} %" for v in app.texture_explained)} (R, G, B).</p>
<h2>Takes</h2>
<table><tr><th>style</th><th>frames</th><th>without a face</th><th>aligned by</th>
<th>alignment error (vs sidecar truth, when present)</th><th>bilinear relative error</th></tr>
{table}</table>
<p>The person check: the tracker's residual on the training frames has median
{float(np.median(residuals)):.2f}; a face fitting worse than {threshold:.2f} is
"not this person".</p>
<h2>PCA spectra</h2><img src="spectra.png" alt="PCA spectra">
<h2>Alignment</h2>
<p>The takes were matched frame to frame by {html.escape(_ALIGNED_BY.get(alignment, alignment))}.
</p><img src="alignment.png" alt="DTW paths">
<h2>Style space</h2>{carried_text}<img src="styles.png" alt="style space">
<h2>Reconstruction error per take</h2><img src="reconstruction.png" alt="reconstruction error">
</body></html>
"""
    return doc, assets
