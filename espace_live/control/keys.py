"""Terminal keys for live control (DESIGN §3.7): ``1``…``9`` styles in manifest order, ``+``/``-``
strength, space bypass, ``q`` finish. Read in their own thread from a terminal that is not the
video input, in cbreak mode (one key at a time, no echo), restored on exit."""

from __future__ import annotations

import os
import select
import sys
import threading
from collections.abc import Callable
from typing import Any

from espace_live.control.state import MAX_STRENGTH, Control, mix_text

#: How much ``+`` and ``-`` change the strength.
STRENGTH_STEP = 0.1
HELP = "keys: 1-9 style, +/- strength, space bypass, q finish"


class KeyControl:
    """Read keys from terminal ``fd`` and apply them to ``control``.

    Parameters
    ----------
    control : Control
    fd : int
        A terminal's file descriptor (default stdin's).
    on_quit : callable
        Called (from the key thread) when ``q`` is pressed.
    say : callable, optional
        Receives a one-line note per change (default: stderr).
    """

    def __init__(self, control: Control, *, fd: int | None = None,
                 on_quit: Callable[[], None] = lambda: None,
                 say: Callable[[str], None] | None = None) -> None:
        self.control = control
        self.fd = sys.stdin.fileno() if fd is None else fd
        self.on_quit = on_quit
        self._say = say or (lambda m: print(f"espace-live: {m}", file=sys.stderr, flush=True))
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._saved: Any = None
        self.quit = False

    def __enter__(self) -> KeyControl:
        import termios
        import tty

        self._saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd)
        self._thread = threading.Thread(target=self._read, name="espace-keys", daemon=True)
        self._thread.start()
        self._say(HELP)
        return self

    def __exit__(self, *exc: object) -> None:
        import termios

        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1)
        if self._saved is not None:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)

    def _read(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.fd], [], [], 0.1)
            if not ready:
                continue
            try:
                data = os.read(self.fd, 64)
            except OSError:
                return
            if not data:
                return
            for ch in data.decode("utf-8", "replace"):
                self.key(ch)

    def key(self, ch: str) -> None:
        """Apply one key (unknown keys are ignored)."""
        c = self.control
        r = c.requested()
        if ch.isdigit() and ch != "0" and int(ch) <= len(c.styles):
            c.update(style=c.styles[int(ch) - 1])
            self._say(f"style {c.styles[int(ch) - 1]}")
        elif ch in "+=-_":
            step = STRENGTH_STEP if ch in "+=" else -STRENGTH_STEP
            x = round(min(MAX_STRENGTH, max(0.0, r.strength + step)), 4)
            c.update(strength=x)
            self._say(f"strength {x:g}")
        elif ch == " ":
            c.update(bypass=not r.bypass)
            style = mix_text(r.target, c.styles)
            self._say("bypass on" if not r.bypass else f"bypass off ({style})")
        elif ch in "qQ":
            self.quit = True
            self._say("finishing")
            self.on_quit()
