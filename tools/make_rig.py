"""Compute a synthetic actor's rig: espace_live/synth/data/<actor>_rig.npz.

Runs our landmarker once on the actor's undeformed photograph (``synth.actors``) and stores its 468
points, a ring of anchor points around the head and along the canvas border (so the whole photo
warps smoothly), and a fixed triangulation over all of them in which no triangle spans the
inner-lip gap (the mouth stays a hole the renderer fills with its own interior).

Usage: ``python tools/make_rig.py [ACTOR …]`` (from the repository root; default every actor
whose rig is missing).
"""

from __future__ import annotations

import sys

import numpy as np
from scipy.spatial import Delaunay

from espace_live.face import mesh
from espace_live.face.landmarker import FaceLandmarker
from espace_live.face.mesh import point_in_polygon
from espace_live.synth.actors import ACTORS, actor_photo, get_actor

PAD = 256  # canvas padding around the photo, pixels on every side


def main() -> None:
    names = sys.argv[1:] or [a for a in ACTORS if not get_actor(a).rig_path.exists()]
    for name in names:
        make_rig(name)


def make_rig(name: str) -> None:
    actor = get_actor(name)
    out = actor.rig_path
    image = np.ascontiguousarray(actor_photo(name))
    faces = FaceLandmarker(min_face=0).detect(image)
    if len(faces) != 1:
        raise SystemExit(f"expected one face in the {name} photo, found {len(faces)}")
    lm = faces[0].landmarks.astype(np.float64)
    h, w = image.shape[:2]
    oval = lm[mesh.REGIONS["face_oval"]]
    centre = oval.mean(axis=0)
    ring1 = centre + 1.5 * (oval - centre)
    ring2 = centre + 2.2 * (oval[::2] - centre)
    # Border of the padded canvas, in photo coordinates.
    xs = np.linspace(-PAD, w - 1 + PAD, 7)
    ys = np.linspace(-PAD, h - 1 + PAD, 7)
    border = np.concatenate(
        [
            np.stack([xs, np.full(7, -PAD)], 1),
            np.stack([xs, np.full(7, h - 1 + PAD)], 1),
            np.stack([np.full(5, -PAD), ys[1:-1]], 1),
            np.stack([np.full(5, w - 1 + PAD), ys[1:-1]], 1),
        ]
    )
    anchors = np.concatenate([ring1, ring2, border])
    kinds = np.concatenate(
        [np.full(len(ring1), 1), np.full(len(ring2), 2), np.full(len(border), 3)]
    )
    pts = np.concatenate([lm, anchors])
    # Open the mouth before triangulating so no triangle joins the upper to the lower lip.
    iod = float(mesh.iod(lm))
    inner = mesh.REGIONS["inner_lips"]
    mouth_y = float(lm[inner, 1].mean())
    lower_lip = set(
        int(i) for i in np.concatenate([inner, mesh.REGIONS["outer_lips"]]) if lm[i, 1] > mouth_y
    )
    opened = pts.copy()
    for i in range(len(lm)):
        # Everything below the mouth line and within the face oval's width moves down.
        if i in lower_lip or (lm[i, 1] > mouth_y + 1.0 and abs(lm[i, 0] - centre[0]) < 0.9 * iod):
            opened[i, 1] += 0.15 * iod
    tri = Delaunay(opened).simplices.astype(np.int32)
    tri = tri[~point_in_polygon(opened[tri].mean(axis=1), opened[inner])]
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    tri = tri[np.abs(cross) > 1e-6]
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        out,
        landmarks=lm.astype(np.float32),
        anchors=anchors.astype(np.float32),
        anchor_kind=kinds.astype(np.int8),
        triangles=tri,
        image_size=np.array([w, h], np.int64),
        pad=np.array(PAD, np.int64),
    )
    print(f"wrote {out}: {len(lm)} landmarks, {len(anchors)} anchors, {len(tri)} triangles")


if __name__ == "__main__":
    main()
