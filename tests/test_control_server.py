"""The control server over HTTP against a paced live input (DESIGN §3.7): changes reach the
output frames within 2 frames and blend in by the 5th, bypass gives the input frames, every
frame still comes out once in order, and bad requests change nothing."""

from __future__ import annotations

import json
import socket
import struct
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("aiohttp")

from control_live import FPS, LiveRun

from espace_live.control.state import BLEND_FRAMES
from espace_live.media.frames import Frame
from espace_live.model import load_model
from espace_live.restyle import Restyler
from espace_live.synth.measure import decode_frames

#: Frames before the first change: the face is found and the effect's fade-in is over.
WARM = 12


@pytest.fixture(scope="module")
def model() -> Any:
    return load_model(None)


@pytest.fixture(scope="module")
def images(test_clip: Path) -> list[np.ndarray]:
    return list(decode_frames(test_clip))


@pytest.fixture(scope="module")
def live(images: list[np.ndarray], model: Any) -> Any:
    with LiveRun(images, model, style="happy", source="happy") as run:
        yield run


def _distance(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a.astype(np.int16) - b).sum())


def _reference(live: LiveRun, model: Any, n: int, **options: Any) -> list[Frame]:
    """The same first ``n`` input frames through a Restyler with fixed settings."""
    r = Restyler(model, source_style="happy", **options)
    out: list[Frame] = []
    for i in range(n):
        out += r.push(live.sent[i])
    return out + r.flush()


def test_a_style_change_reaches_the_output_within_2_frames_and_blends_in_by_5(
        live: LiveRun, model: Any) -> None:
    live.wait_frames(WARM)
    assert all(o.image is live.sent[o.index].image for o in live.out[:WARM])  # happy → happy
    n0 = live.post({"style": "angry"})
    assert live.state()["style"] == "angry"
    live.wait_frames(n0 + 10)
    # The first frame out with the change: the one emitted by the push that took it.
    k0 = live.restyler.control.taken_at - live.restyler.lookahead
    assert k0 <= n0 + 1  # within 2 frames of the answer (the first may have been in the filter)
    ref = _reference(live, model, k0 + 9, style="angry")
    outs = live.out[k0 - 1:k0 + 5]
    # The whole change (input to angry output) over these frames, so that a frame where angry
    # happens to differ little from the input does not make its ratio noisy.
    full = np.mean([_distance(live.sent[o.index].image, ref[o.index].image) for o in outs])
    ratios = [_distance(o.image, ref[o.index].image) / full for o in outs]
    # 1 = still the input; 0 = the angry output itself. The frame before k0 is untouched; k0
    # has part of the change (no jump), and by the 4th frame (k0 + 3) it is all there.
    assert outs[0].image is live.sent[outs[0].index].image
    assert 0.3 < ratios[1] < 0.95, ratios
    assert ratios[4] < 0.12 and ratios[5] < 0.12, ratios
    assert ratios[2] < ratios[1] and ratios[3] < ratios[1], ratios
    assert BLEND_FRAMES <= 5


def test_bypass_gives_the_input_frames_and_comes_back(live: LiveRun) -> None:
    n1 = live.post({"bypass": True})
    assert live.state()["bypass"] is True
    live.wait_frames(n1 + 10)
    changed = [live.out[n1 + k].image is not live.sent[live.out[n1 + k].index].image
               for k in range(10)]
    assert not any(changed[BLEND_FRAMES + 1:]), changed  # the very input frames
    n2 = live.post({"bypass": False, "strength": 0.5})
    live.wait_frames(n2 + 6)
    assert live.out[n2 + 2].image is not live.sent[live.out[n2 + 2].index].image
    state = live.state()
    assert (state["bypass"], state["strength"], state["style"]) == (False, 0.5, "angry")


def test_the_source_can_be_left_to_auto(live: LiveRun) -> None:
    n = live.post({"from": "auto"})
    live.wait_frames(n + 20)
    state = live.state()
    assert state["from"] == "auto" and state["source_style"] == "happy"  # the clip is happy
    n = live.post({"from": {"happy": 1}})
    live.wait_frames(n + 2)
    assert live.state()["from"] == "happy"


def _malformed() -> list[tuple[str, str, Any, dict[str, str]]]:
    js = {"Content-Type": "application/json"}
    return [
        ("POST", "/state", "{", js),                                   # bad JSON
        ("POST", "/state", "[1, 2]", js),                              # not an object
        ("POST", "/state", '"angry"', js),                             # a bare string
        ("POST", "/state", '{"colour": "red"}', js),                   # unknown key
        ("POST", "/state", '{"style": "sleepy"}', js),                 # unknown style
        ("POST", "/state", '{"style": 3}', js),                        # wrong type
        ("POST", "/state", '{"style": "angry:-1"}', js),               # negative weight
        ("POST", "/state", '{"style": {"angry": 0}}', js),             # weights sum to 0
        ("POST", "/state", '{"from": "bored"}', js),                   # unknown source
        ("POST", "/state", '{"strength": "1"}', js),                   # a string for a number
        ("POST", "/state", '{"strength": -0.5}', js),                  # out of range
        ("POST", "/state", '{"strength": NaN}', js),                   # not JSON's number
        ("POST", "/state", '{"bypass": "yes"}', js),                   # not a bool
        ("POST", "/state", '{"style": "sad", "strength": true}', js),  # half good: none applied
        ("POST", "/state", '{"style": "sad", "x": ' + "1" * 5000 + "}", js),  # huge body
        ("POST", "/state", "[" * 2000 + "]" * 2000, js),               # nested too deep
        ("POST", "/state", b"\xff\xfe{}", js),                         # not UTF-8
        ("POST", "/state", '{"style": "sad"}', {"Content-Type": "text/plain"}),  # not JSON type
        ("GET", "/../../etc/passwd", None, {}),                        # path traversal
        ("GET", "/%2e%2e/%2e%2e/etc/passwd", None, {}),                # encoded traversal
        ("GET", "/style.css/../../pyproject.toml", None, {}),          # through an asset
        ("GET", "/admin", None, {}),                                   # unknown path
        ("DELETE", "/state", None, {}),                                # method
        ("GET", "/state", None, {"Host": "evil.example:80"}),          # DNS rebinding
    ]


def test_malformed_requests_are_4xx_with_one_line_and_change_nothing(
        live: LiveRun, capfd: pytest.CaptureFixture[str]) -> None:
    before = {k: v for k, v in live.state().items() if k != "stats"}
    pending_before = live.restyler.control.requested()
    n = len(live.out)
    cases = _malformed()
    assert len(cases) >= 20
    for method, path, body, headers in cases:
        status, text = live.request(method, path, body, headers)
        assert 400 <= status < 500, (method, path, status, text)
        line = text.decode()
        assert line.endswith("\n") and line.count("\n") == 1 and len(line) < 200, line
    after = {k: v for k, v in live.state().items() if k != "stats"}
    assert after == before
    assert live.restyler.control.requested() is pending_before  # not even re-requested
    live.wait_frames(n + 3)
    assert "Traceback" not in capfd.readouterr().err


def test_broken_http_is_4xx_and_quiet(live: LiveRun, capfd: pytest.CaptureFixture[str]) -> None:
    before = live.restyler.control.requested()
    for raw in (b"\x00\x01garbage\r\n\r\n",
                b"GET /state HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: -5\r\n\r\n",
                b"GET /" + b"a" * 10000 + b" HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n",
                b"POST /state HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                b"Transfer-Encoding: chunked\r\n\r\n2000\r\n" + b"x" * 0x2000 + b"\r\n0\r\n\r\n"):
        with socket.create_connection(("127.0.0.1", live.server.port), timeout=5) as s:
            s.sendall(raw)
            head = s.recv(64)
        assert head.split(b" ")[1].startswith(b"4"), head
    assert live.restyler.control.requested() is before
    assert "Traceback" not in capfd.readouterr().err


def test_a_client_that_disconnects_mid_stream_costs_nothing(
        live: LiveRun, capfd: pytest.CaptureFixture[str]) -> None:
    port = live.server.port
    sock = socket.create_connection(("127.0.0.1", port), timeout=5)
    sock.sendall(b"GET /stream.mjpg HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
    got = b""
    while got.count(b"--espaceframe") < 3:
        got += sock.recv(65536)
    assert b"multipart/x-mixed-replace" in got and b"\xff\xd8" in got  # JPEG start
    # A reset, not a polite close: the worst a browser tab can do.
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    sock.close()
    time.sleep(0.2)
    encoded = live.stage.slot.encoded
    n = len(live.out)
    live.wait_frames(n + 10)
    assert live.stage.slot.encoded == encoded  # nobody watches: nothing is encoded
    assert live.server.active == 0
    status, _ = live.request("GET", "/state")
    assert status == 200
    assert "Traceback" not in capfd.readouterr().err


def test_at_most_8_clients_at_once(live: LiveRun) -> None:
    socks = []
    try:
        for _ in range(8):
            s = socket.create_connection(("127.0.0.1", live.server.port), timeout=5)
            s.sendall(b"GET /stream.mjpg HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
            s.recv(100)
            socks.append(s)
        status, text = live.request("GET", "/state")
        assert status == 503 and b"too many clients" in text
    finally:
        for s in socks:
            s.close()
    deadline = time.perf_counter() + 5
    while live.server.active and time.perf_counter() < deadline:
        time.sleep(0.02)
    assert live.request("GET", "/state")[0] == 200


def test_preview_and_page(live: LiveRun) -> None:
    status, jpeg = live.request("GET", "/preview.jpg")
    assert status == 200 and jpeg[:2] == b"\xff\xd8"
    # Polled as fast as a client can: at most 10 encodes a second (the stream runs at 25).
    encoded, t0 = live.stage.slot.encoded, time.perf_counter()
    for _ in range(40):
        assert live.request("GET", "/preview.jpg")[0] == 200
    took = time.perf_counter() - t0
    assert live.stage.slot.encoded - encoded <= 10 * took + 1
    for path, marker in (("/", b"id=\"styles\""), ("/view", b"stream.mjpg"),
                         ("/app.js", b"preview.jpg"), ("/style.css", b".styles")):
        status, body = live.request("GET", path)
        assert status == 200 and marker in body, path
        assert b"http://" not in body and b"https://" not in body  # no CDN
    state = live.state()
    assert state["styles"] == list(live.restyler.styles)
    assert state["stats"]["fps"] > FPS / 3 and state["stats"]["frames"] > 0


def test_every_input_frame_comes_out_once_in_order_with_its_timestamp(live: LiveRun) -> None:
    live.finish()
    assert live.error is None
    sent = [live.sent[i] for i in sorted(live.sent)]
    assert [(f.index, f.pts, f.time_base) for f in live.out] == \
        [(f.index, f.pts, f.time_base) for f in sent]
    assert live.stats is not None and live.stats.dropped == 0


def test_a_token_is_needed_off_loopback(images: list[np.ndarray], model: Any) -> None:
    with LiveRun(images[:5], model, style="happy", source="happy", host="0.0.0.0",
                 max_frames=5) as run:
        token = run.server.token
        assert token and token in run.server.url
        assert run.request("GET", "/state")[0] == 403
        assert run.request("GET", "/state?token=wrong")[0] == 403
        status, body = run.request("GET", f"/state?token={token}")
        assert status == 200 and json.loads(body)["style"] == "happy"
        status, _ = run.request("POST", "/state", {"style": "sad"},
                                {"X-Espace-Token": token})
        assert status == 200
        assert run.request("POST", "/state", {"style": "angry"})[0] == 403
        assert run.restyler.control.requested().target.argmax() == 3  # sad, not angry
