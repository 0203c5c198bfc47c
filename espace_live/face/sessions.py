"""onnxruntime sessions shared by the process, and made early where a command knows it will need
them.

Importing onnxruntime and making the face models' sessions takes ≈ 0.35 s (the identity model's
alone ≈ 0.14 s, its int8 weights folded once). A restyling command needs them for its first
frame, but first imports the restyler and loads its model (≈ 0.3 s more). :func:`warm` starts the
sessions in a thread at the command's start, beside that work (onnxruntime builds a session
without the GIL), and every later ``FaceLandmarker`` or identity model of the process gets the
same session objects. onnxruntime's ``run`` may be called from several threads at once.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Hashable
from concurrent.futures import Future
from typing import Any

__all__ = ["shared", "warm"]

_made: dict[Hashable, Future[Any]] = {}
_lock = threading.Lock()


def shared(key: Hashable, make: Callable[[], Any]) -> Any:
    """The session ``make()`` made once per process for ``key``; a caller that comes while another
    thread is making it waits for that one. A failed make is not kept: the next caller tries
    again (and sees its error)."""
    with _lock:
        made = _made.get(key)
        mine = made is None
        if made is None:
            made = _made[key] = Future()
    if mine:
        try:
            made.set_result(make())
        except BaseException as exc:
            with _lock:
                _made.pop(key, None)
            made.set_exception(exc)
            raise
    return made.result()


def warm() -> None:
    """Make the landmarker's and the identity model's sessions in a daemon thread, now."""

    def run() -> None:
        from espace_live.face import identity, landmarker

        try:
            landmarker.sessions()
            identity.session()
        except Exception:  # the command that needs them reports the error itself
            pass

    threading.Thread(target=run, name="espace-warm-sessions", daemon=True).start()
