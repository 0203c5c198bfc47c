"""The person check (DESIGN §1): is the face in view the model's own person?

A model restyles only its own person. The check compares the face's identity embedding
(:mod:`espace_live.face.identity`, SFace) with the person's template stored in the model folder
(the mean normalised embedding over the training takes' frames) by cosine similarity, against
thresholds calibrated at training on the takes (and altered copies of them: exposure, colour
temperature, size, blur) and on a bank of other faces (:func:`stranger_bank`). The appearance
model's fit residual is checked besides, by the Restyler, as before.

When it runs (a decision per track, :class:`PersonCheck`):

- when a track starts (a face appears, or re-appears after a loss): every whole face in view is
  embedded and only the best one at or above ``accept`` may be tracked; nothing is restyled
  before it passes, not one frame; when none passes, the next frames look again, and after
  :data:`ACQUIRE_TRIES` in a row the faces in view are strangers;
- after a cut of the track (the fit looked lost, part of the face left the frame): again before
  the effect resumes;
- while tracking, every :data:`RECHECK_FRAMES` frames, in a worker thread whose result is
  applied :data:`RESULT_DELAY` frames later (so the filter does not wait for it, and the output
  does not depend on the machine's speed); below ``keep`` the track is a stranger;
- at once when a cheap appearance signature of the aligned face (a 32×32 grey crop, normalised)
  drifts away from the one seen at the last passing check: the person may have changed.

A model folder without a template (written before the check) keeps the residual check alone,
with a one-line notice.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import functools
import os
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from espace_live.face.identity import (
    FaceEmbedder,
    aligned_crop,
    alignment,
    five_points,
    normalised,
)
from espace_live.samples import Samples

#: The background recheck's thread runs at this nice value (Linux), below the filter's threads.
BACKGROUND_NICE = 10
#: While tracking, the identity is embedded again every this many frames (3 s at 30 fps): an
#: embedding takes ≈ 20 ms of CPU (31 ms on a loaded machine), ≈ 0.25 ms per frame amortised
#: here; a swap of person is caught sooner by the drift of the signature or a cut of the track.
RECHECK_FRAMES = 90
#: A new face that is not (yet) this person is looked at again on this many frames in a row
#: before it is called a stranger: a face coming back into the frame is embedded while its
#: landmarks settle (measured on ``leave-return``: 0.34 two frames after it is back in view,
#: against 0.79 for the same face before it left; threshold 0.40).
ACQUIRE_TRIES = 4
#: A background check's result is applied this many frames after it was asked for (the
#: filter waits for it there if it is late: 5 frames made it wait 43 ms on a loaded machine).
RESULT_DELAY = 15
#: The grey signature's side and the correlation with the last checked signature below which
#: the identity is checked at once. Measured on the synthetic actor (every 3rd frame of a
#: talking clip against its first): 0.77–1.0, and 0.93–0.95 under ×1.4 exposure or a cooler
#: light; other faces put in its place (the cameraman, two real people): −0.05 to 0.27.
SIGNATURE_SIZE = 32
SIGNATURE_DRIFT = 0.60
#: Calibration: accept at least this similarity (OpenCV Zoo's SFace threshold is 0.363), and
#: at least this much above the most similar stranger of the bank.
ACCEPT_FLOOR = 0.40
STRANGER_MARGIN = 0.12
#: While tracking, a face stays this person down to ``accept`` minus this.
KEEP_SLACK = 0.08
NO_TEMPLATE_NOTICE = ("this model has no identity template (made by an older espace-live): "
                      "the person check uses the appearance fit alone; retrain it to add one")


@dataclass(frozen=True)
class PersonIdentity:
    """The person's identity as the model folder stores it.

    Attributes
    ----------
    template : (128,) float32 ndarray
        Unit mean embedding of the person.
    accept : float
        Cosine similarity at or above which a new face is this person.
    keep : float
        While tracked, the face stays this person at or above this similarity.
    """

    template: np.ndarray
    accept: float
    keep: float

    @classmethod
    def from_model(cls, model: Any) -> PersonIdentity | None:
        """The identity of a loaded model, or None for a folder without a template."""
        from espace_live.model import IDENTITY_EMBEDDER

        ident = model.manifest.get("identity")
        if not isinstance(ident, dict) or "identity_template" not in model.arrays:
            return None
        if ident.get("embedder") != IDENTITY_EMBEDDER:
            return None  # another embedder's template cannot be compared with ours
        return cls(template=np.asarray(model.arrays["identity_template"], np.float32),
                   accept=float(ident["accept"]), keep=float(ident["keep"]))

    def similarity(self, embedding: np.ndarray) -> float:
        return float(np.dot(normalised(embedding), self.template))


# --------------------------------------------------------------------------------------------
# Calibration (training)


#: The stranger bank's embeddings as shipped (``tools/build_strangers.py``): computing them
#: takes ≈ 5 s of every training.
STRANGERS_FILE = ("face", "strangers.npz")


def _identity_sha256() -> str:
    import hashlib

    from espace_live.resources import model_path

    return hashlib.sha256(model_path("face", "identity.onnx").read_bytes()).hexdigest()


def shipped_stranger_bank() -> np.ndarray | None:
    """The shipped stranger bank, or None when it is missing or made by another embedder.

    Returns
    -------
    (N, 128) float32 ndarray or None
    """
    from espace_live.resources import model_path

    path = model_path(*STRANGERS_FILE)
    if not path.is_file():
        return None
    with np.load(path) as z:
        if str(z["identity_sha256"]) != _identity_sha256():
            return None
        return np.asarray(z["embeddings"], np.float32)


def stranger_bank(landmarker: Any, embedder: FaceEmbedder) -> np.ndarray:
    """Embeddings of other people's faces, made from images that ship with scikit-image.

    The 100 faces of ``skimage.data.lfw_subset()`` (25×25 grey, upscaled to 200 px on a grey
    canvas) and the cameraman of ``skimage.data.camera()``. Never recorded clips.

    Returns
    -------
    (N, 128) float32 ndarray
    """
    try:
        from skimage import data as skdata
    except ImportError:  # the test and synth extras have it; a bare install trains without
        return np.zeros((0, 128), np.float32)
    images = []
    for face in skdata.lfw_subset()[:100]:
        grey = cv2.resize((np.clip(face, 0, 1) * 255).astype(np.uint8), (200, 200),
                          interpolation=cv2.INTER_CUBIC)
        canvas = np.full((320, 320), 128, np.uint8)
        canvas[60:260, 60:260] = grey
        images.append(canvas)
    images.append(skdata.camera())
    out = []
    for grey in images:
        rgb = np.repeat(grey[..., None], 3, axis=2)
        landmarker.reset()
        out += [embedder.embed(rgb, f.landmarks) for f in landmarker.process(rgb)]
    return np.asarray(out, np.float32).reshape(-1, 128)


def variants(image: np.ndarray) -> Iterable[np.ndarray]:
    """Altered copies of a training frame, as a call alters a face: exposure ±40 %, a warmer
    and a cooler colour temperature, half size and blur (each returned at the frame's size)."""
    f = image.astype(np.float32)
    for gain in (0.6, 1.4):
        yield np.clip(f * gain, 0, 255).astype(np.uint8)
    for rgb in ((1.15, 1.0, 0.8), (0.8, 1.0, 1.2)):
        yield np.clip(f * np.asarray(rgb, np.float32), 0, 255).astype(np.uint8)
    h, w = image.shape[:2]
    small = cv2.resize(image, (w // 3, h // 3), interpolation=cv2.INTER_AREA)
    yield cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    yield cv2.GaussianBlur(image, (0, 0), 1.5)


def calibrate(own: np.ndarray, altered: np.ndarray,
              strangers: np.ndarray) -> tuple[PersonIdentity, dict[str, Any]]:
    """The template and thresholds from the person's embeddings and the strangers'.

    Parameters
    ----------
    own : (N, 128) ndarray
        Embeddings of training frames (unaltered): the template is their normalised mean.
    altered : (A, 128) ndarray
        Embeddings of altered training frames (:func:`variants`): reported in the figures.
    strangers : (M, 128) ndarray
        Other faces (:func:`stranger_bank`).

    Returns
    -------
    PersonIdentity
    dict
        Calibration figures for the manifest.
    """
    own = normalised(np.asarray(own, np.float32).reshape(-1, 128))
    if len(own) == 0:
        raise ValueError("no training frame could be embedded")
    template = normalised(own.mean(axis=0))
    person = own @ template
    alt = normalised(np.asarray(altered, np.float32).reshape(-1, 128)) @ template
    strange = normalised(np.asarray(strangers, np.float32).reshape(-1, 128)) @ template
    worst_stranger = float(strange.max()) if strange.size else 0.0
    # The thresholds come from the takes' own frames; the altered copies are reported only:
    # their low tail (a third of the size, blurred) moves with which frames were sampled
    # (0.46 or 0.38 at the 0.5th percentile on the same takes) and must not pull the
    # threshold down to the strangers.
    own_low = float(np.percentile(person, 0.5))
    accept = max(ACCEPT_FLOOR, worst_stranger + STRANGER_MARGIN)
    if accept > own_low - 0.02:
        # The person's own frames come close to the strangers: split the difference.
        accept = max(0.5 * (own_low + worst_stranger), worst_stranger + 0.02)
    keep = max(accept - KEEP_SLACK, worst_stranger + 0.5 * STRANGER_MARGIN)
    keep = min(keep, accept)

    def r4(v: float) -> float:
        return round(float(v), 4)

    stats = {
        "own_frames": len(own), "altered_frames": len(alt), "strangers": len(strange),
        "own_similarity_p50": r4(np.median(person)),
        "own_similarity_p0_5": r4(own_low),
        "own_similarity_min": r4(person.min()),
        "altered_similarity_p50": r4(np.median(alt)) if alt.size else 0.0,
        "altered_similarity_p0_5": r4(np.percentile(alt, 0.5)) if alt.size else 0.0,
        "altered_similarity_min": r4(alt.min()) if alt.size else 0.0,
        "stranger_similarity_max": r4(worst_stranger),
        "stranger_similarity_p50": r4(np.median(strange)) if strange.size else 0.0,
    }
    return PersonIdentity(template, float(accept), float(keep)), stats


def identity_from_frames(
    frames: Iterable[tuple[np.ndarray, np.ndarray]], *, landmarker: Any,
    altered_every: int = 8, embedder: FaceEmbedder | None = None,
) -> tuple[PersonIdentity, dict[str, Any]]:
    """Embed the person's training frames (and altered copies of every ``altered_every``-th),
    the stranger bank, and :func:`calibrate`.

    Parameters
    ----------
    frames : iterable of (image, points)
        Training frames (RGB uint8) and their face's points (468 or the subset).
    landmarker : FaceLandmarker
        For the stranger bank (its state is reset).
    """
    emb = embedder or FaceEmbedder()
    own, altered = [], []
    for i, (image, points) in enumerate(frames):
        own.append(emb.embed(image, points))
        if i % altered_every == 0:
            altered += [emb.embed(v, points) for v in variants(image)]
    global _BANK
    if _BANK is None:  # the same faces for every training of a process
        shipped = shipped_stranger_bank() if embedder is None else None
        _BANK = shipped if shipped is not None else stranger_bank(landmarker, emb)
    return calibrate(np.asarray(own), np.asarray(altered), _BANK)


_BANK: np.ndarray | None = None


# --------------------------------------------------------------------------------------------
# The check at run time


def _lower_priority() -> None:
    # The background recheck must not take the CPU from the filter, decoder or encoder: on Linux
    # a thread has its own nice value (elsewhere this does nothing).
    with contextlib.suppress(AttributeError, OSError):
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), BACKGROUND_NICE)


def _signature(image: np.ndarray, points: np.ndarray) -> np.ndarray:
    m = alignment(five_points(points), size=SIGNATURE_SIZE)
    crop = cv2.warpAffine(image, m, (SIGNATURE_SIZE, SIGNATURE_SIZE), flags=cv2.INTER_AREA)
    g = crop.astype(np.float32).mean(axis=2).ravel()
    g -= g.mean()
    return g / max(float(np.linalg.norm(g)), 1e-6)


class PersonCheck:
    """The identity half of the person check for one stream (see the module docstring).

    Parameters
    ----------
    identity : PersonIdentity
    embedder : FaceEmbedder, optional
    recheck : int
        Frames between background checks while tracking.

    Attributes
    ----------
    embeddings : int
        Embeddings computed so far (on the caller's thread or in the background).
    frame_s : Samples
        Seconds the check took on the caller's thread, per frame (one sample per :meth:`tick`;
        background embeddings are not in it).
    """

    def __init__(self, identity: PersonIdentity, *, embedder: FaceEmbedder | None = None,
                 recheck: int = RECHECK_FRAMES) -> None:
        self.identity = identity
        self.embedder = embedder or FaceEmbedder()
        self.recheck = int(recheck)
        self.embeddings = 0
        self.last_similarity = float("nan")
        self._pool: concurrent.futures.ThreadPoolExecutor | None = None
        self._pending: concurrent.futures.Future[np.ndarray] | None = None
        self._pending_at = 0
        self._pending_signature: np.ndarray | None = None
        self._frame = 0
        self._checked_at = -(10**9)
        self._signature: np.ndarray | None = None
        self._due_now = True
        self._misses = 0
        self.frame_s = Samples()
        self._spent = 0.0

    def prepare(self) -> None:
        self.embedder.prepare()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def tick(self) -> None:
        """One frame has passed (call once per frame pushed, before the frame's checks)."""
        if self._frame:
            self.frame_s.append(self._spent)
        self._spent = 0.0
        self._frame += 1

    def _similarity(self, image: np.ndarray, points: np.ndarray) -> float:
        self.embeddings += 1
        s = self.identity.similarity(self.embedder.embed(image, points))
        self.last_similarity = s
        return s

    def pick(self, image: np.ndarray, faces: Sequence[Any]) -> list[Any]:
        """A track starts: the faces that are this person, most similar first (each face's
        ``landmarks`` are its 468 points)."""
        t0 = time.perf_counter()
        try:
            return self._pick(image, faces)
        finally:
            self._spent += time.perf_counter() - t0

    def _pick(self, image: np.ndarray, faces: Sequence[Any]) -> list[Any]:
        self._drop_pending()
        scored = [(self._similarity(image, f.landmarks), i) for i, f in enumerate(faces)]
        ok = sorted((s, i) for s, i in scored if s >= self.identity.accept)[::-1]
        if ok:
            self._misses = 0
            self._passed(image, faces[ok[0][1]].landmarks)
        else:
            self._misses += 1
        return [faces[i] for _, i in ok]

    def give_up(self) -> bool:
        """After a :meth:`pick` found nobody: whether the faces in view are strangers now
        (:data:`ACQUIRE_TRIES` picks in a row found nobody), else look again next frame."""
        if self._misses < ACQUIRE_TRIES:
            return False
        self._misses = 0
        return True

    def invalidate(self) -> None:
        """The track was cut: check again before the effect resumes."""
        self._due_now = True
        self._drop_pending()

    def still(self, image: np.ndarray, points: np.ndarray) -> bool:
        """Whether the tracked face (468 points or the model's subset) is still this person."""
        t0 = time.perf_counter()
        try:
            return self._still(image, points)
        finally:
            self._spent += time.perf_counter() - t0

    def _still(self, image: np.ndarray, points: np.ndarray) -> bool:
        if not self._due_now and self._signature is not None:
            drift = float(_signature(image, points) @ self._signature)
            if drift < SIGNATURE_DRIFT:
                self._due_now = True
        if self._due_now:
            self._drop_pending()
            ok = self._similarity(image, points) >= self.identity.keep
            if ok:
                self._passed(image, points)
            return ok
        if self._pending is not None and self._frame >= self._pending_at + RESULT_DELAY:
            emb = self._pending.result()
            self._pending = None
            s = self.identity.similarity(emb)
            self.last_similarity = s
            if s < self.identity.keep:
                return False
            self._checked_at = self._pending_at
            self._signature = self._pending_signature
        if self._pending is None and self._frame - self._checked_at >= self.recheck:
            crop = aligned_crop(image, points)
            if self._pool is None:
                self._pool = concurrent.futures.ThreadPoolExecutor(
                    max_workers=1, thread_name_prefix="espace-identity",
                    initializer=_lower_priority)
            self.embeddings += 1
            self._pending = self._pool.submit(self.embedder.embed_crop, crop)
            self._pending_at = self._frame
            self._pending_signature = _signature(image, points)
        return True

    def _passed(self, image: np.ndarray, points: np.ndarray) -> None:
        self._checked_at = self._frame
        self._signature = _signature(image, points)
        self._due_now = False

    def _drop_pending(self) -> None:
        if self._pending is not None:
            self._pending.cancel()
            self._pending = None


@functools.lru_cache(maxsize=1)
def shared_embedder() -> FaceEmbedder:
    """One embedder (one onnxruntime session, ≈ 0.1 s to make) for every check of a process."""
    return FaceEmbedder()


def person_check_for(model: Any, warn: Callable[[str], None]) -> PersonCheck | None:
    """The check for a loaded model; None (with the one-line notice) without a template."""
    identity = PersonIdentity.from_model(model)
    if identity is None:
        warn(NO_TEMPLATE_NOTICE)
        return None
    return PersonCheck(identity, embedder=shared_embedder())
