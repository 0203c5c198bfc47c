"""Cameras, through a small registry of backends.

``open_camera("camera:0")`` tries each registered backend in order until one opens the device.
The real backends are PyAV's ``v4l2`` demuxer and OpenCV's ``VideoCapture``; tests (and the
recording issue) register their own, for example a file played at its frame rate
(:class:`PacedSource`), with :func:`register_camera_backend`.

A camera's frames are stamped with the arrival clock (microseconds since the first frame), since a
live device has no container timestamps worth keeping.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

from espace_live.errors import DeviceError, UsageError
from espace_live.media.frames import Frame
from espace_live.media.source import AudioPacket, AvSource, Source, VideoInfo

CLOCK_TB = Fraction(1, 1_000_000)


@dataclass(frozen=True)
class CameraRequest:
    """What the user asked of a camera: the device index or path, and a capture rate."""

    index: int
    path: str
    fps: float | None = None


CameraFactory = Callable[[CameraRequest], Source]
_BACKENDS: dict[str, CameraFactory] = {}
_ORDER: list[str] = []


def register_camera_backend(name: str, factory: CameraFactory, *, first: bool = True) -> None:
    """Register ``factory(request) -> Source`` as the camera backend ``name``.

    ``first`` puts it ahead of the built-in backends. A factory that cannot open the device
    raises :class:`DeviceError`, and the next backend is tried.
    """
    unregister_camera_backend(name)
    _BACKENDS[name] = factory
    _ORDER.insert(0, name) if first else _ORDER.append(name)


def unregister_camera_backend(name: str) -> None:
    """Remove a backend; unknown names are ignored."""
    _BACKENDS.pop(name, None)
    if name in _ORDER:
        _ORDER.remove(name)


def camera_backends() -> list[str]:
    """The registered backend names, in the order they are tried."""
    return list(_ORDER)


def parse_camera(spec: str, *, fps: float | None = None) -> CameraRequest:
    """Parse ``camera:N`` or ``/dev/videoN`` into a :class:`CameraRequest`."""
    m = re.fullmatch(r"camera:(\d+)", spec) or re.fullmatch(r"/dev/video(\d+)", spec)
    if not m:
        raise UsageError(f"bad camera {spec!r}: give camera:N or /dev/videoN")
    index = int(m.group(1))
    return CameraRequest(index=index, path=f"/dev/video{index}", fps=fps)


def open_camera(spec: str, *, fps: float | None = None, backend: str | None = None) -> Source:
    """Open a camera through the first backend that can.

    Raises
    ------
    DeviceError
        No backend could open the device; the message names each backend's reason.
    """
    request = parse_camera(spec, fps=fps)
    names = [backend] if backend else list(_ORDER)
    reasons = []
    for name in names:
        factory = _BACKENDS.get(name)
        if factory is None:
            raise UsageError(f"unknown camera backend {name!r}; known: {', '.join(_ORDER)}")
        try:
            src = factory(request)
        except DeviceError as exc:
            reasons.append(f"{name}: {exc}")
            continue
        src.kind = "camera"
        return src
    raise DeviceError(
        f"no camera at {spec} ({'; '.join(reasons) or 'no backend'}); "
        "list devices with: espace-live record --list-devices"
    )


class PacedSource(Source):
    """Play another source at the pace of its timestamps, restamped by the arrival clock.

    This turns a file into something that behaves like a camera: frames arrive in real time
    whether or not anyone is ready for them. ``speed`` 2 plays twice as fast.
    """

    def __init__(self, inner: Source, *, speed: float = 1.0, kind: str = "camera") -> None:
        self._inner = inner
        self._speed = speed
        self.kind = kind  # type: ignore[assignment]
        self.name = inner.name
        self.audio_stream = inner.audio_stream
        v = inner.video
        self.video = VideoInfo(
            v.width, v.height, CLOCK_TB, v.fps, v.frames, v.duration, v.codec, v.pix_fmt, v.rotation
        )

    def __iter__(self) -> Iterator[Frame | AudioPacket]:
        start = None
        first_time = 0.0
        for item in self._inner:
            if isinstance(item, AudioPacket):
                yield item
                continue
            t = item.time or 0.0
            if start is None:
                start, first_time = time.perf_counter(), t
            due = start + (t - first_time) / self._speed
            delay = due - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            now = time.perf_counter()
            pts = round((now - start) / CLOCK_TB)
            yield Frame(item.image, pts, CLOCK_TB, item.index, now)

    def close(self) -> None:
        self._inner.close()


class OpenCVCamera(Source):
    """A camera read with ``cv2.VideoCapture``."""

    def __init__(self, request: CameraRequest) -> None:
        import cv2
        import cv2.utils.logging as cv_logging

        # OpenCV logs each backend it tries to stderr; our own error says it in one line.
        previous = cv_logging.getLogLevel()
        cv_logging.setLogLevel(cv_logging.LOG_LEVEL_ERROR)
        try:
            cap = cv2.VideoCapture(request.index)
        finally:
            cv_logging.setLogLevel(previous)
        if not cap.isOpened():
            cap.release()
            raise DeviceError("cannot open device")
        if request.fps:
            cap.set(cv2.CAP_PROP_FPS, request.fps)
        self._cap = cap
        self.kind = "camera"
        self.name = f"camera:{request.index}"
        w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        rate = cap.get(cv2.CAP_PROP_FPS) or request.fps
        self.video = VideoInfo(
            w, h, CLOCK_TB, float(rate) if rate else None, None, None, "opencv", None
        )

    def __iter__(self) -> Iterator[Frame | AudioPacket]:
        import cv2

        start = None
        index = 0
        while True:
            ok, bgr = self._cap.read()
            if not ok:
                if index == 0:
                    raise DeviceError(f"{self.name} delivered no frame")
                raise DeviceError(f"{self.name} stopped delivering frames")
            now = time.perf_counter()
            start = now if start is None else start
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            yield Frame(rgb, round((now - start) / CLOCK_TB), CLOCK_TB, index, now)
            index += 1

    def close(self) -> None:
        self._cap.release()


class _V4l2Camera(Source):
    """A V4L2 device demuxed by PyAV, restamped by the arrival clock."""

    def __init__(self, request: CameraRequest) -> None:
        if not Path(request.path).exists():
            raise DeviceError(f"{request.path} does not exist")
        options = {"framerate": str(request.fps)} if request.fps else {}
        try:
            inner = AvSource(request.path, kind="camera", format="v4l2", options=options)
        except Exception as exc:
            raise DeviceError(str(exc)) from exc
        self._paced = PacedSource(inner, speed=float("inf"))
        self.kind = "camera"
        self.name = request.path
        self.video = self._paced.video
        self.audio_stream = None

    def __iter__(self) -> Iterator[Frame | AudioPacket]:
        return iter(self._paced)

    def close(self) -> None:
        self._paced.close()


register_camera_backend("v4l2", _V4l2Camera, first=False)
register_camera_backend("opencv", OpenCVCamera, first=False)
