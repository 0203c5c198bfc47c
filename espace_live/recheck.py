"""The landmarker's periodic look at a tracked face, run beside the stream instead of in it.

Every ``restyle.CHECK_PERIOD`` frames the generic landmarker places the tracked face again, a
short eigen fit from its points judges the track and re-anchors it, and the person check looks
at the face. Measured at 640×480 (shipped model): the landmarker 5.1 ms, the short fit 2.1 ms
and the person's signature 0.5 ms, so on the stream's thread every fifth push took 13.6 ms
against 7.6 ms for the others, and those pushes were the filter's p99.

Here that look runs on a thread of its own while the stream's thread tracks, restyles and
writes the same frame and the next; its verdict is taken at the start of the push
``restyle.VERDICT_LAG`` (2) frames after it (waiting for it if need be), never later, so the
output does not depend on how the threads were scheduled. What it changes: the checked frame
and the one after it are restyled from the eigen-tracker's own fits (as the frames before them
were), and the re-anchored fit takes over from the frame after those.
"""

from __future__ import annotations

import concurrent.futures
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from espace_live.face.tracker import Fit

__all__ = ["Recheck", "Verdict"]


@dataclass(frozen=True)
class Verdict:
    """What a look at the tracked face found.

    ``kind`` is ``"keep"`` (the face is where it was and this person's: ``fit`` re-anchors the
    track and ``box`` is the face's new box, x0, y0, x1, y1 pixels), ``"stranger"`` (someone
    else is in the tracked place) or ``"again"`` (anything else: lost, moved, cut by the frame's
    edge; the stream's own thread looks again, on the next frame, as for an untracked face).
    """

    kind: Literal["keep", "stranger", "again"]
    fit: Fit | None = None
    box: np.ndarray | None = None


class Recheck:
    """One look at a time on a worker thread, collected by the stream's thread.

    Parameters
    ----------
    judge : callable
        ``judge(image, *args) -> Verdict``, run on the worker. It must not share mutable state
        with what the stream's thread does between :meth:`submit` and :meth:`collect`.
    """

    def __init__(self, judge: Callable[..., Verdict]) -> None:
        self._judge = judge
        self._pool: concurrent.futures.ThreadPoolExecutor | None = None
        self._job: concurrent.futures.Future[Verdict] | None = None
        self._copy: np.ndarray | None = None

    @property
    def pending(self) -> bool:
        """Whether a look was submitted and not yet collected."""
        return self._job is not None

    def submit(self, image: np.ndarray, *args: Any, copy: bool) -> None:
        """Start a look at ``image`` ((H, W, 3) uint8 RGB).

        ``copy``: the caller may change or reuse ``image`` before :meth:`collect` (the frame
        leaves the Restyler in the same push), so the look works on a copy kept for the next.
        """
        if self._job is not None:
            raise RuntimeError("a look is still pending: collect it first")
        if copy:
            if self._copy is None or self._copy.shape != image.shape:
                self._copy = np.empty_like(image)
            np.copyto(self._copy, image)
            image = self._copy
        if self._pool is None:
            self._pool = concurrent.futures.ThreadPoolExecutor(
                max_workers=1, thread_name_prefix="espace-recheck")
        self._job = self._pool.submit(self._judge, image, *args)

    def collect(self) -> Verdict | None:
        """The pending look's verdict (waiting for it), or None when none is pending.

        An error raised by the look is raised here.
        """
        job, self._job = self._job, None
        return None if job is None else job.result()

    def close(self) -> None:
        """Wait for a pending look (dropping its verdict) and stop the worker."""
        self._job = None
        if self._pool is not None:  # its shutdown waits for the pending look
            self._pool.shutdown(wait=True)
            self._pool = None
