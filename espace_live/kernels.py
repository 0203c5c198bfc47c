"""Compiling the numba kernels: one decorator, and a cache that every install can write.

Every kernel is ``numba.njit(cache=True, nogil=True)`` (``nogil`` so that the decode and encode
threads run beside it). numba keeps the compiled code beside the source (``__pycache__``), or,
when the install is read-only, in the user's cache (``~/.cache/numba``); ``NUMBA_CACHE_DIR``
overrides both. Where none of them can be written (a read-only install run by a user without a
writable home, as a service or in a locked-down container) numba refuses to compile a cached
function at all; :func:`kernel` then caches in a per-user folder of the temporary directory
(made private to the user: a cache holds code that is run), and where even that cannot be
had, compiles without a cache (every run then pays the compilation, ≈ 20 s, instead of
failing).

Where the run path's kernels were compiled ahead of time for this source (:mod:`espace_live.aot`),
a kernel is an :class:`AheadKernel` that calls the compiled signature its arguments match, and
numba is not imported unless a call matches none.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

from espace_live import aot

__all__ = ["AheadKernel", "ahead_of_time", "fallback_cache_dir", "kernel", "registry"]

F = TypeVar("F", bound=Callable[..., Any])

#: The run path's kernels compiled ahead of time (espace_live.aot), when this source has them.
_AHEAD = aot.load()
#: Every kernel declared, by ``module.qualname``: (function, options, what ``kernel`` returned).
_REGISTRY: dict[str, tuple[Callable[..., Any], dict[str, Any], Any]] = {}


def _blas_alone() -> None:
    """Load SciPy's BLAS module by itself, before numba looks for it.

    At its first kernel numba checks that BLAS is there with ``import
    scipy.linalg.cython_blas``, which runs the whole ``scipy.linalg`` package (≈ 0.4 s of every
    start, docs/method.md "Start-up"). No kernel here calls BLAS, and the check only needs the
    extension module, which loads in a few milliseconds on its own. Where SciPy's layout is not
    the expected one nothing is done, and numba imports the package as before.
    """
    name = "scipy.linalg.cython_blas"
    if name in sys.modules or "scipy.linalg" in sys.modules:
        return
    try:
        scipy = importlib.util.find_spec("scipy")
        if scipy is None or not scipy.submodule_search_locations:
            return
        folder = Path(next(iter(scipy.submodule_search_locations))) / "linalg"
        found = sorted(folder.glob("cython_blas.*.so")) + sorted(folder.glob("cython_blas.*.pyd"))
        if not found:
            return
        spec = importlib.util.spec_from_file_location(name, found[0])
        if spec is None or spec.loader is None:
            return
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    except Exception:  # any failure leaves numba's own import to do it
        sys.modules.pop(name, None)


def fallback_cache_dir() -> Path:
    """The folder :func:`kernel` caches in when numba finds no writable place of its own."""
    return Path(tempfile.gettempdir()) / f"espace-live-{aot.uid()}" / "numba"


def kernel(**options: Any) -> Callable[[F], F]:
    """``numba.njit(cache=True, nogil=True, **options)``, cached wherever it can be.

    Where this source's kernels were compiled ahead of time (:mod:`espace_live.aot`), the
    kernel is an :class:`AheadKernel` instead, and numba is imported only if a call's arguments
    match none of its compiled signatures.

    Parameters
    ----------
    **options
        More numba options (``fastmath``, ``inline``).
    """

    def wrap(fn: F) -> F:
        name = f"{fn.__module__}.{fn.__qualname__}"
        made: Any = (AheadKernel(fn, options, _AHEAD.get(name, ())) if _AHEAD is not None
                     else _jit(fn, options))
        _REGISTRY[name] = (fn, dict(options), made)
        return made

    return wrap


def registry() -> dict[str, tuple[Callable[..., Any], dict[str, Any], Any]]:
    """Every kernel declared so far: name → (function, options, numba dispatcher or
    :class:`AheadKernel`)."""
    return dict(_REGISTRY)


def ahead_of_time() -> bool:
    """Whether this process runs kernels compiled ahead of time."""
    return _AHEAD is not None


class AheadKernel:
    """A kernel's signatures compiled ahead of time, with numba's dispatcher behind them.

    A compiled function trusts its arguments, so each call goes to the signature numba would
    type the arguments as, or else to one whose code is right for them (an ``A``-layout or
    read-only array signature given a contiguous or writeable array;
    :func:`espace_live.aot.load`); any other call, with keywords, or a kernel with no compiled
    signature, goes to the numba dispatcher, made (and numba imported) on first need. numba
    compiling another kernel that calls this one sees that dispatcher too (``_numba_type_``).
    """

    def __init__(self, fn: Callable[..., Any], options: dict[str, Any],
                 exports: tuple[aot.Export, ...]) -> None:
        functools.update_wrapper(self, fn)
        self.py_func = fn
        self.exports = exports
        self._options = options
        self._dispatcher: Any = None

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if not kwargs:
            safe = None
            for matches, compiled in self.exports:
                level = matches(args)
                if level == 2:
                    return compiled(*args)
                if level and safe is None:
                    safe = compiled
            if safe is not None:
                return safe(*args)
        return self.dispatcher(*args, **kwargs)

    @property
    def dispatcher(self) -> Any:
        """numba's own dispatcher of the kernel (cached as :func:`kernel` caches)."""
        if self._dispatcher is None:
            self._dispatcher = _jit(self.py_func, self._options)
        return self._dispatcher

    @property
    def _numba_type_(self) -> Any:
        return self.dispatcher._numba_type_


def _jit(fn: F, options: dict[str, Any]) -> F:
    import numba

    _numba_setup()
    compiled = _cached(fn, options)
    if compiled is None:
        folder = fallback_cache_dir()
        if aot.private_dir(folder.parent):
            with _cache_dir(folder):
                compiled = _cached(fn, options)
    return compiled if compiled is not None else numba.njit(nogil=True, **options)(fn)


@functools.lru_cache(maxsize=1)
def _numba_setup() -> None:
    # Before any kernel is called: numba looks for BLAS when it first loads one.
    _blas_alone()


def _cached(fn: F, options: dict[str, Any]) -> F | None:
    """The cached kernel, or None where numba finds no folder it can write."""
    import numba

    try:
        return numba.njit(cache=True, nogil=True, **options)(fn)
    except RuntimeError as exc:
        if "cannot cache" not in str(exc):
            raise
        return None


@contextlib.contextmanager
def _cache_dir(path: Path) -> Iterator[None]:
    """numba's cache folder set to ``path`` while a kernel is decorated (its locator is chosen
    then), and put back after: the host program's own cached functions are not moved."""
    from numba.core import config as _config

    config: Any = _config  # numba sets its options at import: mypy sees none of them
    before = config.CACHE_DIR
    config.CACHE_DIR = str(path)
    try:
        yield
    finally:
        config.CACHE_DIR = before
