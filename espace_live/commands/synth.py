"""``espace-live synth``: render a synthetic talking-face clip with its ground truth.

Writes ``OUT`` (video with the speech as AAC) and ``OUT`` with the extension ``.npz`` (the
sidecar of DESIGN §3.3), and for each ``--as STYLE`` the same take rendered in that style as
``OUT-stem.as_STYLE.ext`` + ``.npz``. Needs the ``synth`` extra (espeak-ng, scikit-image).
"""

from __future__ import annotations

import argparse
import re
import sys

from espace_live.errors import MissingDependencyError, UsageError


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` → ``(640, 480)``; UsageError unless both are even and ≥ 32."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", text)
    if not m:
        raise UsageError(f"--size wants WxH, e.g. 640x480, got {text!r}")
    w, h = int(m.group(1)), int(m.group(2))
    if w < 32 or h < 32 or w % 2 or h % 2:
        raise UsageError(f"--size must be even and at least 32x32, got {text!r}")
    return w, h


def main(args: argparse.Namespace) -> int:
    size = parse_size(args.size)
    try:
        from espace_live.synth.actors import get_actor
        from espace_live.synth.clip import render_clip
        from espace_live.synth.scenarios import SCENARIOS
        from espace_live.synth.styles import face_style
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise MissingDependencyError(
            f"'espace-live synth' needs the synth extra (pip install 'espace-live[synth]'): {exc}"
        ) from None
    if args.scenario not in SCENARIOS:
        raise UsageError(f"unknown scenario {args.scenario!r}; known: {', '.join(SCENARIOS)}")
    get_actor(args.actor)
    face_style(args.style)
    for s in args.as_styles:
        face_style(s)
    if args.output == "-":
        raise UsageError("synth writes a file and its sidecar: give -o FILE, not -")
    written = render_clip(
        args.output,
        style=args.style,
        passage=args.passage,
        text=args.text,
        seed=args.seed,
        size=size,
        fps=args.fps,
        scenario=args.scenario,
        as_styles=tuple(args.as_styles),
        actor=args.actor,
    )
    for path in written:
        print(f"espace-live: wrote {path} and {path.with_suffix('.npz')}", file=sys.stderr)
    return 0
