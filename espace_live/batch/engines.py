"""Where a batch's tasks run: a process pool on this machine, or a Dask cluster.

Both take :class:`~espace_live.batch.work.Task` items and give back
:class:`~espace_live.batch.work.TaskResult` items as tasks finish, in any order. Both load the
model once per worker process, not once per file, and both retry the task of a worker that died
(:data:`MAX_ATTEMPTS` times in all) on another worker.

- ``local``: :class:`concurrent.futures.ProcessPoolExecutor` (spawned processes). When one of
  its workers dies the pool breaks and every task it held comes back: they are resubmitted to a
  fresh pool (the tasks of the other workers, cut short too, start again).
- ``dask``: :mod:`dask.distributed` (the optional extra ``cluster``): a running scheduler at
  ``address``, or a local cluster. The model folder's files travel to each worker once, in a
  worker plugin, so the workers need no access to it; the scheduler itself reschedules the task
  of a lost worker (Dask's ``allowed-failures``).
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import sys
import uuid
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from types import TracebackType
from typing import Any

from espace_live.batch.work import Task, TaskResult, init_worker, run_task
from espace_live.errors import DeviceError, MissingDependencyError

#: Attempts per task before a dying worker fails its file.
MAX_ATTEMPTS = 3


def _lost(task: Task, attempts: int) -> TaskResult:
    return TaskResult(task.key, False, f"a worker died on it {attempts} times")


class LocalEngine:
    """A pool of ``workers`` processes on this machine.

    Parameters
    ----------
    workers : int
    model : str or None
        The model folder each worker loads at start (None: the shipped default).
    load_model : bool
        False for ``--passthrough``, which never needs it.
    """

    name = "local"

    def __init__(self, workers: int, model: str | None, *, load_model: bool = True) -> None:
        self.workers = workers
        self._model = model
        self._load = load_model
        self._pool: ProcessPoolExecutor | None = None
        self._futures: dict[Future[TaskResult], Task] = {}
        self._attempts: dict[str, int] = {}

    def __enter__(self) -> LocalEngine:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close(cancel=kind is not None)

    def _ensure_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            # Spawned, not forked: the parent may hold threads (decoders, onnxruntime) that a
            # fork would copy half-way.
            self._pool = ProcessPoolExecutor(
                self.workers, mp_context=multiprocessing.get_context("spawn"),
                initializer=init_worker, initargs=(self._model, self._load))
        return self._pool

    def submit(self, task: Task) -> None:
        """Queue a task."""
        self._attempts[task.key] = self._attempts.get(task.key, 0) + 1
        self._futures[self._ensure_pool().submit(run_task, task)] = task

    def results(self) -> Iterator[TaskResult]:
        """Results as tasks finish, until every submitted task has one."""
        while self._futures:
            done, _ = wait(list(self._futures), return_when=FIRST_COMPLETED)
            broken: list[Task] = []
            for fut in done:
                yield from self._collect(fut, broken)
            if broken:
                # Every other task of the broken pool ends the same way (or finished just
                # before): collect them all, then resubmit to a fresh pool.
                for fut in list(self._futures):
                    yield from self._collect(fut, broken)
                if self._pool is not None:
                    self._pool.shutdown(wait=False, cancel_futures=True)
                    self._pool = None
                for task in broken:
                    if self._attempts.get(task.key, 0) >= MAX_ATTEMPTS:
                        yield _lost(task, self._attempts[task.key])
                    else:
                        self.submit(task)

    def _collect(self, fut: Future[TaskResult], broken: list[Task]) -> Iterator[TaskResult]:
        task = self._futures.pop(fut)
        try:
            yield fut.result()
        except BrokenProcessPool:
            broken.append(task)
        except Exception as exc:  # a result that would not unpickle, say
            yield TaskResult(task.key, False, f"internal error: {type(exc).__name__}: {exc}")

    def close(self, *, cancel: bool = False) -> None:
        """Stop the pool; ``cancel`` ends running tasks at once (Ctrl-C)."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if cancel:
            processes = list(getattr(pool, "_processes", {}).values())
            # On Ctrl-C the workers may be gone already: a pipe to them that breaks while the
            # pool stops must not replace the interrupt (it read as "the reader went away",
            # exit 0, on a loaded machine).
            with contextlib.suppress(OSError):
                pool.shutdown(wait=False, cancel_futures=True)
            for proc in processes:
                proc.terminate()
            for proc in processes:
                proc.join(5)
        else:
            pool.shutdown(wait=True)


def _model_files(model: str | None) -> tuple[str, dict[str, bytes]]:
    """The model folder's manifest and the files it lists, as bytes, to ship to workers."""
    import json

    from espace_live.resources import model_path

    folder = Path(model) if model else model_path("default")
    manifest = json.loads((folder / "manifest.json").read_text())
    names = ["manifest.json", *manifest.get("files", {})]
    return folder.name, {name: (folder / name).read_bytes() for name in names}


class DaskEngine:
    """Tasks on a Dask cluster: the scheduler at ``address``, or ``workers`` local processes.

    Parameters
    ----------
    address : str or None
        ``tcp://HOST:8786`` of a running scheduler; None starts a local cluster.
    workers : int
        Worker processes of the local cluster (ignored with ``address``).
    model : str or None
        The model folder; its files are sent to each worker once.
    load_model : bool
        False for ``--passthrough``.
    worker_log : Path, optional
        Where a local cluster's worker processes write their stderr (their warnings, and the
        tracebacks Dask's processes print when they are shut down on Ctrl-C); default: ours.
    """

    name = "dask"

    def __init__(self, address: str | None, workers: int, model: str | None, *,
                 load_model: bool = True, worker_log: Path | None = None) -> None:
        try:
            import distributed
        except ImportError as exc:
            raise MissingDependencyError(
                "--engine dask needs dask.distributed: pip install 'espace-live[cluster]'"
            ) from exc
        self._distributed = distributed
        self._cluster: Any = None
        try:
            if address:
                self._client = distributed.Client(address, timeout="10s")
            else:
                with _stderr_to(worker_log):
                    self._cluster = distributed.LocalCluster(
                        n_workers=workers, threads_per_worker=1, processes=True,
                        dashboard_address=None, silence_logs=logging.ERROR)
                self._client = distributed.Client(self._cluster)
        except (OSError, TimeoutError) as exc:
            if self._cluster is not None:
                self._cluster.close()
            where = address or "a local cluster"
            raise DeviceError(f"cannot reach the Dask scheduler at {where}: {exc}") from exc
        self.workers = len(self._client.scheduler_info().get("workers", {})) or workers
        if load_model:
            name, files = _model_files(model)
            from espace_live.batch.dask_plugin import ModelPlugin

            self._client.register_plugin(ModelPlugin(model, name, files), name="espace-model")
        self._futures: dict[Any, Task] = {}
        self._queue: Any = distributed.as_completed()

    def __enter__(self) -> DaskEngine:
        return self

    def submit(self, task: Task) -> None:
        """Queue a task (a unique key, so that a rerun never reuses an old result)."""
        fut = self._client.submit(run_task, task, key=f"espace-{task.key}-{uuid.uuid4().hex}",
                                  pure=False)
        self._futures[fut] = task
        self._queue.add(fut)

    def results(self) -> Iterator[TaskResult]:
        """Results as tasks finish, until every submitted task has one."""
        killed = self._distributed.KilledWorker
        while self._futures:
            fut = next(self._queue)
            task = self._futures.pop(fut)
            try:
                yield fut.result()
            except killed:
                yield _lost(task, MAX_ATTEMPTS)
            except Exception as exc:
                yield TaskResult(task.key, False, f"internal error: {type(exc).__name__}: {exc}")

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if kind is not None:
            # Interrupted mid-call, Dask logs its own cancelled callbacks: nothing for the user.
            for name in ("distributed", "tornado"):
                logging.getLogger(name).setLevel(logging.CRITICAL)
        self.close()

    def close(self) -> None:
        """Cancel what is left and let go of the cluster (a local one is shut down)."""
        try:
            if self._futures:
                self._client.cancel(list(self._futures))
            self._client.close()
        finally:
            if self._cluster is not None:
                self._cluster.close()


@contextlib.contextmanager
def _stderr_to(path: Path | None) -> Iterator[None]:
    """Point file descriptor 2 at ``path`` meanwhile, so that processes started now inherit it."""
    if path is None:
        yield
        return
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(path, "ab") as log:
            os.dup2(log.fileno(), 2)
        yield
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)


def open_engine(kind: str, *, workers: int | None, address: str | None, model: str | None,
                load_model: bool = True,
                worker_log: Path | None = None) -> LocalEngine | DaskEngine:
    """The engine named on the command line (``local`` or ``dask``)."""
    n = workers or os.cpu_count() or 1
    if kind == "dask":
        return DaskEngine(address, n, model, load_model=load_model, worker_log=worker_log)
    return LocalEngine(n, model, load_model=load_model)
