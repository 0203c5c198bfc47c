"""The ``espace-live`` command: argument parsing, subcommands and exit codes (DESIGN §3.1).

Exit status: 0 success; 1 a runtime failure with a one-line message; 2 a usage error. No
traceback unless ``--debug``. Nothing but media goes to stdout when stdout is the sink.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from types import FrameType
from typing import Any, NoReturn

from espace_live import __version__
from espace_live.errors import EspaceError, UsageError

SUBCOMMANDS = ("run", "batch", "train", "synth", "landmarks", "record", "info", "bench",
               "demo")


def _say(message: str) -> None:
    print(f"espace-live: {message}", file=sys.stderr, flush=True)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2) instead of a usage dump."""

    def error(self, message: str) -> NoReturn:
        _say(f"error: {message} (see {self.prog} --help)")
        raise SystemExit(2)


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive: {text!r}")
    return value


def _int_range(lo: int, hi: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be in {lo}..{hi}: {value}")
        return value

    return parse


def _add_run_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "input",
        nargs="?",
        default="-",
        metavar="INPUT",
        help="'-' (stdin, default), a file, camera:N, /dev/videoN, or a URL "
        "(udp://, srt://, rtsp://, http(s)://)",
    )
    p.add_argument(
        "-o",
        "--output",
        default="-",
        metavar="OUTPUT",
        help="'-' (stdout, NUT unless -f; default), a file, udp://…, srt://…, vcam, null",
    )
    _add_restyle_options(p)
    p.add_argument(
        "--drop",
        choices=("never", "oldest"),
        default=None,
        help="when the filter falls behind: never drop (files, pipes) or drop the oldest "
        "frame (cameras, network; default by input kind)",
    )
    p.add_argument(
        "--timeout",
        type=_positive_float,
        metavar="S",
        help="give up (output finalised, exit 1) when a live input delivers nothing for S "
        "seconds (default 5 for cameras, 10 for network streams, none for files and pipes)",
    )
    _add_encoder_options(p)
    p.add_argument(
        "--fps",
        type=_positive_float,
        metavar="N",
        help="a camera's capture rate (never resamples a file or stream)",
    )
    p.add_argument(
        "--passthrough",
        action="store_true",
        help="decode and re-encode with the filter skipped: the speed baseline",
    )
    p.add_argument(
        "--control",
        metavar="[HOST:]PORT",
        help="serve a live control page and JSON API (style, strength, bypass, preview) on "
        "HOST:PORT (host default 127.0.0.1; any other host needs the token printed at "
        "start-up); with a terminal on stdin, keys 1-9, +/-, space and q do the same",
    )
    p.add_argument("--debug", action="store_true", help="show tracebacks")


def _add_restyle_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--model", metavar="DIR", help="model folder (default: the shipped models/default)"
    )
    p.add_argument(
        "--style",
        default="neutral",
        metavar="TARGET",
        help="target style or mix, e.g. neutral or happy:0.7,neutral:0.3",
    )
    p.add_argument(
        "--from",
        dest="source_style",
        default="auto",
        metavar="SOURCE",
        help="the input's style or mix, or auto (default)",
    )
    p.add_argument(
        "--strength",
        type=float,
        default=1.0,
        metavar="X",
        help="how much of the predicted change to apply (default 1)",
    )
    p.add_argument(
        "--texture-strength",
        type=float,
        default=1.0,
        metavar="X",
        help="scale of the texture change relative to --strength, on top of the model's own "
        "learnt gain (default 1)",
    )
    p.add_argument(
        "--lookahead",
        type=_int_range(0, 64),
        default=None,
        metavar="L",
        help="frames of look-ahead (default (bundle-1)//2; 0 is causal)",
    )
    p.add_argument(
        "--absolute",
        action="store_true",
        help="output the model's reconstruction (the paper's eq. 13), for comparison",
    )


def _add_encoder_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "-f",
        "--format",
        dest="format",
        metavar="FORMAT",
        help="output container (nut, mpegts, matroska, mp4, y4m, …)",
    )
    p.add_argument("--codec", metavar="NAME", help="video encoder (default libx264)")
    p.add_argument(
        "--crf", type=_int_range(0, 63), metavar="N", help="encoder quality (default 18)"
    )
    p.add_argument(
        "--preset",
        metavar="NAME",
        help="x264 preset (default veryfast for files, ultrafast for live outputs)",
    )


def _non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must not be negative: {text!r}")
    return value


def _add_batch_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="video files, globs ('lectures/*.mp4') or folders (searched recursively)")
    p.add_argument("-o", "--output", required=True, metavar="OUT_DIR",
                   help="the output folder: OUT_DIR/<input stem>.<ext> and OUT_DIR/batch.json")
    _add_restyle_options(p)
    _add_encoder_options(p)
    p.add_argument("--passthrough", action="store_true",
                   help="decode and re-encode with the filter skipped")
    p.add_argument("--engine", choices=("local", "dask"), default="local",
                   help="local: a process pool on this machine (default); dask: a Dask cluster")
    p.add_argument("--address", metavar="URL",
                   help="the Dask scheduler (tcp://HOST:8786); default: a local cluster")
    p.add_argument("--workers", type=_int_range(1, 1024), metavar="N",
                   help="worker processes (default: the number of cores)")
    p.add_argument("--segment", type=_non_negative_float, default=60.0, metavar="S",
                   help="cut files longer than S seconds at keyframes and restyle the pieces "
                   "in parallel (default 60; 0 never cuts)")
    p.add_argument("--overlap", type=_non_negative_float, default=1.0, metavar="S",
                   help="seconds each piece starts early to warm up, discarded (default 1)")
    p.add_argument("--debug", action="store_true", help="show tracebacks")


def build_parser() -> argparse.ArgumentParser:
    """The whole command-line contract (every subcommand, even those handled elsewhere)."""
    parser = _Parser(
        prog="espace-live",
        description="Change the apparent facial expression of a speaker on video, in real time on "
        "a CPU, keeping what the mouth says. 'run' is the default subcommand: "
        "espace-live --style neutral < in.nut > out.nut",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"espace-live {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="SUBCOMMAND", parser_class=_Parser)

    run = sub.add_parser("run", help="restyle a video (the default subcommand)")
    _add_run_options(run)

    batch = sub.add_parser("batch", help="restyle many files into a folder, here or on a Dask "
                           "cluster")
    _add_batch_options(batch)

    train = sub.add_parser("train", help="train a model folder from takes of one text in styles")
    train.add_argument("--take", action="append", required=True, metavar="STYLE=PATH")
    train.add_argument("-o", "--output", required=True, metavar="MODEL_DIR")
    train.add_argument("--reference", metavar="STYLE")
    train.add_argument("--shape-modes", type=_int_range(1, 400), default=None,
                       help="Ks (default: chosen by cross-validation, at most 64)")
    train.add_argument("--texture-modes", type=_int_range(1, 400), default=None,
                       help="Kg per channel (default: chosen by cross-validation, at most 16)")
    train.add_argument("--content-dim", type=_int_range(1, 400), default=None,
                       help="J (default: chosen by cross-validation)")
    train.add_argument("--style-dim", type=_int_range(1, 64), default=None, metavar="I")
    train.add_argument("--posture", choices=("off", "on", "auto"), default="off",
                       help="carry the head's posture in the model (auto: by validation)")
    train.add_argument("--bundle", type=_int_range(1, 15), default=3)
    train.add_argument("--align", choices=("auto", "audio", "lips"), default="auto",
                       help="match the takes by their audio, by the lips (takes without "
                            "sound), or auto: the audio where every take has it (default)")
    train.add_argument("--styles-from", action="append", default=[], metavar="DONOR",
                       help="with one --take neutral=PATH: carry the styles of these model "
                            "folders or donor banks onto the take (repeatable; 'bank': the "
                            "shipped donor bank)")
    train.add_argument("--debug", action="store_true")

    synth = sub.add_parser("synth", help="render a synthetic talking-face clip with ground truth")
    synth.add_argument("--actor", default=None, metavar="NAME",
                       help="the actor (default astronaut; see docs/synth.md)")
    synth.add_argument("--style", default="neutral")
    group = synth.add_mutually_exclusive_group()
    group.add_argument("--passage", default=None, metavar="NAME")
    group.add_argument("--text", default=None)
    synth.add_argument("--seed", type=int, default=0)
    synth.add_argument("--size", default="640x480", metavar="WxH")
    synth.add_argument("--fps", type=_positive_float, default=30.0)
    synth.add_argument("--scenario", default="talk")
    synth.add_argument("--as", dest="as_styles", action="append", default=[], metavar="STYLE")
    synth.add_argument("-o", "--output", required=True, metavar="OUT")
    synth.add_argument("--debug", action="store_true")

    lm = sub.add_parser("landmarks", help="find faces and their 468 landmarks in an image or video")
    lm.add_argument("path", metavar="IMAGE_OR_VIDEO")
    lm.add_argument("--json", metavar="OUT")
    lm.add_argument("--draw", metavar="OUT.png")
    lm.add_argument("--debug", action="store_true")

    rec = sub.add_parser("record", help="record takes of your own face to train on")
    rec.add_argument("--styles", metavar="S1,S2,…",
                     help="the styles to read, in order; 'neutral' alone: the other styles come "
                          "from the shipped donor bank")
    rgroup = rec.add_mutually_exclusive_group()
    rgroup.add_argument("--passage", metavar="NAME")
    rgroup.add_argument("--text-file", metavar="FILE")
    rec.add_argument("-o", "--output", metavar="TAKES_DIR")
    rec.add_argument("--camera", type=int, default=0, metavar="N")
    rec.add_argument("--mic", type=int, default=None, metavar="N")
    rec.add_argument("--yes", action="store_true", help="accept every take without asking")
    rec.add_argument("--train", metavar="MODEL_DIR", help="train a model from the takes at the end")
    rec.add_argument("--list-devices", action="store_true")
    rec.add_argument("--debug", action="store_true")

    info = sub.add_parser("info", help="print a model folder's styles, dimensions and statistics")
    info.add_argument("model", metavar="MODEL_DIR")
    info.add_argument("--debug", action="store_true")

    bench = sub.add_parser("bench", help="measure speed and quality; regenerate docs/benchmarks.md")
    bench.add_argument("names", nargs="*", metavar="NAME")
    budget = bench.add_mutually_exclusive_group()
    budget.add_argument("--quick", action="store_const", const="quick", dest="budget")
    budget.add_argument("--long", action="store_const", const="long", dest="budget")
    bench.add_argument("--json", metavar="OUT",
                       help="the JSON results, merged with earlier runs' (default: beside "
                            "the report, docs/benchmarks.json)")
    bench.add_argument("--readme", metavar="PATH",
                       help="whose headline table to regenerate from the JSON (default: "
                            "README.md in the report's parent folder's parent; skipped when "
                            "it has no headline markers)")
    bench.add_argument(
        "--report",
        default="docs/benchmarks.md",
        metavar="MD",
        help="the Markdown report to update (default docs/benchmarks.md)",
    )
    bench.add_argument("--list", action="store_true", help="list the benchmarks")
    bench.add_argument("--debug", action="store_true")

    demo = sub.add_parser(
        "demo", help="run the main job on the shipped default, into ./espace-demo/"
    )
    demo.add_argument("-o", "--output", default="espace-demo", metavar="DIR")
    demo.add_argument("--debug", action="store_true")
    # The top-level help shows every subcommand's full synopsis: the whole contract on one page.
    synopsis = "".join(p.format_usage().replace("usage: ", "  ") for p in sub.choices.values())
    parser.epilog = (
        f"synopsis:\n{synopsis}\nespace-live SUBCOMMAND --help explains each subcommand's options."
    )
    return parser


def _normalise(argv: list[str]) -> list[str]:
    # 'run' is the default subcommand: anything that does not start with a subcommand is run's.
    if not argv or argv[0] in ("-h", "--help", "--version"):
        return argv
    if argv[0] in SUBCOMMANDS:
        return argv
    return ["run", *argv]


def _handler(command: str) -> Callable[[argparse.Namespace], int]:
    # Each subcommand lives in espace_live.commands.<name>, imported only when it runs, so that
    # `espace-live --help` and a pipe's start-up load nothing they do not use.
    module = importlib.import_module(f"espace_live.commands.{command}")
    handler: Callable[[argparse.Namespace], int] = module.main
    return handler


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns (and, as a script, exits with) the exit status."""
    args_list = _normalise(list(sys.argv[1:] if argv is None else argv))
    parser = build_parser()
    if not args_list:
        args_list = ["run"]
    args = parser.parse_args(args_list)
    debug = bool(getattr(args, "debug", False))
    previous = _install_signal_handlers()
    try:
        return _handler(args.command)(args)
    except EspaceError as exc:
        if debug:
            raise
        _say(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
        return exc.exit_code
    except BrokenPipeError:
        # The reader of our output went away: nothing to tell it.
        _silence_stdout()
        return 0
    except KeyboardInterrupt:
        _say("interrupted")
        return 130
    except Exception as exc:  # last resort: one line, not a traceback
        if debug:
            raise
        _say(f"internal error: {type(exc).__name__}: {exc} (run with --debug for a traceback)")
        return 1
    finally:
        _restore_signal_handlers(previous)


def _on_terminate(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def _install_signal_handlers() -> dict[int, Any] | None:
    if threading.current_thread() is not threading.main_thread():
        return None
    previous: dict[int, Any] = {signal.SIGTERM: signal.signal(signal.SIGTERM, _on_terminate)}
    # Past a file-size limit (ulimit -f) the kernel kills the writer with SIGXFSZ unless it is
    # ignored; ignored, the write fails with EFBIG and the user gets a one-line error instead.
    if hasattr(signal, "SIGXFSZ"):
        previous[signal.SIGXFSZ] = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    return previous


def _restore_signal_handlers(previous: dict[int, Any] | None) -> None:
    for signum, handler in (previous or {}).items():
        signal.signal(signum, handler)


def _silence_stdout() -> None:
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except OSError:
        pass


__all__ = ["SUBCOMMANDS", "UsageError", "build_parser", "main"]
