"""The batch itself: plan the files, skip what is current, run the rest, join, record.

Every file ends in exactly one record of ``batch.json``: ``done`` (its output complete under
its final name), ``failed`` (a one-line reason; the others go on), or ``skipped`` (left alone
on purpose: two inputs that would write the same output). Files already ``done`` with the same
identity and options are not touched again. Outputs are written under temporary names in the
output folder and renamed only when complete; on Ctrl-C the temporaries are removed and the
records stay as they were, so a rerun resumes.
"""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from espace_live.batch import plan
from espace_live.batch.engines import open_engine
from espace_live.batch.join import join_segments
from espace_live.batch.state import BatchState
from espace_live.batch.work import Task, TaskResult
from espace_live.errors import EspaceError, OutputError

#: A local Dask cluster's worker processes write their stderr here, in the output folder.
WORKER_LOG = ".dask-workers.log"


class Reporter(Protocol):
    """What the batch tells as it goes (the command's progress bar, or nothing)."""

    def planned(self, files: int, frames: int) -> None:
        """Called once planning is done: every input file, and the frames to restyle."""

    def task_done(self, frames: int) -> None: ...

    def file_done(self, record: dict[str, Any]) -> None: ...


class _Quiet:
    def planned(self, files: int, frames: int) -> None:
        pass

    def task_done(self, frames: int) -> None:
        pass

    def file_done(self, record: dict[str, Any]) -> None:
        pass


@dataclass
class Summary:
    """What a batch did. ``worker_s`` is the workers' own time (building the restyler and the
    pipeline), ``setup_s`` the part of it spent building restylers, ``elapsed`` the wall time."""

    done: int = 0
    failed: int = 0
    skipped: int = 0
    frames: int = 0
    tasks: int = 0
    elapsed: float = 0.0
    worker_s: float = 0.0
    setup_s: float = 0.0
    workers: int = 1
    engine: str = "local"
    interrupted: bool = False
    records: list[dict[str, Any]] = field(default_factory=list)
    #: Per task: (worker, start, end) on the workers' wall clocks, and the batch's own start.
    timeline: list[tuple[str, float, float]] = field(default_factory=list)
    started: float = 0.0

    def scheduling(self) -> dict[str, float]:
        """The engine's time outside the tasks: ``startup_s`` from the batch's start to the
        first task's, and ``gap_s_per_task``, the mean time a worker waited between finishing
        one task and starting its next (dispatch, results, bookkeeping)."""
        if not self.timeline:
            return {"startup_s": 0.0, "gap_s_per_task": 0.0}
        first = min(t[1] for t in self.timeline)
        gaps: list[float] = []
        by_worker: dict[str, list[tuple[float, float]]] = {}
        for worker, start, end in self.timeline:
            by_worker.setdefault(worker, []).append((start, end))
        for spans in by_worker.values():
            spans.sort()
            gaps += [max(0.0, b[0] - a[1]) for a, b in itertools.pairwise(spans)]
        return {"startup_s": first - self.started,
                "gap_s_per_task": sum(gaps) / len(gaps) if gaps else 0.0}

    @property
    def fps(self) -> float:
        return self.frames / self.elapsed if self.elapsed > 0 else 0.0

    @property
    def files_per_minute(self) -> float:
        return 60.0 * self.done / self.elapsed if self.elapsed > 0 else 0.0


@dataclass
class _Job:
    key: str
    input: Path
    output: Path
    fmt: str
    base: dict[str, Any]  # the record's fields known before the run
    tasks: list[Task]
    results: dict[str, TaskResult] = field(default_factory=dict)


def _temp(out_dir: Path, stem: str, ext: str, tag: str | None = None) -> Path:
    """``.<stem>.part<ext>`` (a whole output), or ``.<stem>.<tag>.part<ext>`` (a segment)."""
    return out_dir / (f".{stem}.part{ext}" if tag is None else f".{stem}.{tag}.part{ext}")


def run_batch(
    inputs: Sequence[str],
    out_dir: str | Path,
    options: plan.RestyleOptions,
    *,
    engine: str = "local",
    address: str | None = None,
    workers: int | None = None,
    segment: float = 60.0,
    overlap: float = 1.0,
    reporter: Reporter | None = None,
) -> Summary:
    """Restyle every input file into ``out_dir`` (DESIGN §3.8).

    Parameters
    ----------
    inputs : sequence of str
        Paths, globs or folders.
    out_dir : path
        The output folder (created); it holds the outputs and ``batch.json``.
    options : RestyleOptions
        ``run``'s restyle and encoder options, the same for every file.
    engine : {"local", "dask"}
    address : str, optional
        A Dask scheduler (``engine="dask"``); none starts a local cluster.
    workers : int, optional
        Worker processes (default: the number of cores).
    segment, overlap : float
        Files longer than ``segment`` seconds are cut at keyframes; each piece starts
        ``overlap`` seconds early to warm up (0: never cut).
    reporter : Reporter, optional

    Returns
    -------
    Summary
    """
    t_start = time.perf_counter()
    wall_start = time.time()
    report = reporter or _Quiet()
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create {out}: {exc.strerror or exc}") from exc
    if options.model:
        options = plan.RestyleOptions(**{**options.__dict__,
                                         "model": str(Path(options.model).resolve())})
    state = BatchState(out)
    files = plan.expand_inputs(inputs, exclude=out)
    opts_rec = options.record(segment=segment, overlap=overlap)
    summary = Summary(engine=engine, started=wall_start, workers=workers or os.cpu_count() or 1)
    jobs = _plan(files, out, options, opts_rec, state, summary, segment, overlap, report)
    tasks = sorted((t for j in jobs.values() for t in j.tasks),
                   key=lambda t: -t.frames_estimate)
    report.planned(len(files), sum(t.frames_estimate for t in tasks))
    summary.tasks = len(tasks)
    if not tasks:
        summary.elapsed = time.perf_counter() - t_start
        return summary
    try:
        with open_engine(engine, workers=workers, address=address, model=options.model,
                         load_model=not options.passthrough,
                         worker_log=out / WORKER_LOG) as eng:
            summary.workers = eng.workers
            for task in tasks:
                eng.submit(task)
            for result in eng.results():
                job = jobs[result.key.rsplit("#", 1)[0]]
                job.results[result.key] = result
                summary.worker_s += result.setup_s + result.run_s
                summary.setup_s += result.setup_s
                if result.started:
                    summary.timeline.append((result.worker, result.started, result.ended))
                report.task_done(result.frames)
                if len(job.results) == len(job.tasks):
                    _finish(job, state, summary, report)
                    del jobs[job.key]
    except KeyboardInterrupt:
        summary.interrupted = True
    finally:
        for job in jobs.values():
            _clean(job)
        log = out / WORKER_LOG
        if log.exists() and log.stat().st_size == 0:
            log.unlink()
        summary.elapsed = time.perf_counter() - t_start
    return summary


def _plan(files: list[Path], out: Path, options: plan.RestyleOptions, opts_rec: dict[str, Any],
          state: BatchState, summary: Summary, segment: float, overlap: float,
          report: Reporter) -> dict[str, _Job]:
    jobs: dict[str, _Job] = {}
    claimed: dict[Path, Path] = {}
    for path in files:
        key = str(path.resolve())
        fmt, ext = plan.output_format(options.format, path)
        target = out / f"{path.stem}{ext}"
        base: dict[str, Any] = {"input": key, "output": str(target.resolve()),
                                "options": opts_rec}
        if target.resolve() in claimed:
            rec = {**base, "status": "skipped", "frames": 0, "seconds": 0.0,
                   "reason": f"{claimed[target.resolve()]} writes the same output"}
            _record(state, key, rec, summary, report)
            continue
        claimed[target.resolve()] = path
        try:
            base.update(plan.file_identity(path))
        except OSError as exc:
            try:
                plan.probe(path)  # its one-line reason is `run`'s
                reason = f"cannot read {path}: {exc.strerror or exc}"
            except EspaceError as err:
                reason = str(err).splitlines()[0]
            _fail(state, key, base, reason, summary, report)
            continue
        if state.is_current(key, {k: base[k] for k in ("size", "sha256_1mib")}, opts_rec):
            summary.skipped += 1
            report.file_done({**state.files[key], "status": "skipped",
                              "reason": "already done with these options"})
            continue
        try:
            info = plan.probe(path, segment=segment)
        except EspaceError as exc:
            _fail(state, key, base, str(exc).splitlines()[0], summary, report)
            continue
        segs = plan.plan_segments(info, segment=segment, overlap=overlap, fmt=fmt)
        tasks = []
        for seg in segs:
            tag = None if len(segs) == 1 else f"seg{seg.index:04d}"
            tasks.append(Task(f"{key}#{seg.index}", key, str(path), str(_temp(out, path.stem,
                              ext, tag)), fmt, options, seg,
                              info.frames_between(seg.start, seg.end)))
        jobs[key] = _Job(key, path, target, fmt, base, tasks)
    return jobs


def _record(state: BatchState, key: str, rec: dict[str, Any], summary: Summary,
            report: Reporter) -> None:
    state.record(key, **rec)
    summary.records.append(rec)
    status = rec["status"]
    if status == "done":
        summary.done += 1
        summary.frames += int(rec.get("frames", 0))
    elif status == "failed":
        summary.failed += 1
    else:
        summary.skipped += 1
    report.file_done(rec)


def _fail(state: BatchState, key: str, base: dict[str, Any], reason: str, summary: Summary,
          report: Reporter, seconds: float = 0.0) -> None:
    _record(state, key, {**base, "status": "failed", "reason": reason, "frames": 0,
                         "seconds": round(seconds, 3)}, summary, report)


def _finish(job: _Job, state: BatchState, summary: Summary, report: Reporter) -> None:
    results = [job.results[t.key] for t in job.tasks]
    seconds = sum(r.setup_s + r.run_s for r in results)
    bad = next((r for r in results if not r.ok), None)
    if bad is not None:
        _clean(job)
        _fail(state, job.key, job.base, bad.reason or "failed", summary, report, seconds)
        return
    try:
        if len(job.tasks) == 1:
            frames = results[0].frames
            os.replace(job.tasks[0].output, job.output)
        else:
            joined = _temp(job.output.parent, job.input.stem, job.output.suffix)
            parts = []
            for task, res in zip(job.tasks, results, strict=True):
                if res.first_time is None:
                    raise OutputError(f"segment {task.segment.index} of {job.input.name} "
                                      "holds no frame")
                parts.append((Path(task.output), res.first_time))
            frames = join_segments(parts, job.input, joined, fmt=job.fmt)
            os.replace(joined, job.output)
            _clean(job)
    except (EspaceError, OSError) as exc:
        _clean(job)
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        _fail(state, job.key, job.base, reason, summary, report, seconds)
        return
    _record(state, job.key, {**job.base, "status": "done", "reason": None, "frames": frames,
                             "seconds": round(seconds, 3), "segments": len(job.tasks)},
            summary, report)


def _clean(job: _Job) -> None:
    paths = [Path(t.output) for t in job.tasks]
    paths.append(_temp(job.output.parent, job.input.stem, job.output.suffix))
    for p in paths:
        p.unlink(missing_ok=True)
