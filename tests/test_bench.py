"""The benchmark registry and report, and the io benchmark end to end (quick budget)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from espace_live.bench import registry, report
from espace_live.cli import main


def test_register_and_render() -> None:
    @registry.register("test-dummy", summary="a test")
    def dummy(budget: registry.Budget) -> dict[str, object]:
        return {"budget": budget, "fps": 12.5, "nested": {"x": 1}}

    try:
        bench = registry._REGISTRY["test-dummy"]
        text = registry.default_render(bench.fn("quick"))
        assert "| fps | 12.5 |" in text and "| nested.x | 1 |" in text
        with pytest.raises(ValueError, match="twice"):
            registry.register("test-dummy", summary="again")(lambda b: {})
    finally:
        registry._REGISTRY.pop("test-dummy", None)


def test_report_sections_are_replaced_not_duplicated(tmp_path: Path) -> None:
    md = tmp_path / "b.md"
    report.update_report(md, {"a": "<!-- bench:a begin -->\nA1\n<!-- bench:a end -->\n"})
    report.update_report(md, {"b": "<!-- bench:b begin -->\nB1\n<!-- bench:b end -->\n"})
    report.update_report(md, {"a": "<!-- bench:a begin -->\nA2\n<!-- bench:a end -->\n"})
    text = md.read_text()
    assert "A2" in text and "A1" not in text and "B1" in text and text.count("bench:a begin") == 1


def test_bench_io_writes_its_figures(tmp_path: Path) -> None:
    md, js = tmp_path / "benchmarks.md", tmp_path / "bench.json"
    assert main(["bench", "io", "--quick", "--report", str(md), "--json", str(js)]) == 0
    text = md.read_text()
    assert "## `io`" in text and "1280x720" in text and "espace-live bench io --quick" in text
    rows = json.loads(js.read_text())["io"]["result"]["sizes"]
    assert [r["size"] for r in rows] == ["640x480", "1280x720"]
    assert all(r["file_fps"] > 0 and r["null_fps"] > r["file_fps"] * 0.5 for r in rows)


def test_unknown_benchmark_is_a_usage_error() -> None:
    assert main(["bench", "no-such-bench"]) == 2
