"""Terminal keys (espace_live.control.keys) read from a real pseudo-terminal."""

from __future__ import annotations

import os
import pty
import termios
import time

import numpy as np

from espace_live.control.keys import KeyControl
from espace_live.control.state import Control

STYLES = ("neutral", "happy", "angry", "sad")


def _wait(cond: object, timeout: float = 5.0) -> bool:
    deadline = time.perf_counter() + timeout
    while time.perf_counter() < deadline:
        if cond():  # type: ignore[operator]
            return True
        time.sleep(0.01)
    return False


def test_keys_change_style_strength_bypass_and_finish() -> None:
    c = Control(STYLES, target=np.eye(4)[0], source=None, strength=1.0)
    master, slave = pty.openpty()
    notes: list[str] = []
    quit_calls: list[int] = []
    before = termios.tcgetattr(slave)
    try:
        with KeyControl(c, fd=slave, on_quit=lambda: quit_calls.append(1),
                        say=notes.append) as keys:
            assert not termios.tcgetattr(slave)[3] & termios.ICANON  # one key at a time
            os.write(master, b"3")
            assert _wait(lambda: c.requested().target.argmax() == 2)
            os.write(master, b"++-")
            assert _wait(lambda: abs(c.requested().strength - 1.1) < 1e-9)
            os.write(master, b" ")
            assert _wait(lambda: c.requested().bypass)
            os.write(master, b"9x0")  # no 9th style, unknown keys: ignored
            os.write(master, b"q")
            assert _wait(lambda: quit_calls == [1])
            assert keys.quit
            assert c.requested().target.argmax() == 2 and c.requested().bypass
        assert termios.tcgetattr(slave) == before  # the terminal is given back as it was
        assert notes[0].startswith("keys:") and "style angry" in notes and "bypass on" in notes
    finally:
        os.close(master)
        os.close(slave)
