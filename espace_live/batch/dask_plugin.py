"""The Dask worker plugin that gives each worker the model once (imported only with Dask)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from distributed import WorkerPlugin


class ModelPlugin(WorkerPlugin):
    """Writes the model folder's files into the worker's own directory and loads the model
    there, once per worker process (a restarted worker runs it again).

    Parameters
    ----------
    model : str or None
        The name tasks ask for (the folder given on the command line; None: the default).
    name : str
        The folder's own name, kept on the worker.
    files : dict of str to bytes
        The manifest and every file it lists.
    """

    def __init__(self, model: str | None, name: str, files: dict[str, bytes]) -> None:
        self.model = model
        self.name = name
        self.files = files

    def setup(self, worker: Any) -> None:
        from espace_live.batch.work import install_model, warm_up
        from espace_live.model import load_model

        folder = Path(worker.local_directory) / "espace-model" / self.name
        folder.mkdir(parents=True, exist_ok=True)
        for rel, data in self.files.items():
            (folder / rel).write_bytes(data)
        model = load_model(folder)
        warm_up(model)
        install_model(self.model, model)
