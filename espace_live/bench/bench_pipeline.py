"""Benchmark ``pipeline``: the whole filter end to end, against ``--passthrough`` in the same run.

- fps at 640×480, 1280×720 and 1920×1080 (``quick``: 640×480 only), file → file and file →
  null, restyling and ``--passthrough``, interleaved run by run so both see the same load;
- time per stage (decode, track, restyle, synthesis, composite, encode), p50 and p99, pooled
  over the restyling file → file runs;
- latency from a frame's arrival to its output, with look-ahead 0 and 1, from a source paced
  at 1× real time into the encoder a pipe or virtual camera gets (ultrafast, zerolatency);
- start-up, as whole ``espace-live run`` commands in fresh processes: what restyling adds over
  ``--passthrough`` on a one-second clip with warm caches, the very first run (empty numba and
  prepared-table caches, as after ``pip install``), launch to the first frame out with a source
  that delivers in real time from launch, and a four-second 1280×720 clip file → file as whole
  commands;
- the filter's time per frame for the same face in a 640×480 and a 1920×1080 frame, and its
  CPU share of one core (its stream thread and its worker threads) with a 30 fps live source
  at 1280×720;
- the floors (``espace_live.bench.floors``): the same file → file runs and the live CPU with
  the synthesis alone and with all of the filter but the synthesis.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from espace_live.bench.floors import file_floors, floor_stages, render_floors
from espace_live.bench.registry import Budget, register
from espace_live.bench.timing import (
    TimedStage,
    close_stage,
    scratch_dir,
    time_run,
    worker_cpu_s,
)

SIZES: dict[str, tuple[tuple[int, int], ...]] = {
    "quick": ((640, 480),),
    "full": ((640, 480), (1280, 720), (1920, 1080)),
    "long": ((640, 480), (1280, 720), (1920, 1080)),
}
#: A sentence of about five seconds: long enough for steady state, short to render at 1080p.
TEXT = ("The quick brown fox jumps over the lazy dog, and then it runs back home "
        "before the rain begins.")
QUICK_TEXT = "The quick brown fox jumps over the lazy dog."
#: About one second: start-up, not frames, is what a whole command of it measures.
SHORT_TEXT = "Hello there."
#: About four seconds, the acceptance's short 1280×720 clip.
FOUR_SECONDS_TEXT = "The quick brown fox jumps over the lazy dog, and back again."
STAGES = ("decode", "track", "restyle", "synthesis", "composite", "encode")


def _pct(values: Any, q: float) -> float:
    return float(np.percentile(values, q) * 1000) if values else float("nan")


def make_clip(path: Path, *, size: tuple[int, int], quick: bool = False,
              text: str | None = None) -> Path:
    """A synthetic-actor clip (happy, with speech) of one sentence at ``size``."""
    from espace_live.synth.clip import render_clip

    render_clip(path, style="happy", text=text or (QUICK_TEXT if quick else TEXT), seed=11,
                size=size)
    return path


def _restyler(*, lookahead: int | None = None) -> Any:
    from espace_live.restyle import Restyler

    # In place, as `espace-live run` does with the frames it decodes.
    return Restyler(None, style="neutral", source_style="happy", lookahead=lookahead,
                    warn=lambda _m: None, inplace=True)


def throughput(clip: Path, tmp: Path, *, runs: int) -> dict[str, Any]:
    """fps of restyle and passthrough, file → file and → null; stage times of the file runs."""
    fps: dict[str, list[float]] = {k: [] for k in
                                   ("file_restyle", "file_pass", "null_restyle", "null_pass")}
    stage_s: dict[str, list[float]] = {s: [] for s in STAGES}
    for _ in range(runs):
        r = _restyler()
        stats = time_run(clip, str(tmp / "out.mp4"), stage=r)
        fps["file_restyle"].append(stats.fps)
        stage_s["decode"] += stats.decode_s
        stage_s["encode"] += stats.encode_s
        for name in ("track", "restyle", "synthesis", "composite"):
            stage_s[name] += getattr(r.stats, f"{name}_s", [])
        fps["file_pass"].append(time_run(clip, str(tmp / "pass.mp4")).fps)
        fps["null_restyle"].append(time_run(clip, "null", stage=_restyler()).fps)
        fps["null_pass"].append(time_run(clip, "null").fps)
    med = {k: float(np.median(v)) for k, v in fps.items()}
    return {
        **{f"{k}_fps": v for k, v in med.items()},
        "file_ratio": med["file_restyle"] / med["file_pass"],
        "null_ratio": med["null_restyle"] / med["null_pass"],
        "stages_ms": {s: {"p50": _pct(v, 50), "p99": _pct(v, 99)} for s, v in stage_s.items()},
        "runs": runs,
    }


def latency(clip: Path, tmp: Path, *, lookahead: int | None) -> dict[str, float]:
    """Arrival → written, ms, through a 1× paced source into a live encoder; ``lookahead``
    None: ``--passthrough``, the baseline of the same run."""
    from espace_live import pipeline
    from espace_live.media.camera import PacedSource
    from espace_live.media.sink import AvSink, default_encoder
    from espace_live.media.source import open_source

    stage = None
    if lookahead is not None:
        stage = _restyler(lookahead=lookahead)
        stage.prepare()  # as `espace-live run` does before it opens a live input
    with open_source(str(clip)) as inner:
        src = PacedSource(inner)
        sink = AvSink(str(tmp / f"live{lookahead}.nut"), kind="file", format="nut",
                      encoder=default_encoder("pipe", "nut"), fps=src.video.fps)
        stats = pipeline.run(src, sink, stage=stage, drop="oldest")
    return {"p50": _pct(stats.latency_s, 50), "p99": _pct(stats.latency_s, 99),
            "dropped": stats.dropped, "frames": stats.frames_out}


def _command(clip: Path | str, *, passthrough: bool = False,
             output: Path | None = None) -> list[str]:
    out = ["-o", str(output)] if output is not None else ["-o", "-", "-f", "nut"]
    cmd = [sys.executable, "-m", "espace_live", "run", str(clip), *out]
    return cmd + (["--passthrough"] if passthrough else ["--style", "neutral", "--from", "happy"])


def whole_command(clip: Path, *, passthrough: bool = False, env: dict[str, str] | None = None,
                  paced: bool = False, output: Path | None = None) -> dict[str, float]:
    """One ``espace-live run`` in a fresh process: launch → first video bytes on its stdout,
    launch → exit, and its peak RSS (MiB). ``paced``: the clip reaches its stdin at 1× real
    time from launch, as a live source's frames would. ``output``: a file it writes instead of
    its stdout (file → file, as its extension says; no first-frame time)."""
    cmd = _command("-" if paced else clip, passthrough=passthrough, output=output)
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            stdin=subprocess.PIPE if paced else subprocess.DEVNULL,
                            env={**os.environ, **(env or {})})
    assert proc.stdout is not None
    feeder = None
    if paced:
        feeder = threading.Thread(target=_feed_paced, args=(clip, proc.stdin), daemon=True)
        feeder.start()
    first = proc.stdout.read(1) if output is None else b"-"
    first_s = time.perf_counter() - t0 if output is None else float("nan")
    # The child's own high-water mark (VmHWM restarts at exec; getrusage of a child forked
    # from this large process would count the pages it shared before exec).
    peak = _peak_rss_mib(proc.pid)
    while proc.stdout.read(1 << 14):
        peak = max(peak, _peak_rss_mib(proc.pid))
    if proc.wait() != 0 or not first:
        raise RuntimeError(f"espace-live run exited with {proc.returncode}")
    if feeder is not None:
        feeder.join()
    return {"first_frame_s": first_s, "total_s": time.perf_counter() - t0,
            "peak_rss_mib": peak}


def _feed_paced(clip: Path, pipe: Any) -> None:
    """Write ``clip`` as NUT into ``pipe``, each video packet when its time has come."""
    import av

    t0 = time.perf_counter()
    try:
        with av.open(str(clip)) as inp, av.open(pipe, "w", format="nut") as out:
            streams = {s.index: out.add_stream_from_template(s) for s in inp.streams
                       if s.type in ("video", "audio")}
            for pkt in inp.demux(*[inp.streams[i] for i in streams]):
                if pkt.dts is None:
                    continue
                if pkt.stream.type == "video" and pkt.pts is not None:
                    delay = t0 + float(pkt.pts * pkt.time_base) - time.perf_counter()
                    if delay > 0:
                        time.sleep(delay)
                pkt.stream = streams[pkt.stream.index]
                out.mux(pkt)
                pipe.flush()
    except (BrokenPipeError, OSError):
        pass  # the reader gave up; its exit status says why
    finally:
        pipe.close()


def _ahead_of_time() -> str:
    """Have the run path's kernels compiled ahead of time for the warm runs (espace_live.aot):
    ``"yes"``, or why not."""
    from espace_live import aot

    if not aot.enabled():
        return "turned off (ESPACE_LIVE_AOT=0)"
    if aot.built():
        return "yes"
    try:
        aot.build(quiet=True)
    except RuntimeError as exc:
        return str(exc)
    return "yes"


def startup(short: Path, tmp: Path, *, runs: int, cold: bool) -> dict[str, Any]:
    """Start-up as whole commands (see the module docstring); medians of ``runs``."""
    ahead = _ahead_of_time()
    rows: dict[str, list[dict[str, float]]] = {"restyle": [], "pass": [], "paced": []}
    if ahead == "yes":
        rows["restyle_numba"] = []
    for _ in range(runs):
        rows["pass"].append(whole_command(short, passthrough=True))
        rows["restyle"].append(whole_command(short))
        rows["paced"].append(whole_command(short, paced=True))
        if "restyle_numba" in rows:
            rows["restyle_numba"].append(whole_command(short, env={"ESPACE_LIVE_AOT": "0"}))
    out: dict[str, Any] = {
        k: {m: float(np.median([r[m] for r in v])) for m in v[0]} for k, v in rows.items()}
    out["ahead_of_time"] = ahead
    out["added_s"] = out["restyle"]["total_s"] - out["pass"]["total_s"]
    # The same figures as the headline's start-up line always gave.
    out["first_frame_s"] = out["restyle"]["first_frame_s"]
    out["peak_rss_mib"] = out["restyle"]["peak_rss_mib"]
    if cold:
        # As after `pip install`: nothing cached. (Its exit would start the build ahead of time
        # in the background, beside the runs that follow here: not in the bench.)
        env = {"NUMBA_CACHE_DIR": str(tmp / "numba-cold"),
               "ESPACE_LIVE_CACHE_DIR": str(tmp / "prepared-cold"), "ESPACE_LIVE_AOT": "0"}
        out["cold"] = whole_command(short, env=env)
    return out


def four_seconds(clip: Path, tmp: Path, *, runs: int) -> dict[str, Any]:
    """A four-second 1280×720 clip file → file (an .mp4, the encoder a file gets) as whole
    commands, restyle and passthrough interleaved."""
    totals: dict[str, list[float]] = {"restyle": [], "pass": []}
    out = tmp / "four-out.mp4"
    for _ in range(runs):
        totals["pass"].append(whole_command(clip, passthrough=True, output=out)["total_s"])
        totals["restyle"].append(whole_command(clip, output=out)["total_s"])
    med = {k: float(np.median(v)) for k, v in totals.items()}
    return {"restyle_s": med["restyle"], "pass_s": med["pass"],
            "ratio": med["pass"] / med["restyle"], "seconds": _seconds(clip)}


def _seconds(clip: Path) -> float:
    from espace_live.media.source import open_source

    with open_source(str(clip)) as src:
        return float((src.video.frames or 0) / (src.video.fps or 30.0))


def same_face(clip: Path, *, frames: int) -> dict[str, dict[str, float]]:
    """The filter's ms per frame for the same face centred in 640×480 and 1920×1080 frames."""
    from espace_live.bench.bench_person import _decode
    from espace_live.media.frames import Frame

    images = _decode(clip, frames)
    out = {}
    for w, h in ((640, 480), (1920, 1080)):
        canvas = [_centred(img, (w, h)) for img in images]
        stage = _restyler()
        stage.prepare()
        times = []
        for i, img in enumerate(canvas):
            frame = Frame(img.copy(), i, None, i)  # in place: each push gets its own frame
            t0 = time.perf_counter()
            stage.push(frame)
            times.append(time.perf_counter() - t0)
        stage.flush()
        times = times[10:]
        out[f"{w}x{h}"] = {"p50": _pct(times, 50), "p99": _pct(times, 99)}
    out["ratio"] = {"p50": out["1920x1080"]["p50"] / out["640x480"]["p50"]}
    return out


def _centred(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    w, h = size
    ih, iw = image.shape[:2]
    canvas = np.empty((h, w, 3), np.uint8)
    canvas[:] = np.median(image[:, :4].reshape(-1, 3), axis=0).astype(np.uint8)
    y0, x0 = (h - ih) // 2, (w - iw) // 2
    canvas[y0 : y0 + ih, x0 : x0 + iw] = image
    return canvas


def live_cpu(clip: Path, tmp: Path, inner: Any = None) -> dict[str, Any]:
    """The filter thread's CPU with a 1× paced (camera-like) source into a live encoder;
    ``inner``: the stage (default a Restyler)."""
    from espace_live import pipeline
    from espace_live.media.camera import PacedSource
    from espace_live.media.sink import AvSink, default_encoder
    from espace_live.media.source import open_source

    restyler = _restyler() if inner is None else inner
    stage = TimedStage(restyler)
    stage.prepare()
    before = worker_cpu_s()
    with open_source(str(clip)) as inner:
        src = PacedSource(inner)
        fps = float(src.video.fps or 30.0)
        sink = AvSink(str(tmp / "cpu.nut"), kind="file", format="nut",
                      encoder=default_encoder("pipe", "nut"), fps=fps)
        t0 = time.perf_counter()
        stats = pipeline.run(src, sink, stage=stage, drop="oldest")
        wall = time.perf_counter() - t0
    # The worker threads' CPU (the landmarker's periodic look, the identity recheck) is read
    # before the Restyler closes them.
    workers = sum(v - before.get(k, 0.0) for k, v in worker_cpu_s().items())
    close_stage(restyler)
    cpu = float(np.sum([r[2] for r in stage.rows]))
    return {**stage.cpu_ms(), "fps": fps, "frames": stats.frames_out, "dropped": stats.dropped,
            "share": (cpu + workers) / wall, "stream_share": cpu / wall,
            "worker_share": workers / wall, "size": f"{src.video.width}x{src.video.height}"}


def _latency_label(key: str) -> str:
    return "`--passthrough`" if key == "passthrough" else f"look-ahead {key}"


def _peak_rss_mib(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def _render(result: dict[str, Any]) -> str:
    lines = [
        "Input: a synthetic-actor clip (happy, speaking; H.264 + AAC, 30 fps) restyled to "
        "neutral with `models/default`; `--passthrough` runs interleaved with the restyle "
        f"runs; medians of {result['runs']} runs. As `espace-live run` does, each restyle run "
        "loads its landmarker and tracker (`Restyler.prepare`) before the input opens and the "
        "clock starts; the start-up line below times the whole command.",
        "",
        "| size | file → file fps | passthrough | ratio | file → null fps | passthrough | ratio |",
        "|---|---|---|---|---|---|---|",
    ]
    for size, row in result["sizes"].items():
        lines.append(
            f"| {size} | {row['file_restyle_fps']:.1f} | {row['file_pass_fps']:.1f} | "
            f"**{row['file_ratio']:.2f}** | {row['null_restyle_fps']:.1f} | "
            f"{row['null_pass_fps']:.1f} | {row['null_ratio']:.2f} |")
    lines += ["", "Time per stage, restyling file → file (ms per frame):", "",
              "| size | " + " | ".join(STAGES) + " |", "|---|" + "---|" * len(STAGES)]
    for size, row in result["sizes"].items():
        st = row["stages_ms"]
        lines.append(f"| {size} | " + " | ".join(
            f"{st[s]['p50']:.2f} / {st[s]['p99']:.2f}" for s in STAGES) + " |")
    lines.append("")
    lines.append("(p50 / p99; decode and encode run in their own threads beside the filter.)")
    lines += ["", "![time per stage](bench/pipeline_stages.png)"]
    lat = result["latency_ms"]
    su = result["startup"]
    lines += [
        "",
        "Latency from a frame's arrival (source paced at 1×) to its output, ms: "
        + "; ".join(f"{_latency_label(k)}: p50 {v['p50']:.1f}, p99 {v['p99']:.1f}"
                    f" ({v['dropped']} dropped)" for k, v in lat.items()) + ".",
    ]
    base = lat.get("passthrough")
    if base:
        frame_ms = 1000 / 30
        lines += [
            "",
            f"Added by restyling, p50: look-ahead 0 **{lat['0']['p50'] - base['p50']:+.1f} ms** "
            f"(target ≤ +8), look-ahead 1 **{lat['1']['p50'] - base['p50']:+.1f} ms** (target "
            f"≤ one frame + 8 = +{frame_ms + 8:.1f}).",
        ]
    lines += [
        "",
        "Start-up, whole `espace-live run` commands in fresh processes (medians; the run "
        "path's kernels compiled ahead of time for the warm runs: "
        f"{su.get('ahead_of_time', 'no')}):",
        "",
        "| | restyle | `--passthrough` | added by restyling | target |",
        "|---|---|---|---|---|",
        f"| a {su['clip_s']:.1f}-second 640×480 clip, launch → exit, warm caches | "
        f"{su['restyle']['total_s']:.2f} s | {su['pass']['total_s']:.2f} s | "
        f"**{su['added_s']:+.2f} s** | ≤ +0.5 s |",
    ]
    if "restyle_numba" in su:
        lines.append(
            f"| the same without the kernels compiled ahead of time (numba's own cache) | "
            f"{su['restyle_numba']['total_s']:.2f} s | | "
            f"{su['restyle_numba']['total_s'] - su['pass']['total_s']:+.2f} s | |")
    if "cold" in su:
        cold = su["cold"]["total_s"]
        lines.append(
            f"| the same, the very first run (empty numba and prepared-table caches) | "
            f"{cold:.2f} s | | **{cold - su['pass']['total_s']:+.2f} s** | ≤ +15 s |")
    lines.append(
        f"| launch → first frame out, warm caches | {su['restyle']['first_frame_s']:.2f} s | "
        f"{su['pass']['first_frame_s']:.2f} s | | |")
    lines.append(
        f"| launch → first frame out, the clip arriving at 1× from launch (a live source) | "
        f"{su['paced']['first_frame_s']:.2f} s | | | |")
    four = result.get("four_seconds")
    if four:
        lines.append(
            f"| a {four['seconds']:.1f}-second 1280×720 clip file → file (.mp4), launch → exit | "
            f"{four['restyle_s']:.2f} s | {four['pass_s']:.2f} s | ratio **{four['ratio']:.2f}** "
            "| ≥ 0.75 |")
    lines += ["", f"Peak memory of the restyling command: {su['peak_rss_mib']:.0f} MiB."]
    if four:
        lines += ["", "(The four-second clip's commands write an .mp4 file, file → file as the "
                  "long clips above; the one-second clip's write NUT to their stdout.)"]
    face = result.get("same_face")
    if face:
        lines += [
            "",
            "The filter's time per frame (one `push`, in place) for the same face centred in a "
            f"640×480 and a 1920×1080 frame: p50 {face['640x480']['p50']:.2f} → "
            f"{face['1920x1080']['p50']:.2f} ms (**{face['ratio']['p50']:.2f}×**; target ≤ 1.3×), "
            f"p99 {face['640x480']['p99']:.2f} → {face['1920x1080']['p99']:.2f} ms.",
        ]
    cpu = result.get("live_cpu")
    if cpu:
        lines += [
            "",
            f"The filter's CPU with a {cpu['fps']:.0f} fps live source at {cpu['size']} "
            f"(paced at 1×, into the live encoder): **{100 * cpu['share']:.1f} % of one core** "
            f"(target ≤ 25 %): the stream's thread "
            f"{100 * cpu.get('stream_share', cpu['share']):.1f} %"
            f" (per frame p50 {cpu['cpu_p50_ms']:.2f} ms, p99 {cpu['cpu_p99_ms']:.2f} ms) and its "
            f"worker threads (the landmarker's periodic look, the identity recheck) "
            f"{100 * cpu.get('worker_share', 0.0):.1f} %; {cpu['dropped']} dropped.",
        ]
    if result.get("floors"):
        live = result.get("live_floors")
        if live and cpu:
            live = {**live, "full": cpu}
        lines += ["", *render_floors(result["floors"], live)]
    return "\n".join(lines)


def _plots(result: dict[str, Any]) -> dict[str, bytes]:
    from espace_live.learn.plots import bars

    sizes = list(result["sizes"])
    series = [(f"{s} p50", [result["sizes"][s]["stages_ms"][st]["p50"] for st in STAGES])
              for s in sizes]
    return {"pipeline_stages.png": bars(list(STAGES), series, title="Time per stage",
                                        xlabel="ms per frame (p50)")}


@register("pipeline", summary="end-to-end fps against --passthrough, time per stage, latency, "
          "start-up and memory", render=_render, plots=_plots)
def bench_pipeline(budget: Budget) -> dict[str, Any]:
    quick = budget == "quick"
    runs = 1 if quick else 3
    sizes: dict[str, Any] = {}
    with scratch_dir() as name:
        tmp = Path(name)
        clips = {s: make_clip(tmp / f"clip{s[0]}x{s[1]}.mp4", size=s, quick=quick)
                 for s in SIZES[budget]}
        small = clips[(640, 480)]
        time_run(small, "null", stage=_restyler())  # loads the models and numba caches
        for (w, h), clip in clips.items():
            sizes[f"{w}x{h}"] = throughput(clip, tmp, runs=runs)
        lat = {str(k): latency(small, tmp, lookahead=k) for k in (0, 1)}
        lat["passthrough"] = latency(small, tmp, lookahead=None)
        short = make_clip(tmp / "short.mp4", size=(640, 480), text=SHORT_TEXT)
        su = startup(short, tmp, runs=runs, cold=not quick)
        su["clip_s"] = _seconds(short)
        result: dict[str, Any] = {"sizes": sizes, "latency_ms": lat, "startup": su,
                                  "runs": runs}
        result["same_face"] = same_face(small, frames=30 if quick else 150)
        big_size = (1280, 720) if (1280, 720) in clips else (640, 480)
        big = clips[big_size]
        result["live_cpu"] = live_cpu(big, tmp)
        # One recording pass per clip serves its file floors and, for the big one, the live.
        stages = {size: floor_stages(clip, _restyler) for size, clip in clips.items()}
        result["floors"] = {f"{w}x{h}": file_floors(clip, tmp / "floor.mp4", stages[(w, h)],
                                                    runs=runs)
                            for (w, h), clip in clips.items()}
        result["live_floors"] = {k: live_cpu(big, tmp, stages[big_size][k]())
                                 for k in ("synthesis", "no_synthesis")}
        if not quick:
            four = make_clip(tmp / "four.mp4", size=(1280, 720), text=FOUR_SECONDS_TEXT)
            result["four_seconds"] = four_seconds(four, tmp, runs=runs)
    return result
