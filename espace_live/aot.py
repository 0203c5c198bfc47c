"""The run path's numba kernels compiled ahead of time into one extension module.

A restyling command spent ≈ 0.7 s of its start-up in numba alone, even with every kernel in
numba's cache: importing numba (≈ 0.3 s), its typing registries, and loading each kernel from
the cache (docs/method.md, "Start-up"). The kernels a restyle calls are the same every run, so
they are compiled once more, ahead of time, by ``numba.pycc`` into an extension module kept in
the user's cache, and a later run imports that module (a few milliseconds) and never imports
numba at all.

- **What**: every kernel signature a short restyle of the shipped demo clip calls (the
  eigen-tracker, the synthesis, the landmarker's crop warp), with the options each kernel is
  declared with and the GIL released as ``nogil=True`` releases it, for this machine's CPU.
- **Where**: ``<cache>/aot`` beside the prepared tables (:func:`espace_live.prepared.cache_dir`;
  ``ESPACE_LIVE_CACHE_DIR`` moves both), a folder of the user's own: a module holds code that is
  run. The module's name carries a key of this package's source, NumPy's and Python's versions
  and the CPU, so a changed line, an upgrade or another machine sharing the home never runs
  stale code.
- **When**: ``espace-live run`` and ``demo``, restyling without a module for their key, start
  the build as they exit (detached, at low priority, one at a time; :func:`schedule`), unless
  a C compiler or setuptools is missing. A program using the Python API builds nothing
  behind its back. ``python -m espace_live.aot build`` does it at once.
  ``ESPACE_LIVE_AOT=0`` turns both off (numba's own cache then serves, as before).
- **Safety**: a compiled function does not check its arguments, so each one is called only
  with arguments numba itself would type exactly as the signature it was compiled for (dtype,
  dimensions, layout, read-only and aligned flags, scalar types); anything else goes to numba's
  own dispatcher, compiled or cached as without this module (:class:`espace_live.kernels`).
"""

from __future__ import annotations

import atexit
import functools
import hashlib
import importlib.util
import json
import os
import platform
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Export", "build", "built", "enabled", "folder", "load", "private_dir", "schedule",
           "uid"]

#: Bumped when the module's layout or the argument checks change.
FORMAT = 1
#: Frames of the demo clip the signature-collecting restyle pushes.
WORKLOAD_FRAMES = 24
#: A build lock older than this is taken for a build that died.
LOCK_STALE_S = 900.0
#: Modules kept in one cache (for as many installs or versions sharing it).
KEEP = 4

#: Scalar types as numba types a Python value (``typeof``): the value types that give each.
_SCALARS: dict[str, tuple[type, ...]] = {
    "float64": (float, np.float64),
    "float32": (np.float32,),
    "int64": (int, np.int64),
    "int32": (np.int32,),
    "uint8": (np.uint8,),
    "bool": (bool, np.bool_),
}

Check = Callable[[Any], int]
#: One compiled signature of a kernel: how well a call's arguments match it (2 exactly, 1 safely,
#: 0 not), and the function.
Export = tuple[Callable[[tuple[Any, ...]], int], Callable[..., Any]]


def enabled() -> bool:
    """Whether modules compiled ahead of time are used and built (``ESPACE_LIVE_AOT``)."""
    return os.environ.get("ESPACE_LIVE_AOT", "1").strip().lower() not in ("0", "off", "no", "")


def folder() -> Path | None:
    """Where the modules are kept, or None with the cache turned off."""
    from espace_live.prepared import cache_dir

    base = cache_dir()
    return None if base is None else base / "aot"


def uid() -> int:
    """This process's user id (0 where the platform has none)."""
    return os.getuid() if hasattr(os, "getuid") else 0


def private_dir(path: Path) -> bool:
    """Whether ``path`` exists (made if need be) as this user's alone: nobody else may have put
    code there."""
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = path.stat()
    except OSError:
        return False
    return st.st_uid == uid() and not st.st_mode & 0o077


def _cpu() -> str:
    """What identifies this CPU's instruction set (the module is compiled for the host's)."""
    try:
        text = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return f"{platform.machine()}|{platform.processor()}"
    keep = [ln for ln in text.splitlines()
            if ln.split(":")[0].strip() in ("model name", "flags", "Features", "CPU part")]
    return "\n".join(sorted(set(keep)))


@functools.lru_cache(maxsize=1)
def key() -> str:
    """The key of this package's source, NumPy, Python and the CPU: a module's name carries it."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256(f"{FORMAT}|{sys.version}|{np.__version__}|{platform.machine()}|".encode())
    h.update(_cpu().encode())
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:20]


def built(where: Path | None = None) -> bool:
    """Whether the module for this source is in ``where`` (default :func:`folder`)."""
    where = where or folder()
    return where is not None and _paths(where, key())[1].exists()


def _module_name(k: str) -> str:
    return f"espace_live_aot_{k}"


def _paths(where: Path, k: str) -> tuple[Path, Path]:
    name = _module_name(k)
    return (where / f"{name}{sysconfig.get_config_var('EXT_SUFFIX') or '.so'}",
            where / f"{name}.json")


# -- loading -----------------------------------------------------------------------------------


def _check(spec: Sequence[Any]) -> Check:
    """The check of one argument against one compiled argument type: 2 where numba's ``typeof``
    gives exactly that type, 1 where the compiled code is still right for the value (an array
    of any layout for an ``A`` one, a writeable array for a read-only one), 0 otherwise."""
    kind = spec[0]
    if kind == "array":
        dtype, ndim, layout = np.dtype(spec[1]), int(spec[2]), str(spec[3])
        readonly, aligned = bool(spec[4]), bool(spec[5])

        def array(a: Any) -> int:
            if type(a) is not np.ndarray or a.dtype != dtype or a.ndim != ndim:
                return 0
            f = a.flags
            if f.aligned != aligned or (not readonly and not f.writeable):
                return 0
            got = "C" if f.c_contiguous else "F" if f.f_contiguous else "A"
            if got != layout and layout != "A":
                return 0
            return 2 if got == layout and f.writeable != readonly else 1

        return array
    if kind == "scalar":
        accepted = _SCALARS[spec[1]]
        return lambda a: 2 * (type(a) in accepted)
    if kind == "tuple":
        n, accepted = int(spec[1]), _SCALARS[spec[2]]
        return lambda a: 2 * (type(a) is tuple and len(a) == n
                              and all(type(x) in accepted for x in a))
    raise ValueError(f"unknown argument kind {kind!r}")


def _matcher(specs: Sequence[Sequence[Any]]) -> Callable[[tuple[Any, ...]], int]:
    checks = tuple(_check(s) for s in specs)
    n = len(checks)

    def matches(args: tuple[Any, ...]) -> int:
        """2: numba would type the arguments exactly so; 1: the code is right for them; 0."""
        if len(args) != n:
            return 0
        level = 2
        for c, a in zip(checks, args, strict=True):
            level = min(level, c(a))
            if not level:
                return 0
        return level

    return matches


def load() -> dict[str, tuple[Export, ...]] | None:
    """The compiled kernels by name (``module.qualname``), or None where there is no module for
    this source (or it is turned off, or not the user's own)."""
    if not enabled():
        return None
    where = folder()
    if where is None or not where.is_dir():
        return None
    so, manifest = _paths(where, key())
    if not so.exists() or not manifest.exists() or not private_dir(where):
        return None
    try:
        st = so.stat()
        if st.st_uid != uid() or st.st_mode & 0o022:
            return None
        entries = json.loads(manifest.read_text())["exports"]
        spec = importlib.util.spec_from_file_location(_module_name(key()), so)
        if spec is None or spec.loader is None:
            return None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        out: dict[str, list[Export]] = {}
        for e in entries:
            out.setdefault(e["kernel"], []).append((_matcher(e["args"]),
                                                    getattr(module, e["symbol"])))
    except Exception:  # a damaged or foreign module: numba's own cache serves instead
        return None
    return {k: tuple(v) for k, v in out.items()}


# -- building ----------------------------------------------------------------------------------


def toolchain() -> str | None:
    """Why a module cannot be built here (no C compiler, no setuptools), or None."""
    if importlib.util.find_spec("setuptools") is None:
        return "setuptools is not installed"
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    if shutil.which(cc) is None and shutil.which("cc") is None:
        return f"no C compiler ({cc}) on PATH"
    return None


def _spec_of(t: Any) -> list[Any] | None:
    """The argument check of a numba type, or None for a kind the checks do not cover."""
    from numba.core import types
    from numba.np.numpy_support import as_dtype

    if isinstance(t, types.Array):
        return ["array", as_dtype(t.dtype).str, t.ndim, t.layout, not t.mutable, bool(t.aligned)]
    if isinstance(t, (types.Integer, types.Float, types.Boolean)) and str(t) in _SCALARS:
        return ["scalar", str(t)]
    if isinstance(t, types.UniTuple) and str(t.dtype) in _SCALARS:
        return ["tuple", t.count, str(t.dtype)]
    return None


def _workload() -> None:
    """A short restyle of the shipped demo clip, every way the run path calls the kernels."""
    import itertools

    from espace_live.face.landmarker import load_kernels
    from espace_live.media.frames import Frame
    from espace_live.media.source import open_source
    from espace_live.resources import model_path
    from espace_live.restyle import Restyler

    load_kernels()
    with open_source(str(model_path("demo") / "demo_happy.mp4")) as src:
        frames = [f for f in itertools.islice((x for x in src if isinstance(x, Frame)),
                                              WORKLOAD_FRAMES)]
    for lookahead, inplace in ((None, True), (0, False)):
        r = Restyler(None, style="neutral", source_style="happy", lookahead=lookahead,
                     inplace=inplace, warn=lambda _m: None)
        try:
            r.prepare()
            for f in frames:
                r.push(Frame(f.image.copy(), f.pts, f.time_base, f.index))
            r.flush()
        finally:
            r.close()


def _compile(out: Path, k: str) -> int:
    """Run the workload with numba's dispatchers, then compile what it called into ``out``."""
    import numba.pycc.compiler as pycc_compiler
    from numba.core.codegen import AOTCPUCodegen
    from numba.core.cpu import FastMathOptions
    from numba.pycc import CC

    from espace_live import kernels

    _workload()
    cc = CC(_module_name(k))
    cc.output_dir = str(out)
    cc.target_cpu = "host"  # as numba's JIT compiles: for this CPU
    cc.verbose = False
    options: dict[Any, dict[str, Any]] = {}
    exports: list[dict[str, Any]] = []
    for name, (fn, opts, dispatcher) in sorted(kernels.registry().items()):
        for i, sig in enumerate(getattr(dispatcher, "nopython_signatures", [])):
            specs = [_spec_of(t) for t in sig.args]
            if any(s is None for s in specs):
                continue
            symbol = f"k{len(exports)}_{i}"
            cc.export(symbol, sig)(fn)
            options[fn] = opts
            exports.append({"kernel": name, "symbol": symbol, "args": specs})
    if not exports:
        raise RuntimeError("the workload called no kernel")
    original = pycc_compiler.compile_extra

    def compile_extra(typingctx: Any, targetctx: Any, func: Any, args: Any, return_type: Any,
                      flags: Any, locals: Any, **kw: Any) -> Any:
        flags.release_gil = True  # what nogil=True does for a dispatcher
        fm = options.get(func, {}).get("fastmath")
        if fm:
            flags.fastmath = FastMathOptions(fm)
        return original(typingctx, targetctx, func, args, return_type, flags, locals, **kw)

    def host_features(self: Any) -> str:
        # The host's own instruction-set features, as numba's JIT compiles with: the CPU's
        # model name alone may imply some a virtual machine does not offer.
        return str(self._get_host_cpu_features())

    features = AOTCPUCodegen._customize_tm_features
    pycc_compiler.compile_extra = compile_extra  # type: ignore[assignment]
    AOTCPUCodegen._customize_tm_features = host_features  # type: ignore[method-assign]
    try:
        cc.compile()
    finally:
        pycc_compiler.compile_extra = original
        AOTCPUCodegen._customize_tm_features = features  # type: ignore[method-assign]
    _, manifest = _paths(out, k)
    manifest.write_text(json.dumps({"format": FORMAT, "exports": exports}, indent=1))
    return len(exports)


def build(*, where: Path | None = None, quiet: bool = False) -> Path:
    """Build the module for this source now, in a child process, and return its path.

    Raises
    ------
    RuntimeError
        Where it cannot be built (no compiler, a cache that is not the user's own, or the
        compile failed), saying why.
    """
    dest = where or folder()
    if dest is None:
        raise RuntimeError("the cache is turned off (ESPACE_LIVE_CACHE_DIR)")
    why = toolchain()
    if why:
        raise RuntimeError(f"cannot compile ahead of time: {why}")
    if not private_dir(dest):
        raise RuntimeError(f"{dest} is not a folder of this user's own")
    env = {**os.environ, "ESPACE_LIVE_AOT": "0"}
    cmd = [sys.executable, "-m", "espace_live.aot", "_compile", str(dest)]
    done = subprocess.run(cmd, env=env, capture_output=quiet, text=True, check=False)
    if done.returncode != 0:
        tail = (done.stderr or "").strip().splitlines()[-1:] if quiet else []
        raise RuntimeError("compiling ahead of time failed" + (f": {tail[0]}" if tail else ""))
    return _paths(dest, key())[0]


def _compile_into(dest: Path) -> None:
    k = key()
    with tempfile.TemporaryDirectory(prefix="aot-", dir=dest) as tmp:
        n = _compile(Path(tmp), k)
        so, manifest = _paths(Path(tmp), k)
        final_so, final_manifest = _paths(dest, k)
        os.chmod(so, 0o700)
        # The module first, then the manifest that makes it used: a reader never sees a
        # manifest without its module.
        os.replace(so, final_so)
        os.replace(manifest, final_manifest)
    _prune(dest)
    print(f"espace-live: {n} kernel signatures compiled ahead of time into {final_so}",
          file=sys.stderr)


def _prune(dest: Path) -> None:
    """Keep the :data:`KEEP` most recently built modules: several installs (or versions) may
    share one cache, and each must not delete the others' module."""
    built = sorted(dest.glob("espace_live_aot_*.json"), key=lambda p: p.stat().st_mtime,
                   reverse=True)
    for manifest in built[KEEP:]:
        for f in dest.glob(f"{manifest.stem}.*"):
            f.unlink(missing_ok=True)


_scheduled = False


def schedule() -> None:
    """Build the module in the background when this process exits, if there is none for this
    source and it can be built (once per process; one build at a time per cache)."""
    global _scheduled
    if _scheduled or not enabled():
        return
    from espace_live import kernels

    if kernels.ahead_of_time() or toolchain() is not None:
        return
    _scheduled = True
    atexit.register(_spawn)


def _spawn() -> None:
    dest = folder()
    if dest is None or not private_dir(dest):
        return
    lock = dest / "build.lock"
    try:
        if lock.exists() and time.time() - lock.stat().st_mtime < LOCK_STALE_S:
            return
        lock.write_text(str(os.getpid()))
        subprocess.Popen(
            [sys.executable, "-m", "espace_live.aot", "_background", str(dest)],
            env={**os.environ, "ESPACE_LIVE_AOT": "0"}, stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    except OSError:
        pass


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["_compile"]:
        _compile_into(Path(args[1]))
        return 0
    if args[:1] == ["_background"]:
        dest = Path(args[1])
        try:
            if hasattr(os, "nice"):
                os.nice(10)
            _compile_into(dest)
        finally:
            (dest / "build.lock").unlink(missing_ok=True)
        return 0
    if args[:1] == ["build"]:
        try:
            build()
        except RuntimeError as exc:
            print(f"espace-live: {exc}", file=sys.stderr)
            return 1
        return 0
    print("usage: python -m espace_live.aot build", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
