"""Tables built from a model once and kept on disk between runs.

Loading a model builds its texture samplers, the synthesis mesh and the eigen-tracker's
prepared matrices. Each is a pure function of the model's arrays and of this package's code, so
:func:`memoised` keeps its result in a per-user cache, keyed by both, and the next run reads it
back instead of building it (and importing what building needs: SciPy). The cache is only a
speed-up: a read-only or full disk, a damaged file or a cache turned off all fall back to
building, with the same result.

Where: ``$ESPACE_LIVE_CACHE_DIR`` if set (empty or ``off``: no cache), else
``$XDG_CACHE_HOME/espace-live/prepared``, else ``~/.cache/espace-live/prepared``. The folder
keeps at most :data:`LIMIT_BYTES`; the least recently used entries go first.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import importlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")

#: Bumped when the file layout changes (a change of the builders' code needs no bump: their
#: source is part of the key).
FORMAT = 1
#: The cache folder's size limit.
LIMIT_BYTES = 512 * 2**20
#: The package folders and modules whose source is in every key: the builders and what they
#: call (a changed line there must not read back a table built by the old code).
_KEYED_SOURCES = ("face", "synthesis.py", "prepared.py")
_SPEC = "__spec__"


def cache_dir() -> Path | None:
    """The cache folder, or None when the cache is turned off (``ESPACE_LIVE_CACHE_DIR``)."""
    env = os.environ.get("ESPACE_LIVE_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("", "off", "0", "none") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "espace-live" / "prepared"


def memoised(build: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """``build(*args, **kwargs)``, read from the cache when the same call was built before.

    Parameters
    ----------
    build : callable
        A pure function of its arguments (ndarrays, numbers, strings, tuples of them) that
        returns a frozen dataclass of ndarrays and numbers (nested dataclasses and tuples too).

    Returns
    -------
    The built object; ndarrays keep their dtype, layout and writeable flag (numba compiles a
    read-only or differently laid out array as a different type).
    """
    folder = cache_dir()
    if folder is None:
        return build(*args, **kwargs)
    try:
        key = _key(build, args, kwargs)
    except TypeError:
        return build(*args, **kwargs)
    path = folder / f"{build.__name__}-{key}.npz"
    obj = _read(path)
    if obj is not None:
        with contextlib.suppress(OSError):
            os.utime(path)  # least recently used goes first
        return obj
    obj = build(*args, **kwargs)
    try:
        _write(path, obj)
        _prune(folder)
    except (OSError, TypeError):
        pass  # not cacheable here (read-only, full) or of a kind the file cannot hold
    return obj


# -- key ---------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _source_digest() -> bytes:
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for name in _KEYED_SOURCES:
        p = root / name
        files = sorted(p.rglob("*.py")) if p.is_dir() else [p]
        for f in files:
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.digest()


def _key(build: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any]) -> str:
    h = hashlib.sha256()
    h.update(f"{FORMAT}|{np.__version__}|{build.__module__}.{build.__qualname__}|".encode())
    h.update(_source_digest())
    for v in args:
        _hash_value(h, v)
    for k in sorted(kwargs):
        h.update(f"|{k}=".encode())
        _hash_value(h, kwargs[k])
    return h.hexdigest()[:32]


def _hash_value(h: Any, v: Any) -> None:
    if isinstance(v, np.ndarray):
        a = np.ascontiguousarray(v)
        h.update(f"a{a.dtype.str}{a.shape}{v.flags.c_contiguous}{v.flags.writeable}".encode())
        h.update(a.tobytes())
    elif isinstance(v, (tuple, list)):
        h.update(f"t{len(v)}(".encode())
        for x in v:
            _hash_value(h, x)
        h.update(b")")
    elif v is None or isinstance(v, (bool, int, float, str, np.generic)):
        h.update(f"v{type(v).__name__}:{v!r}".encode())
    else:
        raise TypeError(f"cannot key a {type(v).__name__}")


# -- file --------------------------------------------------------------------------------------


def _encode(obj: Any, arrays: dict[str, np.ndarray]) -> Any:
    if isinstance(obj, np.ndarray):
        if not (obj.flags.c_contiguous or obj.flags.f_contiguous) or obj.dtype.hasobject:
            raise TypeError("only contiguous arrays of plain dtypes are cached")
        name = f"a{len(arrays)}"
        arrays[name] = obj
        return {"a": name, "w": bool(obj.flags.writeable)}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        cls = type(obj)
        if not cls.__module__.startswith("espace_live."):
            raise TypeError(f"{cls.__qualname__} is not one of this package's")
        fields = {f.name: _encode(getattr(obj, f.name), arrays)
                  for f in dataclasses.fields(obj) if f.init}
        return {"d": f"{cls.__module__}:{cls.__qualname__}", "f": fields}
    if isinstance(obj, tuple):
        return {"t": [_encode(x, arrays) for x in obj]}
    if isinstance(obj, np.generic):
        return {"n": obj.dtype.str, "v": obj.item()}
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return {"v": obj}
    raise TypeError(f"cannot cache a {type(obj).__name__}")


def _decode(spec: Any, arrays: Any) -> Any:
    if "a" in spec:
        a = arrays[spec["a"]]
        if not spec["w"]:
            a.setflags(write=False)
        return a
    if "d" in spec:
        module, _, qualname = str(spec["d"]).partition(":")
        if not module.startswith("espace_live."):
            raise ValueError("not one of this package's classes")
        found: Any = importlib.import_module(module)
        for part in qualname.split("."):
            found = getattr(found, part)
        if not (isinstance(found, type) and dataclasses.is_dataclass(found)):
            raise ValueError(f"{qualname} is not a dataclass")
        factory: Callable[..., Any] = found
        return factory(**{k: _decode(v, arrays) for k, v in spec["f"].items()})
    if "t" in spec:
        return tuple(_decode(x, arrays) for x in spec["t"])
    if "n" in spec:
        return np.dtype(spec["n"]).type(spec["v"])
    return spec["v"]


def _write(path: Path, obj: Any) -> None:
    arrays: dict[str, np.ndarray] = {}
    spec = _encode(obj, arrays)
    arrays[_SPEC] = np.frombuffer(json.dumps(spec).encode(), np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)  # type: ignore[arg-type]
        os.replace(tmp, path)  # readers see the whole file or none
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _read(path: Path) -> Any | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        spec = json.loads(arrays.pop(_SPEC).tobytes().decode())
        return _decode(spec, arrays)
    except FileNotFoundError:
        return None
    except Exception:  # whatever is wrong with a cache file, building mends it
        # A damaged or foreign file (truncated, an older layout, a class since changed).
        with contextlib.suppress(OSError):
            path.unlink()
        return None


def _prune(folder: Path) -> None:
    entries = []
    for p in folder.glob("*.npz"):
        try:
            st = p.stat()
        except OSError:
            continue
        entries.append((st.st_mtime, st.st_size, p))
    total = sum(size for _, size, _ in entries)
    for _, size, p in sorted(entries, key=lambda e: e[0]):
        if total <= LIMIT_BYTES:
            break
        try:
            p.unlink()
            total -= size
        except OSError:
            pass
