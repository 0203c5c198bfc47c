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
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import numba
from numba.core import config as _config

__all__ = ["fallback_cache_dir", "kernel"]

F = TypeVar("F", bound=Callable[..., Any])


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


# Before any kernel is called: numba looks for BLAS when it first loads one.
_blas_alone()


def fallback_cache_dir() -> Path:
    """The folder :func:`kernel` caches in when numba finds no writable place of its own."""
    return Path(tempfile.gettempdir()) / f"espace-live-{_uid()}" / "numba"


def _uid() -> int:
    return os.getuid() if hasattr(os, "getuid") else 0


def _private(folder: Path) -> bool:
    """Whether ``folder`` exists (made if need be) as this user's alone: nobody else may have
    put code there."""
    try:
        folder.mkdir(mode=0o700, exist_ok=True)
        st = folder.stat()
    except OSError:
        return False
    return st.st_uid == _uid() and not st.st_mode & 0o077


def kernel(**options: Any) -> Callable[[F], F]:
    """``numba.njit(cache=True, nogil=True, **options)``, cached wherever it can be.

    Parameters
    ----------
    **options
        More numba options (``fastmath``, ``inline``).
    """

    def wrap(fn: F) -> F:
        compiled = _cached(fn, options)
        if compiled is None:
            folder = fallback_cache_dir()
            if _private(folder.parent):
                with _cache_dir(folder):
                    compiled = _cached(fn, options)
        return compiled if compiled is not None else numba.njit(nogil=True, **options)(fn)

    return wrap


def _cached(fn: F, options: dict[str, Any]) -> F | None:
    """The cached kernel, or None where numba finds no folder it can write."""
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
    config: Any = _config  # numba sets its options at import: mypy sees none of them
    before = config.CACHE_DIR
    config.CACHE_DIR = str(path)
    try:
        yield
    finally:
        config.CACHE_DIR = before
