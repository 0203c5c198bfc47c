"""The landmarker's periodic look beside the stream: its worker, its copy, its verdicts, and a
Restyler whose output does not depend on how long the look takes."""

from __future__ import annotations

import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from espace_live.media.frames import Frame
from espace_live.model import load_model
from espace_live.recheck import Recheck, Verdict
from espace_live.restyle import CHECK_PERIOD, VERDICT_LAG, Restyler
from espace_live.synth.measure import decode_frames


def _reader(go: threading.Event, seen: list[int]) -> Any:
    def judge(image: np.ndarray, tag: str) -> Verdict:
        go.wait(5)
        seen.append(int(image[0, 0, 0]))
        return Verdict("again" if tag == "a" else "keep")
    return judge


@pytest.mark.parametrize("copy", [True, False])
def test_a_copied_frame_is_read_as_it_was_when_submitted(copy: bool) -> None:
    go, seen = threading.Event(), list[int]()
    rc = Recheck(_reader(go, seen))
    image = np.full((4, 6, 3), 7, np.uint8)
    rc.submit(image, "a", copy=copy)
    image[:] = 200  # the caller reuses its frame while the look runs
    go.set()
    verdict = rc.collect()
    assert verdict is not None and verdict.kind == "again"
    assert seen == [7 if copy else 200]
    rc.close()


def test_one_look_at_a_time_and_errors_reach_the_collector() -> None:
    go, seen = threading.Event(), list[int]()
    go.set()
    rc = Recheck(_reader(go, seen))
    assert rc.collect() is None and not rc.pending
    image = np.zeros((2, 2, 3), np.uint8)
    rc.submit(image, "k", copy=False)
    assert rc.pending
    with pytest.raises(RuntimeError, match="pending"):
        rc.submit(image, "k", copy=False)
    verdict = rc.collect()
    assert verdict is not None and verdict.kind == "keep" and not rc.pending

    def broken(image: np.ndarray) -> Verdict:
        raise ValueError("the look failed")

    rc2 = Recheck(broken)
    rc2.submit(image, copy=False)
    with pytest.raises(ValueError, match="the look failed"):
        rc2.collect()
    rc.close()
    rc2.close()
    rc2.submit(image, copy=True)  # a closed recheck starts its worker again on demand
    with pytest.raises(ValueError):
        rc2.collect()
    rc2.close()


@pytest.fixture(scope="module")
def model(trained_model: tuple[Path, dict[str, Any]]) -> Any:
    return load_model(trained_model[0])


@pytest.fixture(scope="module")
def frames(test_clip: Path) -> list[Frame]:
    return [Frame(img, i, None, i) for i, img in enumerate(decode_frames(test_clip))][:60]


def _restyler(model: Any, lookahead: int, *, delay: float = 0.0) -> tuple[Restyler, list[str]]:
    r = Restyler(model, style="neutral", source_style="happy", lookahead=lookahead,
                 warn=lambda _m: None)
    r.prepare()
    threads: list[str] = []
    real = r._landmarker.process  # type: ignore[union-attr]

    def process(image: np.ndarray) -> Any:
        threads.append(threading.current_thread().name)
        if delay and threading.current_thread() is not threading.main_thread():
            time.sleep(delay)  # a slow look: the next push must wait for it, not skip it
        return real(image)

    r._landmarker.process = process  # type: ignore[union-attr,method-assign]
    return r, threads


def _images(r: Restyler, frames: list[Frame]) -> list[np.ndarray]:
    out: list[Frame] = []
    for f in frames:
        out += r.push(Frame(f.image.copy(), f.pts, f.time_base, f.index))
    out += r.flush()
    r.close()
    assert [f.index for f in out] == [f.index for f in frames]
    return [f.image for f in out]


# Look-ahead 0 and 1 hand the checked frame back before its verdict (the look reads a copy);
# look-ahead 2 still holds it.
@pytest.mark.parametrize("lookahead", [0, 1, 2])
def test_the_looks_run_beside_the_stream_and_do_not_change_its_output(
        model: Any, frames: list[Frame], lookahead: int) -> None:
    r, threads = _restyler(model, lookahead)
    # With the person check on: its clock must not depend on when the look reads it.
    assert r._person is not None
    fast = _images(r, frames)
    assert r.stats.restyled >= len(frames) - 15
    beside = [t for t in threads if t.startswith("espace-recheck")]
    # Once the face is tracked, every look is on the recheck thread, one per CHECK_PERIOD frames.
    assert len(beside) >= (r.stats.restyled - 2 * CHECK_PERIOD) // CHECK_PERIOD
    assert len(threads) - len(beside) <= 10  # the acquisition's, on the stream's thread
    r2, _ = _restyler(model, lookahead, delay=0.03)
    slow = _images(r2, frames)
    assert all(np.array_equal(a, b) for a, b in zip(fast, slow, strict=True))


def _up_to_the_verdict(r: Restyler, frames: list[Frame], i: int) -> int:
    """Push from frames[i] until a look started after the judge was patched (one pending
    before it is collected first), then through the VERDICT_LAG − 1 pushes before its verdict
    lands; the index of the frame whose push takes it."""
    while True:
        r.push(frames[i])
        i += 1
        if r._recheck.pending:
            break
    for _ in range(VERDICT_LAG - 1):
        r.push(frames[i])
        i += 1
        assert r._recheck.pending
    return i


def test_a_stranger_verdict_leaves_the_next_frame_alone(model: Any, frames: list[Frame]) -> None:
    r, _ = _restyler(model, 0)
    out: list[Frame] = []
    for f in frames[:30]:
        out += r.push(f)
    assert r._state == "track"
    r._recheck._judge = lambda image, box, lost_at: Verdict("stranger")
    i = _up_to_the_verdict(r, frames, 30)
    assert r._state == "track"
    nxt = frames[i]
    got = r.push(nxt)
    assert r._state == "stranger" and r.stats.stranger
    assert got[0] is nxt  # left alone, the very frame that went in
    r.close()


def test_a_keep_verdict_moves_the_track_by_the_looks_correction(
        model: Any, frames: list[Frame]) -> None:
    r, _ = _restyler(model, 0)
    for f in frames[:30]:
        r.push(f)
    assert r._state == "track" and r._tracker is not None
    anchor = r._tracker.last
    assert anchor is not None
    # The look found the face 3 px right and 2 px up of where the stream's own fit had it.
    shift = np.array([3.0, -2.0], np.float32)
    r._recheck._judge = lambda image, box, lost_at: Verdict(
        "keep", replace(anchor, points=anchor.points + shift),
        np.asarray(box, np.float32))
    i = _up_to_the_verdict(r, frames, 30)
    checked, last = r._checked, r._tracker.last
    assert checked is not None and last is not None
    resumed: list[Any] = []
    real = r._tracker.resume
    r._tracker.resume = lambda fit: (resumed.append(fit), real(fit))  # type: ignore[method-assign]
    r.push(frames[i])
    # The tracker keeps the motion it followed since the checked frame, corrected by the look.
    want = last.points + (anchor.points + shift - checked.points)
    np.testing.assert_allclose(resumed[0].points, want, atol=1e-3)
    r.close()


def test_an_again_verdict_sends_the_next_frame_to_the_landmarker(
        model: Any, frames: list[Frame]) -> None:
    r, threads = _restyler(model, 0)
    for f in frames[:30]:
        r.push(f)
    r._recheck._judge = lambda image, box, lost_at: Verdict("again")
    i = _up_to_the_verdict(r, frames, 30)
    threads.clear()
    r.push(frames[i])
    assert threads == [threading.main_thread().name]  # this frame's look, on the stream's thread
    assert r._state == "track" and not r._check_now
    r.close()
