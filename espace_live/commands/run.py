"""``espace-live run``: a source through the restyler (or ``--passthrough``) into a sink."""

from __future__ import annotations

import argparse
import contextlib
import sys
import threading
from typing import Any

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
    address = getattr(args, "control", None)
    if address is not None and args.passthrough:
        raise UsageError("--control needs the restyler: it cannot go with --passthrough")
    if address is not None:
        from espace_live.control.api import parse_address

        parse_address(address)  # a bad address is a usage error before the model loads
    stage: Any = None
    if not args.passthrough:
        from espace_live import aot
        from espace_live.face import sessions

        sessions.warm()  # the face models' sessions, beside the imports and the model's loading
        from espace_live.restyle import Restyler

        # Without the kernels compiled ahead of time, this command has them built for the
        # next one as it exits (docs/method.md, "Start-up").
        aot.schedule()

        stage = Restyler(args.model, style=args.style, source_style=args.source_style,
                         strength=args.strength, lookahead=args.lookahead,
                         texture_strength=args.texture_strength,
                         absolute=args.absolute, warn=_notice,
                         inplace=True)  # the decoded frames are this command's own
    live = in_kind in ("camera", "network")
    drop: pipeline.DropPolicy = args.drop or ("oldest" if live else "never")
    timeout = args.timeout or STALL_TIMEOUT.get(in_kind)
    stop = threading.Event()
    with contextlib.ExitStack() as live_control:
        keys = None
        if address is not None:
            # Listen before the tracker's second of set-up: a busy port fails at once.
            stage.control.attach()  # keep tracking while the output is the input
            stage, keys = _start_control(live_control, stage, address, args.input, stop)
        if stage is not None:
            stage.prepare()  # before the input opens: a camera's first frames must not wait
        status = _run(args, stage, drop, timeout, live, stop, keys)
    return status


def _start_control(stack: contextlib.ExitStack, restyler: Any, address: str, input_spec: str,
                   stop: threading.Event) -> tuple[Any, Any]:
    """The control server (and the terminal keys) of ``--control``, closed by ``stack``."""
    from espace_live.control.api import parse_address
    from espace_live.control.keys import KeyControl
    from espace_live.control.server import ControlServer
    from espace_live.control.stage import LiveStage

    host, port = parse_address(address)
    stage = LiveStage(restyler)
    server = stack.enter_context(ControlServer(
        restyler.control, stage.slot, host=host, port=port, figures=stage.figures,
        source_style=lambda: restyler.stats.source_style))
    _notice(f"control page at {server.url}")
    keys = None
    if input_spec != "-" and sys.stdin is not None and sys.stdin.isatty():
        keys = stack.enter_context(KeyControl(restyler.control, on_quit=stop.set))
    return stage, keys


def _run(args: argparse.Namespace, stage: Any, drop: pipeline.DropPolicy, timeout: float | None,
         live: bool, stop: threading.Event, keys: Any = None) -> int:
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

        def on_progress(stats: pipeline.PipelineStats) -> None:
            progress(stats)
            if hasattr(stage, "dropped"):
                stage.dropped = stats.dropped

        try:
            stats = pipeline.run(src, sink, stage=stage, drop=drop, on_progress=on_progress,
                                 stall_timeout=timeout, stop=stop)
        finally:
            progress.finish()
    if stats.dropped:
        _notice(
            f"dropped {stats.dropped} of {stats.frames_in + stats.dropped} frames "
            "(the filter fell behind the live source)"
        )
    if stats.interrupted and keys is not None and keys.quit:
        _notice(f"finished (q): {stats.frames_out} frames written and the output finalised")
        return 0
    if stats.interrupted:
        _notice(f"interrupted: {stats.frames_out} frames written and the output finalised")
        return 130
    return 0
