"""Compute the person check's stranger bank (``person.stranger_bank``) and write it to
``models/face/strangers.npz`` with the sha256 of the embedder it was made with, so training does
not embed the same 101 faces every time. Run it after changing ``models/face/identity.onnx``.

    python tools/build_strangers.py
"""

from __future__ import annotations

import numpy as np

from espace_live.face.identity import FaceEmbedder
from espace_live.face.landmarker import FaceLandmarker
from espace_live.person import STRANGERS_FILE, _identity_sha256, stranger_bank
from espace_live.resources import model_path


def main() -> None:
    bank = stranger_bank(FaceLandmarker(tracking=False, max_faces=1), FaceEmbedder())
    out = model_path(*STRANGERS_FILE)
    np.savez_compressed(out, embeddings=bank.astype(np.float32),
                        identity_sha256=np.asarray(_identity_sha256()),
                        source=np.asarray("skimage.data.lfw_subset()[:100] and skimage.data"
                                          ".camera(), embedded by espace_live.person"
                                          ".stranger_bank"))
    print(f"wrote {out}: {len(bank)} faces")


if __name__ == "__main__":
    main()
