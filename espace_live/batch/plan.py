"""What a batch will do: the input files, their output names, identities and segments.

Inputs are paths, globs or folders (searched recursively for video files). Each input becomes
``OUT_DIR/<stem>.<ext>``; a file longer than ``segment`` seconds is cut at its own keyframes
into pieces that workers restyle apart (each starting ``overlap`` seconds early to warm up).
"""

from __future__ import annotations

import glob
import hashlib
import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import av

from espace_live.errors import InputError, UsageError
from espace_live.media.frames import as_fraction
from espace_live.media.sink import EXT_FORMATS, FORMAT_ALIASES, audio_copyable

#: Extensions a folder is searched for (a file named on the command line is tried whatever
#: its extension).
VIDEO_EXTS = frozenset({*EXT_FORMATS, ".mpg", ".mpeg", ".wmv", ".3gp", ".ogv", ".mts"})
#: The extension written for each ``--format``.
FORMAT_EXTS = {"mp4": ".mp4", "mov": ".mov", "matroska": ".mkv", "webm": ".webm",
               "nut": ".nut", "mpegts": ".ts", "yuv4mpegpipe": ".y4m", "avi": ".avi",
               "flv": ".flv"}
#: Containers whose segments can be joined by copying packets (their video keeps the timestamps
#: the encoder gave it, and the audio is copied whole from the input).
JOINABLE_FORMATS = frozenset({"mp4", "mov", "matroska"})
_IDENTITY_BYTES = 1 << 20


@dataclass(frozen=True)
class RestyleOptions:
    """``run``'s restyle and encoder options, as every worker receives them."""

    model: str | None = None
    style: str = "neutral"
    source_style: str = "auto"
    strength: float = 1.0
    texture_strength: float = 1.0
    lookahead: int | None = None
    absolute: bool = False
    passthrough: bool = False
    format: str | None = None
    codec: str | None = None
    crf: int | None = None
    preset: str | None = None

    def record(self, *, segment: float, overlap: float) -> dict[str, Any]:
        """The options as ``batch.json`` keeps them: what decides whether an output is current.

        The model is named by its folder and the sha256 of its manifest (which holds the sha256
        of every graph), so a retrained model redoes the files.
        """
        out = asdict(self)
        out["model_sha256"] = model_digest(self.model)
        out["segment"] = segment
        out["overlap"] = overlap
        return out


def check_options(options: RestyleOptions) -> None:
    """Refuse bad restyle options before any worker starts, from the model's manifest alone
    (loading the model itself is each worker's business).

    Raises
    ------
    UsageError
        An unknown style or a bad mix, a look-ahead out of range, a negative strength.
    ModelError
        No readable manifest in the model folder.
    """
    from espace_live.autostyle import parse_mix
    from espace_live.errors import ModelError
    from espace_live.resources import model_path

    if options.passthrough:
        return
    if options.strength < 0 or options.texture_strength < 0:
        raise UsageError("--strength and --texture-strength must not be negative")
    folder = Path(options.model) if options.model else model_path("default")
    try:
        manifest = json.loads((folder / "manifest.json").read_text())
        styles, bundle = list(manifest["styles"]), int(manifest["bundle"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ModelError(f"{folder} is not a model folder (no readable manifest.json)") from exc
    parse_mix(options.style, styles)
    if options.source_style != "auto":
        parse_mix(options.source_style, styles)
    if options.lookahead is not None and not 0 <= options.lookahead <= bundle - 1:
        raise UsageError(f"--lookahead must be in 0..{bundle - 1}, got {options.lookahead}")


def model_digest(model: str | None) -> str:
    """sha256 of a model folder's manifest (the shipped default when ``model`` is None)."""
    from espace_live.resources import model_path

    folder = Path(model) if model else model_path("default")
    manifest = folder / "manifest.json"
    try:
        return hashlib.sha256(manifest.read_bytes()).hexdigest()
    except OSError as exc:
        raise InputError(f"no model folder at {folder}: {exc.strerror or exc}") from exc


def expand_inputs(specs: Sequence[str], *, exclude: Path | None = None) -> list[Path]:
    """The input files named by paths, globs and folders, in order, each once.

    A path that does not exist is kept (it fails as that file's own error); a glob or folder
    that names nothing adds nothing; nothing at all is a usage error. Files inside ``exclude``
    (the output folder: its outputs are not inputs) are left out.
    """
    found: list[Path] = []
    for spec in specs:
        path = Path(spec)
        if path.is_dir():
            found.extend(sorted(p for p in path.rglob("*")
                                if p.is_file() and p.suffix.lower() in VIDEO_EXTS))
        elif any(c in spec for c in "*?[") and not path.exists():
            found.extend(sorted(Path(p) for p in glob.glob(spec, recursive=True)
                                if Path(p).is_file()))
        else:
            found.append(path)
    seen: set[Path] = set()
    unique = []
    skip = exclude.resolve() if exclude is not None else None
    for p in found:
        key = p.resolve()
        if skip is not None and key.is_relative_to(skip):
            continue
        if key not in seen:
            seen.add(key)
            unique.append(p)
    if not unique:
        raise UsageError(f"no input files in {' '.join(specs)}")
    return unique


def output_format(fmt: str | None, input_path: Path) -> tuple[str, str]:
    """The container format and extension of an output: ``--format``, else the input's."""
    if fmt:
        name = FORMAT_ALIASES.get(fmt, fmt)
        if name not in FORMAT_EXTS:
            raise UsageError(f"batch cannot write format {fmt!r}: use one of "
                             f"{', '.join(sorted(FORMAT_EXTS))}")
        return name, FORMAT_EXTS[name]
    ext = input_path.suffix.lower()
    if ext in EXT_FORMATS:
        return EXT_FORMATS[ext], ext
    return "matroska", ".mkv"


def file_identity(path: Path) -> dict[str, Any]:
    """Size and sha256 of the first MiB: enough to notice a replaced input, cheap on hours."""
    with open(path, "rb") as f:
        head = f.read(_IDENTITY_BYTES)
    return {"size": path.stat().st_size, "sha256_1mib": hashlib.sha256(head).hexdigest()}


@dataclass(frozen=True)
class Probe:
    """What a batch needs to know of an input before it schedules it."""

    duration: float
    frames: int | None
    time_base: Fraction
    start_pts: int
    keyframes: tuple[int, ...]  # keyframe pts in time_base units (only when asked for)
    audio_codec: str | None
    fps: float | None = None

    def frames_between(self, start: int | None, end: int | None) -> int:
        """About how many frames lie in ``[start, end)`` (None: the file's own ends)."""
        t0 = self.start_pts if start is None else start
        t1 = self.start_pts + round(self.duration / self.time_base) if end is None else end
        if self.fps:
            return max(1, round(float((t1 - t0) * self.time_base) * self.fps))
        return self.frames or 1


def probe(path: Path, *, keyframes: bool | None = None, segment: float = 0.0) -> Probe:
    """Open an input and read its video's length, time base and (for long files) keyframes.

    Parameters
    ----------
    path : Path
    keyframes : bool, optional
        Demux the whole video stream for its keyframe times; default: when the file is
        longer than ``segment`` seconds.
    segment : float
        The segment length (0: never cut).

    Raises
    ------
    InputError
        The file is missing, unreadable, or holds no video stream.
    """
    from espace_live.media.source import open_source

    # open_source gives the one-line reasons of `run` (missing, empty, not a video, no frame).
    with open_source(str(path)) as src:
        info = src.video
        audio = src.audio_stream.codec_context.name if src.audio_stream is not None else None
    try:
        container = av.open(str(path), metadata_errors="replace")
    except (av.FFmpegError, OSError) as exc:
        raise InputError(f"cannot read {path} as video: {exc}") from exc
    with container:
        vs = container.streams.video[0]
        tb = as_fraction(vs.time_base) or info.time_base
        start = int(vs.start_time or 0)
        duration = info.duration
        if duration is None and container.duration:
            duration = container.duration / 1_000_000
        want = keyframes if keyframes is not None else bool(segment and (duration or 0) > segment)
        kfs: list[int] = []
        last = start
        if want or duration is None:
            for packet in container.demux(vs):
                if packet.pts is None:
                    continue
                last = max(last, int(packet.pts))
                if packet.is_keyframe:
                    kfs.append(int(packet.pts))
            if duration is None:
                duration = float((last - start) * tb)
    return Probe(float(duration or 0.0), info.frames, tb, start, tuple(sorted(kfs)), audio,
                 info.fps)


@dataclass(frozen=True)
class Segment:
    """One piece of a file: frames with ``start ≤ pts < end`` are kept (``None``: open end);
    decoding and restyling start at ``warm`` (≤ start) so that the tracker and bundle are warm."""

    index: int
    start: int | None
    end: int | None
    warm: int | None


def plan_segments(info: Probe, *, segment: float, overlap: float, fmt: str) -> list[Segment]:
    """Cut a file every ``segment`` seconds, at the nearest keyframe where one lies within a
    quarter segment; one whole segment when the file is short or its output cannot be joined
    by copying."""
    whole = [Segment(0, None, None, None)]
    if not segment or info.duration <= segment or fmt not in JOINABLE_FORMATS:
        return whole
    if info.audio_codec is not None and not audio_copyable(fmt, info.audio_codec):
        return whole
    tb = info.time_base
    seg_ticks = round(segment / tb)
    end = info.start_pts + round(info.duration / tb)
    cuts: list[int] = []
    target = info.start_pts + seg_ticks
    kfs = [k for k in info.keyframes if k > info.start_pts]
    # A last piece shorter than half a segment is folded into the one before it.
    while target < end - seg_ticks // 2:
        near = min(kfs, key=lambda k: abs(k - target)) if kfs else None
        # Far from any keyframe (a file with keyframes minutes apart) the cut is made where it
        # is due: the piece then decodes from the keyframe before it, which costs decoding only.
        cut = near if near is not None and abs(near - target) <= seg_ticks // 4 else target
        if (not cuts or cut > cuts[-1]) and cut < end:
            cuts.append(cut)
        target += seg_ticks
    if not cuts:
        return whole
    warm_ticks = round(overlap / tb)
    bounds: list[int | None] = [None, *cuts, None]
    out = []
    for i in range(len(bounds) - 1):
        start, stop = bounds[i], bounds[i + 1]
        warm = None if start is None else max(info.start_pts, start - warm_ticks)
        out.append(Segment(i, start, stop, warm))
    return out


def dumps(obj: Any) -> str:
    """JSON as ``batch.json`` writes it (stable key order, readable)."""
    return json.dumps(obj, indent=1, sort_keys=True)
