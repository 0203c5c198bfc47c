"""Join a file's restyled segments into one output, frame-exactly, with its audio carried once.

Each segment holds the encoded frames of its own time range (``start ≤ pts < end``) with the
input's timestamps, so joining is copying packets: the video packets of every segment in order,
and the input's audio packets (copied whole from the input, exactly as ``run`` copies them),
interleaved by decode time. Nothing is decoded or re-encoded.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator, Sequence
from fractions import Fraction
from pathlib import Path
from typing import Any

import av

from espace_live.errors import OutputError
from espace_live.media.frames import as_fraction


def _packets(container: Any, stream: Any, order: int,
             shift: Fraction | None = None) -> Iterator[tuple[float, int, Any]]:
    """The stream's packets keyed by decode time; ``shift`` (seconds, video parts) moves them so
    that the part's first frame shows at the time its task reported."""
    ticks: int | None = None
    leading: list[Any] = []  # packets before the first known decode time (Matroska keeps none)
    for packet in container.demux(stream):
        if packet.size == 0 or packet.pts is None:
            continue
        if shift is not None:
            if ticks is None:
                tb = as_fraction(packet.time_base) or Fraction(1, 90000)
                ticks = round(shift / tb - Fraction(packet.pts))
            packet.pts += ticks
            if packet.dts is None:
                leading.append(packet)
                continue
            packet.dts += ticks
            # Give the leading packets decode times just before this one's, in order.
            for i, early in enumerate(leading):
                early.dts = packet.dts - (len(leading) - i)
                yield _keyed(early, order)
            leading.clear()
        yield _keyed(packet, order)
    for early in leading:
        early.dts = early.pts
        yield _keyed(early, order)


def _keyed(packet: Any, order: int) -> tuple[float, int, Any]:
    t = packet.dts if packet.dts is not None else packet.pts
    return float(t * packet.time_base), order, packet


def join_segments(parts: Sequence[tuple[Path, Fraction]], input_path: Path, output: Path, *,
                  fmt: str) -> int:
    """Write ``output`` from the segment files ``parts`` and the audio of ``input_path``.

    Parameters
    ----------
    parts : sequence of (Path, Fraction)
        The segments in time order, each a container of ``fmt`` with one video stream, and the
        presentation time (seconds, the input's clock) of its first frame. Containers shift a
        file's timestamps by their own rules (an MP4 edit list, an MPEG-TS mux delay), so each
        part is put back where its first frame belongs.
    input_path : Path
        The original input; its first audio stream is copied into the output.
    output : Path
        The file to write (the caller renames it into place).
    fmt : str
        The container format.

    Returns
    -------
    int
        Video frames written.

    Raises
    ------
    OutputError
        A segment is missing or unreadable, the segments' timestamps overlap, or the output
        cannot be written.
    """
    opened: list[Any] = []
    try:
        for part, _ in parts:
            # The edit list's start is rounded to the movie's millisecond clock: the samples'
            # own times are exact, and the shift below puts them in place.
            options = {"ignore_editlist": "1"} if fmt in ("mp4", "mov") else {}
            opened.append(av.open(str(part), options=options))
        source = av.open(str(input_path), metadata_errors="replace")
        opened.append(source)
        out = av.open(str(output), "w", format=fmt)
    except (av.FFmpegError, OSError) as exc:
        for c in opened:
            c.close()
        raise OutputError(f"cannot join the segments of {input_path.name}: {exc}") from exc
    frames = 0
    try:
        template = opened[0].streams.video[0]
        v_out = out.add_stream_from_template(template)
        v_out.time_base = template.time_base
        a_in = source.streams.audio[0] if source.streams.audio else None
        a_out = out.add_stream_from_template(a_in) if a_in is not None else None
        video = _chain(opened[: len(parts)], [first for _, first in parts])
        streams: list[Iterator[tuple[float, int, Any]]] = [video]
        if a_in is not None:
            streams.append(_packets(source, a_in, 1))
        last_dts: Fraction | None = None
        for _, order, packet in heapq.merge(*streams, key=lambda item: (item[0], item[1])):
            if order == 0:
                dts = None if packet.dts is None else packet.dts * as_fraction(packet.time_base)
                if dts is not None and last_dts is not None and dts <= last_dts:
                    raise OutputError(f"cannot join the segments of {input_path.name}: "
                                      f"decode times overlap at {float(dts):.3f} s")
                last_dts = dts
                packet.stream = v_out
                frames += 1
            else:
                packet.stream = a_out
            out.mux(packet)
    except av.FFmpegError as exc:
        raise OutputError(f"cannot write {output}: {exc}") from exc
    finally:
        try:
            out.close()
        except av.FFmpegError as exc:
            raise OutputError(f"cannot write {output}: {exc}") from exc
        for c in opened:
            c.close()
    return frames


def _chain(containers: Sequence[Any],
           firsts: Sequence[Fraction]) -> Iterator[tuple[float, int, Any]]:
    for c, first in zip(containers, firsts, strict=True):
        yield from _packets(c, c.streams.video[0], 0, shift=first)
