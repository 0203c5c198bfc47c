"""The run path's kernels compiled ahead of time (espace_live.aot, espace_live.kernels).

One module is built per test session the way a user's first restyle builds it: a restyling
process with no module for this source starts the build as it exits. The other tests run child
processes against it (the suite itself runs with ``ESPACE_LIVE_AOT=0``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from espace_live import aot

pytestmark = pytest.mark.skipif(aot.toolchain() is not None,
                                reason=f"cannot compile ahead of time: {aot.toolchain()}")

#: A restyle of the demo clip's first frames: the outputs, and whether numba was imported.
RESTYLE = textwrap.dedent("""
    import itertools, sys
    import numpy as np
    from espace_live import kernels
    from espace_live.media.frames import Frame
    from espace_live.media.source import open_source
    from espace_live.resources import model_path
    from espace_live.restyle import Restyler
    with open_source(str(model_path("demo") / "demo_happy.mp4")) as src:
        frames = list(itertools.islice((f for f in src if isinstance(f, Frame)), 12))
    r = Restyler(None, style="neutral", source_style="happy", warn=lambda m: None)
    r.prepare()
    outs = [o.image for f in frames for o in r.push(f)] + [o.image for o in r.flush()]
    r.close()
    np.save(sys.argv[1], np.stack(outs))
    print(kernels.ahead_of_time(), "numba" in sys.modules)
""")


def _env(cache: Path, *, ahead: bool) -> dict[str, str]:
    return {**os.environ, "ESPACE_LIVE_CACHE_DIR": str(cache),
            "ESPACE_LIVE_AOT": "1" if ahead else "0"}


def _python(code: str, *args: str, env: dict[str, str]) -> str:
    done = subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True,
                          text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout.strip()


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A cache holding the module, built as the first restyling command exits."""
    from espace_live.resources import model_path

    folder = tmp_path_factory.mktemp("aot-cache")
    folder.chmod(0o700)
    assert _python(RESTYLE, str(folder / "first.npy"), env=_env(folder, ahead=True)) == \
        "False True"
    # The Python API builds nothing behind its caller's back ...
    assert not (folder / "aot").exists() or not any((folder / "aot").iterdir())
    # ... the command does, as it exits.
    done = subprocess.run(
        [sys.executable, "-m", "espace_live", "run", str(model_path("demo") / "demo_happy.mp4"),
         "-o", str(folder / "first.mp4"), "--style", "neutral", "--from", "happy"],
        env=_env(folder, ahead=True), capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    manifest = aot._paths(folder / "aot", aot.key())[1]
    deadline = time.monotonic() + 240
    while not (manifest.exists() and not (folder / "aot" / "build.lock").exists()):
        assert time.monotonic() < deadline, "the background build did not finish"
        time.sleep(0.5)
    return folder


def test_the_first_restyle_builds_the_module_and_the_next_runs_without_numba(
        cache: Path, tmp_path: Path) -> None:
    ahead, jit = tmp_path / "ahead.npy", tmp_path / "jit.npy"
    assert _python(RESTYLE, str(ahead), env=_env(cache, ahead=True)) == "True False"
    assert _python(RESTYLE, str(jit), env=_env(cache, ahead=False)) == "False True"
    a, b = np.load(ahead), np.load(jit).astype(np.int16)
    assert a.shape == b.shape and len(a) == 12
    # The same kernels, compiled once more: the fused warp's reassociated sums (fastmath) are
    # vectorised a little differently, which rounds a handful of values the other way
    # (measured: 5 of 11 million, by 1) and nothing else.
    diff = np.abs(a - b)
    assert diff.max() <= 1 and np.count_nonzero(diff) <= 1e-5 * diff.size
    np.testing.assert_array_equal(np.load(cache / "first.npy"), b)
    manifest = json.loads(aot._paths(cache / "aot", aot.key())[1].read_text())
    kernels = {e["kernel"] for e in manifest["exports"]}
    assert "espace_live.face._tracker_kernels.fit_level" in kernels
    assert "espace_live.face._warp_kernels._warp_blend_kernel" in kernels


def test_arguments_matching_no_signature_go_to_numba(cache: Path) -> None:
    code = textwrap.dedent("""
        import sys
        import numpy as np
        from espace_live.face import _warp_kernels as W
        tex = np.arange(12, dtype=np.float32).reshape(4, 3)
        index = np.array([[0, 1, -1], [3, 2, 1]], np.int32)
        dense = np.zeros((2, 3, 4), np.float32)
        W._scatter_texture(tex, index, dense, 3)
        before = "numba" in sys.modules
        other = np.zeros((2, 3, 4), np.float32)
        W._scatter_texture(tex.astype(np.float64), index, other, 3)   # float64: not compiled
        strided = np.zeros((2, 3, 8), np.float32)[:, :, ::2]          # not contiguous
        W._scatter_texture(tex, index, strided, 3)
        tex.flags.writeable = False   # read-only: numba types it otherwise; not compiled
        fixed = np.zeros((2, 3, 4), np.float32)
        W._scatter_texture(tex, index, fixed, 3)
        same = all(np.array_equal(dense, x) for x in (other, strided, fixed))
        print(type(W._scatter_texture).__name__, before, "numba" in sys.modules, same,
              float(dense[1, 2, 1]))
    """)
    assert _python(code, env=_env(cache, ahead=True)) == "AheadKernel False True True 4.0"


def test_a_compiled_signature_serves_arguments_its_code_is_right_for(cache: Path) -> None:
    code = textwrap.dedent("""
        import sys
        import numpy as np
        from espace_live.face._tracker_kernels import texture_params
        from espace_live import kernels
        k = kernels.registry()["espace_live.face._tracker_kernels.texture_params"][2]
        readonly = [m for m, _ in k.exports]
        print(len(readonly), "numba" in sys.modules)
    """)
    n, imported = _python(code, env=_env(cache, ahead=True)).split()
    assert int(n) >= 1 and imported == "False"
    # The check itself: a writeable array passes a read-only signature (safely), a read-only
    # one never passes a writeable signature, and an A-layout signature takes any layout.
    ro = aot._check(["array", "<f4", 2, "C", True, True])
    rw = aot._check(["array", "<f4", 2, "C", False, True])
    any_layout = aot._check(["array", "<f4", 2, "A", False, True])
    a = np.zeros((3, 4), np.float32)
    frozen = a.copy()
    frozen.flags.writeable = False
    assert (ro(a), ro(frozen), rw(a), rw(frozen)) == (1, 2, 2, 0)
    assert (any_layout(a[:, ::2]), any_layout(a), rw(a[:, ::2])) == (2, 1, 0)
    assert rw(a.astype(np.float64)) == 0 and rw(a[None]) == 0


def test_a_compiled_kernel_lets_other_threads_run(cache: Path) -> None:
    code = textwrap.dedent("""
        import sys, threading
        import numpy as np
        from espace_live.face.landmarker import _fixed_point_map
        n = 3000
        xy, alpha = np.empty((n, n, 2), np.int16), np.empty((n, n), np.uint16)
        inv = np.array([[1.01, 0.02, 3.0], [0.01, 0.99, 2.0], [1e-6, 2e-6, 1.0]])
        started, done, count = threading.Event(), threading.Event(), 0
        def work():
            started.set()
            for _ in range(3):
                _fixed_point_map(inv, xy, alpha)
            done.set()
        t = threading.Thread(target=work)
        t.start()
        started.wait()
        while not done.is_set():
            count += 1
        t.join()
        print("numba" in sys.modules, count)
    """)
    numba_imported, count = _python(code, env=_env(cache, ahead=True)).split()
    assert numba_imported == "False"
    # Holding the GIL through three calls of ~0.1 s each, the loop would barely advance.
    assert int(count) > 100_000


def test_a_module_not_the_users_own_alone_is_not_loaded(cache: Path,
                                                        monkeypatch: pytest.MonkeyPatch,
                                                        tmp_path: Path) -> None:
    copy = tmp_path / "cache"
    (copy / "aot").mkdir(parents=True)
    copy.chmod(0o700)
    (copy / "aot").chmod(0o700)
    for p in (cache / "aot").glob("espace_live_aot_*"):
        (copy / "aot" / p.name).write_bytes(p.read_bytes())
        (copy / "aot" / p.name).chmod(0o700)
    monkeypatch.setenv("ESPACE_LIVE_CACHE_DIR", str(copy))
    monkeypatch.setenv("ESPACE_LIVE_AOT", "1")
    assert aot.load() is not None
    so = aot._paths(copy / "aot", aot.key())[0]
    so.chmod(0o770)  # others in the group could have replaced it
    assert aot.load() is None
    so.chmod(0o700)
    (copy / "aot").chmod(0o755)  # the folder is not private
    assert aot.load() is None
    (copy / "aot").chmod(0o700)
    monkeypatch.setenv("ESPACE_LIVE_AOT", "0")
    assert aot.load() is None


def test_a_build_keeps_other_installs_modules(tmp_path: Path) -> None:
    for i in range(6):
        for suffix in (".json", ".cpython-311-x86_64-linux-gnu.so"):
            f = tmp_path / f"espace_live_aot_{i:020d}{suffix}"
            f.write_text("x")
            os.utime(f, (1000 + i, 1000 + i))
    aot._prune(tmp_path)
    kept = sorted(p.name[:36] for p in tmp_path.glob("*.json"))
    assert kept == [f"espace_live_aot_{i:020d}" for i in range(2, 6)]
    assert len(list(tmp_path.iterdir())) == 2 * aot.KEEP
