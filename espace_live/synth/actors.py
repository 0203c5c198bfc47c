"""The synthetic actors (DESIGN §3.3 ``--actor``): one real photograph each, its rig, its framing
and its own style behaviour.

Every actor is a different photograph with a licence that allows it (``docs/synth.md`` lists
the sources). Its rig (``data/<name>_rig.npz``, made by ``tools/make_rig.py``) holds our
landmarker's 468 points on the photo; the deformation fields are built from them the same way
for every actor (:mod:`.rig`), so an actor differs by its face, framing, photo quality and how it
acts: :attr:`Actor.style_gain` scales how strongly each style shows, :attr:`Actor.posture`
how far its styles move the head (DESIGN §1, "Head posture belongs to the style").

Roles keep the measurements honest: ``train`` actors are the ones defaults may be tuned on,
``tune`` the second one tuning looks at, and the ``report`` actor is never tuned on — only
reported (``bench restyle``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Literal

import numpy as np

from espace_live.errors import UsageError

__all__ = ["ACTORS", "DEFAULT_ACTOR", "Actor", "actor_photo", "get_actor"]

_DATA = Path(__file__).with_name("data")

Role = Literal["train", "tune", "report"]


@dataclass(frozen=True)
class Actor:
    """One synthetic actor.

    Attributes
    ----------
    name : str
    role : {"train", "tune", "report"}
    source : str
        Where the photograph comes from and its licence.
    photo_smile : float
        The photo's own smile on the styles' absolute scale (0: the mouth at rest).
    face_height : float
        Share of the frame height from p10 to p152 in the default framing (sets the IOD).
    centre : (float, float)
        Where the face centre sits in the frame (shares of width and height).
    style_gain : tuple of (str, float)
        How strongly each style shows (1 = the style as written in :mod:`.styles`).
    posture : float
        How far the styles move the head (0: not at all; 1: the styles' posture as written).
    soften : float
        Gaussian blur sigma (photo pixels) applied to the photo before use: a soft photo.
    grey : bool
        The photo is rendered in grey.
    canvas : {"mirror", "smear"}
        How the photo extends past its edges: a blurred mirror, or its edge smeared outwards (for
        a small framing, where a mirror would show a second face).
    """

    name: str
    role: Role
    source: str
    photo_smile: float = 0.0
    face_height: float = 0.40
    centre: tuple[float, float] = (0.5, 0.48)
    style_gain: tuple[tuple[str, float], ...] = ()
    posture: float = 0.0
    soften: float = 0.0
    grey: bool = False
    canvas: Literal["mirror", "smear"] = "mirror"

    def gain(self, style: str) -> float:
        """How strongly ``style`` shows on this actor."""
        return dict(self.style_gain).get(style, 1.0)

    @property
    def rig_path(self) -> Path:
        return _DATA / f"{self.name}_rig.npz"


def _skimage_astronaut() -> np.ndarray:
    from skimage import data as skdata

    return np.asarray(skdata.astronaut()[:, :, :3])


def _file(name: str) -> Callable[[], np.ndarray]:
    def load() -> np.ndarray:
        import cv2

        img = cv2.imread(str(_DATA / name), cv2.IMREAD_COLOR)
        if img is None:  # pragma: no cover - a broken install
            raise FileNotFoundError(f"actor photo missing: {_DATA / name}")
        return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))

    return load


#: Photo loaders by actor name (kept apart from :class:`Actor` so the dataclass stays data).
_PHOTOS: dict[str, Callable[[], np.ndarray]] = {
    "astronaut": _skimage_astronaut,
    "hopper": _file("hopper.jpg"),
    "photographer": _file("photographer.jpg"),
    "canon": _file("canon.jpg"),
    "dahlgren": _file("dahlgren.jpg"),
}

ACTORS: dict[str, Actor] = {
    "astronaut": Actor(
        name="astronaut",
        role="train",
        source="skimage.data.astronaut(): Eileen Collins, NASA (public domain)",
        photo_smile=1.5,
    ),
    "hopper": Actor(
        name="hopper",
        role="tune",
        source="Grace Hopper, US Navy photograph (public domain), as matplotlib ships it "
        "(mpl-data/sample_data/grace_hopper.jpg); cropped and scaled",
        photo_smile=0.3,
        face_height=0.30,
        style_gain=(("happy", 0.7), ("angry", 1.3), ("sad", 1.2)),
        posture=0.0,
    ),
    "photographer": Actor(
        name="photographer",
        role="tune",
        source="\"Woman Photographer\" by pedrosimoes7, CC BY 2.0 (the Gramps 6.0.8 example "
        "media, O4.jpg); cropped and scaled",
        photo_smile=0.6,
        face_height=0.22,
        centre=(0.45, 0.5),
        style_gain=(("happy", 1.3), ("angry", 0.8), ("surprised", 1.2)),
        posture=1.0,
        canvas="smear",
    ),
    "canon": Actor(
        name="canon",
        role="tune",
        source="\"Portrait of a Canon-man\" by mescon, CC BY 2.0 (the Gramps 6.0.8 example "
        "media, O3.jpg); cropped and scaled",
        photo_smile=0.2,
        face_height=0.62,
        centre=(0.5, 0.5),
        style_gain=(("angry", 1.2), ("sad", 0.8)),
        posture=0.4,
    ),
    "dahlgren": Actor(
        name="dahlgren",
        role="report",
        source="E. W. Dahlgren, portrait c. 1900 (public domain by age; the Gramps example "
        "media, E_W_Dahlgren.jpg); cropped, downscaled 2.5x and upscaled back (soft)",
        photo_smile=0.0,
        face_height=0.45,
        centre=(0.52, 0.47),
        style_gain=(("happy", 0.9), ("angry", 1.1)),
        posture=0.7,
        soften=0.8,
        grey=True,
    ),
}

DEFAULT_ACTOR = "astronaut"


def get_actor(name: str | None = None) -> Actor:
    """The :class:`Actor` called ``name`` (default :data:`DEFAULT_ACTOR`); UsageError naming the
    known ones."""
    key = name or DEFAULT_ACTOR
    try:
        return ACTORS[key]
    except KeyError:
        raise UsageError(f"unknown actor {key!r}; known: {', '.join(ACTORS)}") from None


@lru_cache(maxsize=8)
def actor_photo(name: str) -> np.ndarray:
    """(H, W, 3) uint8 RGB read-only: the actor's photograph as rendered (softened, grey)."""
    import cv2

    actor = get_actor(name)
    img: np.ndarray = np.ascontiguousarray(_PHOTOS[actor.name](), np.uint8)
    if actor.soften > 0:
        img = np.asarray(cv2.GaussianBlur(img, (0, 0), actor.soften))
    if actor.grey:
        g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        img = np.ascontiguousarray(np.repeat(g[..., None], 3, axis=2))
    img.setflags(write=False)
    return img
