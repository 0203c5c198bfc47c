"""``espace-live train``: takes of one text in several styles → a model folder."""

from __future__ import annotations

import argparse
import sys
import time

from espace_live.train import TrainOptions, parse_takes, train


def main(args: argparse.Namespace) -> int:
    takes = parse_takes(args.take)
    options = TrainOptions(
        shape_modes=args.shape_modes, texture_modes=args.texture_modes,
        content_dim=args.content_dim, style_dim=args.style_dim, bundle=args.bundle,
        reference=args.reference,
        posture={"off": False, "on": True, "auto": None}[args.posture],
        align=args.align,
    )
    t0 = time.perf_counter()
    result = train(takes, args.output, options=options,
                   progress=lambda m: print(f"espace-live: {m}", file=sys.stderr, flush=True))
    stats = result.get("training", {})
    print(f"espace-live: trained {', '.join(result['styles'])} on {stats.get('bundles')} bundles "
          f"in {time.perf_counter() - t0:.1f} s; wrote {args.output} (report: "
          f"{args.output}/report.html)", file=sys.stderr)
    return 0
