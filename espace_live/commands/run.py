"""``espace-live run``: a source through the restyler (or ``--passthrough``) into a sink."""

from __future__ import annotations

import argparse
import sys

from espace_live import pipeline
from espace_live.commands.progress import Progress
from espace_live.errors import UsageError
from espace_live.media.sink import open_sink, sink_kind
from espace_live.media.source import open_source, source_kind

#: Seconds without a frame after which a live input counts as stopped.
STALL_TIMEOUT = {"camera": 5.0, "network": 10.0}


def _notice(message: str) -> None:
    print(f"espace-live: {message}", file=sys.stderr, flush=True)


def main(args: argparse.Namespace) -> int:
    if not 0.0 <= args.strength <= 4.0:
        raise UsageError(f"--strength must be in 0..4, got {args.strength}")
    in_kind = source_kind(args.input)
    sink_kind(args.output)  # a bad sink is a usage error before the source is touched
    if args.input == "-" and (sys.stdin is None or sys.stdin.isatty()):
        raise UsageError("no input: give a file, or pipe video into stdin (see espace-live --help)")
    if args.output == "-" and (sys.stdout is None or sys.stdout.isatty()):
        raise UsageError("refusing to write video to a terminal: give -o FILE, or pipe stdout")
    stage = None
    if not args.passthrough:
        from espace_live.restyle import Restyler

        stage = Restyler(args.model, style=args.style, source_style=args.source_style,
                         strength=args.strength, lookahead=args.lookahead,
                         texture_strength=args.texture_strength,
                         absolute=args.absolute, warn=_notice)
        stage.prepare()  # before the input opens: a camera's first frames must not wait
    live = in_kind in ("camera", "network")
    drop: pipeline.DropPolicy = args.drop or ("oldest" if live else "never")
    timeout = args.timeout or STALL_TIMEOUT.get(in_kind)
    with open_source(args.input, fps=args.fps) as src:
        sink = open_sink(
            args.output,
            format=args.format,
            codec=args.codec,
            crf=args.crf,
            preset=args.preset,
            audio_stream=src.audio_stream,
            fps=src.video.fps or args.fps,
            notice=_notice,
            rotation=src.video.rotation,
        )
        progress = Progress(total=src.video.frames, live=live)
        try:
            stats = pipeline.run(src, sink, stage=stage, drop=drop, on_progress=progress,
                                 stall_timeout=timeout)
        finally:
            progress.finish()
    if stats.dropped:
        _notice(
            f"dropped {stats.dropped} of {stats.frames_in + stats.dropped} frames "
            "(the filter fell behind the live source)"
        )
    if stats.interrupted:
        _notice(f"interrupted: {stats.frames_out} frames written and the output finalised")
        return 130
    return 0
