"""Recording takes: a camera and a microphone on one clock, into Matroska (H.264 + FLAC).

The camera runs in a thread and stamps each frame with its arrival time
(``time.perf_counter()``, :attr:`Frame.arrival`). The microphone is a sounddevice-style input
stream whose callback reports when each block was sampled (``inputBufferAdcTime``) on the
stream's own clock; :class:`ClockMap` maps that clock onto ``perf_counter`` from the callbacks'
``currentTime``. Both streams are written with presentation times on that common clock, so the
file's audio/video offset is the offset that was in the room.

sounddevice (and PortAudio beneath it) is imported only when a microphone is opened, through
:data:`microphone_backend`, which tests replace by a stand-in with the same interface.
"""

from __future__ import annotations

import contextlib
import glob
import importlib
import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np

from espace_live.errors import DeviceError, InputError, MissingDependencyError, OutputError
from espace_live.media.frames import Frame
from espace_live.media.source import Source

__all__ = [
    "ClockMap",
    "Microphone",
    "RecordedTake",
    "TakeCheck",
    "check_take",
    "default_microphone",
    "find_microphone",
    "list_cameras",
    "list_microphones",
    "load_sounddevice",
    "open_microphone",
    "reading_time",
    "record_take",
]

#: Reading pace assumed for a take's length when nobody presses Enter (words per second).
READING_RATE = 2.5
#: Seconds added to the reading time (a breath before and after).
READING_MARGIN_S = 3.0
#: A take's audio RMS must lie between these (dBFS): below is a muted or absent microphone.
MIN_LEVEL_DB = -50.0
#: Share of samples at full scale above which a take counts as clipped.
MAX_CLIPPED = 0.001
#: Share of frames that must hold a face.
MIN_FACE_SHARE = 0.95
#: A take's length may differ from the first take's by this fraction.
LENGTH_TOLERANCE = 0.4
_MKV_TB = Fraction(1, 1000)  # Matroska keeps milliseconds


def _default_sounddevice() -> Any:
    return importlib.import_module("sounddevice")


#: Returns the sounddevice module (or a stand-in with its ``query_devices``, ``default`` and
#: ``InputStream``); replaced by tests.
microphone_backend: Callable[[], Any] = _default_sounddevice


def load_sounddevice() -> Any:
    """Import the microphone backend, turning a missing PortAudio into a clear error.

    Raises
    ------
    MissingDependencyError
        sounddevice is not installed, or PortAudio (``libportaudio2``) is missing.
    """
    try:
        return microphone_backend()
    except ImportError as exc:
        raise MissingDependencyError(
            "recording needs sounddevice: pip install 'espace-live[record]'"
        ) from exc
    except OSError as exc:
        # sounddevice raises OSError("PortAudio library not found") at import.
        raise MissingDependencyError(
            f"recording needs the PortAudio library ({exc}): sudo apt-get install libportaudio2"
        ) from exc


@dataclass(frozen=True)
class DeviceInfo:
    """One capture device: its index (``--camera N`` / ``--mic N``), name and a detail."""

    index: int
    name: str
    detail: str = ""


def _sysfs_cameras() -> list[DeviceInfo]:
    found = []
    for dev in sorted(glob.glob("/dev/video*")):
        tail = dev.removeprefix("/dev/video")
        if not tail.isdigit():
            continue
        try:
            name = Path(f"/sys/class/video4linux/video{tail}/name").read_text().strip()
        except OSError:
            name = dev
        found.append(DeviceInfo(int(tail), name, dev))
    return found


#: Lists the cameras (V4L2 devices by default); replaced by tests.
camera_enumerator: Callable[[], list[DeviceInfo]] = _sysfs_cameras


def list_cameras() -> list[DeviceInfo]:
    """The cameras ``--camera N`` can open."""
    return camera_enumerator()


def list_microphones() -> list[DeviceInfo]:
    """The input devices ``--mic N`` can open (raises MissingDependencyError without PortAudio)."""
    sd = load_sounddevice()
    out = []
    for i, dev in enumerate(sd.query_devices()):
        if int(dev.get("max_input_channels", 0)) > 0:
            rate = float(dev.get("default_samplerate", 0) or 0)
            out.append(DeviceInfo(i, str(dev.get("name", f"device {i}")),
                                  f"{dev['max_input_channels']} ch, {rate:g} Hz"))
    return out


class ClockMap:
    """Map a stream clock onto ``perf_counter`` from callback observations.

    Each callback sees the stream's ``currentTime`` and reads the common clock a little later;
    that lag is never negative, so the smallest difference seen is the best estimate of the
    offset between the clocks.
    """

    def __init__(self) -> None:
        self._best = float("inf")

    def observe(self, stream_now: float, clock_now: float) -> None:
        self._best = min(self._best, clock_now - stream_now)

    @property
    def offset(self) -> float:
        """Common-clock time minus stream time (s); raises if nothing was observed."""
        if not np.isfinite(self._best):
            raise DeviceError("the microphone delivered no audio")
        return self._best


class Microphone:
    """A mono input stream collecting samples and their sampling times on the common clock.

    Parameters
    ----------
    device : int or None
        Index for ``--mic N``; None: the default input device.
    samplerate : float, optional
        Default: the device's own.
    blocksize : int
        Frames per callback (0 lets PortAudio choose).
    clock : callable
        The common clock (``time.perf_counter``).
    """

    def __init__(
        self,
        device: int | None = None,
        *,
        samplerate: float | None = None,
        blocksize: int = 1024,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        sd = load_sounddevice()
        device, info = find_microphone(device)
        self.name = str(info.get("name", "microphone"))
        self.samplerate = int(samplerate or float(info.get("default_samplerate") or 48000))
        self._clock = clock
        self._blocks: list[np.ndarray] = []
        self._starts: list[float] = []  # ADC time of each block's first sample minus its index
        self._count = 0
        self._overflows = 0
        self._map = ClockMap()
        self._lock = threading.Lock()
        try:
            self._stream = sd.InputStream(
                device=device, channels=1, samplerate=self.samplerate, blocksize=blocksize,
                dtype="float32", callback=self._callback,
            )
        except Exception as exc:  # PortAudioError is not importable without PortAudio
            raise DeviceError(
                f"cannot open microphone {self.name!r}: {str(exc).splitlines()[0]}; "
                "list devices with: espace-live record --list-devices"
            ) from exc

    def _callback(self, indata: np.ndarray, frames: int, time_info: Any, status: Any) -> None:
        now = self._clock()
        with self._lock:
            if status and getattr(status, "input_overflow", False):
                self._overflows += 1
            stream_now = float(time_info.currentTime)
            adc = float(time_info.inputBufferAdcTime)
            if stream_now <= 0.0:
                # A host API without stream times: the arrival clock is all there is, and the
                # block is taken to have just finished.
                stream_now, adc = now, now - frames / self.samplerate
            elif adc <= 0.0:
                adc = stream_now - frames / self.samplerate
            self._map.observe(stream_now, now)
            self._starts.append(adc - self._count / self.samplerate)
            self._blocks.append(np.array(indata[:, 0], dtype=np.float32))
            self._count += frames

    def start(self) -> None:
        try:
            self._stream.start()
        except Exception as exc:  # PortAudioError
            raise DeviceError(f"cannot start microphone {self.name!r}: "
                              f"{str(exc).splitlines()[0]}") from exc

    def stop(self) -> None:
        self._stream.stop()
        self._stream.close()

    def result(self) -> tuple[np.ndarray, float]:
        """The samples ((N,) float32) and the common-clock time of the first one."""
        with self._lock:
            if not self._blocks:
                raise DeviceError(f"the microphone {self.name!r} delivered no audio")
            samples = np.concatenate(self._blocks)
            # Samples are contiguous, so one start time places them all; a median over the
            # blocks rides out a driver's jittery ADC stamps.
            start = float(np.median(self._starts)) + self._map.offset
        return samples, start

    @property
    def overflows(self) -> int:
        return self._overflows


def default_microphone() -> int | None:
    """The index of the default input device, or None when there is none."""
    sd = load_sounddevice()
    inputs = _inputs(sd)
    default = sd.default.device  # an (input, output) pair, or one index for both
    try:
        idx = default[0]
    except (TypeError, IndexError, KeyError):
        idx = default
    if isinstance(idx, int | np.integer) and int(idx) in inputs:
        return int(idx)
    return inputs[0] if inputs else None


def _inputs(sd: Any) -> list[int]:
    return [i for i, d in enumerate(sd.query_devices()) if int(d.get("max_input_channels", 0)) > 0]


def find_microphone(device: int | None = None) -> tuple[int, dict[str, Any]]:
    """The input device ``--mic device`` names (None: the default): its index and description.

    Raises
    ------
    DeviceError
        No input device, or ``device`` is not one.
    MissingDependencyError
        sounddevice or PortAudio is missing.
    """
    hint = "list devices with: espace-live record --list-devices"
    sd = load_sounddevice()
    inputs = _inputs(sd)
    if not inputs:
        raise DeviceError(f"no microphone found (no audio input device); {hint}")
    if device is None:
        device = default_microphone()
    if device is None or device not in inputs:
        raise DeviceError(f"no microphone at --mic {device} (inputs: "
                          f"{', '.join(map(str, inputs))}); {hint}")
    return device, dict(sd.query_devices()[device])


def open_microphone(device: int | None = None, **options: Any) -> Microphone:
    """Open an input device as a :class:`Microphone` (not started)."""
    return Microphone(device, **options)


@dataclass(frozen=True)
class RecordedTake:
    """A take written to disk.

    Attributes
    ----------
    path : Path
    frames : int
        Video frames written.
    duration : float
        Seconds from the first to one frame past the last video frame.
    audio_offset : float
        Seconds from the first video frame to the first audio sample, on the common clock.
    samplerate : int
    overflows : int
        Audio blocks the device reported as overflowed (samples lost).
    """

    path: Path
    frames: int
    duration: float
    audio_offset: float
    samplerate: int
    overflows: int = 0


def reading_time(text: str) -> float:
    """Seconds a take of ``text`` lasts when nobody stops it: words at a reading pace + margin."""
    return len(text.split()) / READING_RATE + READING_MARGIN_S


def _camera_frames(camera: Source, out: queue.Queue[Any], stop: threading.Event) -> None:
    try:
        for item in camera:
            if stop.is_set():
                break
            if isinstance(item, Frame):
                out.put(item)
    except BaseException as exc:  # handed to the recording thread, which raises it
        out.put(exc)
    finally:
        out.put(None)


def record_take(
    camera: Source,
    microphone: Microphone,
    out_path: str | Path,
    *,
    seconds: float | None = None,
    stop: threading.Event | None = None,
    on_frame: Callable[[Frame], None] | None = None,
    clock: Callable[[], float] = time.perf_counter,
    crf: int = 18,
    preset: str = "veryfast",
) -> RecordedTake:
    """Record one take until ``seconds`` have passed, ``stop`` is set, or the camera ends.

    Parameters
    ----------
    camera : Source
        An open camera (frames stamped with ``arrival`` on ``clock``); iterated here, not closed.
    microphone : Microphone
        Not yet started; started and stopped here.
    out_path : path
        The Matroska file to write (H.264 yuv420p + FLAC mono).
    seconds : float, optional
        Length limit, counted from the first video frame.
    stop : threading.Event, optional
        Set by another thread (e.g. on Enter) to end the take.
    on_frame : callable, optional
        Sees every frame (a preview, a progress line).
    clock : callable
        The common clock; the camera's arrival stamps must be on it.
    crf, preset : int, str
        libx264 settings.

    Returns
    -------
    RecordedTake

    Raises
    ------
    DeviceError
        The camera or the microphone delivered nothing.
    """
    out_path = Path(out_path)
    if not out_path.parent.is_dir():
        raise OutputError(f"cannot write {out_path}: no such directory {out_path.parent}")
    stop = stop or threading.Event()
    frames_q: queue.Queue[Any] = queue.Queue(maxsize=64)
    halt = threading.Event()
    fps = camera.video.fps or 30.0
    writer: _TakeWriter | None = None
    times: list[float] = []
    microphone.start()
    thread = threading.Thread(target=_camera_frames, args=(camera, frames_q, halt), daemon=True)
    thread.start()
    error: BaseException | None = None
    try:
        while True:
            try:
                item = frames_q.get(timeout=0.1)
            except queue.Empty:
                if stop.is_set():
                    break
                continue
            if item is None:
                break
            if isinstance(item, BaseException):
                error = item
                break
            t = item.arrival or clock()
            if writer is None:
                writer = _TakeWriter(out_path, item.image, fps, microphone.samplerate,
                                     crf=crf, preset=preset)
            elif t <= times[-1]:
                t = times[-1] + 1e-3  # Matroska needs strictly rising times
            times.append(t)
            writer.add_frame(item.image, t)
            if on_frame is not None:
                on_frame(item)
            if stop.is_set() or (seconds is not None and t - times[0] >= seconds):
                break
    except BaseException:
        if writer is not None:
            writer.abandon()
        raise
    finally:
        halt.set()
        microphone.stop()
        _drain(frames_q)
        # The caller closes the camera next: the reading thread must be out of it first.
        thread.join(timeout=5.0)
    if error is not None:
        if writer is not None:
            writer.abandon()
        raise error
    if writer is None:
        raise DeviceError(f"the camera {camera.name} delivered no frame")
    samples, audio_start = microphone.result()
    offset = audio_start - times[0]
    writer.finish(samples, offset)
    duration = times[-1] - times[0] + 1.0 / fps
    return RecordedTake(out_path, len(times), duration, offset, microphone.samplerate,
                        microphone.overflows)


def _drain(q: queue.Queue[Any]) -> None:
    # Unblock the camera thread if it waits on a full queue.
    try:
        while True:
            q.get_nowait()
    except queue.Empty:
        pass


class _TakeWriter:
    """Encode frames as they come; mux everything at the end, once the audio's start is known.

    Holding the (small) encoded packets lets both streams be shifted by one constant so that
    the earlier of them starts at 0, whichever device started first.
    """

    def __init__(self, path: Path, image: np.ndarray, fps: float, rate: int, *, crf: int,
                 preset: str) -> None:
        self.path = path
        try:
            self._oc: Any = av.open(str(path), "w", format="matroska")
        except OSError as exc:
            raise OutputError(f"cannot write {path}: {exc}") from exc
        h, w = image.shape[:2]
        vs: Any = self._oc.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001))
        vs.width, vs.height = w - w % 2, h - h % 2  # 4:2:0 needs even sizes
        vs.pix_fmt = "yuv420p"
        vs.time_base = _MKV_TB
        vs.codec_context.time_base = _MKV_TB
        vs.options = {"crf": str(crf), "preset": preset}
        self._vs = vs
        aus: Any = self._oc.add_stream("flac", rate=rate)
        aus.layout = "mono"
        aus.format = "s16"
        self._as = aus
        self._rate = rate
        self._t0: float | None = None
        self._packets: list[av.Packet] = []

    def add_frame(self, image: np.ndarray, t: float) -> None:
        self._t0 = t if self._t0 is None else self._t0
        img = np.ascontiguousarray(image[: self._vs.height, : self._vs.width])
        vf = av.VideoFrame.from_ndarray(img, format="rgb24").reformat(format="yuv420p")
        vf.pts = round((t - self._t0) / _MKV_TB)
        vf.time_base = _MKV_TB
        self._packets.extend(self._vs.encode(vf))

    def finish(self, samples: np.ndarray, audio_offset: float) -> None:
        """Mux the video and the audio whose first sample is ``audio_offset`` s after frame 0."""
        self._packets.extend(self._vs.encode(None))
        shift = min(0.0, audio_offset)
        v0 = round(-shift / _MKV_TB)
        a0 = round((audio_offset - shift) * self._rate)
        timed: list[tuple[float, int, av.Packet]] = []
        for pk in self._packets:
            pk.pts = pk.pts + v0 if pk.pts is not None else None
            pk.dts = pk.dts + v0 if pk.dts is not None else pk.pts
            timed.append((float((pk.dts or 0) * _MKV_TB), 1, pk))
        timed += [(t, 0, pk) for t, pk in _audio_packets(self._as, samples, self._rate, a0)]
        timed.sort(key=lambda x: (x[0], x[1]))
        try:
            for _, _, pk in timed:
                self._oc.mux(pk)
            self._oc.close()
        except OSError as exc:
            raise OutputError(f"cannot write {self.path}: {exc}") from exc

    def abandon(self) -> None:
        with contextlib.suppress(Exception):
            self._oc.close()
        self.path.unlink(missing_ok=True)


def _audio_packets(
    stream: Any, samples: np.ndarray, rate: int, start: int, block: int = 4096
) -> Iterator[tuple[float, av.Packet]]:
    pcm = (np.clip(samples, -1.0, 1.0) * 32767.0).round().astype(np.int16)
    tb = Fraction(1, rate)
    frames: list[av.AudioFrame | None] = []
    for i in range(0, len(pcm), block):
        af = av.AudioFrame.from_ndarray(pcm[i : i + block].reshape(1, -1), format="s16",
                                        layout="mono")
        af.sample_rate = rate
        af.pts = start + i
        af.time_base = tb
        frames.append(af)
    frames.append(None)
    for item in frames:
        for pk in stream.encode(item):
            yield float(pk.pts * (pk.time_base or tb)), pk


@dataclass(frozen=True)
class TakeCheck:
    """What :func:`check_take` found; ``ok`` when ``problems`` is empty."""

    frames: int
    face_share: float
    level_db: float
    clipped: float
    duration: float
    problems: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.problems


def check_take(
    path: str | Path, *, first_length: float | None = None, landmarker: Any = None
) -> TakeCheck:
    """Check a recorded take: a face in ≥ 95 % of frames, a usable audio level, its length.

    Parameters
    ----------
    path : path
    first_length : float, optional
        The first take's length (s); this one must be within ±40 % of it.
    landmarker : FaceLandmarker, optional
        Reused across takes (default: a new one in tracking mode).
    """
    from espace_live.face.landmarker import FaceLandmarker
    from espace_live.media.audio import read_audio
    from espace_live.media.source import open_source

    lm = landmarker or FaceLandmarker(tracking=True, max_faces=1)
    lm.reset()
    frames = faces = 0
    first = last = None
    with open_source(str(path)) as src:
        for item in src:
            if not isinstance(item, Frame):
                continue
            frames += 1
            faces += bool(lm.process(item.image))
            first = item.time if first is None else first
            last = item.time
    if frames == 0:
        raise InputError(f"{path} holds no video frame")
    span = (last or 0.0) - (first or 0.0)
    duration = span + (span / (frames - 1) if frames > 1 else 1 / 30)
    samples = read_audio(path).samples
    rms = float(np.sqrt(np.mean(np.square(samples, dtype=np.float64)))) if samples.size else 0.0
    level = 20.0 * np.log10(max(rms, 1e-10))
    clipped = float(np.mean(np.abs(samples) >= 0.999)) if samples.size else 0.0
    share = faces / frames
    problems = []
    if share < MIN_FACE_SHARE:
        problems.append(f"a face in only {share:.0%} of the frames (needs {MIN_FACE_SHARE:.0%}): "
                        "face the camera, in good light")
    if level < MIN_LEVEL_DB:
        problems.append(f"the sound is almost silent ({level:.0f} dBFS): is the microphone on?")
    if clipped > MAX_CLIPPED:
        problems.append(f"the sound clips ({clipped:.1%} of samples at full scale): "
                        "lower the input gain or sit further away")
    if first_length and abs(duration - first_length) > LENGTH_TOLERANCE * first_length:
        problems.append(f"{duration:.1f} s long where the first take was {first_length:.1f} s "
                        f"(±{LENGTH_TOLERANCE:.0%}): read the whole text once")
    return TakeCheck(frames, share, float(level), clipped, duration, tuple(problems))
