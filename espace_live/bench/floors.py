"""The pipeline's floors: what a file → file run and a live run cost when the filter does only
part of its work (``bench pipeline``, the speed issue's "measure the floor").

A restyling filter must both follow the face and synthesise it. Two stages split the
:class:`~espace_live.restyle.Restyler`'s work between those two:

- **synthesis alone**: the Restyler's own :class:`~espace_live.synthesis.Synthesizer` renders
  each frame, in place, from the arguments a full restyle of the same clip gave it (recorded in
  a first pass), so tracking, the periodic look, the restyle and its set-up cost nothing;
- **all but the synthesis**: the Restyler tracks, looks, restyles and prepares every frame as it
  does, and its synthesis returns the frame as it came.

Each runs interleaved with ``--passthrough`` and the full Restyler in the same run. If either
alone is already below a bar, no faster remainder can bring the whole filter above it: the bar
asks for the pair to cost less than one of them does.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from espace_live.bench.timing import close_stage
from espace_live.media.frames import Frame
from espace_live.synthesis import Synthesizer

#: The stages of a floor run, in the order they are interleaved.
KINDS = ("pass", "synthesis", "no_synthesis", "full")


@contextmanager
def _render_replaced(render: Callable[..., Any]) -> Iterator[None]:
    """Every Synthesizer's ``render`` is ``render`` (called as the method) inside the block."""
    original = Synthesizer.render
    Synthesizer.render = render  # type: ignore[method-assign]
    try:
        yield
    finally:
        Synthesizer.render = original  # type: ignore[method-assign]


def record_synthesis(clip: Path, make: Callable[[], Any]) -> tuple[Synthesizer | None,
                                                                    dict[int, tuple]]:
    """Restyle ``clip`` with the stage ``make()`` gives and keep what each frame's synthesis got.

    Returns
    -------
    synthesizer : Synthesizer or None
        The one the Restyler rendered with (None: no frame was synthesised).
    calls : dict
        Frame index → ``(src_points, dst_points, pose, delta_texture, options)``, copies.
    """
    from espace_live.media.source import open_source

    original = Synthesizer.render
    # id of a frame's pixels -> its index. A frame is rendered before the Restyler hands it
    # back, and only an array freed after that can lend its id to a later frame.
    owner: dict[int, int] = {}
    calls: dict[int, tuple] = {}
    used: list[Synthesizer] = []

    def recording(self: Synthesizer, image: np.ndarray, src: np.ndarray, dst: np.ndarray,
                  pose: np.ndarray, delta: np.ndarray | None, **options: Any) -> Any:
        kept = {k: v.copy() if isinstance(v, np.ndarray) else v
                for k, v in options.items() if k != "out"}
        calls[owner[id(image)]] = (src.copy(), dst.copy(), pose.copy(),
                                   None if delta is None else delta.copy(), kept)
        used[:] = [self]
        return original(self, image, src, dst, pose, delta, **options)

    stage = make()
    stage.prepare()
    with _render_replaced(recording), open_source(str(clip)) as src:
        for item in src:
            if not isinstance(item, Frame):
                continue
            owner[id(item.image)] = item.index
            stage.push(item)
        stage.flush()
    close_stage(stage)
    return (used[0] if used else None), calls


class SynthesisAlone:
    """A stage that only synthesises: each recorded frame rendered in place, the rest passed."""

    def __init__(self, synthesizer: Synthesizer | None, calls: dict[int, tuple]) -> None:
        self.synthesizer = synthesizer
        self.calls = calls

    def push(self, frame: Frame) -> list[Frame]:
        call = self.calls.get(frame.index)
        if call is not None and self.synthesizer is not None:
            src, dst, pose, delta, options = call
            self.synthesizer.render(frame.image, src, dst, pose, delta, out=frame.image,
                                    **options)
        return [frame]

    def flush(self) -> list[Frame]:
        return []


class WithoutSynthesis:
    """A stage that does all of ``inner``'s work but its synthesis (the frame passes as it
    came)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner

    @staticmethod
    def _unchanged(self: Synthesizer, image: np.ndarray, *args: Any,
                   out: np.ndarray | None = None, **options: Any) -> Any:
        if out is not None and out is not image:
            out[...] = image
            return out, (0, 0, 0, 0)
        return image, (0, 0, 0, 0)

    def prepare(self) -> None:
        self.inner.prepare()

    def push(self, frame: Frame) -> list[Frame]:
        with _render_replaced(self._unchanged):
            out: list[Frame] = self.inner.push(frame)
        return out

    def flush(self) -> list[Frame]:
        with _render_replaced(self._unchanged):
            out: list[Frame] = self.inner.flush()
        return out

    def close(self) -> None:
        close_stage(self.inner)


def floor_stages(clip: Path, make: Callable[[], Any]) -> dict[str, Callable[[], Any]]:
    """Makers of the four stages of :data:`KINDS` for ``clip`` (``None`` is ``--passthrough``;
    ``make`` gives a fresh full Restyler)."""
    synthesizer, calls = record_synthesis(clip, make)
    return {
        "pass": lambda: None,
        "synthesis": lambda: SynthesisAlone(synthesizer, calls),
        "no_synthesis": lambda: WithoutSynthesis(make()),
        "full": make,
    }


def file_floors(clip: Path, output: Path, stages: dict[str, Callable[[], Any]], *,
                runs: int) -> dict[str, Any]:
    """fps and process CPU per frame of each stage of :data:`KINDS` (``stages``, as
    :func:`floor_stages` made them for ``clip``), file → file, interleaved run by run; medians
    and each one's ratio to ``--passthrough``."""
    from espace_live.bench.timing import time_run

    fps: dict[str, list[float]] = {k: [] for k in KINDS}
    cpu: dict[str, list[float]] = {k: [] for k in KINDS}
    for _ in range(runs):
        for kind in KINDS:
            stage = stages[kind]()
            c0 = _process_cpu_s()
            stats = time_run(clip, str(output), stage=stage)
            cpu[kind].append((_process_cpu_s() - c0) / max(stats.frames_out, 1) * 1000)
            fps[kind].append(stats.fps)
            close_stage(stage)
    med = {k: float(np.median(v)) for k, v in fps.items()}
    cpu_ms = {k: float(np.median(v)) for k, v in cpu.items()}
    return {"fps": med, "ratio": {k: med[k] / med["pass"] for k in KINDS if k != "pass"},
            "cpu_ms": cpu_ms, "runs": runs}


def _process_cpu_s() -> float:
    """This process's CPU seconds, all threads (decode, encode, filter and its workers): the
    time other tenants of a shared machine run is not in it, as it is in wall-clock fps (their
    load still slows each instruction)."""
    import resource

    use = resource.getrusage(resource.RUSAGE_SELF)
    return use.ru_utime + use.ru_stime


def render_floors(floors: dict[str, Any], live: dict[str, Any] | None = None) -> list[str]:
    """Markdown lines for ``bench pipeline``'s report: the file floors per size, and the live
    CPU shares of the same stages (``live``: kind → a ``live_cpu`` result)."""
    lines = [
        "Floors (`espace_live.bench.floors`): file → file fps as a ratio to `--passthrough` "
        "when the filter does only part of its work, interleaved in the same run "
        f"(medians of {next(iter(floors.values()))['runs']}). *Synthesis alone*: the "
        "Restyler's own synthesis renders each frame from what a full restyle of the clip gave "
        "it (tracking, look, restyle free); *all but the synthesis*: the Restyler with a "
        "synthesis that leaves the frame as it came. The whole filter needs both.",
        "",
        "| size | passthrough fps | synthesis alone | all but the synthesis | whole filter |",
        "|---|---|---|---|---|",
    ]
    for size, row in floors.items():
        r = row["ratio"]
        lines.append(f"| {size} | {row['fps']['pass']:.1f} | **{r['synthesis']:.2f}** | "
                     f"**{r['no_synthesis']:.2f}** | {r['full']:.2f} |")
    lines += [
        "",
        "The same runs' process CPU per frame (all threads): `--passthrough`'s, and what each "
        "stage adds to it, ms. A run as CPU-bound as `--passthrough`'s reaches a ratio r only "
        "if the filter adds at most (1/r − 1) × passthrough's CPU:",
        "",
        "| size | passthrough | synthesis alone adds | all but the synthesis adds | whole filter "
        "adds | ratio 0.9 leaves | ratio 0.8 leaves |",
        "|---|---|---|---|---|---|---|",
    ]
    for size, row in floors.items():
        c = row["cpu_ms"]
        base = c["pass"]
        lines.append(
            f"| {size} | {base:.2f} | {c['synthesis'] - base:+.2f} | "
            f"{c['no_synthesis'] - base:+.2f} | {c['full'] - base:+.2f} | "
            f"{base / 9:.2f} | {base / 4:.2f} |")
    if live:
        shares = ", ".join(f"{_LABELS[k]} {100 * v['share']:.1f} %" for k, v in live.items())
        first = next(iter(live.values()))
        lines += ["", f"The same stages' CPU with the {first['fps']:.0f} fps live source at "
                  f"{first['size']} (share of one core, stream and worker threads): {shares}."]
    return lines


_LABELS = {"synthesis": "synthesis alone", "no_synthesis": "all but the synthesis",
           "full": "whole filter"}
