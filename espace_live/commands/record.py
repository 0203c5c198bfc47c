"""``espace-live record``: read one text in several styles in front of the camera, then train.

For each style: the text to read, a countdown, the take (until Enter on a terminal; otherwise
for as long as the text takes to read, or until the camera ends), its check (face, sound level,
length), and a retake offered when the check fails. ``--yes`` keeps every take without asking.
"""

from __future__ import annotations

import argparse
import contextlib
import re
import select
import sys
import textwrap
import threading
import time
from pathlib import Path

from espace_live import record as rec
from espace_live.errors import DeviceError, InputError, OutputError, UsageError
from espace_live.media.camera import open_camera

#: Seconds of countdown before a take on a terminal.
COUNTDOWN_S = 3
_HINT = "list devices with: espace-live record --list-devices"


def _say(message: str = "") -> None:
    print(message, file=sys.stderr, flush=True)


def main(args: argparse.Namespace) -> int:
    if args.list_devices:
        return _list_devices()
    styles = _styles(args.styles)
    text = _text(args)
    if not args.output:
        raise UsageError("give the takes folder with -o TAKES_DIR")
    out = Path(args.output)
    _check_devices(args.camera, args.mic)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create {out}: {exc.strerror or exc}") from exc

    from espace_live.face.landmarker import FaceLandmarker

    interactive = sys.stdin.isatty()
    landmarker = FaceLandmarker(tracking=True, max_faces=1)
    first_length: float | None = None
    takes: list[tuple[str, Path]] = []
    for n, style in enumerate(styles, 1):
        while True:
            path = out / f"{style}.mkv"
            _prompt(n, len(styles), style, text, countdown=COUNTDOWN_S if interactive else 0)
            took = _one_take(args, path, text, interactive)
            check = rec.check_take(path, first_length=first_length, landmarker=landmarker)
            _say(f"  {took.frames} frames, {check.duration:.1f} s; face in {check.face_share:.0%} "
                 f"of frames; sound {check.level_db:.0f} dBFS; audio starts "
                 f"{took.audio_offset * 1000:+.0f} ms from the first frame")
            if check.ok or not _retake(check, assume_yes=args.yes):
                break
        if first_length is None:
            first_length = check.duration
        takes.append((style, path))

    alone = len(takes) == 1  # one neutral take: the shipped donor bank carries the styles
    specs = " ".join(f"--take {s}={p}" for s, p in takes) + (" --styles-from bank" if alone
                                                            else "")
    _say(f"\nrecorded {len(takes)} take{'' if alone else 's'} in {out}")
    if not args.train:
        _say(f"train on {'it' if alone else 'them'} with:\n  espace-live train {specs} "
             "-o MODEL_DIR")
        return 0
    from espace_live.train import Take, train, train_from_neutral

    t0 = time.perf_counter()
    if alone:
        from espace_live.resources import model_path

        _say("espace-live: one neutral take: the other styles are carried from the shipped "
             "donor bank (models/donors); record more styles for a model of your own moods")
        result = train_from_neutral(Take(*takes[0]), [model_path("donors")], args.train,
                                    progress=lambda m: _say(f"espace-live: {m}"))
    else:
        result = train([Take(s, p) for s, p in takes], args.train,
                       progress=lambda m: _say(f"espace-live: {m}"))
    _say(f"espace-live: trained {', '.join(result['styles'])} in {time.perf_counter() - t0:.1f} s; "
         f"wrote {args.train} (report: {Path(args.train) / 'report.html'})")
    return 0


def _styles(spec: str | None) -> list[str]:
    if not spec:
        raise UsageError("give the styles to record with --styles S1,S2,… (e.g. neutral,happy)")
    styles = [s.strip() for s in spec.split(",") if s.strip()]
    for s in styles:
        if not re.fullmatch(r"[A-Za-z0-9_-]+", s):
            raise UsageError(f"bad style name {s!r}: use letters, digits, '-' and '_'")
    if len(set(styles)) != len(styles):
        raise UsageError(f"each style may be recorded once: {spec}")
    if len(styles) < 2 and styles != ["neutral"]:
        raise UsageError("record neutral alone (the donor bank carries the other styles) or at "
                         "least two styles: --styles neutral,happy")
    return styles


def _text(args: argparse.Namespace) -> str:
    if args.text_file:
        try:
            text = Path(args.text_file).read_text(encoding="utf-8")
        except OSError as exc:
            raise InputError(f"cannot read {args.text_file}: {exc.strerror or exc}") from exc
        text = " ".join(text.split())
        if not text:
            raise InputError(f"{args.text_file} is empty")
        return text
    if args.passage:
        from espace_live.synth.passages import get_passage

        return get_passage(args.passage)
    raise UsageError("give the text to read with --passage NAME or --text-file FILE")


def _check_devices(camera: int, mic: int | None) -> None:
    """Fail before the first take, naming every missing device."""
    problems = []
    try:
        rec.find_microphone(mic)
    except DeviceError:
        problems.append("no microphone" if mic is None else f"no microphone at --mic {mic}")
    try:
        open_camera(f"camera:{camera}").close()
    except DeviceError:
        problems.append(f"no camera at --camera {camera}")
    if problems:
        raise DeviceError(f"{' and '.join(problems)}; {_HINT}")


def _prompt(n: int, total: int, style: str, text: str, *, countdown: int) -> None:
    _say(f"\ntake {n}/{total}: read this text {style.upper()}:\n")
    _say(textwrap.indent(textwrap.fill(text, 72), "    "))
    _say()
    for i in range(countdown, 0, -1):
        print(f"\r  starting in {i} …", end="", file=sys.stderr, flush=True)
        time.sleep(1.0)
    if countdown:
        print("\r" + " " * 24 + "\r", end="", file=sys.stderr)


def _one_take(
    args: argparse.Namespace, path: Path, text: str, interactive: bool
) -> rec.RecordedTake:
    stop = threading.Event()
    if interactive:
        _discard_typeahead()
        _say("  ● recording: press Enter when you have finished reading")
        seconds = max(60.0, 3 * rec.reading_time(text))
        waiter = threading.Thread(target=_wait_for_enter, args=(stop,), daemon=True)
        waiter.start()
    else:
        seconds = rec.reading_time(text)
        _say(f"  ● recording for up to {seconds:.0f} s")
    camera = open_camera(f"camera:{args.camera}")
    try:
        microphone = rec.open_microphone(args.mic)
        return rec.record_take(camera, microphone, path, seconds=seconds, stop=stop)
    finally:
        stop.set()
        camera.close()


def _wait_for_enter(stop: threading.Event) -> None:
    # Polls so that a take ended by its length limit does not leave a reader behind.
    while not stop.is_set():
        ready, _, _ = select.select([sys.stdin], [], [], 0.1)
        if ready:
            sys.stdin.readline()
            stop.set()


def _retake(check: rec.TakeCheck, *, assume_yes: bool) -> bool:
    """Report the failed check; True to record the take again."""
    for problem in check.problems:
        _say(f"  ✗ {problem}")
    if assume_yes:
        _say("  kept anyway (--yes)")
        return False
    _discard_typeahead()
    print("  record this take again? [Y/n] ", end="", file=sys.stderr, flush=True)
    line = sys.stdin.readline()  # stdout stays free for data; prompts go to stderr
    if not line:
        _say("\n  (no answer: kept)")
        return False
    return line.strip().lower() in ("", "y", "yes")


def _discard_typeahead() -> None:
    # Keys pressed early (during the countdown, after the camera ended) must not stop the
    # next take or answer the next question.
    if sys.stdin.isatty():
        with contextlib.suppress(Exception):
            import termios

            termios.tcflush(sys.stdin, termios.TCIFLUSH)


def _list_devices() -> int:
    cams = rec.list_cameras()
    print("cameras (--camera N):")
    for c in cams:
        print(f"  {c.index:>3}  {c.name}" + (f"  ({c.detail})" if c.detail else ""))
    if not cams:
        print("  none found")
    print("microphones (--mic N):")
    sys.stdout.flush()
    mics = rec.list_microphones()  # without PortAudio: the error, after the cameras
    default = rec.default_microphone()
    for m in mics:
        mark = "  [default]" if m.index == default else ""
        print(f"  {m.index:>3}  {m.name}  ({m.detail}){mark}")
    if not mics:
        print("  none found")
    return 0
