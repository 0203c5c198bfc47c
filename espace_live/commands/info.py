"""``espace-live info``: a model folder's styles, dimensions and training statistics."""

from __future__ import annotations

import argparse
import json
from typing import Any

from espace_live.model import load_model


def _flat(prefix: str, value: Any, out: list[tuple[str, str]]) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flat(f"{prefix}.{k}" if prefix else str(k), v, out)
    else:
        out.append((prefix, json.dumps(value) if not isinstance(value, str) else value))


def main(args: argparse.Namespace) -> int:
    model = load_model(args.model)
    m = model.manifest
    print(f"model      {model.path}")
    print(f"styles     {', '.join(model.styles)}")
    print(f"dimensions K={m['K']} (shape {m['Ks']} + texture 3x{m['Kg']}), J={m['J']}, "
          f"I={m.get('I')}, bundle={m['bundle']}")
    print(f"mesh       {len(m['mesh']['subset'])} points, {len(m['mesh']['triangles'])} "
          f"triangles, reference frame {m['mesh']['ref_size'][0]}x{m['mesh']['ref_size'][1]}")
    auto = m["auto_style"]
    print(f"auto style window {auto['window']} frames, margin {auto['margin']}")
    print(f"person check: residual threshold {m['residual_threshold']:.3f}")
    ident = m.get("identity")
    if isinstance(ident, dict):
        print(f"identity     {ident['embedder']}: accept {ident['accept']:.3f}, "
              f"keep {ident['keep']:.3f} (cosine similarity with the template)")
    else:
        print("identity     none (an older model: the residual check alone)")
    donors = m.get("training", {}).get("donors")
    if isinstance(donors, dict) and donors:
        print("carried    " + "; ".join(f"{st} from {', '.join(map(str, donors[st]))}"
                                        for st in model.styles if st in donors)
              + f" (one {m['training'].get('reference', 'neutral')} take of this person's own)")
    rows: list[tuple[str, str]] = []
    _flat("", m.get("training", {}), rows)
    for key, value in rows:
        print(f"  {key:40s} {value}")
    return 0
