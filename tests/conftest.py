"""Shared fixtures: test media made once per session with PyAV, and a CLI runner."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np
import pytest

# The suite runs numba's own dispatchers, and no test process builds the kernels ahead of time
# as it exits (tests/test_aot.py builds and runs them on purpose).
os.environ.setdefault("ESPACE_LIVE_AOT", "0")

from espace_live.media.testclip import read_index, write_test_clip

ROOT = Path(__file__).resolve().parent.parent

# The tables loading a model builds are cached per user (espace_live.prepared); the tests keep
# theirs apart from the user's own, shared by every test (and subprocess) of the session.
os.environ.setdefault("ESPACE_LIVE_CACHE_DIR", tempfile.mkdtemp(prefix="espace-prepared-"))


@pytest.fixture(scope="session")
def media(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder of test clips, made once per session."""
    d = tmp_path_factory.mktemp("media")
    write_test_clip(d / "clip.mp4", size=(320, 240), frames=45)  # H.264 + AAC
    write_test_clip(d / "clip.nut", size=(320, 240), frames=45)
    write_test_clip(d / "flac.mkv", size=(320, 240), frames=30, audio_codec="flac")
    vfr = [0, 3000, 4500, 9000, 18000, 19500, 21000, 30000, 33000, 45000, 46500, 60000]
    write_test_clip(
        d / "vfr.mkv", size=(320, 240), frames=len(vfr), pts=vfr, time_base=Fraction(1, 90000)
    )
    (d / "notes.txt").write_text("this is not a video\n" * 50)
    return d


@dataclass
class Probe:
    """What a clip holds, read back with PyAV (times in seconds)."""

    video_times: list[float]
    audio_times: list[float]
    audio_bytes: list[bytes]
    indices: list[int]
    size: tuple[int, int]
    audio_codec: str | None


def probe(path: str | Path) -> Probe:
    """Demux and decode a clip: presentation times of every packet, audio bytes, frame indices."""
    vt: list[float] = []
    at: list[float] = []
    ab: list[bytes] = []
    with av.open(str(path)) as c:
        acodec = c.streams.audio[0].codec_context.name if c.streams.audio else None
        vs = c.streams.video[0]
        size = (vs.codec_context.width, vs.codec_context.height)
        for pk in c.demux():
            if pk.size == 0 or pk.pts is None:
                continue
            t = float(pk.pts * pk.time_base)
            if pk.stream.type == "video":
                vt.append(t)
            elif pk.stream.type == "audio":
                at.append(t)
                ab.append(bytes(pk))
    with av.open(str(path)) as c:
        idx = [read_index(f.to_ndarray(format="rgb24")) for f in c.decode(video=0)]
    return Probe(sorted(vt), at, ab, idx, size, acodec)


def relative(times: Sequence[float], origin: float) -> np.ndarray:
    return np.asarray(times) - origin


@pytest.fixture(scope="session")
def cli_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def run_cli(
    args: Sequence[str],
    *,
    env: dict[str, str],
    stdin: Any = None,
    timeout: float = 120,
    input: bytes | None = None,
) -> subprocess.CompletedProcess[bytes]:
    """Run ``python -m espace_live ARGS`` and capture its output."""
    return subprocess.run(
        [sys.executable, "-m", "espace_live", *args],
        env=env,
        stdin=stdin,
        input=input,
        capture_output=True,
        timeout=timeout,
        check=False,
    )


TRAIN_STYLES = ("neutral", "happy", "angry")


@pytest.fixture(scope="session")
def synthetic_takes(tmp_path_factory: pytest.TempPathFactory) -> list[Any]:
    """Three synthetic-actor takes of the short ``piper`` passage, one per style."""
    pytest.importorskip("espeakng_loader")
    from espace_live.synth.clip import render_clip
    from espace_live.train import Take

    d = tmp_path_factory.mktemp("takes")
    takes = []
    for i, style in enumerate(TRAIN_STYLES):
        path = d / f"{style}.mp4"
        render_clip(path, style=style, passage="piper", seed=11 + i)
        takes.append(Take(style, path))
    return takes


@pytest.fixture(scope="session")
def trained_model(synthetic_takes: list[Any],
                  tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """A model folder trained on :func:`synthetic_takes` (content dimension 8)."""
    from espace_live.train import TrainOptions, train

    out = tmp_path_factory.mktemp("model") / "m"
    result = train(synthetic_takes, out, options=TrainOptions(content_dim=8))
    return out, result


@pytest.fixture(scope="session")
def test_clip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A happy clip of an unseen passage, with its neutral --as truth beside it."""
    pytest.importorskip("espeakng_loader")
    from espace_live.synth.clip import render_clip

    path = tmp_path_factory.mktemp("clip") / "happy.mp4"
    render_clip(path, style="happy", text="Bob bought a big blue map.", seed=5,
                as_styles=["neutral"])
    return path
