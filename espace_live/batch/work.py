"""What a batch worker runs: one file, or one segment of one, through the ordinary pipeline.

A worker process loads the model once (:func:`init_worker` for the local pool, a Dask worker
plugin for a cluster) and keeps it for every task it is given; each task builds its own
:class:`~espace_live.restyle.Restyler` on that model, because a Restyler holds one stream's state.

A segment is decoded from the keyframe at or before its warm-up start; frames from the warm-up
start on go through the restyler (so its tracker, style estimate and bundle are warm when the
segment proper begins), and only output frames with ``start ≤ pts < end`` are written. A few
frames past the end are pushed too, so that the last kept frames see the same look-ahead as in a
single run. Errors come back as data (a one-line reason), never as a raised exception, so that
every engine reports them alike.
"""

from __future__ import annotations

import itertools
import os
import signal
import socket
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import av

from espace_live import pipeline
from espace_live.batch.plan import RestyleOptions, Segment
from espace_live.errors import EspaceError, InputError
from espace_live.media.frames import Frame, as_fraction
from espace_live.media.sink import open_sink
from espace_live.media.source import open_source

#: A test seam: when this environment variable names a file that exists, the first worker to
#: remove it exits at once (``os._exit``) a few frames into its task, as a killed worker would.
#: Several files (separated by ``os.pathsep``) kill as many workers, one each.
DIE_ONCE_ENV = "ESPACE_BATCH_DIE_ONCE"
_DIE_AFTER_FRAMES = 5

_MODELS: dict[str, Any] = {}


@dataclass(frozen=True)
class Task:
    """One unit of work: a whole file, or one segment of it, into a temporary output."""

    key: str  # unique in the batch: the file's key and the segment's index
    file_key: str
    input: str
    output: str
    format: str
    options: RestyleOptions
    segment: Segment
    frames_estimate: int = 0


@dataclass(frozen=True)
class TaskResult:
    """What a task did. ``setup_s`` is building the restyler; ``run_s`` the pipeline itself."""

    key: str
    ok: bool
    reason: str | None = None
    frames: int = 0
    setup_s: float = 0.0
    run_s: float = 0.0
    worker: str = ""
    first_time: Fraction | None = None  # seconds: the first frame written, on the input's clock
    started: float = 0.0  # wall clock (time.time()) when the worker began and ended the task
    ended: float = 0.0


def _model_key(model: str | None) -> str:
    # The name as given (the batch passes an absolute path): a Dask worker's own working
    # folder must not change which model a task finds.
    return model or "<default>"


def init_worker(model: str | None, load: bool = True) -> None:
    """A local worker's start: Ctrl-C belongs to the batch, and the model is loaded once."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if load:
        warm_up(cached_model(model))


def warm_up(model: Any) -> None:
    """Build what every restyler of this process shares (the tracker's model, ≈ 0.3 s) now,
    so that no file pays for it."""
    _ = model.tracker_model


def install_model(model: str | None, loaded: Any) -> None:
    """Put an already-loaded model in this process's cache under the name tasks ask for."""
    _MODELS[_model_key(model)] = loaded


def cached_model(model: str | None) -> Any:
    """The model this process has loaded for ``model`` (loading it the first time)."""
    key = _model_key(model)
    if key not in _MODELS:
        from espace_live.model import load_model

        _MODELS[key] = load_model(model)
    return _MODELS[key]


def _notice(message: str) -> None:
    print(f"espace-live: {message}", file=sys.stderr, flush=True)


class _Window:
    """A stage that keeps the restyler's output frames with ``start ≤ pts < end``."""

    def __init__(self, stage: pipeline.Stage, segment: Segment) -> None:
        self._stage = stage
        self._start = segment.start
        self._end = segment.end
        self._pushed = 0
        self._die = os.environ.get(DIE_ONCE_ENV)
        self.first_time: Fraction | None = None

    def push(self, frame: Frame) -> list[Frame]:
        self._pushed += 1
        if self._die and self._pushed == _DIE_AFTER_FRAMES:
            _die_once(self._die)
        return self._keep(self._stage.push(frame))

    def flush(self) -> list[Frame]:
        return self._keep(self._stage.flush())

    def _keep(self, frames: list[Frame]) -> list[Frame]:
        kept = [f for f in frames
                if (self._start is None or (f.pts is not None and f.pts >= self._start))
                and (self._end is None or (f.pts is not None and f.pts < self._end))]
        if kept and self.first_time is None and kept[0].pts is not None:
            self.first_time = kept[0].pts * (kept[0].time_base or Fraction(0))
        return kept


def _die_once(markers: str) -> None:
    for marker in markers.split(os.pathsep):
        try:
            os.remove(marker)
        except OSError:
            continue  # another worker took it, or there is none
        os._exit(70)


def segment_frames(path: str, segment: Segment, *, extra: int) -> Iterator[Frame]:
    """The frames of ``path`` from ``segment.warm`` to ``extra`` frames past ``segment.end``.

    Seeks to the keyframe at or before the warm-up start; a container whose seek lands late
    is read from its beginning instead, so no frame of the segment is ever missed.
    """
    try:
        container = av.open(path, metadata_errors="replace")
    except (av.FFmpegError, OSError) as exc:
        raise InputError(f"cannot read {path} as video: {exc}") from exc
    with container:
        vs = container.streams.video[0]
        vs.thread_type = "AUTO"
        tb = as_fraction(vs.time_base)
        frames = _decoded(container, vs)
        if segment.warm is not None:
            container.seek(segment.warm, stream=vs, backward=True, any_frame=False)
            frames = _decoded(container, vs)
            first = next(frames, None)
            if first is not None and first.pts is not None and first.pts > segment.warm:
                container.seek(vs.start_time or 0, stream=vs, backward=True)
                frames = _decoded(container, vs)
            elif first is not None:
                frames = itertools.chain([first], frames)
        after = 0
        for index, vframe in enumerate(frames):
            if vframe.pts is None:
                raise InputError(f"{path} has frames without timestamps: cannot cut it")
            if segment.warm is not None and vframe.pts < segment.warm:
                continue
            if segment.end is not None and vframe.pts >= segment.end:
                after += 1
                if after > extra:
                    return
            yield Frame(vframe.to_ndarray(format="rgb24"), int(vframe.pts), tb, index,
                        time.perf_counter())


def _decoded(container: Any, vs: Any) -> Iterator[Any]:
    for packet in container.demux(vs):
        try:
            yield from packet.decode()
        except av.InvalidDataError:
            continue  # one corrupt packet costs its frame, as in `run`


def run_task(task: Task) -> TaskResult:
    """Restyle one file or segment into ``task.output``; never raises for a bad input."""
    worker = f"{socket.gethostname()}:{os.getpid()}"
    wall0 = time.time()
    t0 = time.perf_counter()
    try:
        opts = task.options
        stage: pipeline.Stage = pipeline.Passthrough()
        lookahead = 0
        if not opts.passthrough:
            from espace_live.restyle import Restyler

            restyler = Restyler(cached_model(opts.model), style=opts.style,
                                source_style=opts.source_style, strength=opts.strength,
                                lookahead=opts.lookahead,
                                texture_strength=opts.texture_strength,
                                absolute=opts.absolute, inplace=True,
                                warn=lambda m: _notice(f"{Path(task.input).name}: {m}"))
            restyler.prepare()
            stage = restyler
            lookahead = restyler.lookahead
        t1 = time.perf_counter()
        window = _Window(stage, task.segment)
        whole = task.segment.start is None and task.segment.end is None
        with open_source(task.input) as src:
            sink = open_sink(task.output, format=task.format, codec=opts.codec, crf=opts.crf,
                             preset=opts.preset,
                             audio_stream=src.audio_stream if whole else None,
                             fps=src.video.fps, notice=_notice, rotation=src.video.rotation)
            frames: Any = src if whole else segment_frames(task.input, task.segment,
                                                           extra=lookahead + 1)
            stats = pipeline.run(frames, sink, stage=window)
        t2 = time.perf_counter()
        return TaskResult(task.key, True, None, stats.frames_out, t1 - t0, t2 - t1, worker,
                          window.first_time, wall0, time.time())
    except EspaceError as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    except MemoryError:
        reason = "out of memory"
    except Exception as exc:
        reason = f"internal error: {type(exc).__name__}: {exc}".splitlines()[0]
    Path(task.output).unlink(missing_ok=True)
    return TaskResult(task.key, False, reason, 0, 0.0, time.perf_counter() - t0, worker,
                      None, wall0, time.time())
