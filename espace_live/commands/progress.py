"""What the command prints on stderr while it runs: a progress bar or a live status line."""

from __future__ import annotations

import sys
from typing import TextIO

from espace_live.pipeline import PipelineStats


class Progress:
    """A progress bar for files (done/total, fps, ETA) or a status line for live sources.

    Prints only when ``stream`` is a terminal, on one line rewritten in place.
    """

    def __init__(self, *, total: int | None, live: bool, stream: TextIO | None = None) -> None:
        self._stream = stream or sys.stderr
        self._total = total
        self._live = live
        self.enabled = bool(getattr(self._stream, "isatty", lambda: False)())
        self._shown = False

    def __call__(self, stats: PipelineStats) -> None:
        if not self.enabled:
            return
        self._stream.write("\r" + self.line(stats) + "\x1b[K")
        self._stream.flush()
        self._shown = True

    def line(self, stats: PipelineStats) -> str:
        """The text of the line for these stats."""
        fps = stats.fps
        if self._live or not self._total:
            lat = sorted(stats.latency_s[-60:])
            latency = f"{lat[len(lat) // 2] * 1000:.0f} ms" if lat else "–"
            return (
                f"{stats.frames_out} frames  {fps:5.1f} fps  latency {latency}  "
                f"dropped {stats.dropped}"
            )
        done = min(stats.frames_out, self._total)
        width = 30
        filled = int(width * done / self._total)
        eta = (self._total - done) / fps if fps > 0 else float("inf")
        eta_text = f"{eta:4.0f} s" if eta != float("inf") else "  – s"
        return (
            f"[{'#' * filled}{'.' * (width - filled)}] {done}/{self._total}  "
            f"{fps:5.1f} fps  ETA {eta_text}"
        )

    def finish(self) -> None:
        """End the line so later messages start on their own."""
        if self._shown:
            self._stream.write("\n")
            self._stream.flush()
