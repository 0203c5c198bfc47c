"""``espace-live bench``: run registered benchmarks, write JSON, regenerate the report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from espace_live.bench import report
from espace_live.bench.registry import Budget, discover
from espace_live.errors import UsageError


def main(args: argparse.Namespace) -> int:
    registry = discover()
    if args.list:
        for name, bench in registry.items():
            print(f"{name:12s} {bench.summary}")
        return 0
    unknown = [n for n in args.names if n not in registry]
    if unknown:
        raise UsageError(f"unknown benchmark {unknown[0]!r}; known: {', '.join(registry)}")
    chosen = [registry[n] for n in (args.names or registry)]
    budget: Budget = args.budget or "full"
    results = report.run_benchmarks(chosen, budget)
    command = "espace-live bench " + " ".join(
        [*(args.names or []), *([f"--{budget}"] if budget != "full" else [])]
    )
    sections = {b.name: report.section(b, results[b.name], command.strip()) for b in chosen}
    report.update_report(Path(args.report), sections)
    if args.json:
        report.write_json(Path(args.json), results)
    for b in chosen:
        print(report.section(b, results[b.name], command.strip()), file=sys.stderr)
    print(
        f"espace-live: wrote {args.report}" + (f" and {args.json}" if args.json else ""),
        file=sys.stderr,
    )
    return 0
