"""The control page and JSON API over HTTP (DESIGN §3.7), served by aiohttp in its own thread.

    GET  /             the page (style buttons, strength, bypass, source, figures, preview)
    GET  /view         the output alone, full window (OBS Browser Source)
    GET  /state        the settings, the model's styles, the source style and live figures
    POST /state        any of style, from, strength, bypass (JSON, at most 4 KiB)
    GET  /preview.jpg  the latest output frame (encoded at most 10 times a second)
    GET  /stream.mjpg  the output as MJPEG, at the stream's own rate

The server owns an event loop in a daemon thread. The filter's thread never waits on it: it
swaps a reference into a :class:`FrameSlot` and the controller writes a pending record that the
Restyler takes between frames. Only the page's own files, shipped in the package, are served.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import logging
import secrets
import threading
from collections.abc import Awaitable, Callable
from importlib import resources
from typing import Any

from espace_live.control.api import (
    MAX_BODY,
    ApiError,
    apply_changes,
    is_loopback,
    parse_changes,
    state_document,
)
from espace_live.control.preview import FrameSlot
from espace_live.control.state import Control
from espace_live.errors import MissingDependencyError, OutputError

#: Requests served at once (a stream counts while it runs); the next one gets a 503.
MAX_CLIENTS = 8
#: ``/preview.jpg`` re-encodes at most this often (seconds).
PREVIEW_PERIOD = 0.1
#: Longest an encode waits for the filter to finish its frame (seconds).
IDLE_WAIT = 0.05
#: Longest a stream waits for a new frame before looking again (seconds). Streams are woken by
#: the filter's put instead (one wake-up per frame, no polling of the GIL): the encode then runs
#: right after the filter finished a frame, in its idle time.
STREAM_POLL = 0.25
TOKEN_HEADER = "X-Espace-Token"
#: The page's files: the URL path → (file in the package's ``page`` folder, content type).
ASSETS = {
    "/": ("index.html", "text/html"),
    "/view": ("view.html", "text/html"),
    "/app.js": ("app.js", "application/javascript"),
    "/style.css": ("style.css", "text/css"),
}
BOUNDARY = "espaceframe"


def _aiohttp() -> Any:
    try:
        from aiohttp import web
    except ImportError:
        raise MissingDependencyError(
            "--control needs aiohttp: pip install 'espace-live[control]'") from None
    return web


def _assets() -> dict[str, tuple[bytes, str]]:
    page = resources.files("espace_live.control") / "page"
    return {path: ((page / name).read_bytes(), ctype) for path, (name, ctype) in ASSETS.items()}


class ControlServer:
    """Serve the control page and API for one Restyler, beside its stream.

    Parameters
    ----------
    control : Control
        The Restyler's live settings (``restyler.control``).
    slot : FrameSlot
        Where the filter leaves its latest output frame.
    host, port : str, int
        Where to listen; port 0 picks a free one (see :attr:`port`).
    figures : callable, optional
        Returns live figures for ``GET /state`` (fps, latency, drops, restarts).
    source_style : callable, optional
        Returns what ``auto`` decided last, or None.
    token : str, optional
        Required of every request unless ``host`` is loopback (default: a new random one).

    Use as a context manager; :attr:`url` is the page's address (with the token when needed).

    Raises
    ------
    MissingDependencyError
        aiohttp is not installed.
    OutputError
        The address cannot be listened on (in use, not this machine's).
    """

    def __init__(self, control: Control, slot: FrameSlot, *, host: str = "127.0.0.1",
                 port: int = 0, figures: Callable[[], dict[str, float]] | None = None,
                 source_style: Callable[[], str | None] | None = None,
                 token: str | None = None, max_clients: int = MAX_CLIENTS) -> None:
        self._web = _aiohttp()
        self.control = control
        self.slot = slot
        self.host = host
        self.port = port
        self._figures = figures or dict
        self._source_style = source_style or (lambda: None)
        self.loopback = is_loopback(host)
        self.token = None if self.loopback else (token or secrets.token_urlsafe(16))
        self.max_clients = max_clients
        self.active = 0
        self.refused = 0
        self._assets = _assets()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._closing = False
        self._streams = 0
        self._next_frame: asyncio.Future[None] | None = None

    # -- life cycle ----------------------------------------------------------------------------

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        base = f"http://{host}:{self.port}/"
        return base if self.token is None else f"{base}?token={self.token}"

    def __enter__(self) -> ControlServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        """Listen and serve in a daemon thread; returns once listening."""
        # aiohttp reports a client's bad request on its own logger; a handler here keeps
        # Python's last-resort handler from printing it (and a traceback) on stderr.
        logging.getLogger("aiohttp").addHandler(logging.NullHandler())
        self._thread = threading.Thread(target=self._serve, name="espace-control", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._error is not None:
            raise OutputError(f"cannot serve the control page on {self.host}:{self.port}: "
                              f"{self._error}") from None

    def close(self) -> None:
        """Stop serving (open streams end) and wait for the thread."""
        self._closing = True
        self.slot.on_put = None
        if self._loop is not None and self._thread is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=5)

    def _serve(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        loop.set_exception_handler(lambda _loop, _ctx: None)  # a reset client is not news
        runner = None
        try:
            runner = loop.run_until_complete(self._start())
        except BaseException as exc:
            self._error = exc
            self._ready.set()
            loop.close()
            return
        self._ready.set()
        try:
            loop.run_forever()
        finally:
            with contextlib.suppress(Exception):  # best effort at shutdown
                loop.run_until_complete(runner.cleanup())
            loop.close()

    async def _start(self) -> Any:
        web = self._web
        app = web.Application(middlewares=[self._guard], client_max_size=MAX_BODY)
        app.router.add_get("/state", self._get_state)
        app.router.add_post("/state", self._post_state)
        app.router.add_get("/preview.jpg", self._preview)
        app.router.add_get("/stream.mjpg", self._stream)
        for path in self._assets:
            app.router.add_get(path, self._asset)
        runner = web.AppRunner(app, access_log=None, handle_signals=False, shutdown_timeout=1.0)
        await runner.setup()
        site = web.TCPSite(runner, self.host, self.port)
        try:
            await site.start()
        except BaseException:
            await runner.cleanup()
            raise
        server = getattr(site, "_server", None)
        if self.port == 0 and server is not None and server.sockets:
            self.port = int(server.sockets[0].getsockname()[1])
        return runner

    # -- requests ------------------------------------------------------------------------------

    def _text(self, status: int, reason: str) -> Any:
        return self._web.Response(status=status, text=reason + "\n", content_type="text/plain")

    @property
    def _guard(self) -> Any:
        web = self._web

        @web.middleware
        async def guard(request: Any, handler: Callable[[Any], Awaitable[Any]]) -> Any:
            if self.active >= self.max_clients:
                self.refused += 1
                return self._text(503, f"too many clients (at most {self.max_clients} at once)")
            self.active += 1
            try:
                refusal = self._refusal(request)
                if refusal is not None:
                    return refusal
                return await handler(request)
            except ApiError as exc:
                return self._text(exc.status, str(exc))
            except web.HTTPException as exc:
                reason = {404: f"no such page: {request.path[:80]}",
                          405: f"{request.method} is not allowed on {request.path[:80]}",
                          413: f"request body over {MAX_BODY} bytes"}.get(exc.status, exc.reason)
                return self._text(exc.status, reason)
            except (ConnectionError, asyncio.CancelledError):
                raise
            except Exception as exc:  # one line, never a traceback
                return self._text(500, f"internal error: {type(exc).__name__}")
            finally:
                self.active -= 1

        return guard

    def _refusal(self, request: Any) -> Any:
        if self.loopback:
            # Bound to this machine: a page elsewhere must not reach us through a name that
            # resolves here (DNS rebinding), so the Host header must name loopback too.
            if not is_loopback(_host_name(request.host or "")):
                return self._text(403, "this control page answers only on loopback addresses")
            return None
        given = request.query.get("token") or request.headers.get(TOKEN_HEADER, "")
        assert self.token is not None
        if not hmac.compare_digest(given.encode(), self.token.encode()):
            return self._text(403, "a token is required: use the address printed at start-up")
        return None

    async def _asset(self, request: Any) -> Any:
        body, ctype = self._assets[request.path]
        return self._web.Response(body=body, content_type=ctype,
                                  headers={"Cache-Control": "no-cache"})

    def _state(self) -> Any:
        doc = state_document(self.control, source_style=self._source_style(),
                             figures=self._figures())
        return self._web.Response(text=json.dumps(doc), content_type="application/json",
                                  headers={"Cache-Control": "no-store"})

    async def _get_state(self, request: Any) -> Any:
        return self._state()

    async def _post_state(self, request: Any) -> Any:
        if request.content_length is not None and request.content_length > MAX_BODY:
            raise ApiError(413, f"request body over {MAX_BODY} bytes")
        if request.content_type != "application/json":
            raise ApiError(415, "POST /state takes Content-Type: application/json")
        body = await request.read()
        apply_changes(self.control, parse_changes(body))
        return self._state()

    async def _idle(self) -> None:
        """Until the filter is between frames (at most :data:`IDLE_WAIT`): the encode then
        takes the machine's spare time, not the filter's."""
        for _ in range(int(IDLE_WAIT / 0.001)):
            if not self.slot.busy:
                return
            await asyncio.sleep(0.001)

    async def _preview(self, request: Any) -> Any:
        await self._idle()
        got = self.slot.jpeg(max_age=PREVIEW_PERIOD)
        if got is None:
            return self._text(503, "no output frame yet")
        return self._web.Response(body=got[0], content_type="image/jpeg",
                                  headers={"Cache-Control": "no-store"})

    async def _stream(self, request: Any) -> Any:
        web = self._web
        response = web.StreamResponse(headers={
            "Content-Type": f"multipart/x-mixed-replace; boundary={BOUNDARY}",
            "Cache-Control": "no-store",
        })
        await response.prepare(request)
        seen = -1
        self._watch(+1)
        try:
            while not self._closing:
                if self.slot.seq == seen:
                    await self._wait_frame()
                    continue
                await self._idle()
                got = self.slot.jpeg()
                if got is None:
                    await self._wait_frame()
                    continue
                jpeg, seen = got
                head = (f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\n"
                        f"Content-Length: {len(jpeg)}\r\n\r\n").encode()
                await response.write(head + jpeg + b"\r\n")
        except (ConnectionError, asyncio.CancelledError):
            pass  # the client went away: nothing to clean up but this loop
        finally:
            self._watch(-1)
        return response

    def _watch(self, change: int) -> None:
        """Count open streams; the filter signals new frames only while there is one."""
        self._streams += change
        loop = self._loop
        if self._streams > 0 and self.slot.on_put is None and loop is not None:

            def signal() -> None:  # the filter's thread: never waits
                with contextlib.suppress(RuntimeError):  # the loop closed meanwhile
                    loop.call_soon_threadsafe(self._frame_came)

            self.slot.on_put = signal
        elif self._streams == 0:
            self.slot.on_put = None

    def _frame_came(self) -> None:
        fut, self._next_frame = self._next_frame, None
        if fut is not None and not fut.done():
            fut.set_result(None)

    async def _wait_frame(self) -> None:
        assert self._loop is not None
        if self._next_frame is None:
            self._next_frame = self._loop.create_future()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(asyncio.shield(self._next_frame), STREAM_POLL)


def _host_name(header: str) -> str:
    """The name in a Host header: ``[::1]:8080`` → ``::1``, ``localhost:8080`` → ``localhost``."""
    if header.startswith("["):
        return header[1:].partition("]")[0]
    return header.rsplit(":", 1)[0] if header.count(":") == 1 else header
