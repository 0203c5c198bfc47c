"""Shipped files are found in a checkout and in an installed wheel alike."""

from __future__ import annotations

from espace_live import resources


def test_models_dir_exists_and_paths_resolve() -> None:
    d = resources.models_dir()
    assert d.is_dir()
    assert resources.model_path("face", "x.onnx") == d / "face" / "x.onnx"
