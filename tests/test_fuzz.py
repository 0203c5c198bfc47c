"""Property-based fuzzing (hypothesis) of the three boundaries that take outside data: the
command line, the model loader and the media source. Each must answer with a result or one of
the EspaceError family (a one-line message, exit 1 or 2), never another exception."""

from __future__ import annotations

import contextlib
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from espace_live.cli import build_parser, main
from espace_live.errors import EspaceError
from espace_live.media.source import open_source
from espace_live.media.testclip import write_test_clip
from espace_live.model import load_model, seal_manifest
from espace_live.resources import model_path

# Seeded: a clean clone's CI run draws the same examples as the last run here (derandomize
# alone seeds from the test's location, which differs between checkouts).
FUZZ = settings(max_examples=60, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])

# -- the command line ---------------------------------------------------------------------------

FLAGS = ["--style", "--from", "--strength", "--lookahead", "--model", "--drop", "-f", "--codec",
         "--crf", "--preset", "--fps", "--timeout", "--texture-strength", "-o", "--absolute",
         "--passthrough", "--debug", "--quick", "--long", "--json", "--list", "--as",
         "--scenario", "--size", "--seed", "--passage", "-h"]
WORDS = st.sampled_from([*FLAGS, "run", "info", "bench", "synth", "train", "landmarks", "demo",
                         "record", "-", "null", "vcam", "neutral", "happy:0.5,angry:0.5", "auto",
                         "0", "-1", "2.5", "nan", "inf", "1e309", "x", "", "camera:99",
                         "/nonexistent/in.mp4", "udp://", "never", "oldest", "nut", "mp4"])
TEXT = st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=12)


@FUZZ
@seed(2002)
@given(st.lists(st.one_of(WORDS, TEXT), max_size=8))
def test_the_parser_accepts_or_exits_2(argv: list[str]) -> None:
    try:
        build_parser().parse_args(argv)
    except SystemExit as exc:
        assert exc.code in (0, 2)


@FUZZ
@seed(2002)
@given(argv=st.lists(st.one_of(WORDS, TEXT), max_size=6))
def test_a_command_on_a_missing_input_is_one_line(argv: list[str],
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    # Only commands that must fail on the missing input (none may run for long or need a device).
    for command in (["run", "/nonexistent/in.mp4", "-o", "null"], ["info", "/nonexistent/m"]):
        try:
            # (--debug asks for the traceback.)
            code = main([*command, *(a for a in argv if a not in ("-h", "--list", "-",
                                                                   "--debug"))])
        except SystemExit as exc:  # argparse's own exit on a bad flag
            code = exc.code  # type: ignore[assignment]
        err = capsys.readouterr().err
        assert code in (1, 2), (argv, code, err)
        assert "Traceback" not in err and "internal error" not in err, err


# -- the model loader ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def model_copy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("model") / "m"
    shutil.copytree(model_path("default"), d)
    return d


JSON = st.recursive(st.none() | st.booleans() | st.integers(-3, 10**6)
                    | st.floats(allow_nan=True) | st.text(max_size=8),
                    lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=5), c,
                                                                          max_size=3),
                    max_leaves=6)


def _paths(value: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix] if prefix else []
    if isinstance(value, dict):
        for k, v in value.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(value, list) and len(value) <= 8:
        for i, v in enumerate(value):
            out += _paths(v, (*prefix, i))
    return out


@FUZZ
@seed(2002)
@given(data=st.data())
def test_a_mutated_manifest_loads_or_is_refused(model_copy: Path, data: st.DataObject) -> None:
    original = (model_copy / "manifest.json").read_text()
    manifest = json.loads(original)
    paths = _paths(manifest)
    edits = data.draw(st.lists(st.tuples(st.sampled_from(paths), JSON, st.booleans()),
                               min_size=1, max_size=3))
    for path, value, delete in edits:
        node = manifest
        try:
            for key in path[:-1]:
                node = node[key]
            if delete and isinstance(node, dict):
                node.pop(path[-1], None)
            else:
                node[path[-1]] = value
        except (KeyError, IndexError, TypeError):
            continue
    try:
        (model_copy / "manifest.json").write_text(json.dumps(seal_manifest(manifest)))
        try:
            model = load_model(model_copy)
        except EspaceError:
            return
        from espace_live.restyle import Restyler

        with contextlib.suppress(EspaceError):
            Restyler(model, style=model.styles[0], source_style="auto")
    finally:
        (model_copy / "manifest.json").write_text(original)


@FUZZ
@seed(2002)
@given(junk=st.binary(min_size=0, max_size=64), where=st.integers(0, 10**7))
def test_corrupt_model_bytes_are_refused(model_copy: Path, junk: bytes, where: int) -> None:
    for name in ("manifest.json", "arrays.npz", "restyle.onnx"):
        f = model_copy / name
        original = f.read_bytes()
        at = where % (len(original) + 1)
        try:
            f.write_bytes(original[:at] + junk + original[at + len(junk):])
            if f.read_bytes() == original:
                continue
            try:
                load_model(model_copy)
            except EspaceError:
                continue
            # Only a manifest that still says the same (the hashes are in it) may load.
            assert name == "manifest.json"
            assert json.loads(f.read_bytes()) == json.loads(original)
        finally:
            f.write_bytes(original)


# -- media with mutated headers ------------------------------------------------------------------

@pytest.fixture(scope="module")
def clips(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("fuzzclips")
    return {ext: write_test_clip(d / f"c.{ext}", size=(64, 48), frames=6)
            for ext in ("mp4", "nut", "mkv")}


@FUZZ
@seed(2002)
@given(ext=st.sampled_from(["mp4", "nut", "mkv"]),
       edits=st.lists(st.tuples(st.integers(0, 2047), st.integers(0, 255)), min_size=1,
                      max_size=12))
def test_a_mutated_header_decodes_or_is_refused(clips: dict[str, Path], tmp_path: Path,
                                                ext: str, edits: list[tuple[int, int]]) -> None:
    data = bytearray(clips[ext].read_bytes())
    for pos, byte in edits:
        if pos < len(data):
            data[pos] = byte
    path = tmp_path / f"m.{ext}"
    path.write_bytes(bytes(data))
    try:
        with open_source(str(path)) as src:
            frames = [item for item in src if hasattr(item, "image")]
    except EspaceError:
        return
    assert all(f.image.dtype == np.uint8 and f.image.ndim == 3 for f in frames)
