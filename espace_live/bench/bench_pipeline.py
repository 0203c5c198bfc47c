"""Benchmark ``pipeline``: the whole filter end to end, against ``--passthrough`` in the same run.

- fps at 640×480, 1280×720 and 1920×1080 (``quick``: 640×480 only), file → file and file →
  null, restyling and ``--passthrough``, interleaved run by run so both see the same load;
- time per stage (decode, track, restyle, synthesis, composite, encode), p50 and p99, pooled
  over the restyling file → file runs;
- latency from a frame's arrival to its output, with look-ahead 0 and 1, from a source paced
  at 1× real time into the encoder a pipe or virtual camera gets (ultrafast, zerolatency);
- start-up: ``espace-live run`` in a fresh process (warm numba cache) from launch to the first
  bytes of video on its stdout, and that process's peak memory.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from espace_live.bench.registry import Budget, register
from espace_live.bench.timing import scratch_dir, time_run

SIZES: dict[str, tuple[tuple[int, int], ...]] = {
    "quick": ((640, 480),),
    "full": ((640, 480), (1280, 720), (1920, 1080)),
    "long": ((640, 480), (1280, 720), (1920, 1080)),
}
#: A sentence of about five seconds: long enough for steady state, short to render at 1080p.
TEXT = ("The quick brown fox jumps over the lazy dog, and then it runs back home "
        "before the rain begins.")
QUICK_TEXT = "The quick brown fox jumps over the lazy dog."
STAGES = ("decode", "track", "restyle", "synthesis", "composite", "encode")


def _pct(values: Any, q: float) -> float:
    return float(np.percentile(values, q) * 1000) if values else float("nan")


def make_clip(path: Path, *, size: tuple[int, int], quick: bool) -> Path:
    """A synthetic-actor clip (happy, with speech) of one sentence at ``size``."""
    from espace_live.synth.clip import render_clip

    render_clip(path, style="happy", text=QUICK_TEXT if quick else TEXT, seed=11, size=size)
    return path


def _restyler(*, lookahead: int | None = None) -> Any:
    from espace_live.restyle import Restyler

    return Restyler(None, style="neutral", source_style="happy", lookahead=lookahead,
                    warn=lambda _m: None)


def throughput(clip: Path, tmp: Path, *, runs: int) -> dict[str, Any]:
    """fps of restyle and passthrough, file → file and → null; stage times of the file runs."""
    fps: dict[str, list[float]] = {k: [] for k in
                                   ("file_restyle", "file_pass", "null_restyle", "null_pass")}
    stage_s: dict[str, list[float]] = {s: [] for s in STAGES}
    for _ in range(runs):
        r = _restyler()
        stats = time_run(clip, str(tmp / "out.mp4"), stage=r)
        fps["file_restyle"].append(stats.fps)
        stage_s["decode"] += stats.decode_s
        stage_s["encode"] += stats.encode_s
        for name in ("track", "restyle", "synthesis", "composite"):
            stage_s[name] += getattr(r.stats, f"{name}_s", [])
        fps["file_pass"].append(time_run(clip, str(tmp / "pass.mp4")).fps)
        fps["null_restyle"].append(time_run(clip, "null", stage=_restyler()).fps)
        fps["null_pass"].append(time_run(clip, "null").fps)
    med = {k: float(np.median(v)) for k, v in fps.items()}
    return {
        **{f"{k}_fps": v for k, v in med.items()},
        "file_ratio": med["file_restyle"] / med["file_pass"],
        "null_ratio": med["null_restyle"] / med["null_pass"],
        "stages_ms": {s: {"p50": _pct(v, 50), "p99": _pct(v, 99)} for s, v in stage_s.items()},
        "runs": runs,
    }


def latency(clip: Path, tmp: Path, *, lookahead: int) -> dict[str, float]:
    """Arrival → written, ms, through a 1× paced source into a live encoder."""
    from espace_live import pipeline
    from espace_live.media.camera import PacedSource
    from espace_live.media.sink import AvSink, default_encoder
    from espace_live.media.source import open_source

    stage = _restyler(lookahead=lookahead)
    stage.prepare()  # as `espace-live run` does before it opens a live input
    with open_source(str(clip)) as inner:
        src = PacedSource(inner)
        sink = AvSink(str(tmp / f"live{lookahead}.nut"), kind="file", format="nut",
                      encoder=default_encoder("pipe", "nut"), fps=src.video.fps)
        stats = pipeline.run(src, sink, stage=stage, drop="oldest")
    return {"p50": _pct(stats.latency_s, 50), "p99": _pct(stats.latency_s, 99),
            "dropped": stats.dropped, "frames": stats.frames_out}


def startup(clip: Path) -> dict[str, float]:
    """Launch → first video bytes on stdout of ``espace-live run``, and its peak RSS (MiB)."""
    cmd = [sys.executable, "-m", "espace_live", "run", str(clip), "-o", "-", "-f", "nut",
           "--style", "neutral", "--from", "happy"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    assert proc.stdout is not None
    first = proc.stdout.read(1)
    first_s = time.perf_counter() - t0
    # The child's own high-water mark (VmHWM restarts at exec; getrusage of a child forked
    # from this large process would count the pages it shared before exec).
    peak = _peak_rss_mib(proc.pid)
    while proc.stdout.read(1 << 14):
        peak = max(peak, _peak_rss_mib(proc.pid))
    if proc.wait() != 0 or not first:
        raise RuntimeError(f"espace-live run exited with {proc.returncode}")
    return {"first_frame_s": first_s, "total_s": time.perf_counter() - t0,
            "peak_rss_mib": peak}


def _peak_rss_mib(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def _render(result: dict[str, Any]) -> str:
    lines = [
        "Input: a synthetic-actor clip (happy, speaking; H.264 + AAC, 30 fps) restyled to "
        "neutral with `models/default`; `--passthrough` runs interleaved with the restyle "
        f"runs; medians of {result['runs']} runs. As `espace-live run` does, each restyle run "
        "loads its landmarker and tracker (`Restyler.prepare`) before the input opens and the "
        "clock starts; the start-up line below times the whole command.",
        "",
        "| size | file → file fps | passthrough | ratio | file → null fps | passthrough | ratio |",
        "|---|---|---|---|---|---|---|",
    ]
    for size, row in result["sizes"].items():
        lines.append(
            f"| {size} | {row['file_restyle_fps']:.1f} | {row['file_pass_fps']:.1f} | "
            f"**{row['file_ratio']:.2f}** | {row['null_restyle_fps']:.1f} | "
            f"{row['null_pass_fps']:.1f} | {row['null_ratio']:.2f} |")
    lines += ["", "Time per stage, restyling file → file (ms per frame):", "",
              "| size | " + " | ".join(STAGES) + " |", "|---|" + "---|" * len(STAGES)]
    for size, row in result["sizes"].items():
        st = row["stages_ms"]
        lines.append(f"| {size} | " + " | ".join(
            f"{st[s]['p50']:.2f} / {st[s]['p99']:.2f}" for s in STAGES) + " |")
    lines.append("")
    lines.append("(p50 / p99; decode and encode run in their own threads beside the filter.)")
    lines += ["", "![time per stage](bench/pipeline_stages.png)"]
    lat = result["latency_ms"]
    su = result["startup"]
    lines += [
        "",
        "Latency from a frame's arrival (source paced at 1×) to its output, ms: "
        + "; ".join(f"look-ahead {k}: p50 {v['p50']:.1f}, p99 {v['p99']:.1f}"
                    f" ({v['dropped']} dropped)" for k, v in lat.items()) + ".",
        "",
        f"Start-up of `espace-live run` (warm numba cache): first frame out after "
        f"{su['first_frame_s']:.2f} s; peak memory {su['peak_rss_mib']:.0f} MiB.",
    ]
    return "\n".join(lines)


def _plots(result: dict[str, Any]) -> dict[str, bytes]:
    from espace_live.learn.plots import bars

    sizes = list(result["sizes"])
    series = [(f"{s} p50", [result["sizes"][s]["stages_ms"][st]["p50"] for st in STAGES])
              for s in sizes]
    return {"pipeline_stages.png": bars(list(STAGES), series, title="Time per stage",
                                        xlabel="ms per frame (p50)")}


@register("pipeline", summary="end-to-end fps against --passthrough, time per stage, latency, "
          "start-up and memory", render=_render, plots=_plots)
def bench_pipeline(budget: Budget) -> dict[str, Any]:
    quick = budget == "quick"
    runs = 1 if quick else 3
    sizes: dict[str, Any] = {}
    with scratch_dir() as name:
        tmp = Path(name)
        clips = {s: make_clip(tmp / f"clip{s[0]}x{s[1]}.mp4", size=s, quick=quick)
                 for s in SIZES[budget]}
        small = clips[(640, 480)]
        time_run(small, "null", stage=_restyler())  # loads the models and numba caches
        for (w, h), clip in clips.items():
            sizes[f"{w}x{h}"] = throughput(clip, tmp, runs=runs)
        lat = {str(k): latency(small, tmp, lookahead=k) for k in (0, 1)}
        su = startup(small)
    return {"sizes": sizes, "latency_ms": lat, "startup": su, "runs": runs}
