"""The benchmark registry (DESIGN §3.6).

A benchmark is a named function ``fn(budget) -> dict`` where ``budget`` is ``"quick"``, ``"full"``
or ``"long"``. It returns a JSON-serialisable dict of figures; the registry turns it into a section
of ``docs/benchmarks.md`` with the benchmark's own ``render`` function, or a default table.

Benchmarks register themselves with :func:`register` in a module ``espace_live/bench/bench_*.py``;
:func:`discover` imports every such module, so adding a benchmark never edits a shared file.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

Budget = Literal["quick", "full", "long"]
BUDGETS: tuple[Budget, ...] = ("quick", "full", "long")


@dataclass(frozen=True)
class Benchmark:
    """A registered benchmark."""

    name: str
    fn: Callable[[Budget], dict[str, Any]]
    summary: str
    render: Callable[[dict[str, Any]], str] | None = None
    plots: Callable[[dict[str, Any]], dict[str, bytes]] | None = None


_REGISTRY: dict[str, Benchmark] = {}


def register(
    name: str,
    *,
    summary: str,
    render: Callable[[dict[str, Any]], str] | None = None,
    plots: Callable[[dict[str, Any]], dict[str, bytes]] | None = None,
) -> Callable[[Callable[[Budget], dict[str, Any]]], Callable[[Budget], dict[str, Any]]]:
    """Register ``fn(budget) -> dict`` under ``name``.

    Parameters
    ----------
    name : str
        The name given on the command line (``espace-live bench NAME``).
    summary : str
        One line saying what is measured; printed by ``bench --list`` and in the report.
    render : callable, optional
        ``render(result) -> str`` giving the Markdown body of the benchmark's report section.
        The default is a two-column table of the result's scalar figures.
    plots : callable, optional
        ``plots(result) -> {file name: PNG bytes}``; the report writes them into a ``bench/``
        folder beside itself, where ``render``'s Markdown may link them (``bench/NAME.png``).
    """

    def deco(fn: Callable[[Budget], dict[str, Any]]) -> Callable[[Budget], dict[str, Any]]:
        if name in _REGISTRY and _REGISTRY[name].fn is not fn:
            raise ValueError(f"benchmark {name!r} is registered twice")
        _REGISTRY[name] = Benchmark(name, fn, summary, render, plots)
        return fn

    return deco


def discover() -> dict[str, Benchmark]:
    """Import every ``espace_live.bench.bench_*`` module and return the registry by name."""
    from espace_live import bench as pkg

    for info in pkgutil.iter_modules(pkg.__path__):
        if info.name.startswith("bench_"):
            importlib.import_module(f"{pkg.__name__}.{info.name}")
    return dict(sorted(_REGISTRY.items()))


def default_render(result: dict[str, Any]) -> str:
    """Render a result's scalar figures as a Markdown table (nested dicts flattened with dots)."""
    rows: list[tuple[str, Any]] = []

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, dict):
            for k, v in value.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        elif isinstance(value, int | float | str | bool) or value is None:
            rows.append((prefix, value))

    walk("", result)
    lines = ["| figure | value |", "|---|---|"]
    for key, value in rows:
        text = f"{value:.4g}" if isinstance(value, float) else str(value)
        lines.append(f"| {key} | {text} |")
    return "\n".join(lines)
