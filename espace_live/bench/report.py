"""Run benchmarks and regenerate their sections of ``docs/benchmarks.md``.

Each benchmark owns one section, delimited by HTML comments, so re-running one benchmark leaves
the others' figures (and their dates) as they were.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import re
import sys
import time
from pathlib import Path
from typing import Any

from espace_live.bench.registry import Benchmark, Budget, default_render

HEADER = """# Benchmarks

Every figure here was written by `espace-live bench` on the machine named in its section; each
section says the command and the date. Speed figures are medians of several runs, and every
speed ratio is against `--passthrough` measured in the same run. Machines are shared and noisy:
compare figures within a section, not across sections.
"""


def machine() -> str:
    """A one-line description of this machine."""
    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def run_benchmarks(benchmarks: list[Benchmark], budget: Budget) -> dict[str, Any]:
    """Run each benchmark; returns ``{name: {"result", "seconds", "date", ...}}``."""
    results: dict[str, Any] = {}
    for bench in benchmarks:
        print(f"espace-live: bench {bench.name} ({budget}) …", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        result = bench.fn(budget)
        results[bench.name] = {
            "summary": bench.summary,
            "budget": budget,
            "date": _dt.date.today().isoformat(),
            "machine": machine(),
            "seconds": round(time.perf_counter() - t0, 1),
            "result": result,
        }
    return results


def section(bench: Benchmark, entry: dict[str, Any], command: str) -> str:
    """The Markdown section of one benchmark's result."""
    body = (bench.render or default_render)(entry["result"])
    return (
        f"<!-- bench:{bench.name} begin -->\n"
        f"## `{bench.name}` — {bench.summary}\n\n"
        f"Command: `{command}` · {entry['date']} · budget `{entry['budget']}` · "
        f"{entry['machine']} · took {entry['seconds']} s\n\n"
        f"{body.strip()}\n"
        f"<!-- bench:{bench.name} end -->\n"
    )


def update_report(path: Path, sections: dict[str, str]) -> None:
    """Replace (or append) the named sections in the Markdown report at ``path``."""
    text = path.read_text() if path.exists() else HEADER
    for name, body in sections.items():
        pattern = re.compile(
            rf"<!-- bench:{re.escape(name)} begin -->.*?<!-- bench:{re.escape(name)} end -->\n?",
            re.S,
        )
        if pattern.search(text):
            text = pattern.sub(body.replace("\\", "\\\\"), text)
        else:
            text = text.rstrip("\n") + "\n\n" + body
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def write_plots(bench: Benchmark, entry: dict[str, Any], report_path: Path) -> list[Path]:
    """Write a benchmark's plots into ``bench/`` beside the report; returns their paths."""
    if bench.plots is None:
        return []
    folder = report_path.parent / "bench"
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, png in bench.plots(entry["result"]).items():
        (folder / name).write_bytes(png)
        written.append(folder / name)
    return written


def read_json(path: Path) -> dict[str, Any]:
    """The results stored at ``path`` (empty when missing or unreadable)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def write_json(path: Path, results: dict[str, Any]) -> dict[str, Any]:
    """Merge ``results`` into the JSON file at ``path`` (other benchmarks kept); returns all."""
    merged = {**read_json(path), **results}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(merged, indent=2, sort_keys=True, default=float) + "\n")
    return merged
