"""A live run for the control tests: a paced source of the synthetic actor's frames through a
controlled Restyler (pipeline.run in a thread) into a sink that keeps every frame, with the
control server beside it."""

from __future__ import annotations

import http.client
import json
import threading
import time
from collections.abc import Iterator
from fractions import Fraction
from typing import Any

from espace_live import pipeline
from espace_live.control.server import ControlServer
from espace_live.control.stage import LiveStage
from espace_live.media.frames import Frame
from espace_live.media.sink import Sink
from espace_live.restyle import Restyler

FPS = 25.0


class Keep(Sink):
    """Keeps every frame written, with the time it arrived."""

    def __init__(self) -> None:
        self.frames: list[Frame] = []
        self.closed = False

    def write(self, item: Any) -> None:
        if isinstance(item, Frame):
            self.frames.append(item)

    def close(self) -> None:
        self.closed = True


class LiveRun:
    """``images`` looped at ``fps`` (a live input) until :meth:`finish`; every frame yielded is
    kept in ``sent`` (index → Frame) to compare the output with."""

    def __init__(self, images: list[Any], model: Any, *, style: str, source: str,
                 fps: float = FPS, max_frames: int = 2000, **server: Any) -> None:
        self.images = images
        self.fps = fps
        self.max_frames = max_frames
        self.sent: dict[int, Frame] = {}
        self.restyler = Restyler(model, style=style, source_style=source)
        self.restyler.control.attach()
        self.restyler.prepare()
        self.stage = LiveStage(self.restyler)
        self.sink = Keep()
        self._stop = threading.Event()
        self.server = ControlServer(self.restyler.control, self.stage.slot,
                                    figures=self.stage.figures,
                                    source_style=lambda: self.restyler.stats.source_style,
                                    **server)
        self.stats: pipeline.PipelineStats | None = None
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _source(self) -> Iterator[Frame]:
        tb = Fraction(1, int(self.fps))
        start = time.perf_counter()
        for i in range(self.max_frames):
            if self._stop.is_set():
                return
            wait = start + i / self.fps - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            f = Frame(self.images[i % len(self.images)], pts=i, time_base=tb, index=i,
                      arrival=time.perf_counter())
            self.sent[i] = f
            yield f

    def _run(self) -> None:
        try:
            self.stats = pipeline.run(self._source(), self.sink, stage=self.stage)
        except BaseException as exc:
            self.error = exc

    def __enter__(self) -> LiveRun:
        self.server.start()
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish()
        self.server.close()

    def finish(self) -> None:
        self._stop.set()
        self._thread.join(timeout=60)

    @property
    def out(self) -> list[Frame]:
        return self.sink.frames

    def wait_frames(self, n: int, timeout: float = 60.0) -> None:
        """Until at least ``n`` frames came out."""
        deadline = time.perf_counter() + timeout
        while len(self.sink.frames) < n:
            if time.perf_counter() > deadline or self.error is not None:
                raise AssertionError(f"only {len(self.sink.frames)} of {n} frames came out "
                                     f"({self.error!r})")
            time.sleep(0.005)

    def request(self, method: str, path: str, body: bytes | str | dict[str, Any] | None = None,
                headers: dict[str, str] | None = None) -> tuple[int, bytes]:
        """One HTTP request to the server: (status, body)."""
        h = dict(headers or {})
        if isinstance(body, dict):
            body = json.dumps(body)
            h.setdefault("Content-Type", "application/json")
        if isinstance(body, str):
            body = body.encode()
        conn = http.client.HTTPConnection("127.0.0.1", self.server.port, timeout=10)
        try:
            conn.request(method, path, body=body, headers=h)
            r = conn.getresponse()
            return r.status, r.read()
        finally:
            conn.close()

    def state(self) -> dict[str, Any]:
        status, body = self.request("GET", "/state")
        assert status == 200, body
        doc: dict[str, Any] = json.loads(body)
        return doc

    def post(self, change: dict[str, Any]) -> int:
        """POST a change; returns how many frames the filter had put out when the answer
        arrived (counted where they leave the filter: the encoder's queue may hold a few)."""
        status, body = self.request("POST", "/state", change)
        assert status == 200, body
        return self.stage.frames
