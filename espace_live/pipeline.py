"""Stream a source through a frame stage into a sink, with decode and encode in their own threads.

    decode thread ──in queue──> caller's thread (stage.push) ──out queue──> encode thread

Queues are bounded. Under ``drop="never"`` (files, pipes) a full queue blocks its producer, so a
slow stage slows the reader and nothing is lost. Under ``drop="oldest"`` (cameras, network) a full
input queue discards its oldest video frame and counts it, so a live source is never held up and
latency stays bounded. Audio packets are never dropped: they bypass the stage and go straight to
the sink, which interleaves them by timestamp.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

from espace_live.errors import DeviceError, EspaceError
from espace_live.media.frames import Frame
from espace_live.media.sink import Sink
from espace_live.media.source import AudioPacket, Source
from espace_live.samples import Samples

DropPolicy = Literal["never", "oldest"]
Item = Frame | AudioPacket
_END = object()
#: What :meth:`BoundedQueue.get` returns when its wait ran out.
TIMEOUT = object()


class Stage(Protocol):
    """What the pipeline runs per frame: a restyler, or the identity for ``--passthrough``."""

    def push(self, frame: Frame) -> list[Frame]: ...

    def flush(self) -> list[Frame]: ...


class Passthrough:
    """The identity stage: every frame comes out as it went in."""

    def push(self, frame: Frame) -> list[Frame]:
        return [frame]

    def flush(self) -> list[Frame]:
        return []


class BoundedQueue:
    """A bounded FIFO whose producer waits (``never``) or drops the oldest frame (``oldest``)."""

    def __init__(self, maxsize: int, *, drop: DropPolicy = "never") -> None:
        self._items: collections.deque[Any] = collections.deque()
        self._maxsize = maxsize
        self._drop = drop
        self._cond = threading.Condition()
        self.dropped = 0
        self._closed = False

    def put(self, item: Any) -> bool:
        """Add an item; returns False when the queue was closed by the consumer."""
        with self._cond:
            while len(self._items) >= self._maxsize and not self._closed:
                if self._drop == "oldest" and isinstance(item, Frame):
                    for i, old in enumerate(self._items):
                        if isinstance(old, Frame):
                            del self._items[i]
                            self.dropped += 1
                            break
                    else:
                        self._cond.wait(0.05)
                else:
                    self._cond.wait(0.05)
            if self._closed:
                return False
            self._items.append(item)
            self._cond.notify_all()
            return True

    def put_end(self) -> None:
        """Mark the end of the stream (never dropped, never blocks)."""
        with self._cond:
            self._items.append(_END)
            self._cond.notify_all()

    def get(self, timeout: float | None = None) -> Any:
        """The next item; :data:`TIMEOUT` when none came within ``timeout`` seconds."""
        deadline = None if timeout is None else time.perf_counter() + timeout
        with self._cond:
            while not self._items:
                if deadline is None:
                    self._cond.wait()
                    continue
                left = deadline - time.perf_counter()
                if left <= 0:
                    return TIMEOUT
                self._cond.wait(left)
            item = self._items.popleft()
            self._cond.notify_all()
            return item

    def close(self) -> None:
        """Tell producers nobody will read on (they stop instead of waiting)."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def __len__(self) -> int:
        return len(self._items)


@dataclass
class PipelineStats:
    """What a run measured. Times are seconds; per-frame records (the most recent 65,536
    frames) are in output order."""

    frames_in: int = 0
    frames_out: int = 0
    audio_packets: int = 0
    dropped: int = 0
    started: float = field(default_factory=time.perf_counter)
    finished: float = 0.0
    first_output: float | None = None
    decode_s: Samples = field(default_factory=Samples)
    stage_s: Samples = field(default_factory=Samples)
    encode_s: Samples = field(default_factory=Samples)
    latency_s: Samples = field(default_factory=Samples)
    interrupted: bool = False

    @property
    def elapsed(self) -> float:
        return (self.finished or time.perf_counter()) - self.started

    @property
    def fps(self) -> float:
        return self.frames_out / self.elapsed if self.elapsed > 0 else 0.0

    def summary(self) -> dict[str, float]:
        """Medians and p99s (milliseconds) of the per-frame figures, plus totals."""

        def pct(values: Samples, q: float) -> float:
            return values.percentile_ms(q)

        return {
            "frames_in": self.frames_in,
            "frames_out": self.frames_out,
            "dropped": self.dropped,
            "fps": self.fps,
            "decode_ms_p50": pct(self.decode_s, 50),
            "stage_ms_p50": pct(self.stage_s, 50),
            "stage_ms_p99": pct(self.stage_s, 99),
            "encode_ms_p50": pct(self.encode_s, 50),
            "latency_ms_p50": pct(self.latency_s, 50),
            "latency_ms_p99": pct(self.latency_s, 99),
        }


def run(
    source: Source | Iterable[Item],
    sink: Sink,
    *,
    stage: Stage | None = None,
    drop: DropPolicy = "never",
    queue_size: int = 8,
    on_progress: Callable[[PipelineStats], None] | None = None,
    progress_every: float = 0.5,
    stop: threading.Event | None = None,
    stall_timeout: float | None = None,
) -> PipelineStats:
    """Stream every item of ``source`` through ``stage`` into ``sink``, then close the sink.

    Parameters
    ----------
    source : Source or iterable of Frame and AudioPacket
        Read in its own thread.
    sink : Sink
        Written in its own thread, and closed (finalised) at the end, also after an error.
    stage : Stage, optional
        Runs in the calling thread; ``None`` is :class:`Passthrough`.
    drop : {"never", "oldest"}
        What a full input queue does (see the module docstring).
    queue_size : int
        Capacity of each queue, in items.
    on_progress : callable, optional
        Called with the stats about every ``progress_every`` seconds, from the calling thread.
    stop : threading.Event, optional
        Set it (e.g. from a signal handler) to end the run early; frames already read are still
        filtered and written, and the sink is finalised.
    stall_timeout : float, optional
        For live sources: when nothing arrives for this many seconds (a camera that stopped
        delivering), end the run with :class:`~espace_live.errors.DeviceError` after
        finalising the sink with every frame received.

    Returns
    -------
    PipelineStats

    Raises
    ------
    EspaceError
        Whatever the source, stage or sink raised; the sink is finalised first.
    """
    stage = stage or Passthrough()
    stop = stop or threading.Event()
    stats = PipelineStats()
    in_q = BoundedQueue(queue_size, drop=drop)
    out_q = BoundedQueue(queue_size)
    errors: list[BaseException] = []
    stalled: DeviceError | None = None

    def reader() -> None:
        try:
            it = iter(source)
            while not stop.is_set():
                t0 = time.perf_counter()
                try:
                    item = next(it)
                except StopIteration:
                    break
                if isinstance(item, Frame):
                    stats.decode_s.append(time.perf_counter() - t0)
                if not in_q.put(item):
                    break
        except BaseException as exc:  # handed to the caller's thread
            errors.append(exc)
        finally:
            in_q.put_end()

    def writer() -> None:
        broken = False
        while True:
            item = out_q.get()
            if item is _END:
                break
            if broken:
                continue
            try:
                t0 = time.perf_counter()
                sink.write(item)
                now = time.perf_counter()
                if isinstance(item, Frame):
                    stats.encode_s.append(now - t0)
                    stats.frames_out += 1
                    if item.arrival:
                        stats.latency_s.append(now - item.arrival)
                    if stats.first_output is None:
                        stats.first_output = now
                else:
                    stats.audio_packets += 1
            except BaseException as exc:
                errors.append(exc)
                broken = True
                stop.set()
                out_q.close()
                in_q.close()

    read_thread = threading.Thread(target=reader, name="espace-decode", daemon=True)
    write_thread = threading.Thread(target=writer, name="espace-encode", daemon=True)
    read_thread.start()
    write_thread.start()
    last_progress = time.perf_counter()
    try:
        while True:
            item = in_q.get(timeout=stall_timeout)
            if item is TIMEOUT:
                stop.set()
                stalled = DeviceError(
                    f"{getattr(source, 'name', 'the source')} stopped delivering frames: "
                    f"nothing for {stall_timeout:g} s (the {stats.frames_in} frames received "
                    "are written)")
                break
            if item is _END:
                # The reader ends early only when told to stop (signal, or a failed sink).
                stats.interrupted = stop.is_set() and not errors
                break
            if isinstance(item, AudioPacket):
                out_q.put(item)
                continue
            stats.frames_in += 1
            t0 = time.perf_counter()
            outputs = stage.push(item)
            stats.stage_s.append(time.perf_counter() - t0)
            for frame in outputs:
                out_q.put(frame)
            if on_progress and time.perf_counter() - last_progress >= progress_every:
                stats.dropped = in_q.dropped
                on_progress(stats)
                last_progress = time.perf_counter()
            if errors:
                break
        if not errors:
            for frame in stage.flush():
                out_q.put(frame)
    except KeyboardInterrupt:
        stats.interrupted = True
        stop.set()
        in_q.close()
        for frame in stage.flush():
            out_q.put(frame)
    finally:
        stop.set()
        in_q.close()
        out_q.put_end()
        write_thread.join()
        stats.dropped = in_q.dropped
        try:
            sink.close()
        except BaseException as exc:
            errors.append(exc)
        stats.finished = time.perf_counter()
    if errors:
        first = next((e for e in errors if isinstance(e, EspaceError)), errors[0])
        raise first
    if stalled is not None:
        raise stalled
    return stats
