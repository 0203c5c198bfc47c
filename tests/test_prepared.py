"""The on-disk cache of what loading a model builds (espace_live.prepared)."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from espace_live import prepared
from espace_live.face.warp import TextureSampler, build_sampler
from espace_live.model import load_model


@pytest.fixture()
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    d = tmp_path / "cache"
    monkeypatch.setenv("ESPACE_LIVE_CACHE_DIR", str(d))
    return d


def _square() -> tuple[np.ndarray, np.ndarray]:
    pts = np.array([[2, 2], [30, 2], [30, 25], [2, 25]], np.float32)
    return pts, np.array([[0, 1, 2], [0, 2, 3]], np.int32)


def _assert_same(a: object, b: object, path: str = "") -> None:
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray), path
        assert a.dtype == b.dtype and a.shape == b.shape, path
        # numba compiles a read-only or differently laid out array as another type
        assert (a.flags.writeable, a.flags.c_contiguous, a.flags.f_contiguous) == (
            b.flags.writeable, b.flags.c_contiguous, b.flags.f_contiguous), path
        assert np.array_equal(a, b, equal_nan=True), path
    elif dataclasses.is_dataclass(a):
        assert type(a) is type(b), path
        for f in dataclasses.fields(a):
            _assert_same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    elif isinstance(a, tuple):
        assert isinstance(b, tuple) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{path}[{i}]")
    else:
        assert type(a) is type(b) and a == b, (path, a, b)


def test_a_second_call_reads_back_what_the_first_built(cache: Path) -> None:
    pts, tris = _square()
    calls = []

    def build(points: np.ndarray, triangles: np.ndarray, *, size: tuple[int, int]
              ) -> TextureSampler:
        calls.append(1)
        return build_sampler(points, triangles, size=size)

    first = prepared.memoised(build, pts, tris, size=(33, 28))
    second = prepared.memoised(build, pts, tris, size=(33, 28))
    assert len(calls) == 1 and len(list(cache.glob("build-*.npz"))) == 1
    _assert_same(first, second)
    assert second is not first


def test_other_arguments_are_another_entry(cache: Path) -> None:
    pts, tris = _square()
    a = prepared.memoised(build_sampler, pts, tris, size=(33, 28))
    b = prepared.memoised(build_sampler, pts + 1, tris, size=(34, 29))
    assert len(list(cache.glob("*.npz"))) == 2 and a.size != b.size


def test_the_eigen_trackers_model_comes_back_identical(cache: Path) -> None:
    from espace_live.face.tracker import build_tracker_model

    app = load_model(None).appearance
    kw = dict(ref_shape=app.ref_shape, ref_size=app.ref_size, triangles=app.triangles,
              shape_modes=app.Ps, shape_var=app.shape_var, tex_mean=app.g0, tex_modes=app.Pg,
              ws=app.ws, wg=app.wg)
    built = prepared.memoised(build_tracker_model, **kw)
    read = prepared.memoised(build_tracker_model, **kw)
    _assert_same(build_tracker_model(**kw), read)
    _assert_same(built, read)


@pytest.mark.parametrize("damage", [b"", b"not a zip at all", b"PK\x03\x04broken"])
def test_a_damaged_entry_is_built_again_and_replaced(cache: Path, damage: bytes) -> None:
    pts, tris = _square()
    prepared.memoised(build_sampler, pts, tris, size=(33, 28))
    (entry,) = cache.glob("*.npz")
    entry.write_bytes(damage)
    again = prepared.memoised(build_sampler, pts, tris, size=(33, 28))
    _assert_same(build_sampler(pts, tris, size=(33, 28)), again)
    assert entry.stat().st_size > 1000  # written anew


def test_a_read_only_cache_folder_still_gives_the_result(cache: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    pts, tris = _square()
    prepared.memoised(build_sampler, pts, tris, size=(33, 28))

    def refuse(*args: object, **kwargs: object) -> None:
        raise PermissionError(13, "Read-only file system")

    # (chmod cannot make a folder read-only for root, which CI may be.)
    monkeypatch.setattr(prepared.tempfile, "mkstemp", refuse)
    read = prepared.memoised(build_sampler, pts, tris, size=(33, 28))  # what is there is read
    new = prepared.memoised(build_sampler, pts + 1, tris, size=(34, 29))  # built, not kept
    assert read.n_pixels > 0 and new.size == (34, 29) and len(list(cache.glob("*.npz"))) == 1


def test_an_unwritable_cache_path_still_gives_the_result(tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    monkeypatch.setenv("ESPACE_LIVE_CACHE_DIR", str(blocker / "cache"))  # under a file
    pts, tris = _square()
    assert prepared.memoised(build_sampler, pts, tris, size=(33, 28)).n_pixels > 0


@pytest.mark.parametrize("value", ["", "off"])
def test_the_cache_can_be_turned_off(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                     value: str) -> None:
    monkeypatch.setenv("ESPACE_LIVE_CACHE_DIR", value)
    monkeypatch.chdir(tmp_path)
    assert prepared.cache_dir() is None
    pts, tris = _square()
    assert prepared.memoised(build_sampler, pts, tris, size=(33, 28)).n_pixels > 0
    assert not list(tmp_path.rglob("*.npz"))


def test_the_default_folder_follows_xdg(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("ESPACE_LIVE_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert prepared.cache_dir() == tmp_path / "espace-live" / "prepared"


def test_the_folder_keeps_to_its_limit_oldest_first(cache: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    pts, tris = _square()
    prepared.memoised(build_sampler, pts, tris, size=(33, 28))
    (old,) = cache.glob("*.npz")
    os.utime(old, (1, 1))
    monkeypatch.setattr(prepared, "LIMIT_BYTES", int(old.stat().st_size * 1.5))
    prepared.memoised(build_sampler, pts + 1, tris, size=(34, 29))
    left = list(cache.glob("*.npz"))
    assert len(left) == 1 and left[0] != old


def test_what_the_cache_cannot_hold_is_returned_unchanged(cache: Path) -> None:
    assert prepared.memoised(lambda n: {"n": n}, 3) == {"n": 3}
    assert prepared.memoised(lambda o: o, object) is object  # an argument it cannot key
    assert not list(cache.glob("*.npz"))


def test_a_warm_start_imports_no_scipy_package(cache: Path) -> None:
    # What loading builds needs scipy.ndimage and scipy.spatial (≈ 0.3 s to import); read back
    # from the cache, a restyle needs neither, nor scipy.linalg (numba's BLAS check finds the
    # one extension module it needs loaded alone: espace_live.kernels).
    code = ("import sys, numpy as np; from espace_live.restyle import Restyler;"
            "from espace_live.media.frames import Frame;"
            "r = Restyler(None, style='neutral', source_style='happy', warn=lambda m: None);"
            "r.prepare(); img = np.full((240, 320, 3), 90, np.uint8);"
            "[r.push(Frame(img, i, None, i), points=r.model.appearance.ref_shape * 1.0)"
            " for i in range(3)]; r.flush();"
            "print(sorted(m for m in ('scipy.ndimage', 'scipy.spatial', 'scipy.linalg')"
            " if m in sys.modules))")
    env = {**os.environ, "ESPACE_LIVE_CACHE_DIR": str(cache)}
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           check=True, env=env).stdout.strip() for _ in range(2)]
    assert runs[0] != "[]", "the first run builds (the test would prove nothing)"
    assert runs[1] == "[]"
