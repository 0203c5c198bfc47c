"""Donors from model folders and donor banks (learn.donors), and the shipped bank."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from espace_live.errors import ModelError
from espace_live.learn.donors import (
    BANK_ARRAYS,
    BANK_MANIFEST,
    donor_from_model,
    is_bank,
    load_donors,
    save_bank,
)
from espace_live.learn.transfer import NEUTRAL, carry_donor
from espace_live.model import load_model
from espace_live.resources import model_path
from espace_live.train import DONOR_OPTIONS


def test_a_bank_gives_back_the_donor_it_was_written_from(tmp_path: Path) -> None:
    m = load_model(None)
    donor = donor_from_model(m, name="astro")
    save_bank([donor], tmp_path / "bank", about={"about": "a test"})
    assert is_bank(tmp_path / "bank") and not is_bank(m.path)
    (back,) = load_donors(tmp_path / "bank")
    assert back.name == "astro" and back.styles == donor.styles
    assert back.bundle == donor.bundle and back.gains == donor.gains
    np.testing.assert_array_equal(back.W, donor.W)
    np.testing.assert_allclose(back.appearance.Ps, donor.appearance.Ps, atol=1e-3)
    assert back.appearance.ref_size == donor.appearance.ref_size
    # The same change comes out of both (the bank keeps the bases in float16, as the folder).
    rng = np.random.default_rng(1)
    pts = m.appearance.ref_shape[None] * 2 + rng.normal(0, 0.5, (12, m.appearance.n_points, 2))
    tex = np.full((12, m.appearance.n_pixels, 3), 120, np.float32)
    a = carry_donor(donor, pts, tex, person=m.appearance.sampler)
    b = carry_donor(back, pts, tex, person=m.appearance.sampler)
    for style in a:
        np.testing.assert_allclose(a[style][0], b[style][0], atol=1e-2)
        np.testing.assert_allclose(a[style][1], b[style][1], atol=1e-3)


def test_a_model_folder_is_one_donor() -> None:
    (d,) = load_donors(load_model(None).path)
    assert d.name == "default" and NEUTRAL in d.styles
    assert d.W.shape[1] == d.bundle * d.appearance.K


@pytest.mark.parametrize("damage", ["format", "arrays"])
def test_a_broken_bank_is_refused_in_one_line(tmp_path: Path, damage: str) -> None:
    bank = save_bank([donor_from_model(load_model(None))], tmp_path / "bank")
    if damage == "format":
        meta = json.loads((bank / BANK_MANIFEST).read_text())
        meta["format"] = "something else"
        (bank / BANK_MANIFEST).write_text(json.dumps(meta))
    else:
        (bank / BANK_ARRAYS).write_bytes(b"not a zip")
    with pytest.raises(ModelError, match="not a readable donor bank") as err:
        load_donors(bank)
    assert "\n" not in str(err.value)


def test_a_donor_without_a_neutral_style_is_refused() -> None:
    import dataclasses

    d = donor_from_model(load_model(None))
    bad = dataclasses.replace(d, styles=tuple(s.upper() for s in d.styles))
    with pytest.raises(ModelError, match="needs a 'neutral' style"):
        carry_donor(bad, np.zeros((3, d.appearance.n_points, 2)), np.zeros((3, 1, 3)),
                    person=d.appearance.sampler)


def test_the_shipped_bank_holds_every_synthetic_actor_in_under_10_mb() -> None:
    from espace_live.synth.actors import ACTORS

    folder = model_path("donors")
    size = sum(f.stat().st_size for f in folder.iterdir())
    assert size < 10_000_000
    donors = load_donors(folder)
    assert sorted(d.name for d in donors) == sorted(ACTORS)
    meta = json.loads((folder / BANK_MANIFEST).read_text())
    for d, entry in zip(donors, meta["donors"], strict=True):
        assert set(d.styles) == {"neutral", "happy", "angry", "sad", "surprised"}
        assert entry["source"]["photo"] and entry["source"]["passage"] == "alice"
        # Trained as a donor is (train.DONOR_OPTIONS), not as the product trainer's default.
        assert d.appearance.Ks == DONOR_OPTIONS.shape_modes
