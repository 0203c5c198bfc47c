"""Build the shipped ``models/default`` from synthetic-actor takes of the ``alice`` passage.

Deterministic: the takes are rendered with fixed seeds (the synthetic actor's frames are
byte-identical for a seed) and the trainer is deterministic, so running this again gives the
same files. Run from a checkout, with the synth extra installed::

    pip install -e '.[synth]'
    python tools/build_default_model.py            # writes models/default
    python tools/build_default_model.py --out DIR  # somewhere else
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from espace_live.synth.clip import render_clip  # noqa: E402
from espace_live.train import Take, TrainOptions, train  # noqa: E402

STYLES = ("neutral", "happy", "angry", "sad", "surprised")
SEED = 2002  # the paper's year
MAX_BYTES = 10_000_000


def build(out: Path, *, styles: tuple[str, ...] = STYLES, passage: str = "alice",
          actor: str | None = None, options: TrainOptions | None = None) -> dict:
    """Render one take per style (of ``actor``, default the astronaut) and train ``out`` from
    them (with ``options``, default the trainer's); returns the manifest."""
    with tempfile.TemporaryDirectory(prefix="espace-default-") as tmp:
        takes = []
        for i, style in enumerate(styles):
            path = Path(tmp) / f"{style}.mp4"
            print(f"rendering {actor or 'astronaut'} {style} …", file=sys.stderr)
            render_clip(path, style=style, passage=passage, seed=SEED + i, actor=actor)
            takes.append(Take(style, path))
        manifest = train(takes, out, options=options or TrainOptions(basis_dtype="float16"),
                         progress=lambda m: print(m, file=sys.stderr))
    size = sum(f.stat().st_size for f in out.iterdir())
    if size > MAX_BYTES:
        raise SystemExit(f"{out} is {size} bytes, over the {MAX_BYTES} budget")
    print(f"wrote {out} ({size / 1e6:.2f} MB)", file=sys.stderr)
    return manifest


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "models" / "default")
    args = parser.parse_args()
    build(args.out)


if __name__ == "__main__":
    main()
