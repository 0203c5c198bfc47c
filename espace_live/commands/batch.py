"""``espace-live batch``: restyle many files into a folder, locally or on a Dask cluster."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, TextIO

from espace_live.batch.plan import RestyleOptions, check_options
from espace_live.batch.runner import Summary, run_batch
from espace_live.errors import UsageError


class BatchProgress:
    """One bar over files and frames on a terminal; a line per finished file otherwise."""

    def __init__(self, stream: TextIO | None = None) -> None:
        self._stream = stream or sys.stderr
        self.tty = bool(getattr(self._stream, "isatty", lambda: False)())
        self._files = 0
        self._frames_total = 0
        self._files_done = 0
        self._failed = 0
        self._frames = 0
        self._t0 = time.perf_counter()
        self._shown = False

    def planned(self, files: int, frames: int) -> None:
        """``files``: every input, including those already recorded (done, failed, skipped)
        while planning; ``frames``: the frames still to restyle."""
        self._files, self._frames_total = files, frames
        self._t0 = time.perf_counter()
        self._draw()

    def task_done(self, frames: int) -> None:
        self._frames += frames
        self._draw()

    def file_done(self, record: dict[str, Any]) -> None:
        status = record["status"]
        self._files_done += 1
        self._failed += status == "failed"
        if self.tty and status != "failed":
            self._draw()
            return
        name = Path(record.get("input", "?")).name
        if status == "done":
            line = (f"done {name} → {record['output']} ({record['frames']} frames, "
                    f"{record['seconds']:.1f} s)")
        elif status == "failed":
            line = f"failed {name}: {record.get('reason')}"
        else:
            line = f"skipped {name}: {record.get('reason')}"
        self._clear()
        print(f"espace-live: {line}", file=self._stream, flush=True)
        self._draw()

    def line(self) -> str:
        """The bar's text."""
        width = 24
        total = max(self._frames_total, 1)
        done = min(self._frames, total)
        filled = int(width * done / total)
        elapsed = time.perf_counter() - self._t0
        fps = self._frames / elapsed if elapsed > 0 else 0.0
        eta = f"{(total - done) / fps:4.0f} s" if fps > 0 else "  – s"
        failed = f" ({self._failed} failed)" if self._failed else ""
        return (f"[{'#' * filled}{'.' * (width - filled)}] files {self._files_done}/"
                f"{self._files}{failed}  frames {self._frames}/{self._frames_total}  "
                f"{fps:5.1f} fps  ETA {eta}")

    def _draw(self) -> None:
        if self.tty and self._files:
            self._stream.write("\r" + self.line() + "\x1b[K")
            self._stream.flush()
            self._shown = True

    def _clear(self) -> None:
        if self._shown:
            self._stream.write("\r\x1b[K")

    def finish(self) -> None:
        if self._shown:
            self._stream.write("\n")
            self._stream.flush()
            self._shown = False


def summary_line(s: Summary) -> str:
    """The closing line: counts, frames and throughput."""
    return (f"batch: {s.done} done, {s.failed} failed, {s.skipped} skipped; {s.frames} frames "
            f"in {s.elapsed:.1f} s ({s.fps:.1f} fps, {s.files_per_minute:.1f} files/min, "
            f"{s.workers} {s.engine} worker{'s' if s.workers != 1 else ''})")


def main(args: argparse.Namespace) -> int:
    if not 0.0 <= args.strength <= 4.0:
        raise UsageError(f"--strength must be in 0..4, got {args.strength}")
    if args.address and args.engine != "dask":
        raise UsageError("--address needs --engine dask")
    if args.segment < 0 or args.overlap < 0:
        raise UsageError("--segment and --overlap must not be negative")
    if args.segment and args.overlap >= args.segment:
        raise UsageError("--overlap must be shorter than --segment")
    options = RestyleOptions(
        model=args.model, style=args.style, source_style=args.source_style,
        strength=args.strength, texture_strength=args.texture_strength,
        lookahead=args.lookahead, absolute=args.absolute, passthrough=args.passthrough,
        format=args.format, codec=args.codec, crf=args.crf, preset=args.preset)
    check_options(options)  # a bad style is a usage error before any worker starts
    progress = BatchProgress()
    try:
        summary = run_batch(args.inputs, args.output, options, engine=args.engine,
                            address=args.address, workers=args.workers, segment=args.segment,
                            overlap=args.overlap, reporter=progress)
    finally:
        progress.finish()
    print(f"espace-live: {summary_line(summary)}"
          + (" — interrupted; rerun to resume" if summary.interrupted else ""),
          file=sys.stderr, flush=True)
    if summary.interrupted:
        return 130
    return 1 if summary.failed else 0
