"""onnxruntime sessions shared by the process (espace_live.face.sessions)."""

from __future__ import annotations

import threading
import time

import pytest

from espace_live.face import identity, landmarker, sessions


def test_landmarkers_and_identity_models_share_their_sessions() -> None:
    a, b = landmarker.FaceLandmarker(), landmarker.FaceLandmarker(tracking=True)
    assert a._det is b._det and a._lmk is b._lmk
    assert landmarker.FaceLandmarker(threads=2)._det is not a._det  # other options, other one
    assert identity.session() is identity.session()


def test_a_caller_waits_for_the_session_another_thread_is_making() -> None:
    made: list[int] = []
    started = threading.Event()

    def slow() -> object:
        started.set()
        time.sleep(0.2)
        made.append(1)
        return object()

    got: list[object] = []
    t = threading.Thread(target=lambda: got.append(sessions.shared("test-slow", slow)))
    t.start()
    started.wait()
    mine = sessions.shared("test-slow", lambda: made.append(2) or object())
    t.join()
    assert made == [1] and got == [mine]


def test_a_failed_make_is_not_kept() -> None:
    def broken() -> object:
        raise OSError("no such model")

    with pytest.raises(OSError, match="no such model"):
        sessions.shared("test-broken", broken)
    assert sessions.shared("test-broken", lambda: "fixed") == "fixed"


def test_warming_makes_the_sessions_a_landmarker_then_gets() -> None:
    sessions.warm()
    deadline = time.monotonic() + 30
    while not all(k in sessions._made and sessions._made[k].done()
                  for k in (("landmarker", "detector.onnx", 1), ("identity", identity.MODEL_FILE))):
        assert time.monotonic() < deadline
        time.sleep(0.01)
    assert landmarker.FaceLandmarker()._det is sessions._made[
        ("landmarker", "detector.onnx", 1)].result()
