"""Paths of the files shipped with the package (the top-level ``models/`` folder).

In a wheel, ``models/`` is installed as ``espace_live/models``; in a source checkout (editable
install or ``PYTHONPATH``) it sits beside the package. Both are found here, so nothing else in the
package needs to know which.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def models_dir() -> Path:
    """Return the folder that holds the shipped models.

    Returns
    -------
    Path
        ``espace_live/models`` inside an installed wheel, else ``<checkout>/models``.
    """
    installed = Path(str(resources.files("espace_live"))) / "models"
    if installed.is_dir():
        return installed
    return Path(__file__).resolve().parent.parent / "models"


def model_path(*parts: str) -> Path:
    """Return the path of a shipped file, e.g. ``model_path("face", "detector.onnx")``."""
    return models_dir().joinpath(*parts)
