"""Benchmark ``long`` (budget ``--long`` only): memory and latency over a long run.

1. 54,000 frames (30 minutes at 30 fps) of a looping synthetic-actor clip through the restyler
   into the null sink at full speed, sampling the process's resident memory: the drift is the
   growth from the median of the run's second tenth (after warm-up) to the median of its last
   tenth, in per cent (the robustness issue holds it to ≤ 5 %).
2. Two minutes of the same loop paced at 1× real time into a live encoder: latency from arrival
   to output per frame, and each minute's median against the first minute's (≤ 20 % apart).

Under the ``quick`` and ``full`` budgets it does a scaled-down run (``full``: 3,000 frames and
20 s paced; ``quick``: 300 frames and 4 s), so that the code path is exercised, and says so in
its section.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from espace_live.bench.registry import Budget, register
from espace_live.bench.timing import scratch_dir
from espace_live.media.frames import Frame
from espace_live.media.source import AudioPacket, Source, open_source

FRAMES = {"quick": 300, "full": 3000, "long": 54_000}
PACED_S = {"quick": 4.0, "full": 20.0, "long": 120.0}


def rss_mib() -> float:
    """This process's resident set size in MiB (Linux ``/proc``; NaN elsewhere)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


class LoopSource(Source):
    """Play a file over and over (video only) with continuous timestamps, ``frames`` in all."""

    def __init__(self, path: str | Path, *, frames: int) -> None:
        self._path = str(path)
        self._frames = frames
        with open_source(self._path) as probe:
            self.video = probe.video
        self.kind = "file"
        self.name = f"{self._path} (looped)"
        self.audio_stream = None

    def __iter__(self) -> Iterator[Frame | AudioPacket]:
        n = 0
        offset = 0
        while n < self._frames:
            first = last = step = None
            with open_source(self._path) as src:
                for item in src:
                    if not isinstance(item, Frame):
                        continue
                    pts = item.pts or 0
                    if last is not None:
                        step = pts - last
                    first = pts if first is None else first
                    last = pts
                    yield Frame(item.image, offset + pts - first, item.time_base, n)
                    n += 1
                    if n >= self._frames:
                        return
            if first is None or last is None:
                return  # a file without frames would loop forever
            # The next pass starts one frame period after this one's last frame.
            offset += last - first + (step or 1)

    def close(self) -> None:
        pass


def memory_run(clip: Path, *, frames: int) -> dict[str, Any]:
    """Full-speed restyle of ``frames`` looped frames into the null sink, sampling RSS."""
    from espace_live import pipeline
    from espace_live.media.sink import NullSink
    from espace_live.restyle import Restyler

    samples: list[tuple[int, float]] = []
    stage = Restyler(None, style="neutral", source_style="happy", warn=lambda _m: None)
    stats = pipeline.run(LoopSource(clip, frames=frames), NullSink(), stage=stage,
                         on_progress=lambda s: samples.append((s.frames_in, rss_mib())),
                         progress_every=1.0)
    samples.append((stats.frames_in, rss_mib()))
    f = np.array([s[0] for s in samples], float)
    r = np.array([s[1] for s in samples], float)
    early = r[(f >= 0.1 * frames) & (f < 0.2 * frames)]
    late = r[f >= 0.9 * frames]
    base = float(np.median(early)) if early.size else float(r[0])
    end = float(np.median(late)) if late.size else float(r[-1])
    return {"frames": stats.frames_out, "fps": stats.fps, "rss_start_mib": base,
            "rss_end_mib": end, "rss_drift_pct": 100 * (end - base) / base,
            "samples": [[int(a), round(float(b), 1)] for a, b in zip(f, r, strict=True)]}


def paced_run(clip: Path, tmp: Path, *, seconds: float) -> dict[str, Any]:
    """The loop at 1× pace into a live encoder: latency per frame over time."""
    from espace_live import pipeline
    from espace_live.media.camera import PacedSource
    from espace_live.media.sink import AvSink, default_encoder
    from espace_live.restyle import Restyler

    loop = LoopSource(clip, frames=int(seconds * 30))
    src = PacedSource(loop)
    sink = AvSink(str(tmp / "paced.nut"), kind="file", format="nut",
                  encoder=default_encoder("pipe", "nut"), fps=loop.video.fps)
    stage = Restyler(None, style="neutral", source_style="happy", warn=lambda _m: None)
    stage.prepare()
    stats = pipeline.run(src, sink, stage=stage, drop="oldest")
    lat = np.asarray(stats.latency_s) * 1000
    t = np.arange(len(lat)) / 30.0
    per_s = [float(np.median(lat[(t >= s) & (t < s + 1)])) for s in range(int(t[-1]) + 1)]
    minute = 60.0 if seconds >= 120 else seconds / 2
    first = float(np.median(lat[t < minute]))
    windows = [(t >= m) & (t < m + minute) for m in np.arange(minute, t[-1] + 1e-9, minute)]
    later = [float(np.median(lat[w])) for w in windows if w.any()]
    return {"seconds": seconds, "frames": stats.frames_out, "dropped": stats.dropped,
            "window_s": minute, "first_window_ms": first, "later_windows_ms": later,
            "worst_change_pct": max((100 * abs(v - first) / first for v in later), default=0.0),
            "p50_ms": float(np.median(lat)), "p99_ms": float(np.percentile(lat, 99)),
            "per_second_ms": [round(v, 2) for v in per_s]}


def _plots(result: dict[str, Any]) -> dict[str, bytes]:
    from espace_live.learn.plots import plot

    m = np.asarray(result["memory"]["samples"], float)
    p = result["paced"]
    return {
        "long_rss.png": plot([("RSS", m[:, 0], m[:, 1])], title="Resident memory over the run",
                             xlabel="frames", ylabel="MiB"),
        "long_latency.png": plot(
            [("median latency per second", np.arange(len(p["per_second_ms"])),
              np.asarray(p["per_second_ms"]))],
            title="Latency at 1x pace", xlabel="seconds", ylabel="ms"),
    }


def _render(result: dict[str, Any]) -> str:
    m, p = result["memory"], result["paced"]
    scaled = "" if result["budget"] == "long" else (
        f" (scaled down under budget `{result['budget']}`: `--long` runs 54,000 frames and "
        "120 s paced)")
    return "\n".join([
        f"Restyling a looped synthetic clip at 640×480 into the null sink{scaled}.",
        "",
        "| figure | value | limit |",
        "|---|---|---|",
        f"| frames at full speed | {m['frames']} ({m['fps']:.1f} fps) | |",
        f"| RSS after warm-up → at the end | {m['rss_start_mib']:.0f} → "
        f"{m['rss_end_mib']:.0f} MiB | |",
        f"| RSS drift | {m['rss_drift_pct']:+.2f} % | ≤ 5 % |",
        f"| paced at 1× | {p['seconds']:.0f} s, {p['frames']} frames, {p['dropped']} dropped | |",
        f"| latency p50 / p99 | {p['p50_ms']:.1f} / {p['p99_ms']:.1f} ms | |",
        f"| latency, first {p['window_s']:.0f} s median → later windows | "
        f"{p['first_window_ms']:.1f} → "
        + ", ".join(f"{v:.1f}" for v in p["later_windows_ms"])
        + f" ms (worst {p['worst_change_pct']:.1f} %) | ≤ 20 % |",
        "",
        "![RSS over the run](bench/long_rss.png) ![latency over time](bench/long_latency.png)",
    ])


@register("long", summary="RSS drift over a long run and latency over time at 1x pace",
          render=_render, plots=_plots)
def bench_long(budget: Budget) -> dict[str, Any]:
    from espace_live.bench.bench_pipeline import make_clip

    with scratch_dir() as name:
        tmp = Path(name)
        clip = make_clip(tmp / "loop.mp4", size=(640, 480), quick=budget == "quick")
        memory = memory_run(clip, frames=FRAMES[budget])
        paced = paced_run(clip, tmp, seconds=PACED_S[budget])
    return {"budget": budget, "memory": memory, "paced": paced}
