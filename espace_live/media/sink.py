"""Video sinks: files, pipes, network streams, a virtual camera, and ``null``.

A sink is a context manager with ``write(item)`` for :class:`Frame` and :class:`AudioPacket` items
and ``close()``, which finalises the container. Encoding sinks open lazily on the first frame,
because a live stream's size is known only then.

Timestamps are written back exactly as the source gave them (video frames keep ``pts`` in their
own ``time_base``), so relative presentation times and the audio/video offset survive. Audio is
stream-copied where the container holds the codec, else re-encoded (AAC, or Opus for WebM); only
``vcam`` and ``null`` discard it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any, Literal

import av
import numpy as np

from espace_live.errors import DeviceError, MissingDependencyError, OutputError, UsageError
from espace_live.media.frames import Frame
from espace_live.media.source import AudioPacket

SinkKind = Literal["file", "pipe", "network", "vcam", "null"]

EXT_FORMATS = {
    ".mp4": "mp4",
    ".m4v": "mp4",
    ".mov": "mov",
    ".mkv": "matroska",
    ".webm": "webm",
    ".nut": "nut",
    ".ts": "mpegts",
    ".m2ts": "mpegts",
    ".y4m": "yuv4mpegpipe",
    ".avi": "avi",
    ".flv": "flv",
}
FORMAT_ALIASES = {"mkv": "matroska", "ts": "mpegts", "y4m": "yuv4mpegpipe"}
# Audio codecs each muxer takes as a stream copy; None means any.
_COPYABLE: dict[str, set[str] | None] = {
    "mp4": {"aac", "mp3", "alac", "ac3", "eac3", "opus", "flac"},
    "mov": {"aac", "mp3", "alac", "ac3", "pcm_s16le", "pcm_s24le", "pcm_f32le"},
    "matroska": None,
    "nut": None,
    "mpegts": {"aac", "mp3", "mp2", "ac3", "eac3", "opus"},
    "avi": {"mp3", "ac3", "pcm_s16le", "aac"},
    "flv": {"aac", "mp3"},
    "webm": {"opus", "vorbis"},
    "yuv4mpegpipe": set(),
}
_NO_AUDIO_FORMATS = {"yuv4mpegpipe"}


def audio_copyable(fmt: str, codec: str) -> bool:
    """Whether container ``fmt`` takes audio of ``codec`` as a stream copy (else re-encoded)."""
    allowed = _COPYABLE.get(fmt, set())
    return allowed is None or codec in allowed


_DEFAULT_VIDEO_CODEC = {"webm": "libvpx-vp9", "yuv4mpegpipe": "rawvideo"}


@dataclass(frozen=True)
class EncoderSettings:
    """Video encoder choice for a sink (DESIGN §3.1 defaults)."""

    codec: str = "libx264"
    crf: int | None = 18
    preset: str | None = "veryfast"
    tune: str | None = None

    def options(self) -> dict[str, str]:
        """The encoder's private options as PyAV takes them."""
        opts: dict[str, str] = {}
        if self.codec in ("libx264", "libx265"):
            if self.preset:
                opts["preset"] = self.preset
            if self.crf is not None:
                opts["crf"] = str(self.crf)
            if self.tune:
                opts["tune"] = self.tune
        elif self.codec.startswith("libvpx"):
            if self.crf is not None:
                opts.update({"crf": str(self.crf), "b": "0"})
            opts["deadline"] = "realtime" if self.tune == "zerolatency" else "good"
            opts["cpu-used"] = "8" if self.tune == "zerolatency" else "4"
        elif self.codec in ("mpeg4", "mjpeg") and self.crf is not None:
            opts["qscale"] = str(max(1, min(31, self.crf // 4 or 1)))
        return opts


def sink_kind(spec: str) -> SinkKind:
    """Classify an output spec; unknown kinds are a usage error."""
    if spec in ("-", "pipe:1", "pipe:"):
        return "pipe"
    if spec == "null":
        return "null"
    if spec == "vcam" or spec.startswith("vcam:"):
        return "vcam"
    if spec.startswith(("udp://", "srt://")):
        return "network"
    if "://" in spec:
        raise UsageError(
            f"unknown output kind {spec.split('://')[0]!r}: give a file, '-', udp://, "
            "srt://, vcam or null"
        )
    return "file"


def output_format(spec: str, kind: SinkKind, format: str | None) -> str | None:
    """The container format of an output: ``-f``, else by kind and file extension."""
    if format:
        fmt = FORMAT_ALIASES.get(format, format)
        if fmt not in av.formats_available:
            raise UsageError(f"unknown output format {format!r}")
        return fmt
    if kind == "pipe":
        return "nut"
    if kind == "network":
        return "mpegts"
    if kind == "file":
        ext = Path(spec).suffix.lower()
        if ext not in EXT_FORMATS:
            raise UsageError(
                f"unknown output kind for {spec!r}: use one of {', '.join(sorted(EXT_FORMATS))}, "
                "or give -f FORMAT"
            )
        return EXT_FORMATS[ext]
    return None


def default_encoder(
    kind: SinkKind,
    fmt: str | None,
    *,
    codec: str | None = None,
    crf: int | None = None,
    preset: str | None = None,
) -> EncoderSettings:
    """Encoder defaults: veryfast for files; ultrafast + zerolatency for pipes, streams, vcam."""
    live = kind in ("pipe", "network", "vcam")
    chosen = codec or _DEFAULT_VIDEO_CODEC.get(fmt or "", "libx264")
    if chosen not in av.codecs_available:
        raise UsageError(f"unknown codec {chosen!r}")
    return EncoderSettings(
        codec=chosen,
        crf=18 if crf is None else crf,
        preset=preset or ("ultrafast" if live else "veryfast"),
        tune="zerolatency" if live else None,
    )


class Sink:
    """Base of every sink: a context manager taking frames and audio packets."""

    kind: SinkKind = "file"
    frames_written: int = 0

    def __enter__(self) -> Sink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def write(self, item: Frame | AudioPacket) -> None:
        raise NotImplementedError

    def close(self) -> None:
        """Finalise the output; safe to call twice."""


class NullSink(Sink):
    """Discards everything (counts frames): the end of a speed measurement."""

    kind: SinkKind = "null"

    def write(self, item: Frame | AudioPacket) -> None:
        if isinstance(item, Frame):
            self.frames_written += 1


def _write_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    def wrapped(self: AvSink, *args: Any) -> Any:
        try:
            return fn(self, *args)
        except BrokenPipeError:
            raise
        except av.FFmpegError as exc:
            if getattr(exc, "errno", None) == 32:  # EPIPE through FFmpeg
                raise BrokenPipeError(str(exc)) from exc
            raise OutputError(f"cannot write {self.name}: {_strerror(exc)}") from exc
        except OSError as exc:
            if exc.errno == 32:
                raise BrokenPipeError(str(exc)) from exc
            raise OutputError(f"cannot write {self.name}: {_strerror(exc)}") from exc

    return wrapped


def _strerror(exc: BaseException) -> str:
    return str(getattr(exc, "strerror", None) or exc).split(": ")[-1]


class AvSink(Sink):
    """An encoding sink written by PyAV: files, ``pipe:1``, ``udp://``, ``srt://``.

    Parameters
    ----------
    url : str
        Path or URL given to ``av.open``.
    kind : {"file", "pipe", "network"}
        Sets live-friendly muxer options (packets flushed at once).
    format : str
        Container format name.
    encoder : EncoderSettings
        Video codec and its settings.
    audio_stream : av.AudioStream, optional
        The input's audio stream; its packets arrive through :meth:`write`.
    reencode_audio : bool
        Re-encode audio even where stream copy would fit (network sinks do).
    notice : callable, optional
        Receives one-line notices (pixel-format switches) for stderr.
    rotation : int
        Display rotation to write (see :func:`open_sink`).
    """

    def __init__(
        self,
        url: str,
        *,
        kind: SinkKind,
        format: str,
        encoder: EncoderSettings,
        audio_stream: Any = None,
        reencode_audio: bool = False,
        fps: float | None = None,
        notice: Callable[[str], None] | None = None,
        name: str | None = None,
        rotation: int = 0,
    ) -> None:
        self.kind = kind
        self.rotation = int(rotation) % 360
        self.url = url
        self.name = name or url
        self.format = format
        self.encoder = encoder
        self._notice = notice or (lambda _msg: None)
        self._fps = fps
        self._in_audio = audio_stream
        if audio_stream is not None and format in _NO_AUDIO_FORMATS:
            raise UsageError(f"{format} cannot carry the input's audio: use -f nut or a file")
        copyable = _COPYABLE.get(format, set())
        codec_name = audio_stream.codec_context.name if audio_stream is not None else None
        self._audio_mode: str | None = None
        if audio_stream is not None:
            can_copy = copyable is None or codec_name in copyable
            self._audio_mode = "copy" if can_copy and not reencode_audio else "encode"
        self._container: Any = None
        self._vstream: Any = None
        self._astream: Any = None
        self._pending_audio: list[AudioPacket] = []
        self._resampler: Any = None
        self._closed = False
        self.frames_written = 0
        self.pix_fmt = "yuv420p"

    # -- opening -----------------------------------------------------------------------------

    @_write_errors
    def _open(self, frame: Frame) -> None:
        options = {"flush_packets": "1"} if self.kind in ("pipe", "network") else {}
        url = self.url
        if url.startswith("udp://") and "pkt_size" not in url:
            url += ("&" if "?" in url else "?") + "pkt_size=1316"
        self._container = av.open(url, "w", format=self.format, options=options)
        w, h = frame.size
        rate = Fraction(self._fps).limit_denominator(1001) if self._fps else None
        vs = self._container.add_stream(self.encoder.codec, rate=rate)
        vs.width, vs.height = w, h
        pix = _pixel_format(self.encoder.codec, self.format, w, h)
        if pix != "yuv420p" and self.encoder.codec in ("libx264", "libx265"):
            self._notice(f"{w}x{h} has an odd side: writing {pix} to keep every pixel")
        vs.pix_fmt = self.pix_fmt = pix
        tb = frame.time_base or Fraction(1, 90000)
        vs.time_base = tb
        vs.codec_context.time_base = tb
        if rate:
            vs.codec_context.framerate = rate
        vs.options = self.encoder.options()
        if self.rotation:
            vs.set_display_rotation(self.rotation)
        self._vstream = vs
        if self._audio_mode == "copy":
            self._astream = self._container.add_stream_from_template(self._in_audio)
        elif self._audio_mode == "encode":
            codec = "libopus" if self.format == "webm" else "aac"
            rate_in = self._in_audio.codec_context.sample_rate or 48000
            rate_out = 48000 if codec == "libopus" else rate_in
            astream = self._container.add_stream(codec, rate=rate_out)
            astream.layout = "stereo" if self._in_audio.codec_context.channels > 1 else "mono"
            self._astream = astream
        for pending in self._pending_audio:
            self._write_audio(pending)
        self._pending_audio.clear()

    # -- writing -----------------------------------------------------------------------------

    @_write_errors
    def write(self, item: Frame | AudioPacket) -> None:
        if isinstance(item, AudioPacket):
            if self._audio_mode is None:
                return
            if self._container is None:
                self._pending_audio.append(item)
            else:
                self._write_audio(item)
            return
        if self._container is None:
            self._open(item)
        vframe = av.VideoFrame.from_ndarray(item.image, format="rgb24")
        vframe.pts = item.pts
        vframe.time_base = item.time_base
        for packet in self._vstream.encode(vframe):
            self._container.mux(packet)
        self.frames_written += 1

    def _write_audio(self, item: AudioPacket) -> None:
        if self._audio_mode == "copy":
            packet = item.packet
            packet.stream = self._astream
            self._container.mux(packet)
            return
        for aframe in item.packet.decode():
            self._encode_audio(aframe)

    def _encode_audio(self, aframe: Any) -> None:
        enc = self._astream.codec_context
        if self._resampler is None:
            self._resampler = av.AudioResampler(
                format=enc.format.name,
                layout=enc.layout.name,
                rate=enc.sample_rate,
                frame_size=enc.frame_size or None,
            )
        frames = self._resampler.resample(aframe)
        for out in frames:
            for packet in self._astream.encode(out):
                self._container.mux(packet)

    @_write_errors
    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._container is None:
            return
        try:
            for packet in self._vstream.encode(None):
                self._container.mux(packet)
            if self._audio_mode == "encode" and self._astream is not None:
                if self._resampler is not None:
                    for out in self._resampler.resample(None):
                        for packet in self._astream.encode(out):
                            self._container.mux(packet)
                for packet in self._astream.encode(None):
                    self._container.mux(packet)
        finally:
            self._container.close()


def _pixel_format(codec: str, fmt: str, width: int, height: int) -> str:
    """The encoder pixel format: 4:2:0 where it fits, 4:4:4 where a side is odd."""
    supported = [f.name for f in (av.Codec(codec, "w").video_formats or [])]
    odd = width % 2 == 1 or height % 2 == 1
    lossless = codec in ("ffv1", "png")
    # 4:2:0 cannot hold an odd row or column; 4:4:4 keeps the size exact.
    wanted = ["yuv444p", "rgb24"] if odd or lossless else ["yuv420p", "yuvj420p"]
    if not supported:
        return wanted[0]
    for name in wanted:
        if name in supported:
            return name
    if odd:
        raise UsageError(f"{codec} cannot encode an odd size ({width}x{height}); use libx264")
    return supported[0]


class VcamSink(Sink):
    """Frames to a virtual camera through pyvirtualcam (audio is discarded), paced in real time.

    ``spec`` is ``vcam`` (the first device any backend offers) or ``vcam:/dev/videoN``.
    """

    kind: SinkKind = "vcam"

    def __init__(
        self, spec: str, *, fps: float | None = None, backend: str | None = None, pace: bool = True
    ) -> None:
        try:
            import pyvirtualcam
        except ImportError as exc:
            raise MissingDependencyError(
                "the virtual camera needs pyvirtualcam: pip install 'espace-live[vcam]'"
            ) from exc
        self._pvc = pyvirtualcam
        self._device = spec.split(":", 1)[1] if ":" in spec else None
        self._fps = fps or 30.0
        self._backend = backend
        self._pace = pace
        self._cam: Any = None
        self._start: float | None = None
        self._t0 = 0.0
        self.frames_written = 0
        self.device = ""

    def write(self, item: Frame | AudioPacket) -> None:
        if not isinstance(item, Frame):
            return
        if self._cam is None:
            w, h = item.size
            try:
                self._cam = self._pvc.Camera(
                    w,
                    h,
                    self._fps,
                    fmt=self._pvc.PixelFormat.RGB,
                    device=self._device,
                    backend=self._backend,
                )
            except RuntimeError as exc:
                first = str(exc).splitlines()[0] if str(exc) else "no virtual camera"
                raise DeviceError(
                    f"no virtual camera ({first}); on Linux: sudo modprobe v4l2loopback "
                    "devices=1 exclusive_caps=1 card_label=espace-live (README: Troubleshooting)"
                ) from exc
            self.device = str(self._cam.device)
        t = item.time or self.frames_written / self._fps
        if self._pace:
            now = time.perf_counter()
            if self._start is None:
                self._start, self._t0 = now, t
            delay = self._start + (t - self._t0) - now
            if delay > 0:
                time.sleep(delay)
        self._cam.send(np.ascontiguousarray(item.image))
        self.frames_written += 1

    def close(self) -> None:
        if self._cam is not None:
            self._cam.close()
            self._cam = None


def open_sink(
    spec: str,
    *,
    format: str | None = None,
    codec: str | None = None,
    crf: int | None = None,
    preset: str | None = None,
    audio_stream: Any = None,
    fps: float | None = None,
    pace: bool | None = None,
    notice: Callable[[str], None] | None = None,
    rotation: int = 0,
) -> Sink:
    """Open an output by its command-line spec (DESIGN §3.1).

    Parameters
    ----------
    spec : str
        ``-`` (stdout), a file, ``udp://…``, ``srt://…``, ``vcam`` or ``null``.
    format, codec, crf, preset : optional
        ``-f``, ``--codec``, ``--crf`` and ``--preset``.
    audio_stream : av.AudioStream, optional
        The input's audio stream, to copy or re-encode.
    fps : float, optional
        The nominal frame rate (a hint to the encoder; timestamps are what count).
    pace : bool, optional
        For ``vcam``: deliver frames at their timestamps' pace (default on).
    notice : callable, optional
        Receives one-line notices for stderr.
    rotation : int
        The input's display rotation (degrees counter-clockwise, as PyAV's
        ``VideoFrame.rotation``), written as the output's display matrix so players show the
        frames the same way up.

    Raises
    ------
    UsageError
        Unknown output kind, format or codec.
    """
    kind = sink_kind(spec)
    if kind == "null":
        return NullSink()
    if kind == "vcam":
        if notice and audio_stream is not None:
            notice("a virtual camera carries no sound: the audio is discarded")
        return VcamSink(spec, fps=fps, pace=True if pace is None else pace)
    fmt = output_format(spec, kind, format)
    assert fmt is not None
    encoder = default_encoder(kind, fmt, codec=codec, crf=crf, preset=preset)
    if kind == "file":
        parent = Path(spec).resolve().parent
        if not parent.is_dir():
            raise OutputError(f"cannot write {spec}: folder {parent} does not exist")
    if spec.startswith("srt://") and "srt" not in _protocols():
        raise OutputError(
            f"srt:// is not supported by this FFmpeg build (PyAV {av.__version__} "
            "has no libsrt); use udp:// instead"
        )
    url = "pipe:1" if kind == "pipe" else spec
    return AvSink(
        url,
        kind=kind,
        format=fmt,
        encoder=encoder,
        audio_stream=audio_stream,
        reencode_audio=kind == "network",
        fps=fps,
        notice=notice,
        name="stdout" if kind == "pipe" else spec,
        rotation=rotation,
    )


def _protocols() -> set[str]:
    # PyAV exposes no protocol list; opening a listener-less URL tells whether the protocol exists.
    try:
        av.open("srt://127.0.0.1:1?connect_timeout=1", "r", timeout=0.01).close()
    except av.ProtocolNotFoundError:
        return set()
    except Exception:
        return {"srt"}
    return {"srt"}
