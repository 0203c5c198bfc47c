"""Benchmark ``io``: passthrough speed (decode → RGB → encode) at 640×480 and 1280×720."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from espace_live.bench.registry import Budget, register
from espace_live.bench.timing import median_of, scratch_dir, time_run
from espace_live.media.testclip import write_test_clip

SIZES = ((640, 480), (1280, 720))


def _render(result: dict[str, Any]) -> str:
    lines = [
        f"Input: {result['frames']} frames of the test pattern (H.264 + AAC, 30 fps); "
        f"median of {result['runs']} runs; output H.264 veryfast CRF 18 (file) or discarded "
        "(null).",
        "",
        "| size | file → file fps | file → null fps | decode ms p50 | encode ms p50 |",
        "|---|---|---|---|---|",
    ]
    for row in result["sizes"]:
        lines.append(
            f"| {row['size']} | {row['file_fps']:.1f} | {row['null_fps']:.1f} | "
            f"{row['decode_ms_p50']:.2f} | {row['encode_ms_p50']:.2f} |"
        )
    return "\n".join(lines)


@register("io", summary="passthrough fps, file → file and file → null", render=_render)
def bench_io(budget: Budget) -> dict[str, Any]:
    frames = 90 if budget == "quick" else 300
    runs = 3
    rows = []
    with scratch_dir() as tmp:
        for w, h in SIZES:
            clip = write_test_clip(Path(tmp) / f"in_{w}x{h}.mp4", size=(w, h), frames=frames)
            out = str(Path(tmp) / f"out_{w}x{h}.mp4")
            last: dict[str, Any] = {}

            def to_file(clip: Path = clip, out: str = out, last: dict[str, Any] = last) -> float:
                stats = time_run(clip, out)
                last.update(stats.summary())
                return stats.fps

            def to_null(clip: Path = clip) -> float:
                return time_run(clip, "null").fps

            file_fps = median_of(runs, to_file)
            null_fps = median_of(runs, to_null)
            rows.append(
                {
                    "size": f"{w}x{h}",
                    "file_fps": file_fps["median"],
                    "null_fps": null_fps["median"],
                    "file_fps_range": [file_fps["min"], file_fps["max"]],
                    "null_fps_range": [null_fps["min"], null_fps["max"]],
                    "decode_ms_p50": last["decode_ms_p50"],
                    "encode_ms_p50": last["encode_ms_p50"],
                }
            )
    return {"frames": frames, "runs": runs, "sizes": rows}
