"""Make test media: a moving pattern with a tone, in any container, written by PyAV.

Used by the test suite, the ``io`` benchmark and the set-up check, so that nothing needs media
from outside. Each frame carries its index as a binary code in its top rows, so a reader can tell
exactly which frame it got back after a lossy encode.
"""

from __future__ import annotations

from collections.abc import Sequence
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np

from espace_live.media.sink import EXT_FORMATS

CODE_BITS = 16
_CELL = 8  # pixels per bit cell: wide enough to survive 4:2:0 and CRF 30


def pattern_frame(index: int, width: int, height: int) -> np.ndarray:
    """Return frame ``index`` of the pattern as an (H, W, 3) uint8 RGB array.

    A smooth moving gradient with a bright disc, and the index coded in the top ``_CELL`` rows
    (bit i is cell i from the left; white 1, black 0).
    """
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    phase = index * 0.15
    r = 128 + 100 * np.sin(xx / 37.0 + phase)
    g = 128 + 100 * np.sin(yy / 23.0 - phase * 0.7)
    b = 128 + 100 * np.cos((xx + yy) / 51.0 + phase * 0.3)
    img = np.stack([r, g, b], axis=-1)
    cx = width * (0.5 + 0.3 * np.sin(phase))
    cy = height * (0.5 + 0.3 * np.cos(phase * 0.8))
    disc = (xx - cx) ** 2 + (yy - cy) ** 2 < (min(width, height) * 0.08) ** 2
    img[disc] = 235
    out = np.clip(img, 0, 255).astype(np.uint8)
    bits = min(CODE_BITS, width // _CELL)
    band = min(_CELL, height)
    out[:band, : bits * _CELL] = 0
    for bit in range(bits):
        if (index >> bit) & 1:
            out[:band, bit * _CELL : (bit + 1) * _CELL] = 255
    return out


def read_index(image: np.ndarray) -> int:
    """Read back the frame index coded by :func:`pattern_frame` (robust to lossy coding)."""
    band = image[1 : min(_CELL, image.shape[0]) - 1]
    bits = min(CODE_BITS, image.shape[1] // _CELL)
    value = 0
    for bit in range(bits):
        cell = band[:, bit * _CELL + 2 : (bit + 1) * _CELL - 2]
        if cell.mean() > 128:
            value |= 1 << bit
    return value


def write_test_clip(
    path: str | Path,
    *,
    size: tuple[int, int] = (640, 480),
    fps: int = 30,
    frames: int = 60,
    audio: bool = True,
    audio_codec: str | None = None,
    pts: Sequence[int] | None = None,
    time_base: Fraction | None = None,
    codec: str | None = None,
    format: str | None = None,
    sample_rate: int = 48000,
) -> Path:
    """Write a clip of the moving pattern with a 440 Hz tone.

    Parameters
    ----------
    path : str or Path
        Output path; the container comes from its extension unless ``format`` is given.
    size : (width, height)
    fps : int
        Nominal frame rate; frames are ``1/fps`` apart unless ``pts`` is given.
    frames : int
        Number of video frames.
    audio : bool
        Add a tone track as long as the video.
    audio_codec : str, optional
        Default AAC (FLAC in Matroska is also useful for exact-copy tests).
    pts : sequence of int, optional
        Explicit presentation timestamps in ``time_base`` units (variable frame rate).
    time_base : Fraction, optional
        Default ``1/fps``, or ``1/90000`` when ``pts`` is given.
    codec : str, optional
        Video codec (default libx264, rawvideo for y4m).

    Returns
    -------
    Path
    """
    path = Path(path)
    fmt = format or EXT_FORMATS.get(path.suffix.lower())
    width, height = size
    tb = time_base or (Fraction(1, 90000) if pts is not None else Fraction(1, fps))
    vcodec = codec or ("rawvideo" if fmt == "yuv4mpegpipe" else "libx264")
    with av.open(str(path), "w", format=fmt) as oc:
        vs: Any = oc.add_stream(vcodec, rate=fps)
        vs.width, vs.height = width, height
        vs.pix_fmt = "yuv420p"
        vs.time_base = tb
        vs.codec_context.time_base = tb
        if vcodec == "libx264":
            vs.options = {"preset": "ultrafast", "crf": "16"}
        astream: Any = None
        if audio:
            astream = oc.add_stream(audio_codec or "aac", rate=sample_rate)
            astream.layout = "mono"
        step = round(1 / (fps * tb))
        times = list(pts) if pts is not None else [i * step for i in range(frames)]
        for i, t in enumerate(times[:frames]):
            vf = av.VideoFrame.from_ndarray(pattern_frame(i, width, height), format="rgb24")
            vf.pts = int(t)
            vf.time_base = tb
            for packet in vs.encode(vf):
                oc.mux(packet)
        for packet in vs.encode(None):
            oc.mux(packet)
        if astream is not None:
            last = times[min(frames, len(times)) - 1]
            seconds = float((last - times[0]) * tb) + 1.0 / fps
            _write_tone(astream, oc, seconds, sample_rate)
    return path


def _write_tone(
    astream: Any, oc: Any, seconds: float, sample_rate: int
) -> None:
    chunk = astream.codec_context.frame_size or 1024
    total = round(seconds * sample_rate)
    t = np.arange(total, dtype=np.float64) / sample_rate
    tone = (0.2 * np.sin(2 * np.pi * 440.0 * t)).astype(np.float32)
    fmt = astream.codec_context.format.name
    for start in range(0, total, chunk):
        block = tone[start : start + chunk]
        data: np.ndarray
        if fmt.startswith("s16"):
            data = (block * 32767).astype(np.int16)[None, :]
        elif fmt.startswith("s32"):
            data = (block * 2**31 * 0.999).astype(np.int32)[None, :]
        else:
            data = block[None, :]
        af = av.AudioFrame.from_ndarray(data, format=fmt, layout="mono")
        af.sample_rate = sample_rate
        af.pts = start
        af.time_base = Fraction(1, sample_rate)
        for packet in astream.encode(af):
            oc.mux(packet)
    for packet in astream.encode(None):
        oc.mux(packet)
