"""The benchmark registry and report, and the io benchmark end to end (quick budget)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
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


def test_the_quick_bench_writes_every_section_its_json_plots_and_the_headline(
    tmp_path: Path,
) -> None:
    from espace_live.bench import headline

    docs = tmp_path / "docs"
    readme = tmp_path / "README.md"
    readme.write_text(f"# espace-live\n\n{headline.BEGIN}\n{headline.END}\n")
    assert main(["bench", "--quick", "--report", str(docs / "benchmarks.md")]) == 0
    names = set(registry.discover())
    text = (docs / "benchmarks.md").read_text()
    assert all(f"## `{n}`" in text for n in names) and "espace-live bench --quick" in text
    results = json.loads((docs / "benchmarks.json").read_text())
    assert set(results) == names and all(r["budget"] == "quick" for r in results.values())
    rows = results["io"]["result"]["sizes"]
    assert [r["size"] for r in rows] == ["640x480", "1280x720"]
    assert all(r["file_fps"] > 0 and r["null_fps"] > r["file_fps"] * 0.5 for r in rows)
    pipe = results["pipeline"]["result"]
    assert pipe["sizes"]["640x480"]["file_pass_fps"] > 0 and pipe["startup"]["peak_rss_mib"] > 50
    assert (docs / "bench" / "pipeline_stages.png").stat().st_size > 1000
    floors = pipe["floors"]["640x480"]["ratio"]
    assert set(floors) == {"synthesis", "no_synthesis", "full"}
    assert all(0 < v < 2 for v in floors.values())
    cpu = pipe["floors"]["640x480"]["cpu_ms"]
    assert cpu["full"] > cpu["pass"] > 0  # the filter's work is in the process's CPU
    assert set(pipe["live_floors"]) == {"synthesis", "no_synthesis"}
    assert "synthesis alone" in text and "all but the synthesis" in text
    restyle = results["restyle"]["result"]
    # The mouth-sync ceiling: the truth's own frames through the same landmarker.
    ceiling = restyle["measured"]["truth"]
    assert 0.5 < ceiling["corr"] <= 1 and ceiling["pbm"] == 1.0
    assert "the landmarker's ceiling" in text and "Inner-lip correlation per actor" in text
    real = results["realface"]["result"]
    if real.get("folder") != "absent":  # ../shared/realclips beside the checkout
        happy = real["per_style"]["happy"]
        assert real["alignment"] == "lips" and happy["ratio"] <= 0.35
        luma = happy["inner_lip_luma"]
        # The real smile shows teeth (a brighter mouth than the neutral input's); so must ours.
        assert luma["real"] > luma["input"] + 15 and luma["output"] > luma["input"] + 15
        assert all(r["restyled"] >= 0.95 * r["frames"] for r in real["unseen"].values())
        assert all(r["restyled"] == 0 for r in real["strangers"].values())
        assert (docs / "bench" / "realface_sheet.png").stat().st_size > 1000
    table = readme.read_text()
    assert "file → file at 640×480" in table and "residual ratio" in table


def test_unknown_benchmark_is_a_usage_error() -> None:
    assert main(["bench", "no-such-bench"]) == 2


def _entry(result: dict, date: str = "2026-12-12") -> dict:
    return {"result": result, "date": date, "budget": "full"}


def test_headline_table_comes_from_the_json_and_skips_what_did_not_run(tmp_path: Path) -> None:
    from espace_live.bench import headline

    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{headline.BEGIN}\nold\n{headline.END}\n\nrest\n")
    results = {
        "restyle": _entry({"mean": {"given": 0.5, "auto": 0.6, "constant": 0.9,
                                    "absolute": 1.2}, "auto_accuracy": 0.97,
                           "speed": {"filter_ms_p50": 5.4, "filter_ms_p99": 13.3,
                                     "tracking_ms_p50": 5.3, "tracking_ms_p99": 11.1}}),
        "pipeline": _entry({"sizes": {"1280x720": {"file_restyle_fps": 33.0,
                                                    "file_pass_fps": 44.0,
                                                    "file_ratio": 0.75}}}),
    }
    assert headline.update_readme(readme, results)
    text = readme.read_text()
    assert "old" not in text and text.endswith("rest\n")
    assert "| 0.500 |" in text and "constant offset 0.900" in text and "97 %" in text
    assert "33 fps (0.75×)" in text and "`--passthrough` 44 fps" in text
    assert "| 5.40 / 13.30 ms | while tracking 5.30 / 11.10 ms |" in text
    assert "training time" not in text  # the train benchmark did not run
    assert not headline.update_readme(tmp_path / "missing.md", results)


def test_loop_source_has_continuous_timestamps(tmp_path: Path) -> None:
    from espace_live.bench.bench_long import LoopSource
    from espace_live.media.testclip import write_test_clip

    clip = write_test_clip(tmp_path / "c.mp4", frames=5, size=(64, 48), audio=False)
    frames = list(LoopSource(clip, frames=12))
    assert [f.index for f in frames] == list(range(12))
    times = np.array([float(f.pts * f.time_base) for f in frames])
    assert np.allclose(np.diff(times), 1 / 30, atol=1e-3)


def test_worker_cpu_counts_the_filters_worker_threads_only() -> None:
    import threading
    import time

    from espace_live.bench.timing import worker_cpu_s

    go = threading.Event()
    burnt = [threading.Event(), threading.Event()]

    def burn(done: threading.Event) -> None:
        t0 = time.thread_time()
        while time.thread_time() - t0 < 0.05:
            pass
        done.set()  # its own CPU clock has passed 0.05 s, however loaded the machine is
        go.wait(30)

    mine = threading.Thread(target=burn, args=(burnt[0],), name="espace-recheck-test")
    other = threading.Thread(target=burn, args=(burnt[1],), name="someone-else")
    mine.start()
    other.start()
    try:
        assert all(e.wait(30) for e in burnt)
        got = worker_cpu_s()
        assert mine.ident in got and other.ident not in got
        assert got[mine.ident] >= 0.04
    finally:
        go.set()
        mine.join()
        other.join()
