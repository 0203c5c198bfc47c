"""``espace-live train``: takes of one text in several styles, or one neutral take and donors
(``--styles-from``) → a model folder."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from espace_live.errors import InputError, UsageError
from espace_live.resources import model_path
from espace_live.train import TrainOptions, parse_takes, train, train_from_neutral

#: ``--styles-from bank``: the donor bank that ships in ``models/``.
BANK = "bank"


def donor_paths(specs: list[str]) -> list[Path]:
    """``--styles-from`` values as folders (``bank``: the shipped donor bank)."""
    out: list[Path] = []
    for spec in specs:
        path = model_path("donors") if spec == BANK else Path(spec)
        if not path.is_dir():
            raise InputError(f"--styles-from {spec}: no such model folder or donor bank")
        if path.resolve() not in {p.resolve() for p in out}:  # a folder given twice counts once
            out.append(path)
    return out


def main(args: argparse.Namespace) -> int:
    def say(m: str) -> None:
        print(f"espace-live: {m}", file=sys.stderr, flush=True)

    if args.styles_from:
        if len(args.take) != 1:
            raise UsageError("--styles-from goes with one --take neutral=PATH")
        takes = parse_takes(args.take, least=1)
        donors = donor_paths(args.styles_from)
    else:
        takes = parse_takes(args.take)
    options = TrainOptions(
        shape_modes=args.shape_modes, texture_modes=args.texture_modes,
        content_dim=args.content_dim, style_dim=args.style_dim, bundle=args.bundle,
        reference=args.reference,
        posture={"off": False, "on": True, "auto": None}[args.posture],
        align=args.align,
    )
    t0 = time.perf_counter()
    if args.styles_from:
        result = train_from_neutral(takes[0], donors, args.output,
                                    options=options, progress=say)
    else:
        result = train(takes, args.output, options=options, progress=say)
    stats = result.get("training", {})
    print(f"espace-live: trained {', '.join(result['styles'])} on {stats.get('bundles')} bundles "
          f"in {time.perf_counter() - t0:.1f} s; wrote {args.output} (report: "
          f"{args.output}/report.html)", file=sys.stderr)
    return 0
