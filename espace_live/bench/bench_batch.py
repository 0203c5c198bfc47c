"""Benchmark ``batch``: files per minute and frames per second of ``espace-live batch``.

A synthetic-actor clip (restyled happy → neutral) is copied into a library of N files, which
goes through the batch with 1 and 2 local workers and with the Dask engine (a local cluster of 2
workers), all on this machine. Per engine:

- ``files_per_min`` and ``fps``: wall time from the call to the summary, start-up included, as
  a user sees it; ``steady_files_per_min``: the same without the start-up;
- ``startup_s``: from the call to the first task's start (spawning the workers, importing,
  loading the model once per worker);
- ``gap_s_per_file``: the scheduling overhead per file, the engine's time outside the restyle
  itself: how long a worker waited between finishing one file and starting its next
  (dispatch, results, bookkeeping), on the workers' own clocks;
- ``task_s_per_file`` and ``setup_s_per_file``: the workers' own time per file, and the part of
  it spent building the file's restyler.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from espace_live.bench.registry import Budget, register
from espace_live.bench.timing import scratch_dir

#: (files, clip size, fps, passage) per budget.
SETUP: dict[str, tuple[int, tuple[int, int], float, str]] = {
    "quick": (4, (320, 240), 15.0, "piper"),
    "full": (8, (640, 480), 30.0, "piper"),
    "long": (16, (640, 480), 30.0, "alice"),
}
ENGINES = (("local", 1), ("local", 2), ("dask", 2))


def _library(folder: Path, clip: Path, n: int) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        target = folder / f"take{i:03d}{clip.suffix}"
        if not target.exists():
            shutil.copyfile(clip, target)
    return folder


def _run(inputs: Path, out: Path, engine: str, workers: int) -> dict[str, Any]:
    from espace_live.batch.plan import RestyleOptions
    from espace_live.batch.runner import run_batch

    s = run_batch([str(inputs)], out, RestyleOptions(style="neutral", source_style="happy"),
                  engine=engine, workers=workers, segment=0)
    if s.failed or s.done == 0:
        reasons = [r.get("reason") for r in s.records if r["status"] == "failed"]
        raise RuntimeError(f"batch benchmark: files failed: {reasons[:1]}")
    sched = s.scheduling()
    steady = max(s.elapsed - sched["startup_s"], 1e-9)
    return {
        "engine": engine, "workers": workers, "wall_s": s.elapsed,
        "files_per_min": 60.0 * s.done / s.elapsed, "fps": s.frames / s.elapsed,
        "steady_files_per_min": 60.0 * s.done / steady, "steady_fps": s.frames / steady,
        "startup_s": sched["startup_s"], "gap_s_per_file": sched["gap_s_per_task"],
        "task_s_per_file": s.worker_s / s.done, "setup_s_per_file": s.setup_s / s.done,
    }


def _render(result: dict[str, Any]) -> str:
    lines = [
        f"Library: {result['files']} copies of a {result['clip_frames']}-frame synthetic-actor "
        f"clip ({result['size']}, {result['clip_fps']:g} fps, happy → neutral); H.264 output; "
        f"all on this machine ({result['cores']} cores). A single `espace-live run` of the "
        f"clip restyles at {result['single_fps']:.1f} fps.",
        "",
        "| engine | workers | files/min | fps | steady files/min | steady fps | start-up s | "
        "scheduling s per file | task s per file | restyler set-up s per file |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["engines"]:
        lines.append(
            f"| {r['engine']} | {r['workers']} | {r['files_per_min']:.1f} | {r['fps']:.1f} | "
            f"{r['steady_files_per_min']:.1f} | {r['steady_fps']:.1f} | {r['startup_s']:.1f} | "
            f"{r['gap_s_per_file']:.3f} | {r['task_s_per_file']:.2f} | "
            f"{r['setup_s_per_file']:.3f} |")
    lines += [
        "",
        "Steady: without the start-up (spawning the workers, loading the model once in each). "
        "Scheduling per file: a worker's wait between one file and the next. "
        "docs/batch.md turns these into what a cluster of N machines should reach.",
    ]
    return "\n".join(lines)


@register("batch", summary="espace-live batch: files/min and fps, local 1/2 workers and Dask; "
          "scheduling overhead per file", render=_render)
def bench_batch(budget: Budget) -> dict[str, Any]:
    from espace_live.bench.timing import time_run
    from espace_live.restyle import Restyler
    from espace_live.synth.clip import render_clip

    n, size, fps, passage = SETUP[budget]
    engines = list(ENGINES)
    try:
        import distributed  # noqa: F401
    except ImportError:
        engines = [e for e in engines if e[0] != "dask"]
    with scratch_dir() as tmp:
        root = Path(tmp)
        clip = root / "clip.mp4"
        render_clip(clip, style="happy", passage=passage, seed=5, size=size, fps=fps)
        stats = time_run(clip, str(root / "single.mp4"),
                         stage=Restyler(None, style="neutral", source_style="happy"))
        library = _library(root / "library", clip, n)
        rows = [_run(library, root / f"out-{engine}{workers}", engine, workers)
                for engine, workers in engines]
    return {"files": n, "size": f"{size[0]}x{size[1]}", "clip_fps": fps,
            "clip_frames": stats.frames_out, "single_fps": stats.fps,
            "cores": os.cpu_count(), "engines": rows}
