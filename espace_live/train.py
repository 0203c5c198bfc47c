"""Takes → model folder (DESIGN §1, §2): the offline trainer behind ``espace-live train``.

    takes (video + audio) → generic landmarks (tracking mode) → appearance model → y per frame
      → RASTA-PLP + DTW of each take's audio onto the reference take → aligned columns
      → M-frame bundles → asymmetric + symmetric bilinear fits, auto-style subspaces
      → model folder (ONNX graphs, arrays.npz, manifest.json, report.html)

The trainer reads only the videos. A ground-truth sidecar that happens to sit beside a take is
read by the report alone, after everything that goes into the model has been computed, so the
graphs, arrays and manifest are byte-identical with or without sidecars.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from espace_live.errors import InputError, NoFaceError, UsageError
from espace_live.face.landmarker import FaceLandmarker
from espace_live.face.mesh import SUBSET, triangles
from espace_live.face.tracker import JUDGE_ITERATIONS, EigenTracker, build_tracker_model
from espace_live.face.warp import build_sampler, sample_texture
from espace_live.learn import align, bilinear, capacity, lips
from espace_live.learn.appearance import (
    AppearanceModel,
    fit_appearance_codes,
    recode,
    reference_frame,
    truncate_appearance,
)
from espace_live.learn.donors import Donor, load_donors
from espace_live.learn.mouth import build_mouth_bank
from espace_live.learn.posture import posture_frame, training_postures
from espace_live.learn.shape_pose import fit_shape_pose, fit_shape_pose_across, model_head_poses
from espace_live.learn.transfer import NEUTRAL, CarriedTake, carry_styles
from espace_live.media.audio import AudioTrack, read_audio
from espace_live.media.frames import Frame
from espace_live.media.source import open_source
from espace_live.model import fit_auto_style, write_model_folder
from espace_live.person import identity_from_frames

#: The shortest audio track the takes are aligned by (seconds).
MIN_AUDIO_S = 0.5
#: Share of a take's frames that may lack a face before training refuses it.
MAX_MISSING = 0.2
#: The "not this person" threshold is this many times the median of the tracker's residual on
#: the training takes (a median, since a start from rough landmarks occasionally diverges).
THRESHOLD_FACTOR = 6.0
#: The identity template is the mean embedding of every this-many-th training frame (≈ 20 ms
#: each); altered copies (``person.variants``) are made of every eighth of those.
IDENTITY_EVERY = 12


@dataclass(frozen=True)
class Take:
    """One training take: the style it is read in and its video file (with audio)."""

    style: str
    path: Path


@dataclass
class TakeData:
    """What the first pass measured on one take."""

    take: Take
    points: np.ndarray  # (T, n, 2) float32 subset landmarks, NaN without a face
    fps: float
    n_frames: int
    audio_offset: float = 0.0
    features: np.ndarray = field(default_factory=lambda: np.zeros((0, 9)))
    codes: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    @property
    def missing(self) -> int:
        return int(np.isnan(self.points[:, 0, 0]).sum())


@dataclass(frozen=True, eq=False)
class TakeTruth:
    """Ground truth of a synthetic take, for the oracle (DESIGN §3.5): what the trainer uses
    instead of its own landmarks and audio alignment.

    Attributes
    ----------
    points : (T, n, 2) float32 ndarray
        Mesh-subset points of every frame (x, y pixels).
    content_time : (T,) float64 ndarray
        Position in the text of every frame (the sidecar's ``content_time``).
    """

    points: np.ndarray
    content_time: np.ndarray


@dataclass(frozen=True, eq=False)
class Carried:
    """Styles carried onto the one real take from donor models (:mod:`espace_live.learn.transfer`):
    what :func:`train` learns from instead of takes of its own in those styles.

    Attributes
    ----------
    points : (T, n, 2) float32 ndarray
        The real take's landmarks (mesh subset, x, y; NaN without a face).
    ref_shape, ref_size
        The person's reference frame, in which every texture below is sampled.
    textures : (T, P, 3) float32 ndarray
        The real take's textures in that frame.
    takes : tuple of CarriedTake
    fps : float
        The real take's frame rate.
    """

    points: np.ndarray
    ref_shape: np.ndarray
    ref_size: tuple[int, int]
    textures: np.ndarray
    takes: tuple[CarriedTake, ...]
    fps: float = 30.0


@dataclass(frozen=True)
class TrainOptions:
    """The trainer's dimensions and choices (the ``train`` subcommand's options)."""

    #: Ks, Kg (per channel), J and the ridge: None chooses each by cross-validation on the takes
    #: (:mod:`espace_live.learn.capacity`; DESIGN §1), within :attr:`max_shape_modes` and
    #: :attr:`max_texture_modes`; a number fixes it.
    shape_modes: int | None = None
    texture_modes: int | None = None
    content_dim: int | None = None
    style_dim: int | None = None
    bundle: int = 3
    reference: str | None = None
    dtw_band: float = 0.15
    #: How the takes are matched frame to frame (DESIGN §1, "Takes without sound"): "audio"
    #: (DTW of RASTA-PLP), "lips" (DTW of the mouth's measures, :mod:`espace_live.learn.lips`)
    #: or "auto": the audio where every take has usable sound, else the lips.
    align: str = "auto"
    #: Ridge of the content estimate, relative to each style block's largest singular value
    #: (docs/method.md: with the plain pseudo-inverse, held-out takes came out worse than
    #: untouched). None: cross-validated.
    ridge: float | None = None
    #: The appearance fit's modes, the most the validation may keep.
    max_shape_modes: int = 64
    max_texture_modes: int = 16
    #: Learn the change's gain per block (shape, texture) by cross-validation; False: 1.
    learn_gains: bool = True
    #: Whether y carries the head's posture (DESIGN §1); None lets the validation decide. The
    #: posture is predicted, never read: the content estimate ignores its rows, and the training
    #: postures are the head's own pose (the expression's share is the shape's:
    #: learn.shape_pose) about a centred 0.5 s mean (docs/method.md, "Head posture, predicted
    #: and not read"). Off by default: the validated prediction explains at most 8 % of the
    #: held-out head motion on any actor (posture error 0.92–0.96), and on an actor whose head
    #: keeps still the validation still chose it, moving the background by up to 68 levels.
    posture: bool | None = False
    #: Learn the similarity the pose fit takes from each expression and give it back in the
    #: restyle (:mod:`espace_live.learn.shape_pose`; docs/method.md, "The pose an expression
    #: moves"). False: the shape change is synthesised through the input's pose alone.
    pose_from_shape: bool = True
    basis_dtype: str = "float16"
    #: Rounds of refining the training points with the eigen-tracker (docs/method.md, "Training
    #: points"): fit the appearance model, fit it back to every training frame from the
    #: landmarker's points, refit on the fitted points. 0 trains on the landmarker's points.
    #: One round since 2026-12-17: on the tuning actors three rounds let the points drift (on
    #: the large dim face the third round's fits lost the face: median residual 2.8 → 13.9).
    refine: int = 1
    #: Texture modes per channel of the refining fit (:func:`refine_points`).
    refine_texture_modes: int = 0
    #: Shape modes of the refining fit (None: all the appearance fit's). Measured on the tuning
    #: actors, refining in the 8 leading modes (jaw, smile, brows, nod: ≈ 99 % of the shape
    #: variance) restyles better than in all 64, although its points are a little further from
    #: the truth frame to frame (docs/method.md, "Refining in the leading modes").
    refine_shape_modes: int | None = 8


#: How a model meant as a donor of styles (``train --styles-from``, the shipped bank) is
#: trained: its points refined in every shape mode, 16 shape modes kept. A donor is read through
#: the shapes carried into it, and points refined in every mode keep more of each style's shape
#: change. Hopper from its neutral take with three donors, residual ratio: 0.657 so, 0.761
#: refined in 16 modes, 0.779 with the product trainer's 8 (docs/method.md, "Donors refined in
#: every mode").
DONOR_OPTIONS = TrainOptions(refine_shape_modes=None, shape_modes=16)


def parse_takes(specs: Sequence[str], *, least: int = 2) -> list[Take]:
    """Parse ``STYLE=PATH`` specs; styles must be distinct and at least ``least``."""
    takes = []
    for spec in specs:
        style, sep, path = spec.partition("=")
        if not sep or not style or not path:
            raise UsageError(f"bad --take {spec!r}: give STYLE=PATH")
        takes.append(Take(style.strip(), Path(path)))
    styles = [t.style for t in takes]
    if len(set(styles)) != len(styles):
        raise UsageError("each style may have one take: " + ", ".join(styles))
    if len(takes) < least:
        raise UsageError("training needs takes in at least two styles (or one neutral take "
                         "and --styles-from)")
    for t in takes:
        if not t.path.exists():
            raise InputError(f"no such file: {t.path}")
    return takes


def _fps(path: Path) -> float:
    with open_source(str(path)) as src:
        return float(src.video.fps or 30.0)


#: Decoded frames a training keeps in memory, in bytes: each take is read by several passes
#: (landmarks, appearance, refining, mouth, calibration), and decoding it each time cost ≈ 5 s
#: of a 15-s take's training. Takes past the budget are decoded again by every pass.
FRAME_MEMORY = 2 << 30
_kept: dict[Path, list[Frame]] | None = None


@contextlib.contextmanager
def _keeping_frames() -> Iterator[None]:
    """Within the block, :func:`_frames` keeps each fully read take's frames (up to
    :data:`FRAME_MEMORY` in all); they are dropped when the outermost block ends."""
    global _kept
    outer = _kept
    if outer is None:
        _kept = {}
    try:
        yield
    finally:
        if outer is None:
            _kept = None


_F = TypeVar("_F", bound=Callable[..., Any])


def _keeps_frames(fn: _F) -> _F:
    """Run ``fn`` within :func:`_keeping_frames`."""
    @functools.wraps(fn)
    def run(*args: Any, **kwargs: Any) -> Any:
        with _keeping_frames():
            return fn(*args, **kwargs)
    return run  # type: ignore[return-value]


def _frames(path: Path) -> Iterator[Frame]:
    kept = _kept
    if kept is not None and path in kept:
        yield from kept[path]
        return
    used = sum(f.image.nbytes for frames in (kept or {}).values() for f in frames)
    keep: list[Frame] | None = [] if kept is not None else None
    with open_source(str(path)) as src:
        for item in src:
            if isinstance(item, Frame):
                if keep is not None:
                    used += item.image.nbytes
                    if used > FRAME_MEMORY:
                        keep = None
                    else:
                        keep.append(item)
                yield item
    if keep is not None and kept is not None:
        kept[path] = keep


def landmark_take(take: Take, *, landmarker: FaceLandmarker | None = None) -> TakeData:
    """Landmarks of every frame of a take (tracking mode); NaN where no face is found."""
    lm = landmarker or FaceLandmarker(tracking=True, max_faces=1)
    lm.reset()
    rows = []
    fps = _fps(take.path)
    for item in _frames(take.path):
        faces = lm.process(item.image)
        if faces:
            rows.append(faces[0].landmarks[SUBSET].astype(np.float32))
        else:
            rows.append(np.full((len(SUBSET), 2), np.nan, np.float32))
    if not rows:
        raise InputError(f"{take.path} holds no video frame")
    data = TakeData(take=take, points=np.stack(rows), fps=float(fps), n_frames=len(rows))
    if data.missing > MAX_MISSING * data.n_frames:
        raise NoFaceError(
            f"{take.path}: no face in {data.missing} of {data.n_frames} frames "
            f"(check it with: espace-live landmarks {take.path} --draw check.png)"
        )
    return data


#: The ways ``train`` can match the takes frame to frame (TrainOptions.align).
ALIGNMENTS = ("auto", "audio", "lips")


def take_audio(path: Path) -> AudioTrack:
    """A take's audio at 16 kHz, to align by.

    Raises
    ------
    InputError
        The take has no audio track, or one shorter than :data:`MIN_AUDIO_S`.
    """
    track = read_audio(path, sample_rate=16000)
    if track.duration < MIN_AUDIO_S:
        raise InputError(f"{path}: the audio is too short to align ({track.duration:.2f} s)")
    return track


def audio_features(data: TakeData, track: AudioTrack | None = None) -> None:
    """RASTA-PLP of the take's audio (:func:`take_audio`, unless given), and the audio's offset
    from the first frame."""
    track = track or take_audio(data.take.path)
    data.features = align.rasta_plp(track.samples, sample_rate=track.sample_rate)
    data.audio_offset = track.offset


def audio_pairs(ref: TakeData, take: TakeData, *, band: float) -> np.ndarray:
    """(P, 2) frame pairs (reference, take) of a take mapped onto the reference by its audio.
    Takes without sound go by :func:`~espace_live.learn.lips.align_takes_by_lips` (all takes at
    once: its reliability test compares them)."""
    if take is ref:
        pairs = align.identity_map(ref.n_frames)
    else:
        path, _ = align.align_takes(ref.features, take.features, band=band)
        pairs = align.frame_map(
            path, hop_s=0.010, fps_take=take.fps, fps_ref=ref.fps, n_frames_take=take.n_frames,
            n_frames_ref=ref.n_frames, audio_offset_ref=ref.audio_offset,
            audio_offset_take=take.audio_offset,
        )
    return pairs


def bundles(columns: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Stack M consecutive columns (eq. 16); bundles touching a face-less frame in any style are
    left out in every style alike.

    Parameters
    ----------
    columns : (S, C, K) ndarray
    m : int

    Returns
    -------
    y3 : (S, C', M·K) ndarray
    starts : (C',) int ndarray
        The first reference frame of each kept bundle.
    """
    s, c, k = columns.shape
    if c < m:
        raise UsageError(f"a take of {c} frames cannot fill a bundle of {m}")
    starts = np.arange(c - m + 1)
    stacked = np.stack([columns[:, i : i + c - m + 1] for i in range(m)], axis=2)  # (S, C', M, K)
    ok = np.isfinite(stacked).all(axis=(0, 2, 3))
    return stacked[:, ok].reshape(s, int(ok.sum()), m * k), starts[ok]


def _tracker_for(model: AppearanceModel, texture_modes: int | None = None,
                 **options: Any) -> EigenTracker:
    pg = model.Pg if texture_modes is None else model.Pg[:, :, :texture_modes]
    return EigenTracker(build_tracker_model(
        ref_shape=model.ref_shape, ref_size=model.ref_size, triangles=model.triangles,
        shape_modes=model.Ps, shape_var=model.shape_var, tex_mean=model.g0, tex_modes=pg,
        ws=model.ws, wg=model.wg,
    ), **options)


def _fit_modes(opts: TrainOptions) -> tuple[int, int]:
    """Shape and texture modes of the appearance fit. It keeps every shape mode it may: the
    refining fit takes its own (``refine_shape_modes``) and the model its validated or given Ks,
    both truncations of this one."""
    return (max(opts.shape_modes or 0, opts.max_shape_modes),
            opts.texture_modes or opts.max_texture_modes)


def _refining_model(model: AppearanceModel, opts: TrainOptions) -> AppearanceModel:
    ks = opts.refine_shape_modes
    if ks is None or ks >= model.Ks:
        return model
    return truncate_appearance(model, shape_modes=ks, texture_modes=model.Kg)


def refine_points(model: AppearanceModel, takes: list[TakeData],
                  starts: list[np.ndarray], *, texture_modes: int = 0) -> list[np.ndarray]:
    """The eigen-tracker's fit of ``model`` to every training frame, from the given points.

    The landmarker's points jitter from frame to frame and lag behind fast mouth moves; the
    appearance model fitted on them is blurred by that misregistration, and so are the style
    differences the bilinear model learns. Fitting the model back to each frame registers the
    frames' textures to each other (and the next model fitted on these points is sharper). As
    the Restyler's ``tracking="eigen"``, a frame keeps its starting points where the fit is no
    better there.

    Parameters
    ----------
    model : AppearanceModel
    takes : list of TakeData
    starts : list of (T, n, 2) ndarray
        Per take, the points each frame's fit starts from (NaN: no face).
    texture_modes : int
        Texture modes per channel the fit may use. Few: the modes of a model fitted on
        misregistered frames span the misregistration itself, so a fit with all of them
        projects out the very error that would pull the points into place.

    Returns
    -------
    list of (T, n, 2) float32 ndarray
    """
    tracker = _tracker_for(model, texture_modes)
    out = []
    for data, pts in zip(takes, starts, strict=True):
        new = np.array(pts, np.float32)
        for i, frame in enumerate(_frames(data.take.path)):
            if i >= len(new) or not np.isfinite(new[i]).all():
                continue
            at = tracker.measure(frame.image, new[i]).residual
            fit = tracker.start(frame.image, new[i])
            if np.isfinite(fit.residual) and fit.residual < at:
                new[i] = fit.points
        out.append(new)
    return out


def residual_threshold(
    model: AppearanceModel, takes: list[TakeData], *, every: int = 4
) -> tuple[float, np.ndarray]:
    """Calibrate "not this person": the residual of the Restyler's short fit from the
    landmarker's points (``JUDGE_ITERATIONS``) on the training frames."""
    tracker = _tracker_for(model, start_iterations=JUDGE_ITERATIONS)
    residuals = []
    for data in takes:
        for i, frame in enumerate(_frames(data.take.path)):
            if i % every or not np.isfinite(data.points[i]).all():
                continue
            # The short fit from the landmarker's points, as the Restyler judges a live face.
            residuals.append(tracker.start(frame.image, data.points[i]).residual)
    r = np.asarray(residuals, np.float64)
    r = r[np.isfinite(r)]
    if r.size == 0:
        raise NoFaceError("the tracker could not fit any training frame")
    return float(np.median(r) * THRESHOLD_FACTOR), r


def _capacity(app: AppearanceModel, columns: np.ndarray, opts: TrainOptions,
              postures: np.ndarray) -> capacity.CapacityChoice | None:
    """Cross-validate what the options leave open (None when they fix everything)."""
    fixed = (opts.shape_modes, opts.texture_modes, opts.content_dim, opts.ridge, opts.posture)
    if all(v is not None for v in fixed) and not opts.learn_gains:
        return None
    s, c, _ = columns.shape
    bs = columns[:, :, : app.Ks] / app.ws
    bg = (columns[:, :, app.Ks :] / app.wg).reshape(s, c, 3, app.Kg)
    cands = capacity.default_grid(
        max_shape=app.Ks, max_texture=app.Kg, n_columns=c // 2, posture=opts.posture is not False,
        shape_modes=opts.shape_modes, texture_modes=opts.texture_modes,
        content_dim=opts.content_dim, ridge=opts.ridge,
        posture_weight=None if opts.posture is None else (1.0 if opts.posture else 0.0))
    slot = opts.bundle - 1 - (opts.bundle - 1) // 2  # the frame the default look-ahead emits
    return capacity.choose_capacity(bs, bg, app.shape_var, app.tex_var, bundle=opts.bundle,
                                    slot=slot, candidates=cands, bp=postures)


def _capacity_stats(choice: capacity.CapacityChoice | None) -> dict[str, Any]:
    if choice is None:
        return {"validated": False}
    keys = ("shape_modes", "texture_modes", "content_dim", "ridge", "posture_weight", "error",
            "shape_gain", "texture_gain", "posture_error")

    def row(r: dict[str, Any]) -> dict[str, Any]:
        return {k: (round(r[k], 5) if isinstance(r[k], float) and math.isfinite(r[k])
                    else None if isinstance(r[k], float) else r[k]) for k in keys}

    return {"validated": True, "error": round(choice.error, 5),
            "candidates": len(choice.curve),
            "curve": [row(r) for r in choice.curve[:12]]}


def _identity_frames(takes: list[TakeData], *,
                     every: int = IDENTITY_EVERY) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Every ``every``-th training frame with a face, and the landmarker's points on it."""
    for data in takes:
        for i, frame in enumerate(_frames(data.take.path)):
            if i % every == 0 and i < len(data.points) and np.isfinite(data.points[i]).all():
                yield frame.image, data.points[i]


def _shape_pose(app: AppearanceModel, data: list[TakeData], take_poses: list[np.ndarray],
                paths: dict[str, np.ndarray], ref: TakeData) -> tuple[np.ndarray | None,
                                                                     np.ndarray | None]:
    """L (learn.shape_pose) from the takes' codes, and each style's own share (S, Ks, 4) in the
    takes' order: across the aligned takes when there are several and enough frames; else
    from each take on its own (no style share then); None where even that has too few frames
    (a few seconds of takes against many shape modes)."""
    b = [d.codes[:, : app.Ks] / app.ws for d in data]
    weights = app.pose_weights
    if len(data) >= 2:
        n = ref.n_frames
        cols = [align.columns_for_reference(paths[d.take.style], code, n) for d, code in
                zip(data, b, strict=True)]
        poses = [align.columns_for_reference(paths[d.take.style], p.reshape(len(p), 6), n)
                 for d, p in zip(data, take_poses, strict=True)]
        try:
            return fit_shape_pose_across(np.stack(cols),
                                         np.stack(poses).reshape(len(data), n, 2, 3),
                                         app.ref_shape, weights, fps=ref.fps)
        except UsageError:
            pass  # too few aligned frames for every style's share (two short takes): below
    try:
        return fit_shape_pose(b, take_poses, app.ref_shape, weights,
                              fps=[d.fps for d in data]), None
    except UsageError:
        return None, None  # too few frames even for the shared L: the shape change alone


@_keeps_frames
def train(
    takes: Sequence[Take],
    out_dir: str | Path,
    *,
    options: TrainOptions | None = None,
    progress: Callable[[str], None] | None = None,
    truth: Sequence[TakeTruth] | None = None,
    carried: Carried | None = None,
) -> dict[str, Any]:
    """Train a model folder from takes of one text in several styles.

    Parameters
    ----------
    takes : sequence of Take
        One per style, each a video with the speech audio.
    out_dir : path
        The model folder to write.
    options : TrainOptions
    progress : callable, optional
        Receives one-line progress messages.
    truth : sequence of TakeTruth, optional
        One per take: the oracle's ground-truth points (no landmarker, no refining) and
        alignment (content time instead of DTW). Never a product path: benchmarks only.
    carried : Carried, optional
        The other styles carried onto the one take of ``takes`` (:func:`train_from_neutral`):
        their frames are the take's own, so they align frame for frame.

    Returns
    -------
    dict
        The manifest written, plus (not in the file) ``"timings"`` (seconds per stage),
        ``"frame_pairs"`` (style → (P, 2) reference/take frame pairs of the alignment) and
        ``"bundle_starts"``.
    """
    opts = options or TrainOptions()
    say = progress or (lambda _m: None)
    timings: dict[str, float] = {}
    styles = [t.style for t in takes]
    ref_style = opts.reference or styles[0]
    if ref_style not in styles:
        raise UsageError(f"--reference {ref_style!r} is not one of the takes' styles")

    if truth is not None and len(truth) != len(takes):
        raise UsageError("truth needs one entry per take")
    if carried is not None:
        if len(takes) != 1 or truth is not None:
            raise UsageError("carried styles go with exactly one take of the person's own")
        real_style = takes[0].style
        takes = [*takes, *(Take(c.style, takes[0].path) for c in carried.takes)]
        styles = [t.style for t in takes]
        ref_style = real_style
        if len(set(styles)) != len(styles):
            raise UsageError("a carried style repeats the take's own: " + ", ".join(styles))
    if opts.align not in ALIGNMENTS:
        raise UsageError(f"--align must be one of {', '.join(ALIGNMENTS)}, got {opts.align!r}")
    alignment = "carried" if carried is not None else opts.align
    tracks: dict[Path, AudioTrack] = {}  # each take's audio, decoded once
    if alignment not in ("lips", "carried"):
        silent = []
        for take in takes:
            try:
                tracks[take.path] = take_audio(take.path)
            except InputError:
                if alignment == "audio":
                    raise
                silent.append(take)
        alignment = "lips" if silent else "audio"
        if silent:
            say(f"{silent[0].path.name}{f' and {len(silent) - 1} more' if len(silent) > 1 else ''}"
                " without usable sound: the takes are aligned by the lips")
    t0 = time.perf_counter()
    landmarker = FaceLandmarker(tracking=True, max_faces=1)
    data: list[TakeData] = []
    for k, take in enumerate(takes):
        if carried is not None:
            pts = carried.points if k == 0 else carried.takes[k - 1].points
            d = TakeData(take=take, points=np.asarray(pts, np.float32),
                         fps=carried.fps, n_frames=len(pts))
            data.append(d)
            continue
        say(f"landmarks: {take.style} ({take.path.name})")
        if truth is None:
            d = landmark_take(take, landmarker=landmarker)
        else:
            pts = np.asarray(truth[k].points, np.float32)
            d = TakeData(take=take, points=pts, fps=_fps(take.path), n_frames=len(pts))
        if alignment == "audio":
            audio_features(d, tracks[take.path])
        data.append(d)
    timings["landmarks_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    say("appearance model")
    shapes = np.concatenate([d.points for d in data])

    def images() -> Iterator[np.ndarray]:
        for d in data:
            for f in _frames(d.take.path):
                yield f.image

    ks_fit, kg_fit = _fit_modes(opts)
    if carried is None:
        fit = fit_appearance_codes(shapes, images(), shape_modes=ks_fit, texture_modes=kg_fit)
    else:
        fit = fit_appearance_codes(
            shapes, np.concatenate([carried.textures, *(c.textures for c in carried.takes)]),
            shape_modes=ks_fit, texture_modes=kg_fit, ref_shape=carried.ref_shape,
            ref_size=carried.ref_size)
    app = fit.model
    refined = [d.points for d in data]
    # Carried takes have no frames of their own to refine on (their points are the real take's,
    # moved by the donors).
    for r in range(opts.refine if truth is None and carried is None else 0):
        say(f"refining the training points ({r + 1}/{opts.refine})")
        # Each round starts from the last one's points: the registration improves by rounds.
        refined = refine_points(_refining_model(app, opts), data, refined,
                                texture_modes=opts.refine_texture_modes)
        fit = fit_appearance_codes(np.concatenate(refined), images(),
                                   shape_modes=ks_fit, texture_modes=kg_fit)
        app = fit.model
    start = 0
    for d in data:
        d.codes = fit.codes[start : start + d.n_frames]
        start += d.n_frames
    say("the mouth's interior")
    real = data[:1] if carried is not None else data  # the takes with frames of their own
    mouth_bank = build_mouth_bank([
        (styles.index(d.take.style), pts, (f.image for f in _frames(d.take.path)))
        for d, pts in zip(real, refined[: len(real)], strict=True)])
    timings["appearance_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    say({"audio": "audio alignment", "lips": "lip alignment"}.get(
        alignment, "carried styles: frame for frame with the take"))
    ref = data[styles.index(ref_style)]
    cols = []
    paths = {}
    aligned_how = {}
    by_lips = (lips.align_takes_by_lips([d.points for d in data], [d.fps for d in data],
                                        reference=styles.index(ref_style), band=opts.dtw_band)
               if truth is None and alignment == "lips" else None)
    for k, d in enumerate(data):
        if carried is not None:
            pairs = align.identity_map(ref.n_frames)
            aligned_how[d.take.style] = "reference" if d is ref else "carried"
        elif truth is not None:
            pairs = align.content_time_map(truth[styles.index(ref_style)].content_time,
                                           truth[k].content_time)
        elif by_lips is not None:
            got = by_lips[k]
            pairs, aligned_how[d.take.style] = got.pairs, got.by
            if got.by == "linear":
                say(f"{d.take.path.name}: the lips show too little to align by (by way of "
                    f"another take they land {got.disagreement:.1f} frames from where they "
                    f"land directly, more than the {got.correction:.1f} they would move a "
                    "linear stretch); it is stretched linearly onto the reference: record with "
                    "sound for a better model")
            elif got.by == "lips" and not np.isfinite(got.disagreement):
                say(f"{d.take.path.name}: aligned by the lips untested (the test needs a third "
                    "take to go by)")
        else:
            pairs = audio_pairs(ref, d, band=opts.dtw_band)
            aligned_how[d.take.style] = "reference" if d is ref else "audio"
        cols.append(align.columns_for_reference(pairs, d.codes, ref.n_frames))
        paths[d.take.style] = pairs
    columns = np.stack(cols)  # (S, C, K)
    timings["alignment_s"] = time.perf_counter() - t0

    # The head's posture per frame (learn.posture), aligned like the codes.
    frame = posture_frame(app)
    starts_of = np.cumsum([0] + [d.n_frames for d in data])
    take_poses = [fit.poses[a:b] for a, b in itertools.pairwise(starts_of)]

    def postures_of(model: AppearanceModel) -> tuple[list[np.ndarray], np.ndarray]:
        # With the pose change learnt from the shape, from the head's own pose (the
        # expression's share is the shape's already: learn.shape_pose.head_poses).
        if opts.pose_from_shape and model.shape_pose is None:
            model = replace(model, shape_pose=_shape_pose(model, data, take_poses, paths, ref)[0])
        posts = [training_postures(model_head_poses(model, poses, d.codes), frame, fps=d.fps)
                 for d, poses in zip(data, take_poses, strict=True)]
        cols = [align.columns_for_reference(paths[d.take.style], post, ref.n_frames)
                for d, post in zip(data, posts, strict=True)]
        return posts, np.stack(cols)  # (S, C, 4)

    take_post, post_cols = postures_of(app)

    t0 = time.perf_counter()
    say("choosing the model's capacity")
    choice = _capacity(app, columns, opts, post_cols)
    cap = choice.best if choice is not None else capacity.Capacity(
        int(opts.shape_modes or ks_fit), int(kg_fit), int(opts.content_dim or 10),
        float(opts.ridge or 0.15))
    if (cap.shape_modes, cap.texture_modes) != (app.Ks, app.Kg):
        full = app
        app = truncate_appearance(full, shape_modes=cap.shape_modes,
                                  texture_modes=cap.texture_modes)
        columns = recode(full, app, columns)
        for d in data:
            d.codes = recode(full, app, d.codes)
    style_pose = None
    if opts.pose_from_shape:
        shape_pose, style_pose = _shape_pose(app, data, take_poses, paths, ref)
        app = replace(app, shape_pose=shape_pose)
        if cap.posture_weight > 0:
            take_post, post_cols = postures_of(app)
    gains = ((choice.shape_gain, choice.texture_gain)
             if choice is not None and opts.learn_gains else (1.0, 1.0))
    posture = None
    if cap.posture_weight > 0:
        wp = capacity.posture_block_weight(post_cols, cap.posture_weight)
        columns = np.concatenate([columns, wp * post_cols], axis=2)
        for d, post in zip(data, take_post, strict=True):
            d.codes = np.concatenate([d.codes, wp * post], axis=1)
        posture = {"weight": wp, "point": frame.point, "iod": frame.iod}
    timings["capacity_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    say("bilinear models")
    y3, starts = bundles(columns, opts.bundle)
    j = cap.content_dim
    if y3.shape[1] < j:
        raise UsageError(f"only {y3.shape[1]} bundles for --content-dim {j}: record longer takes")
    # The content is read from the shape and texture only; the posture block is predicted.
    observed = bilinear.read_rows(columns.shape[2], app.K, opts.bundle)
    asym = bilinear.fit_asymmetric(y3, content_dim=j, ridge=cap.ridge, observed=observed)
    sym = bilinear.fit_symmetric(y3, style_dim=opts.style_dim or len(styles), content_dim=j)
    # The style is told by the shape and texture too: the posture rows are zero in every
    # style's subspace, so a live bundle's posture (measured causally, not as in training)
    # adds the same to every style's residual.
    auto = fit_auto_style(y3 if observed is None else y3 * observed,
                          dim=min(j, y3.shape[1] - 1))
    mean_y = np.stack([np.nanmean(d.codes, axis=0) for d in data]).astype(np.float32)
    timings["bilinear_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    say("calibrating the person check")
    threshold, own = residual_threshold(app, real)
    say("calibrating the identity check")
    identity, identity_stats = identity_from_frames(
        _identity_frames(real), landmarker=landmarker)
    timings["calibration_s"] = time.perf_counter() - t0

    aligned_by = "ground truth" if truth is not None else alignment
    recon = bilinear.stack(y3) - asym.W.reshape(len(styles) * y3.shape[2], j) @ asym.B
    stats = {
        "takes": {d.take.style: {"frames": d.n_frames, "frames_without_face": d.missing,
                                 "fps": round(d.fps, 3)} for d in data},
        "reference": ref_style,
        "alignment": aligned_by,
        "alignment_per_take": aligned_how,
        "bundles": int(y3.shape[1]),
        "shape_variance_explained": round(float(app.shape_explained), 6),
        "texture_variance_explained": [round(float(v), 6) for v in app.texture_explained],
        "bilinear_relative_error": round(float(np.linalg.norm(recon) /
                                               np.linalg.norm(bilinear.stack(y3))), 6),
        "tracker_residual_median": round(float(np.median(own)), 4),
        "refine_rounds": int(opts.refine if truth is None else 0),
        "refine_shape_modes": (None if truth is not None or not opts.refine
                               else opts.refine_shape_modes),
        "ridge": float(cap.ridge),
        "capacity": _capacity_stats(choice),
        "posture": posture is not None,
    }
    donors = {c.style: list(c.donors) for c in carried.takes} if carried is not None else None
    if donors is not None:
        stats["donors"] = donors
        stats["residual_judges_person"] = False  # one take's look: the identity decides
    t0 = time.perf_counter()
    say(f"writing {out_dir}")
    from espace_live.learn.report import training_report

    html, assets = training_report(
        app=app, data=data, columns=columns, y3=y3, asymmetric=asym, paths=paths,
        ref=ref, residuals=own, threshold=threshold, styles=styles,
        alignment=aligned_by, aligned_how=aligned_how,
        donors=donors,
    )
    manifest = write_model_folder(
        out_dir, appearance=app, asymmetric=asym, symmetric=sym, styles=styles,
        bundle=opts.bundle, auto_style=auto, residual_threshold=threshold, stats=stats,
        report_html=html, report_assets=assets, style_mean_y=mean_y,
        residual_measure="tracker_fit",
        identity={"template": identity.template, "accept": identity.accept,
                  "keep": identity.keep, "calibration": identity_stats},
        basis_dtype=opts.basis_dtype,  # type: ignore[arg-type]
        restyle={"shape_gain": round(float(gains[0]), 4),
                 "texture_gain": round(float(gains[1]), 4)},
        posture=posture,
        style_pose=style_pose,
        mouth_bank=mouth_bank,
    )
    timings["write_s"] = time.perf_counter() - t0
    return {**manifest, "timings": timings, "bundle_starts": starts, "frame_pairs": paths,
            "take_points": {d.take.style: d.points for d in data},
            "take_fps": {d.take.style: d.fps for d in data}}


@_keeps_frames
def train_from_neutral(
    take: Take,
    donors: Sequence[str | Path | Donor],
    out_dir: str | Path,
    *,
    options: TrainOptions | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """A model of a new person from one neutral take, with the donors' styles carried onto it
    (DESIGN §1, "A new person from one neutral take"; :mod:`espace_live.learn.transfer`).

    Parameters
    ----------
    take : Take
        The person's take, in the style ``"neutral"`` (audio not needed).
    donors : sequence of path or Donor
        Model folders or donor banks of other people (``learn.donors``), each with a neutral
        style; their other styles are averaged across the donors that have them.
    out_dir, options, progress
        As :func:`train`.

    Returns
    -------
    dict
        As :func:`train`; the manifest's ``training.donors`` names each style's donors.
    """
    say = progress or (lambda _m: None)
    if take.style != NEUTRAL:
        raise UsageError(f"--styles-from goes with one take in the {NEUTRAL!r} style, "
                         f"got {take.style!r}")
    if not take.path.exists():
        raise InputError(f"no such file: {take.path}")
    bank = [d for x in donors for d in ([x] if isinstance(x, Donor) else load_donors(x))]
    say(f"landmarks: {take.style} ({take.path.name})")
    data = landmark_take(take)
    opts = options or TrainOptions()
    if opts.refine:
        # The donors' models were trained on refined points (the eigen-tracker's fit of the
        # take's own appearance model): the person's points are read the same way, or the
        # donors misread the content (docs/method.md, "A new person from one neutral take"),
        # and in every mode, as DONOR_OPTIONS refines a donor's.
        say("refining the take's points")
        ks_fit, kg_fit = _fit_modes(opts)
        first = fit_appearance_codes(data.points, (f.image for f in _frames(take.path)),
                                     shape_modes=ks_fit, texture_modes=kg_fit)
        data.points = refine_points(_refining_model(first.model, DONOR_OPTIONS), [data],
                                    [data.points],
                                    texture_modes=opts.refine_texture_modes)[0]
    ref_shape, ref_size = reference_frame(data.points)
    sampler = build_sampler(ref_shape, np.ascontiguousarray(triangles(), np.int32), size=ref_size)
    textures = np.zeros((data.n_frames, sampler.n_pixels, 3), np.float32)
    ok = np.isfinite(data.points).all(axis=(1, 2))
    for i, frame in enumerate(_frames(take.path)):
        if i < data.n_frames and ok[i]:
            sample_texture(sampler, frame.image, data.points[i], out=textures[i])
    say("carrying the donors' styles: " + ", ".join(d.name for d in bank))
    carried = carry_styles(bank, data.points, textures, person=sampler)
    return train([take], out_dir, options=options, progress=progress,
                 carried=Carried(points=data.points, ref_shape=ref_shape, ref_size=ref_size,
                                 textures=textures, takes=tuple(carried), fps=data.fps))
