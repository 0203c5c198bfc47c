"""espace-live: change the apparent facial expression of a speaker, live, on a CPU.

The Python API (DESIGN §3.4)::

    from espace_live import Frame, load_model, Restyler
    model = load_model(None)                     # the shipped default
    r = Restyler(model, style="neutral", source_style="auto")
    out = r.push(Frame(image, pts, time_base))   # [] while the look-ahead fills
    out += r.flush()
"""

from __future__ import annotations

import os as _os

# OpenBLAS's worker threads spin while they wait: beside our decode and encode threads and the
# numba kernels on two cores they made small linear algebra up to 30× slower (an 8035×50 SVD of
# the tracker's set-up: 40 ms on one thread, 0.2–1.2 s on two while the machine was busy). The
# per-frame products are small, so one thread loses nothing. A user's own setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

from typing import Any  # noqa: E402

from espace_live.errors import EspaceError  # noqa: E402
from espace_live.media.frames import Frame  # noqa: E402

__all__ = ["EspaceError", "Frame", "Restyler", "load_model"]
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    # The model and restyler pull in onnxruntime and numba kernels: load them on first use, so
    # that `import espace_live` (and the command line's start-up) stays light.
    if name == "load_model":
        from espace_live.model import load_model

        return load_model
    if name == "Restyler":
        from espace_live.restyle import Restyler

        return Restyler
    raise AttributeError(f"module 'espace_live' has no attribute {name!r}")
