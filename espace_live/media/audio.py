"""Audio tracks as sample arrays: reading a file's audio for alignment, and its timing.

Video frames and audio samples are placed on one clock: :func:`read_audio` reports the time of
its first sample relative to the first video frame (``offset``), so a trainer can map audio
features to video frames exactly even where a container shifts the streams (AAC priming).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import av
import numpy as np

from espace_live.errors import InputError


@dataclass(frozen=True)
class AudioTrack:
    """Decoded audio.

    Attributes
    ----------
    samples : (N,) float32 ndarray
        Mono (channels averaged), in [-1, 1].
    sample_rate : int
    offset : float
        Seconds from the first video frame's presentation time to the first sample (negative
        when the audio starts first); 0 for a file without video.
    """

    samples: np.ndarray
    sample_rate: int
    offset: float

    @property
    def duration(self) -> float:
        return len(self.samples) / self.sample_rate


def read_audio(path: str | Path, *, sample_rate: int | None = None) -> AudioTrack:
    """Decode the first audio stream of a file to mono float32.

    Parameters
    ----------
    path : str or Path
    sample_rate : int, optional
        Resample to this rate (default: the stream's own).

    Raises
    ------
    InputError
        The file is missing, unreadable, or has no audio stream.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"no such file: {path}")
    try:
        container = av.open(str(path))
    except (av.FFmpegError, OSError) as exc:
        raise InputError(f"cannot read {path}: {exc}") from exc
    with container:
        if not container.streams.audio:
            raise InputError(f"{path} has no audio track")
        stream = container.streams.audio[0]
        rate = sample_rate or stream.codec_context.sample_rate or 48000
        resampler = av.AudioResampler(format="flt", layout="mono", rate=rate)
        video_start = _first_video_time(path)
        chunks: list[np.ndarray] = []
        first_time: float | None = None
        for frame in container.decode(stream):
            if first_time is None and frame.pts is not None and frame.time_base is not None:
                first_time = float(frame.pts * frame.time_base)
            for out in resampler.resample(frame):
                chunks.append(out.to_ndarray().reshape(-1))
        for out in resampler.resample(None):
            chunks.append(out.to_ndarray().reshape(-1))
    samples = np.concatenate(chunks).astype(np.float32) if chunks else np.zeros(0, np.float32)
    offset = (first_time or 0.0) - video_start if video_start is not None else 0.0
    return AudioTrack(samples=samples, sample_rate=int(rate), offset=float(offset))


def _first_video_time(path: Path) -> float | None:
    with av.open(str(path)) as c:
        if not c.streams.video:
            return None
        for frame in c.decode(video=0):
            if frame.pts is None or frame.time_base is None:
                return 0.0
            return float(frame.pts * frame.time_base)
    return None
