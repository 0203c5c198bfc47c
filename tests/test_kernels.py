"""Compiling the numba kernels where nothing of the install can be written (espace_live.kernels).

Root writes anywhere, so these tests drop its ``CAP_DAC_OVERRIDE`` for the child process
(``setpriv``): file permissions then hold for it as for any user.
"""

from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
import textwrap
from pathlib import Path

import av
import pytest

from espace_live.kernels import fallback_cache_dir


def _honouring_permissions() -> list[str]:
    """The command prefix under which this user's process is refused what permissions refuse."""
    if os.geteuid() != 0:
        return []
    if shutil.which("setpriv") is None:
        pytest.skip("running as root without setpriv: permissions cannot be made to hold")
    return ["setpriv", "--bounding-set=-dac_override,-dac_read_search"]


def _env(home: Path, tmp: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(HOME=str(home), XDG_CACHE_HOME=str(home / ".cache"), TMPDIR=str(tmp))
    return env


def _locked(path: Path) -> Path:
    """A folder nobody may write (its owner included once the override is dropped)."""
    path.mkdir(parents=True, exist_ok=True)
    path.chmod(0o555)
    return path


def _writable_again(*paths: Path) -> None:
    for p in paths:
        for d in [p, *[q for q in p.rglob("*") if q.is_dir()]]:
            d.chmod(0o755)


def _cached_files(folder: Path) -> set[str]:
    return {p.name for p in folder.rglob("*.nbi")} | {p.name for p in folder.rglob("*.nbc")}


def test_a_kernel_compiles_where_no_cache_can_be_written(tmp_path: Path) -> None:
    prefix = _honouring_permissions()
    pkg = tmp_path / "ro"
    pkg.mkdir()
    (pkg / "summed.py").write_text(textwrap.dedent("""
        import numpy as np
        from espace_live.kernels import kernel

        @kernel()
        def total(x):
            s = 0.0
            for v in x:
                s += v
            return s

        print(total(np.arange(10.0)))
    """))
    _locked(pkg)
    home = _locked(tmp_path / "home")  # a home the user cannot write: numba's own places fail
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    run = [*prefix, sys.executable, "-c", "import sys; sys.path.insert(0, sys.argv[1]); "
           "import summed", str(pkg)]
    try:
        got = subprocess.run(run, env=_env(home, tmp), capture_output=True, text=True,
                             timeout=300)
        assert got.returncode == 0, got.stderr
        assert got.stdout.strip() == "45.0"
        uid = os.getuid()
        cache = tmp / f"espace-live-{uid}" / "numba"
        assert _cached_files(cache), "the kernel was cached in the private temporary folder"
        assert (tmp / f"espace-live-{uid}").stat().st_mode & 0o777 == 0o700
        assert not list(pkg.rglob("*.nbi"))
        # Not even a private temporary folder: compiled uncached, and it still runs.
        _locked(tmp)
        got = subprocess.run(run, env=_env(home, tmp), capture_output=True, text=True,
                             timeout=300)
        assert got.returncode == 0, got.stderr
        assert got.stdout.strip() == "45.0"
    finally:
        _writable_again(pkg, home, tmp)


def test_the_fallback_folder_is_per_user() -> None:
    assert str(os.getuid() if hasattr(os, "getuid") else 0) in fallback_cache_dir().parent.name


@pytest.mark.slow
def test_a_wheel_installed_read_only_runs_and_caches_per_user(tmp_path: Path,
                                                                test_clip: Path) -> None:
    # The "from a wheel installed into a fresh venv": the dependencies come from this
    # environment's site-packages (a .pth after the venv's own), the package from the wheel.
    prefix = _honouring_permissions()
    repo = Path(__file__).resolve().parents[1]
    wheels = tmp_path / "wheels"
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w",
                            str(wheels), str(repo)], capture_output=True, text=True, timeout=600)
    assert built.returncode == 0, built.stderr
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    py = venv / "bin" / "python"
    own = Path(subprocess.run([str(py), "-c", "import site; print(site.getsitepackages()[0])"],
                              capture_output=True, text=True, check=True).stdout.strip())
    (own / "zz_deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    wheel = next(wheels.glob("espace_live-*.whl"))
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                    "--target", str(own), str(wheel)], check=True, timeout=300)
    installed = own / "espace_live"
    assert (installed / "kernels.py").exists()
    for d in [installed, *[q for q in installed.rglob("*") if q.is_dir()]]:
        d.chmod(0o555)
    home = tmp_path / "home"
    home.mkdir()
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = _env(home, tmp)
    env["ESPACE_LIVE_CACHE_DIR"] = str(home / "prepared")
    cmd = [*prefix, str(py), "-m", "espace_live", "run", str(test_clip), "--style", "neutral",
           "--from", "happy"]
    try:
        # (from elsewhere than the checkout: ``-m`` puts the working folder first on the path)
        first = subprocess.run([*cmd, "-o", str(tmp_path / "a.mp4")], env=env, cwd=tmp,
                               capture_output=True, text=True, timeout=600)
        assert first.returncode == 0, first.stderr
        where = subprocess.run([str(py), "-c", "import espace_live; print(espace_live.__file__)"],
                               env=env, cwd=tmp, capture_output=True, text=True,
                               check=True).stdout
        assert where.startswith(str(installed)), where
        assert not list(installed.rglob("*.nbi")), "nothing is written into the install"
        cache = home / ".cache" / "numba"
        kept = _cached_files(cache)
        assert kept, "the kernels are cached in the user's own cache"
        second = subprocess.run([*cmd, "-o", str(tmp_path / "b.mp4")], env=env, cwd=tmp,
                                capture_output=True, text=True, timeout=600)
        assert second.returncode == 0, second.stderr
        assert _cached_files(cache) == kept, "the second run loads them, compiling nothing new"
        frames = [sum(1 for _ in av.open(str(p)).decode(video=0))
                  for p in (test_clip, tmp_path / "a.mp4", tmp_path / "b.mp4")]
        assert frames[0] == frames[1] == frames[2]
    finally:
        _writable_again(installed)
