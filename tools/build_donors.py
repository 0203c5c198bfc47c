"""Build the shipped donor bank ``models/donors`` (``espace-live train --styles-from bank``).

One donor per synthetic actor of docs/synth.md, each trained as a donor is
(``train.DONOR_OPTIONS``: the trainer's defaults with the points refined in every shape mode
and 16 shape modes kept)
on one take per style of the ``alice`` passage, rendered with the seeds ``models/default`` is
built with (so running this again gives the same bank). Averaging
several faces' styles is what keeps one face's quirks (how far its smile goes, whether its head
moves) from being carried onto a new person. Run from a checkout with the synth extra::

    pip install -e '.[synth]'
    python tools/build_donors.py            # writes models/donors
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

# build_default_model.py sits beside this script, whose folder Python puts on sys.path.
from build_default_model import MAX_BYTES, SEED, STYLES  # noqa: E402
from build_default_model import build as build_model  # noqa: E402

from espace_live.learn.donors import donor_from_model, save_bank  # noqa: E402
from espace_live.model import load_model  # noqa: E402
from espace_live.synth.actors import ACTORS, get_actor  # noqa: E402
from espace_live.train import DONOR_OPTIONS  # noqa: E402


def build(out: Path, *, actors: tuple[str, ...] = tuple(ACTORS)) -> Path:
    donors = []
    with tempfile.TemporaryDirectory(prefix="espace-donors-") as tmp:
        for name in actors:
            folder = Path(tmp) / f"model_{name}"
            build_model(folder, actor=name, options=DONOR_OPTIONS)
            donor = donor_from_model(load_model(folder), name=name)
            donors.append(dataclasses.replace(donor, source={
                "actor": name, "photo": get_actor(name).source, "passage": "alice",
                "styles": list(STYLES), "seeds": [SEED + i for i in range(len(STYLES))],
                "trainer": "espace-live train, train.DONOR_OPTIONS (points refined in every "
                           "shape mode, 16 shape modes kept)"}))
    save_bank(donors, out, about={
        "about": "styles of the synthetic actors of docs/synth.md, for a new person from one "
                 "neutral take (espace-live train --styles-from bank)",
        "built_by": "tools/build_donors.py"})
    size = sum(f.stat().st_size for f in out.iterdir())
    if size > MAX_BYTES:
        raise SystemExit(f"{out} is {size} bytes, over the {MAX_BYTES} budget")
    print(f"wrote {out} ({size / 1e6:.2f} MB, {len(donors)} donors)", file=sys.stderr)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "models" / "donors")
    args = parser.parse_args()
    build(args.out)


if __name__ == "__main__":
    main()
