"""Live settings and their blend (espace_live.control.state), the API's words (control.api)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from espace_live.control.api import ApiError, parse_address, parse_changes, state_document
from espace_live.control.state import BLEND_FRAMES, Control, as_weights, mix_text
from espace_live.errors import UsageError

STYLES = ("neutral", "happy", "angry")


def _control(**kw: object) -> Control:
    return Control(STYLES, target=np.array([1.0, 0, 0]), source=np.array([0, 1.0, 0]),
                   strength=1.0, **kw)  # type: ignore[arg-type]


def test_a_change_is_taken_between_frames_and_blends_linearly() -> None:
    c = _control()
    c.step()
    c.update(style="angry")
    assert np.allclose(c.target, [1, 0, 0])  # nothing until the next step
    seen = []
    for _ in range(BLEND_FRAMES + 2):
        c.step()
        seen.append(c.target.copy())
    a = np.array([s[2] for s in seen])
    assert np.allclose(a[:BLEND_FRAMES], np.arange(1, BLEND_FRAMES + 1) / BLEND_FRAMES)
    assert np.allclose(seen[-1], [0, 0, 1])
    assert all(np.isclose(s.sum(), 1) for s in seen)


def test_a_change_during_a_blend_starts_from_where_it_is() -> None:
    c = _control()
    c.update(style="angry")
    c.step()
    mid = c.target.copy()
    c.update(style="happy")
    c.step()
    assert np.allclose(c.target, mid + (np.array([0, 1, 0]) - mid) / BLEND_FRAMES)


def test_bypass_and_strength_multiply_and_blend() -> None:
    c = _control()
    c.update(strength=2.0, bypass=True)
    values = []
    for _ in range(BLEND_FRAMES + 1):
        c.step()
        values.append(c.strength)
    assert values[-1] == 0.0 and c.bypassed
    assert all(v > 0 for v in values[:BLEND_FRAMES - 1])
    c.update(bypass=False)
    for _ in range(BLEND_FRAMES):
        c.step()
    assert c.strength == pytest.approx(2.0) and not c.bypassed


def test_source_auto_blends_with_the_estimate() -> None:
    c = _control()
    c.update(source="auto")
    c.step()
    assert c.needs_estimate
    est = np.array([0.0, 0.0, 1.0])
    w = c.source(est)
    assert np.allclose(w, [0, 1 - 1 / BLEND_FRAMES, 1 / BLEND_FRAMES])
    with pytest.raises(ValueError):
        c.source(None)


def test_bad_values_change_nothing() -> None:
    c = _control()
    before = c.requested()
    for bad in ({"style": "sleepy"}, {"style": {"angry": -1}}, {"strength": 5},
                {"strength": float("nan")}, {"strength": True}, {"bypass": 1},
                {"style": "angry", "strength": -1}, {"source": {"happy,angry": 1}}):
        with pytest.raises(UsageError):
            c.update(**bad)  # type: ignore[arg-type]
        assert c.requested() is before


def test_mixes_in_every_form() -> None:
    w = as_weights({"happy": 3, "angry": 1}, STYLES)
    assert np.allclose(w, [0, 0.75, 0.25])
    assert np.allclose(as_weights("happy:3,angry:1", STYLES), w)
    assert np.allclose(as_weights([0, 3, 1], STYLES), w)
    assert mix_text(w, STYLES) == "happy:0.75,angry:0.25"
    assert mix_text(as_weights("angry", STYLES), STYLES) == "angry"
    assert mix_text(None, STYLES) == "auto"


def test_one_controller_beside_the_stream() -> None:
    c = _control()
    stop = threading.Event()

    def controller() -> None:
        i = 0
        while not stop.is_set():
            c.update(style=STYLES[i % 3], strength=(i % 5) / 2)
            i += 1

    t = threading.Thread(target=controller)
    t.start()
    try:
        for _ in range(3000):
            c.step()
            assert np.isclose(c.target.sum(), 1, atol=1e-5) and 0 <= c.strength <= 2
    finally:
        stop.set()
        t.join()


def test_parse_address() -> None:
    assert parse_address("8080") == ("127.0.0.1", 8080)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address("[::1]:0") == ("::1", 0)
    for bad in ("", "x", "host:", "1:99999", ":80", "a:b"):
        with pytest.raises(UsageError):
            parse_address(bad)


def test_parse_changes_and_state_document() -> None:
    assert parse_changes(b'{"style": "angry", "from": "auto", "strength": 1, "bypass": false}') \
        == {"style": "angry", "source": "auto", "strength": 1.0, "bypass": False}
    with pytest.raises(ApiError) as e:
        parse_changes(b"x" * 5000)
    assert e.value.status == 413
    doc = state_document(_control(), source_style=None, figures={"fps": float("nan")})
    assert doc["style"] == "neutral" and doc["from"] == "happy" and doc["stats"]["fps"] is None
