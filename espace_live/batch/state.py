"""``OUT_DIR/batch.json``: what a batch did to each file, true at every moment.

One record per input (keyed by its resolved path): input, output, size, sha256 of the first
MiB, options, status (``done``, ``failed`` with its one-line reason, ``skipped``), frames,
seconds. The file is rewritten whole under a temporary name and renamed over the old one, so a
reader (or a crash) only ever sees a complete state. A file is current — skipped by a rerun —
when its record is ``done`` with the same identity and options and its output exists.
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from espace_live.batch.plan import dumps
from espace_live.errors import OutputError

STATE_NAME = "batch.json"
SCHEMA = 1


class BatchState:
    """The records of one output folder, loaded from and saved to its ``batch.json``.

    Parameters
    ----------
    out_dir : Path
        The batch's output folder (created if missing).
    """

    def __init__(self, out_dir: Path) -> None:
        self.path = out_dir / STATE_NAME
        self.files: dict[str, dict[str, Any]] = {}
        self._lock = threading.Lock()
        if self.path.exists():
            try:
                data = json.loads(self.path.read_text())
            except (OSError, ValueError) as exc:
                raise OutputError(f"cannot read {self.path}: {exc}; move it away to start "
                                  "afresh") from exc
            if not isinstance(data, dict) or data.get("schema") != SCHEMA:
                raise OutputError(f"{self.path} is not a batch.json of schema {SCHEMA}")
            self.files = dict(data.get("files", {}))

    def is_current(self, key: str, identity: dict[str, Any], options: dict[str, Any]) -> bool:
        """Whether the file's record says it is done with this identity and these options."""
        rec = self.files.get(key)
        if not rec or rec.get("status") != "done" or rec.get("options") != options:
            return False
        if any(rec.get(k) != v for k, v in identity.items()):
            return False
        return Path(rec.get("output", "")).is_file()

    def record(self, key: str, **fields: Any) -> None:
        """Replace a file's record by ``fields`` (plus the time) and save at once."""
        with self._lock:
            self.files[key] = {**fields, "updated": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                  time.gmtime())}
            self._save()

    def forget(self, key: str) -> None:
        """Drop a file's record (it is being redone) and save at once."""
        with self._lock:
            if self.files.pop(key, None) is not None:
                self._save()

    def _save(self) -> None:
        text = dumps({"schema": SCHEMA, "files": self.files})
        tmp = ""
        try:
            fd, tmp = tempfile.mkstemp(prefix=".batch.", suffix=".json.tmp",
                                       dir=self.path.parent)
            with os.fdopen(fd, "w") as f:
                f.write(text + "\n")
                f.flush()
                os.fsync(f.fileno())
            os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide the record from other readers
            os.replace(tmp, self.path)
        except OSError as exc:
            if tmp:
                Path(tmp).unlink(missing_ok=True)
            raise OutputError(f"cannot write {self.path}: {exc.strerror or exc}") from exc
