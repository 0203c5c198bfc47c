"""The latest output frame, handed from the filter's thread to the control server's.

The filter's side is one reference swap per frame (:meth:`FrameSlot.put`): it never waits and
never encodes. JPEG encoding happens on the server's side, only when a client asks, and at most
once per frame however many clients watch.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import cv2

from espace_live.media.frames import Frame

#: JPEG quality of the preview (the preview is for looking at, not for recording).
JPEG_QUALITY = 80


class FrameSlot:
    """A single slot holding the latest frame, and its JPEG encoded on demand.

    Attributes
    ----------
    seq : int
        How many frames were put (a client that saw ``seq`` waits for a larger one).
    encoded : int
        How many JPEGs were encoded (0 while nobody watches).
    busy : bool
        The filter is working on a frame (set by the filter): an encoder that waits for it to
        be False runs in the filter's idle time, not beside it on a two-core machine.
    """

    def __init__(self, *, quality: int = JPEG_QUALITY) -> None:
        self._frame: Frame | None = None
        self.seq = 0
        self.busy = False
        #: Called (from the filter's thread) after each put while set: the server sets it while
        #: a stream is open, to a call that must not wait (``loop.call_soon_threadsafe``).
        self.on_put: Callable[[], None] | None = None
        self.encoded = 0
        self._quality = quality
        self._lock = threading.Lock()  # the encoding side only: the filter never takes it
        self._jpeg = b""
        self._jpeg_seq = -1
        self._jpeg_at = 0.0

    def put(self, frame: Frame) -> None:
        """Offer the newest frame (the filter's thread; one writer)."""
        self._frame = frame
        self.seq += 1
        hook = self.on_put
        if hook is not None:
            hook()

    def jpeg(self, *, max_age: float = 0.0) -> tuple[bytes, int] | None:
        """The latest frame as JPEG bytes and its ``seq``, or None before the first frame.

        Parameters
        ----------
        max_age : float
            Seconds: a JPEG encoded less than this long ago is returned as it is even when a
            newer frame exists (``/preview.jpg`` polling: at most 1 / max_age encodes a second).
        """
        with self._lock:
            frame, seq = self._frame, self.seq
            if frame is None:
                return None
            now = time.perf_counter()
            if self._jpeg_seq == seq or (self._jpeg and now - self._jpeg_at < max_age):
                return self._jpeg, self._jpeg_seq
            bgr = cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR)
            ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, self._quality])
            if not ok:  # pragma: no cover - OpenCV encodes any uint8 RGB image
                return None
            self._jpeg, self._jpeg_seq, self._jpeg_at = buf.tobytes(), seq, now
            self.encoded += 1
            return self._jpeg, seq
