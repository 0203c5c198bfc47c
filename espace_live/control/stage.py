"""The filter's side of live control: the Restyler as a pipeline stage that hands its latest
output to a :class:`~espace_live.control.preview.FrameSlot` and keeps a few live figures."""

from __future__ import annotations

import collections
import time
from typing import Any

from espace_live.control.preview import FrameSlot
from espace_live.media.frames import Frame

#: Seconds of output the live frame rate is measured over.
FPS_WINDOW = 2.0


class LiveStage:
    """Wrap a stage (a :class:`~espace_live.restyle.Restyler`) for ``run --control``.

    Parameters
    ----------
    restyler : Restyler
    slot : FrameSlot, optional
        Receives every frame that comes out (default: a new one, ``self.slot``).

    Attributes
    ----------
    frames : int
        Frames out of the stage so far.
    dropped : int
        Frames the input dropped, as the pipeline last reported (set by the caller).
    """

    def __init__(self, restyler: Any, *, slot: FrameSlot | None = None) -> None:
        self.restyler = restyler
        self.slot = slot or FrameSlot()
        self.dropped = 0
        self._times: collections.deque[float] = collections.deque(maxlen=256)
        self._latency = float("nan")
        self.frames = 0

    def push(self, frame: Frame) -> list[Frame]:
        self.slot.busy = True
        try:
            return self._out(self.restyler.push(frame))
        finally:
            self.slot.busy = False

    def flush(self) -> list[Frame]:
        return self._out(self.restyler.flush())

    def prepare(self) -> None:
        self.restyler.prepare()

    def _out(self, frames: list[Frame]) -> list[Frame]:
        if frames:
            now = time.perf_counter()
            last = frames[-1]
            self.slot.put(last)
            self.frames += len(frames)
            self._times.extend([now] * len(frames))
            if last.arrival:
                self._latency = now - last.arrival
        return frames

    def figures(self) -> dict[str, float]:
        """Live figures for ``GET /state`` (read from the server's thread: plain numbers)."""
        try:
            times = list(self._times)
        except RuntimeError:  # appended to while copied: the next poll will do
            times = []
        now = time.perf_counter()
        recent = [t for t in times if now - t <= FPS_WINDOW]
        fps = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 1 and \
            recent[-1] > recent[0] else 0.0
        stats = getattr(self.restyler, "stats", None)
        return {
            "fps": round(fps, 2),
            "latency_ms": round(self._latency * 1000, 2),
            "dropped": self.dropped,
            "restarts": int(getattr(stats, "restarts", 0)),
            "frames": self.frames,
        }
