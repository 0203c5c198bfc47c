"""``espace-live bench``: run registered benchmarks, write JSON, regenerate the report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from espace_live.bench import headline, report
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
    report_path = Path(args.report)
    json_path = Path(args.json) if args.json else report_path.with_suffix(".json")
    results = report.run_benchmarks(chosen, budget)
    command = " ".join(["espace-live bench", *(args.names or []),
                        *([f"--{budget}"] if budget != "full" else [])])
    sections = {b.name: report.section(b, results[b.name], command) for b in chosen}
    report.update_report(report_path, sections)
    for b in chosen:
        report.write_plots(b, results[b.name], report_path)
    merged = report.write_json(json_path, results)
    readme = Path(args.readme) if args.readme else report_path.parent.parent / "README.md"
    wrote_readme = headline.update_readme(readme, merged)
    for b in chosen:
        print(sections[b.name], file=sys.stderr)
    print(f"espace-live: wrote {report_path} and {json_path}"
          + (f"; headline table in {readme}" if wrote_readme else ""), file=sys.stderr)
    return 0
