"""Video sources: files, pipes, network streams and cameras, all yielding :class:`Frame` items.

A source is a context manager and an iterator of :class:`Frame` (video, RGB) and
:class:`AudioPacket` (compressed audio, in demux order) items. Timestamps are the container's own:
``pts`` in ``time_base`` units exactly as decoded, so a sink can write them back unchanged.

``open_source(spec)`` picks the kind from the spec (DESIGN §3.1): ``-`` is stdin, ``camera:N`` or
``/dev/videoN`` a camera (through :mod:`espace_live.media.camera`), a URL a network stream, anything
else a file.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from fractions import Fraction
from pathlib import Path
from typing import Any, Literal

import av
import numpy as np

from espace_live.errors import InputError, UsageError
from espace_live.media.frames import Frame, as_fraction

SourceKind = Literal["file", "pipe", "network", "camera"]

NETWORK_SCHEMES = ("udp://", "srt://", "rtsp://", "rtp://", "tcp://", "http://", "https://")

# A tiny probe lets a live pipe start within one frame; mpeg-ts then reports its size only with the
# first decoded frame, which is why sinks open lazily on the first frame.
_PIPE_OPTIONS = {"probesize": "32", "analyzeduration": "0"}
_NETWORK_OPTIONS = {
    "udp://": {"timeout": "5000000", "overrun_nonfatal": "1", "fifo_size": "1000000"},
    "srt://": {"timeout": "5000000"},
    "rtsp://": {"rtsp_transport": "tcp", "timeout": "5000000"},
}


_NOT_VIDEO_CODECS = {"ansi", "bintext", "xbin", "idf", "tty"}


@dataclass(frozen=True)
class VideoInfo:
    """What is known of a source's video stream when it opens.

    ``width``/``height`` may be 0 for a live stream whose size only the first frame tells.
    ``frames`` is the container's frame count, or ``None`` when unknown (pipes, live streams).
    """

    width: int
    height: int
    time_base: Fraction
    fps: float | None
    frames: int | None
    duration: float | None
    codec: str
    pix_fmt: str | None
    rotation: int = 0


@dataclass(frozen=True, slots=True)
class AudioPacket:
    """One compressed audio packet, carried through the pipeline untouched (for stream copy)."""

    packet: av.Packet
    stream: Any  # the input av.AudioStream the packet belongs to


def source_kind(spec: str) -> SourceKind:
    """Classify an input spec as ``file``, ``pipe``, ``network`` or ``camera``."""
    if spec in ("-", "pipe:0", "pipe:"):
        return "pipe"
    if spec.startswith("camera:") or spec.startswith("/dev/video"):
        return "camera"
    if spec.startswith(NETWORK_SCHEMES):
        return "network"
    if "://" in spec:
        raise UsageError(
            f"unknown input kind {spec.split('://')[0]!r}: give a file, '-', camera:N or a URL"
        )
    return "file"


class Source:
    """Base of every source: a context manager and an iterator of frames and audio packets."""

    kind: SourceKind = "file"
    name: str = ""
    video: VideoInfo
    audio_stream: Any = None  # the av.AudioStream whose packets this source yields, if any

    def __enter__(self) -> Source:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __iter__(self) -> Iterator[Frame | AudioPacket]:
        raise NotImplementedError

    def close(self) -> None:
        """Release the container or device; safe to call twice."""


def _rotation_of(stream: Any) -> int:
    for side in getattr(stream, "side_data", None) or []:
        rot = getattr(side, "rotation", None)
        if rot is not None:
            return round(rot)
    try:
        tags = dict(stream.metadata)
    except Exception:
        return 0
    rot = tags.get("rotate")
    return int(rot) if rot and rot.lstrip("-").isdigit() else 0


class AvSource(Source):
    """A source demuxed and decoded by PyAV (files, stdin, network streams, v4l2 devices).

    Parameters
    ----------
    url : str
        What ``av.open`` is given (a path, ``pipe:0``, a URL, a device).
    kind : {"file", "pipe", "network", "camera"}
        The kind of source, which sets live-friendly demuxer options.
    format : str, optional
        Force the container format (e.g. ``"v4l2"``, ``"nut"``).
    options : dict, optional
        Extra demuxer options.
    """

    def __init__(
        self,
        url: str,
        *,
        kind: SourceKind = "file",
        format: str | None = None,
        options: dict[str, str] | None = None,
        name: str | None = None,
    ) -> None:
        self.kind = kind
        self.name = name or url
        opts: dict[str, str] = {}
        if kind == "pipe":
            opts.update(_PIPE_OPTIONS)
        if kind == "network":
            for scheme, extra in _NETWORK_OPTIONS.items():
                if url.startswith(scheme):
                    opts.update(extra)
        opts.update(options or {})
        try:
            # Tags are free text: a file's broken UTF-8 must not stop its video from playing.
            self._container = _open_interruptibly(
                lambda: av.open(url, "r", format=format, options=opts, timeout=10.0,
                                metadata_errors="replace"),
                waits=kind in ("pipe", "network"))
        except av.ProtocolNotFoundError as exc:
            scheme = url.split("://")[0] if "://" in url else url
            raise InputError(
                f"{scheme}:// is not supported by this FFmpeg build (PyAV {av.__version__} has no "
                f"lib{scheme}); use udp:// instead"
            ) from exc
        except FileNotFoundError as exc:
            raise InputError(f"no such file: {self.name}") from exc
        except IsADirectoryError as exc:
            raise InputError(f"{self.name} is a directory, not a video") from exc
        except PermissionError as exc:
            raise InputError(f"cannot read {self.name}: permission denied") from exc
        except (av.FFmpegError, OSError) as exc:
            raise InputError(f"cannot read {self.name} as video: {_reason(exc)}") from exc
        videos = self._container.streams.video
        # FFmpeg's tty demuxer renders any text file as ANSI art: that is not a video. A stream
        # of a codec FFmpeg does not know (a damaged header) has no codec context.
        ctx = videos[0].codec_context if videos else None
        if ctx is None or ctx.name in _NOT_VIDEO_CODECS:
            self._container.close()
            raise InputError(f"{self.name} has no video stream")
        vs = self._container.streams.video[0]
        self._vstream = vs
        vs.thread_type = "AUTO" if kind == "file" else "SLICE"
        self.audio_stream = (
            self._container.streams.audio[0] if self._container.streams.audio else None
        )
        tb = as_fraction(vs.time_base) or Fraction(1, 90000)
        rate = vs.average_rate or vs.guessed_rate or vs.base_rate
        fps = float(rate) if rate else None
        duration = float(vs.duration * tb) if vs.duration else None
        frames = int(vs.frames) if vs.frames else None
        self.video = VideoInfo(
            width=int(vs.codec_context.width or 0),
            height=int(vs.codec_context.height or 0),
            time_base=tb,
            fps=fps,
            frames=frames,
            duration=duration,
            codec=vs.codec_context.name,
            pix_fmt=vs.codec_context.pix_fmt,
            rotation=_rotation_of(vs),
        )
        self._closed = False
        # Decode up to the first frame now: a file without one fails at open, and the display
        # rotation, which FFmpeg gives per frame, is known before a sink is opened.
        self._items = self._demux()
        self._pending: list[Frame | AudioPacket] = []
        try:
            for item in self._items:
                self._pending.append(item)
                if isinstance(item, Frame):
                    break
        except BaseException:
            self.close()
            raise

    def __iter__(self) -> Iterator[Frame | AudioPacket]:
        while self._pending:
            yield self._pending.pop(0)
        yield from self._items

    def _demux(self) -> Iterator[Frame | AudioPacket]:
        streams = [self._vstream] + ([self.audio_stream] if self.audio_stream is not None else [])
        tb = self.video.time_base
        step = _pts_step(self.video)
        index = 0
        last_pts: int | None = None
        try:
            for packet in self._container.demux(streams):
                if packet.stream.type == "audio":
                    if packet.size:
                        yield AudioPacket(packet, packet.stream)
                    continue
                for vframe in _decode(packet, self.name):
                    pts = vframe.pts
                    if pts is None:
                        # Raw pipes without timestamps: the frame rate is the clock.
                        pts = 0 if last_pts is None else last_pts + step
                    last_pts = pts
                    if index == 0 and vframe.rotation:
                        self.video = replace(self.video, rotation=round(vframe.rotation))
                    image = vframe.to_ndarray(format="rgb24")
                    yield Frame(image, int(pts), tb, index, time.perf_counter())
                    index += 1
        except av.FFmpegError as exc:
            if index == 0:
                raise InputError(f"cannot decode {self.name}: {_reason(exc)}") from exc
            # A stream cut mid-packet: everything decodable so far has been delivered.
            return
        if index == 0:
            raise InputError(f"{self.name} holds no decodable video frame")

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._container.close()


def _decode(packet: av.Packet, name: str) -> list[av.VideoFrame]:
    try:
        return list(packet.decode())
    except av.InvalidDataError:
        # One corrupt packet in the middle of a stream costs its frame, not the run.
        return []


def _pts_step(info: VideoInfo) -> int:
    if info.fps:
        return max(1, round(1 / (info.fps * info.time_base)))
    return 1


def _reason(exc: BaseException) -> str:
    text = getattr(exc, "strerror", None) or str(exc)
    return str(text).split(":")[-1].strip() or type(exc).__name__


def _open_interruptibly(opener: Any, *, waits: bool) -> Any:
    """``opener()``, run beside the main thread where it may wait for input (a pipe before its
    first bytes, a network stream before its first packet).

    FFmpeg's read does not return to Python on a signal, so a Ctrl-C on the main thread
    blocked in it would wait for input that may never come. The main thread waits here
    instead, where Python runs its signal handlers; on an interrupt the opening thread is left
    to the process's exit.
    """
    if not waits or threading.current_thread() is not threading.main_thread():
        return opener()
    box: dict[str, Any] = {}

    def target() -> None:
        try:
            box["value"] = opener()
        except BaseException as exc:  # handed to the waiting thread
            box["error"] = exc

    thread = threading.Thread(target=target, name="espace-open", daemon=True)
    thread.start()
    while thread.is_alive():
        thread.join(0.05)
    if "error" in box:
        raise box["error"]
    return box["value"]


def open_source(
    spec: str,
    *,
    fps: float | None = None,
    format: str | None = None,
) -> Source:
    """Open an input by its command-line spec.

    Parameters
    ----------
    spec : str
        ``-`` (stdin), a path, ``camera:N``, ``/dev/videoN`` or a URL.
    fps : float, optional
        Capture rate for cameras; ignored for files and streams (never resampled).
    format : str, optional
        Force the input container format.

    Raises
    ------
    InputError
        The input is missing, unreadable or holds no video.
    UsageError
        The spec names no known kind of input.
    """
    kind = source_kind(spec)
    if kind == "camera":
        from espace_live.media.camera import open_camera

        return open_camera(spec, fps=fps)
    if kind == "pipe":
        return AvSource("pipe:0", kind="pipe", format=format, name="stdin")
    if kind == "file":
        path = Path(spec)
        if not path.exists():
            raise InputError(f"no such file: {spec}")
        if path.is_dir():
            raise InputError(f"{spec} is a directory, not a video")
        if path.stat().st_size == 0:
            raise InputError(f"{spec} is empty")
        if not os.access(path, os.R_OK):
            raise InputError(f"cannot read {spec}: permission denied")
    return AvSource(spec, kind=kind, format=format)


def ndarray_source(
    images: list[np.ndarray] | np.ndarray,
    *,
    fps: float = 30.0,
    time_base: Fraction | None = None,
) -> Iterator[Frame]:
    """Yield frames from in-memory images, timed at ``fps`` (for tests and the API)."""
    tb = time_base or Fraction(1, round(fps) if float(fps).is_integer() else 1000)
    step = round(1 / (fps * tb))
    for i, img in enumerate(images):
        yield Frame(np.ascontiguousarray(img), i * step, tb, i, time.perf_counter())
