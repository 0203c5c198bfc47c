"""Benchmark ``control``: what ``run --control`` costs the filter (issue 18's acceptance figure).

A looped synthetic-actor clip at 640×480, paced at 1× (30 fps, as a camera delivers), through
the restyler into the null sink: once plain, and once with the control server beside it and one
client watching ``/stream.mjpg`` (a socket reading the MJPEG stream as fast as it comes, in
another thread, as a browser tab would). The filter's time per frame (the stage's ``push``) is
compared, p50 and p99, in alternating runs; the figure is the median over runs. The limit is
p99 within 0.5 ms of the plain run's. On a machine shared with other work, runs a minute apart
see different loads; so one more run keeps the server up throughout and has the client watch in
every other second, comparing the frames watched with those not, under the same load.
"""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from espace_live.bench.registry import Budget, register
from espace_live.bench.timing import TimedStage, scratch_dir

FRAMES = {"quick": 90, "full": 450, "long": 900}
RUNS = {"quick": 1, "full": 5, "long": 9}


class _Watcher:
    """One MJPEG client in a thread: reads ``/stream.mjpg`` until stopped, counting frames."""

    def __init__(self, port: int) -> None:
        self.frames = 0
        self.bytes = 0
        self._stop = threading.Event()
        self._sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        self._sock.sendall(b"GET /stream.mjpg HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        tail = b""
        while not self._stop.is_set():
            try:
                data = self._sock.recv(1 << 16)
            except OSError:
                return
            if not data:
                return
            self.bytes += len(data)
            chunk = tail + data
            self.frames += chunk.count(b"--espaceframe")
            tail = chunk[-16:]

    def close(self) -> None:
        self._stop.set()
        self._sock.close()
        self._thread.join(timeout=2)


def interleaved_run(clip: Path, *, frames: int, window: float = 1.0) -> dict[str, Any]:
    """One paced run with the control server, a client watching ``/stream.mjpg`` in every other
    ``window`` seconds: the filter's p50/p99 watched and not, under the same machine load."""
    from espace_live import pipeline
    from espace_live.bench.bench_long import LoopSource
    from espace_live.control.server import ControlServer
    from espace_live.control.stage import LiveStage
    from espace_live.media.camera import PacedSource
    from espace_live.media.sink import NullSink
    from espace_live.restyle import Restyler

    restyler = Restyler(None, style="neutral", source_style="happy", warn=lambda _m: None)
    restyler.control.attach()
    restyler.prepare()
    live = LiveStage(restyler)
    stage = TimedStage(live)
    watched: list[tuple[float, float]] = []
    done = threading.Event()
    with ControlServer(restyler.control, live.slot, figures=live.figures) as server:

        def toggle() -> None:
            while not done.wait(window):
                w = _Watcher(server.port)
                t_on = time.perf_counter()
                done.wait(window)
                w.close()
                watched.append((t_on, time.perf_counter()))

        toggler = threading.Thread(target=toggle, daemon=True)
        toggler.start()
        try:
            pipeline.run(PacedSource(LoopSource(clip, frames=frames)), NullSink(), stage=stage,
                         drop="oldest")
        finally:
            done.set()
            toggler.join(timeout=5)
    rows = stage.rows[15:]
    on = np.array([any(a <= t < b for a, b in watched) for t, _, _ in rows])
    ms = np.array([dt for _, dt, _ in rows]) * 1000
    # Frames within 50 ms of a connect or a close belong to neither side.
    edge = np.array([any(abs(t - x) < 0.05 for ab in watched for x in ab) for t, _, _ in rows])

    cpu = np.array([c for _, _, c in rows]) * 1000

    def fig(sel: np.ndarray) -> dict[str, float]:
        return {"frames": int(sel.sum()), "p50_ms": float(np.median(ms[sel])),
                "p99_ms": float(np.percentile(ms[sel], 99)),
                "cpu_p50_ms": float(np.median(cpu[sel])),
                "cpu_p99_ms": float(np.percentile(cpu[sel], 99))}

    w, u = fig(on & ~edge), fig(~on & ~edge)
    return {"watched": w, "unwatched": u, "p99_delta_ms": w["p99_ms"] - u["p99_ms"],
            "encoded": live.slot.encoded}


def one_run(clip: Path, *, frames: int, control: bool) -> dict[str, Any]:
    """Restyle ``frames`` paced frames; with ``control``, serve and watch the stream."""
    from espace_live import pipeline
    from espace_live.bench.bench_long import LoopSource
    from espace_live.media.camera import PacedSource
    from espace_live.media.sink import NullSink
    from espace_live.restyle import Restyler

    restyler = Restyler(None, style="neutral", source_style="happy", warn=lambda _m: None)
    src = PacedSource(LoopSource(clip, frames=frames))
    if not control:
        restyler.prepare()
        timed = TimedStage(restyler)
        stats = pipeline.run(src, NullSink(), stage=timed, drop="oldest")
        extra: dict[str, Any] = {}
    else:
        from espace_live.control.server import ControlServer
        from espace_live.control.stage import LiveStage

        restyler.control.attach()
        restyler.prepare()
        stage = LiveStage(restyler)
        with ControlServer(restyler.control, stage.slot, figures=stage.figures) as server:
            watcher = _Watcher(server.port)
            timed = TimedStage(stage)
            try:
                stats = pipeline.run(src, NullSink(), stage=timed, drop="oldest")
            finally:
                watcher.close()
        extra = {"client_frames": watcher.frames, "jpegs_encoded": stage.slot.encoded,
                 "client_mib": round(watcher.bytes / 2**20, 1)}
    stage_ms = np.asarray(stats.stage_s)[15:] * 1000  # past the first half second
    if stage_ms.size == 0:  # every frame but the first few dropped: nothing to time
        stage_ms = np.array([np.nan])
    return {"frames": stats.frames_out, "dropped": stats.dropped,
            "p50_ms": float(np.median(stage_ms)), "p99_ms": float(np.percentile(stage_ms, 99)),
            **timed.cpu_ms(), **extra}


def _render(result: dict[str, Any]) -> str:
    p, c = result["plain"], result["control"]
    return "\n".join([
        f"A looped synthetic clip at 640×480 paced at 30 fps, {result['frames']} frames per run, "
        f"{result['runs']} alternating run(s) of each (medians); the filter's time per frame.",
        "",
        "| run | filter p50 | filter p99 | its thread's CPU p50 / p99 | dropped | client frames "
        "| JPEGs encoded |",
        "|---|---|---|---|---|---|---|",
        f"| plain | {p['p50_ms']:.2f} ms | {p['p99_ms']:.2f} ms | {p['cpu_p50_ms']:.2f} / "
        f"{p['cpu_p99_ms']:.2f} ms | {p['dropped']:.0f} | | |",
        f"| `--control`, one client on `/stream.mjpg` | {c['p50_ms']:.2f} ms | "
        f"{c['p99_ms']:.2f} ms | {c['cpu_p50_ms']:.2f} / {c['cpu_p99_ms']:.2f} ms | "
        f"{c['dropped']:.0f} | {c['client_frames']:.0f} | {c['jpegs_encoded']:.0f} |",
        "",
        f"p99 difference: {result['p99_delta_ms']:+.2f} ms (limit: within 0.5 ms); of the "
        f"filter thread's own CPU time: {c['cpu_p99_ms'] - p['cpu_p99_ms']:+.2f} ms.",
        "",
        "The same under one load: one run with the server, a client watching in every other "
        "second.",
        "",
        "| frames | filter p50 | filter p99 | its thread's CPU p50 / p99 |",
        "|---|---|---|---|",
        *(f"| {k} ({v['frames']}) | {v['p50_ms']:.2f} ms | {v['p99_ms']:.2f} ms | "
          f"{v['cpu_p50_ms']:.2f} / {v['cpu_p99_ms']:.2f} ms |"
          for k, v in ((k, result["interleaved"][k]) for k in ("unwatched", "watched"))),
        "",
        f"p99 difference: {result['interleaved']['p99_delta_ms']:+.2f} ms.",
    ])


@register("control", summary="the filter's p50/p99 at 640x480 with and without --control "
          "while one client watches /stream.mjpg", render=_render)
def bench_control(budget: Budget) -> dict[str, Any]:
    from espace_live.bench.bench_pipeline import make_clip

    frames, runs = FRAMES[budget], RUNS[budget]
    with scratch_dir() as name:
        clip = make_clip(Path(name) / "loop.mp4", size=(640, 480), quick=budget == "quick")
        one_run(clip, frames=60, control=True)  # warm-up: kernels loaded, first sessions made
        plain, ctl = [], []
        for _ in range(runs):
            plain.append(one_run(clip, frames=frames, control=False))
            ctl.append(one_run(clip, frames=frames, control=True))
        inter = interleaved_run(clip, frames=frames * runs)

    def med(rows: list[dict[str, Any]]) -> dict[str, Any]:
        return {k: float(np.median([r[k] for r in rows])) for k in rows[0]}

    p, c = med(plain), med(ctl)
    return {"interleaved": inter, "budget": budget, "frames": frames, "runs": runs, "plain": p,
            "control": c,
            "p99_delta_ms": c["p99_ms"] - p["p99_ms"],
            "runs_p99_ms": {"plain": [r["p99_ms"] for r in plain],
                            "control": [r["p99_ms"] for r in ctl]}}
