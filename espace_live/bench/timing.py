"""Shared helpers for benchmarks: a whole run through the real pipeline, medians, and a model
trained once per process on synthetic takes."""

from __future__ import annotations

import functools
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from espace_live import pipeline
from espace_live.face import mesh
from espace_live.media.sink import open_sink
from espace_live.media.source import open_source


def time_run(
    input_path: str | Path,
    output: str,
    *,
    stage: pipeline.Stage | None = None,
    **sink_options: Any,
) -> pipeline.PipelineStats:
    """Run ``input_path`` through ``stage`` into ``output`` exactly as ``espace-live run`` does.

    That includes the stage's ``prepare()`` (the Restyler loads its landmarker and builds its
    tracker, ≈ 0.2–0.3 s) before the input opens and the pipeline's clock starts; start-up is
    measured on its own (``bench pipeline``'s start-up row, the whole ``espace-live run``).
    """
    prepare = getattr(stage, "prepare", None)
    if callable(prepare):
        prepare()
    with open_source(str(input_path)) as src:
        sink = open_sink(output, audio_stream=src.audio_stream, fps=src.video.fps,
                         rotation=src.video.rotation, **sink_options)
        return pipeline.run(src, sink, stage=stage)


def close_stage(stage: Any) -> None:
    """Close ``stage`` if it has a ``close`` (a Restyler's worker threads); ``None`` and plain
    stages have nothing to close."""
    close = getattr(stage, "close", None)
    if callable(close):
        close()


class TimedStage:
    """A stage that records when each push started, how long it took, and the filter thread's
    own CPU time in it (which other processes' load does not inflate)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.rows: list[tuple[float, float, float]] = []

    def prepare(self) -> None:
        prepare = getattr(self.inner, "prepare", None)
        if callable(prepare):
            prepare()

    def push(self, frame: Any) -> list[Any]:
        t0, c0 = time.perf_counter(), time.thread_time()
        out: list[Any] = self.inner.push(frame)
        self.rows.append((t0, time.perf_counter() - t0, time.thread_time() - c0))
        return out

    def cpu_ms(self, *, skip: int = 15) -> dict[str, float]:
        """The filter thread's CPU per frame, p50 and p99 (ms), after ``skip`` warm-up frames."""
        cpu = np.array([r[2] for r in self.rows[skip:]] or [np.nan]) * 1000
        return {"cpu_p50_ms": float(np.median(cpu)), "cpu_p99_ms": float(np.percentile(cpu, 99))}

    def flush(self) -> list[Any]:
        out: list[Any] = self.inner.flush()
        return out


#: Name prefixes of the threads a Restyler works in beside the stream's (espace_live.recheck,
#: espace_live.person): their CPU is the filter's too.
WORKER_THREADS = ("espace-recheck", "espace-identity")


def worker_cpu_s(prefixes: tuple[str, ...] = WORKER_THREADS) -> dict[int, float]:
    """CPU seconds so far of each live thread whose name starts with one of ``prefixes``, by
    thread id (Linux: the thread's own CPU clock; elsewhere empty)."""
    import threading

    out = {}
    for t in threading.enumerate():
        if t.ident is None or not t.name.startswith(prefixes):
            continue
        try:
            out[t.ident] = time.clock_gettime(time.pthread_getcpuclockid(t.ident))
        except (AttributeError, OSError):
            continue
    return out


def median_of(runs: int, fn: Callable[[], float]) -> dict[str, float]:
    """Call ``fn`` ``runs`` times; return its median, min and max."""
    values = [fn() for _ in range(runs)]
    return {
        "median": statistics.median(values),
        "min": min(values),
        "max": max(values),
        "runs": runs,
    }


def scratch_dir() -> tempfile.TemporaryDirectory[str]:
    """A temporary folder for a benchmark's media."""
    return tempfile.TemporaryDirectory(prefix="espace-bench-")


@dataclass(frozen=True)
class TrainedTakes:
    """A model trained on synthetic takes, kept for the rest of the process."""

    folder: Path
    takes: tuple[Path, ...]
    styles: tuple[str, ...]
    train_s: float
    result: dict[str, Any]


_KEEP: list[tempfile.TemporaryDirectory[str]] = []


def trained_on(passage: str, styles: tuple[str, ...], *, seed: int = 100,
               actor: str | None = None, oracle: bool = False,
               donor: bool = False) -> TrainedTakes:
    """Render one take of ``passage`` per style (seeds ``seed + i``) and train a model on them.

    Cached per process, so the ``train`` and ``restyle`` benchmarks of one run share one
    training (and its time is measured once). The folder lives until the process exits.
    ``actor`` picks the synthetic actor; ``oracle`` trains the same takes on their ground truth
    (points and alignment: DESIGN §3.5's oracle), and ``donor`` as a donor of styles is
    trained (``train.DONOR_OPTIONS``), both reusing the product model's renders.
    """
    from espace_live.synth.actors import DEFAULT_ACTOR

    return _trained_on(passage, styles, seed, actor or DEFAULT_ACTOR, oracle, donor)


@functools.lru_cache(maxsize=16)
def _trained_on(passage: str, styles: tuple[str, ...], seed: int, actor: str,
                oracle: bool, donor: bool) -> TrainedTakes:
    from espace_live.synth.clip import render_clip
    from espace_live.train import DONOR_OPTIONS, Take, TakeTruth, train

    if oracle or donor:
        base = trained_on(passage, styles, seed=seed, actor=actor)
        takes = [Take(s, p) for s, p in zip(styles, base.takes, strict=True)]
        truth = []
        for t in takes if oracle else ():
            with np.load(t.path.with_suffix(".npz")) as z:
                truth.append(TakeTruth(mesh.subset(z["landmarks"]).astype(np.float32),
                                       z["content_time"].astype(np.float64)))
        folder = base.folder.with_name("oracle" if oracle else "donor")
        t0 = time.perf_counter()
        result = (train(takes, folder, truth=truth) if oracle
                  else train(takes, folder, options=DONOR_OPTIONS))
        return TrainedTakes(folder, base.takes, styles, time.perf_counter() - t0, result)
    tmp = scratch_dir()
    _KEEP.append(tmp)
    takes = []
    for i, style in enumerate(styles):
        path = Path(tmp.name) / f"{passage}_{style}.mp4"
        render_clip(path, style=style, passage=passage, seed=seed + i, actor=actor)
        takes.append(Take(style, path))
    t0 = time.perf_counter()
    result = train(takes, Path(tmp.name) / "model")
    train_s = time.perf_counter() - t0
    return TrainedTakes(Path(tmp.name) / "model", tuple(t.path for t in takes), styles, train_s,
                        result)
