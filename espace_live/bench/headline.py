"""The README's headline table, generated from the benchmarks' JSON (``docs/benchmarks.json``).

One row per headline figure, each against its baseline from the same run (the untouched input
and the constant style offset for quality, ``--passthrough`` for speed) and the target it is
held to. A row whose benchmark has not been run yet is left out, never filled in.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

BEGIN = "<!-- bench:headline begin -->"
END = "<!-- bench:headline end -->"

Row = tuple[str, str, str, str]


def _get(results: dict[str, Any], bench: str, *keys: str) -> Any:
    value: Any = results.get(bench, {}).get("result")
    for key in keys:
        if not isinstance(value, dict) or key not in value:
            return None
        value = value[key]
    return value


def _quality(results: dict[str, Any]) -> list[Row]:
    mean = _get(results, "restyle", "mean")
    if not mean:
        return []
    rows: list[Row] = [
        ("residual ratio on unseen passages, `--from` given (1 = untouched, 0 = truth)",
         f"{mean['given']:.3f}",
         f"untouched 1.000; constant offset {mean['constant']:.3f}; paper's absolute form "
         f"{mean['absolute']:.3f}", "≤ 0.30 given, ≤ 0.35 auto, ≥ 40 % below constant offset"),
        ("residual ratio, `--from auto`", f"{mean['auto']:.3f}", "", "≤ 0.35"),
    ]
    actors = _get(results, "restyle", "actors")
    if actors:
        worst = max(actors, key=lambda a: actors[a]["mean"]["given"])
        rows.append((
            "residual ratio per actor, `--from` given (worst actor)",
            ", ".join(f"{a} {r['mean']['given']:.2f}" for a, r in actors.items())
            + f" (worst: {worst})",
            "oracle (DESIGN §3.5) " + ", ".join(f"{a} {r['oracle']:.2f}"
                                                for a, r in actors.items()),
            "≤ 0.30 on every actor, ≤ 1.3× its oracle"))
    acc = _get(results, "restyle", "auto_accuracy")
    if acc is not None:
        rows.append(("auto style: right source style per window", f"{100 * acc:.0f} %", "",
                     "≥ 95 %"))
    sync = _get(results, "restyle", "mouth")
    if sync:
        rows.append(("mouth sync: inner-lip correlation with the truth; p/b/m closures kept",
                     f"{sync['corr']:.2f}; {100 * sync['pbm']:.0f} %",
                     f"untouched input {sync['input_corr']:.2f}; "
                     f"{100 * sync['input_pbm']:.0f} %", "≥ 0.9; ≥ 90 %"))
    jit = _get(results, "restyle", "jitter_ratio")
    if jit is not None:
        rows.append(("jitter ratio (output landmarks against the truth's)", f"{jit:.2f}", "",
                     "≤ 1.10"))
    track = _get(results, "restyle", "tracking")
    if track:
        rows.append(("tracking error, % of IOD (eigen-tracker)",
                     f"{track['eigen_iod_pct']:.2f}",
                     f"generic landmarker {track['landmarker_iod_pct']:.2f}",
                     "≤ 0.8× the landmarker"))
    return rows


def _speed(results: dict[str, Any]) -> list[Row]:
    rows: list[Row] = []
    speed = _get(results, "restyle", "speed")
    if speed:
        tracking = ("" if "tracking_ms_p50" not in speed else
                    f"while tracking {speed['tracking_ms_p50']:.2f} / "
                    f"{speed['tracking_ms_p99']:.2f} ms")
        rows.append(("filter time per frame at 640×480, p50 / p99 (every push)",
                     f"{speed['filter_ms_p50']:.2f} / {speed['filter_ms_p99']:.2f} ms", tracking,
                     "≤ 6 / ≤ 12 ms"))
    for size, row in (_get(results, "pipeline", "sizes") or {}).items():
        target = "≥ 0.75×" if size == "1280x720" else ""
        rows.append((f"file → file at {size.replace('x', '×')}",
                     f"{row['file_restyle_fps']:.0f} fps ({row['file_ratio']:.2f}×)",
                     f"`--passthrough` {row['file_pass_fps']:.0f} fps", target))
    lat = _get(results, "pipeline", "latency_ms")
    if lat:
        rows.append(("latency, arrival → output at 1× pace, p50 (look-ahead 0 / 1)",
                     f"{lat['0']['p50']:.0f} / {lat['1']['p50']:.0f} ms", "", ""))
    su = _get(results, "pipeline", "startup")
    if su:
        rows.append(("start-up to the first frame; peak memory",
                     f"{su['first_frame_s']:.1f} s; {su['peak_rss_mib']:.0f} MiB", "", ""))
    mem = _get(results, "long", "memory")
    if mem and _get(results, "long", "budget") == "long":
        rows.append(("RSS drift over 54,000 frames", f"{mem['rss_drift_pct']:+.1f} %", "",
                     "≤ 5 %"))
    train_s = _get(results, "train", "train_s")
    if train_s is not None:
        video = _get(results, "train", "seconds_of_video") or float("nan")
        rows.append((f"training time, three takes ({video:.0f} s of video)", f"{train_s:.0f} s",
                     "", "≤ 60 s for 45 s"))
    return rows


def _alignment(results: dict[str, Any]) -> list[Row]:
    rows = _get(results, "train", "alignment") or {}
    if not rows:
        return []
    dtw = max(r["dtw_mean"] for r in rows.values())
    lin = min(r["linear_mean"] for r in rows.values())
    return [("alignment error of takes, frames (worst take)", f"{dtw:.2f} (DTW)",
             f"linear stretch {lin:.2f} (best take)", "DTW below linear stretch")]


SECTIONS: tuple[tuple[str, Callable[[dict[str, Any]], list[Row]]], ...] = (
    ("quality", _quality), ("alignment", _alignment), ("speed", _speed))


def table(results: dict[str, Any]) -> str:
    """The headline table's Markdown (empty string when no benchmark has run)."""
    rows = [row for _name, fn in SECTIONS for row in fn(results)]
    if not rows:
        return ""
    dates = sorted({e.get("date", "") for e in results.values() if isinstance(e, dict)})
    lines = ["| measure | espace-live | baseline, same run | target |", "|---|---|---|---|"]
    lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rows]
    lines += ["", f"Generated by `espace-live bench` from `docs/benchmarks.json` "
              f"({', '.join(d for d in dates if d)}); details in "
              "[docs/benchmarks.md](docs/benchmarks.md)."]
    return "\n".join(lines)


def update_readme(path: Path, results: dict[str, Any]) -> bool:
    """Replace the table between the headline markers in ``path``; False if it has none."""
    try:
        text = path.read_text()
    except OSError:
        return False
    pattern = re.compile(re.escape(BEGIN) + r".*?" + re.escape(END), re.S)
    if not pattern.search(text):
        return False
    body = table(results)
    new = pattern.sub(lambda _m: f"{BEGIN}\n{body}\n{END}", text)
    if new != text:
        path.write_text(new)
    return True
