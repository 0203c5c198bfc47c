"""Shared timing helpers for benchmarks: a whole run through the real pipeline, and medians."""

from __future__ import annotations

import statistics
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from espace_live import pipeline
from espace_live.media.sink import open_sink
from espace_live.media.source import open_source


def time_run(
    input_path: str | Path,
    output: str,
    *,
    stage: pipeline.Stage | None = None,
    **sink_options: Any,
) -> pipeline.PipelineStats:
    """Run ``input_path`` through ``stage`` into ``output`` exactly as ``espace-live run`` does."""
    with open_source(str(input_path)) as src:
        sink = open_sink(output, audio_stream=src.audio_stream, fps=src.video.fps,
                         rotation=src.video.rotation, **sink_options)
        return pipeline.run(src, sink, stage=stage)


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
