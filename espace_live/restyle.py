"""The frame-level restyler (DESIGN §1, §3.4): track, restyle over a sliding bundle, synthesise.

Per frame: the generic landmarker (tracking mode) places the face, optionally refined by the
eigen-tracker; the eigen-tracker's residual at those points says whether this is the model's
person and whether the track is lost (a hand over the mouth); the frame's y joins a sliding
bundle of M frames; once the look-ahead has arrived, the bundle goes through the restyle
graph, which gives the change Δy of the frame being emitted; the input face is warped to the
restyled shape, the texture change is added, and the result is composited into the frame.

    r = Restyler(model, style="neutral", source_style="auto")
    for frame in frames:
        for out in r.push(frame):
            ...
    for out in r.flush():
        ...

Frames come out in order, one per frame pushed, ``lookahead`` frames late. A frame without a
restylable face comes out as the very same object that went in.
"""

from __future__ import annotations

import collections
import concurrent.futures
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from espace_live.autostyle import StyleEstimator, parse_mix
from espace_live.control.state import Control, Mix
from espace_live.errors import UsageError
from espace_live.face.landmarker import Face, FaceLandmarker, box_iou, load_kernels
from espace_live.face.tracker import JUDGE_ITERATIONS, EigenTracker, Fit
from espace_live.face.warp import sample_texture
from espace_live.learn.appearance import (
    delta_to_shape_texture,
    encode_normalised,
    normalise,
    texture_gain,
)
from espace_live.learn.posture import RunningRest, head_similarity
from espace_live.learn.shape_pose import model_head_poses, style_pose_change
from espace_live.media.frames import Frame
from espace_live.model import Model, load_model
from espace_live.person import PersonCheck, person_check_for
from espace_live.prepared import memoised
from espace_live.recheck import Recheck, Verdict
from espace_live.samples import Samples
from espace_live.synthesis import SynthesisMesh, Synthesizer, build_synthesis_mesh

STRANGER_MESSAGE = ("this model was trained on another face: record your own takes "
                    "(see README, 'Train on your own face')")

#: A new face is this person from its first frame that fits within the model's threshold, and a
#: stranger when none of its first this many frames does (a re-entering face fits badly for a
#: few frames while its landmarks settle; a stranger fits badly throughout).
VERIFY_FRAMES = 8
#: Frames over which the effect fades back in after a re-acquired track.
FADE_FRAMES = 5
#: A tracked frame whose residual exceeds this many times the track's recent median is a lost
#: track (a hand over the mouth): measured on the synthetic actor (the short fit's residual,
#: shipped model), 3.9 median, 8.3 p99 and 8.5 at most while the face is clear, 12–17 while a
#: hand covers the mouth.
LOST_FACTOR = 2.5
#: The same for a model from one neutral take (manifest ``training.residual_judges_person``
#: false): it has seen one look of its person, and their other moods fit it worse for seconds
#: at a time. Measured on two tuning actors' one-take models (piper, their own happy and angry
#: clips): those moods rose to at most 3.9× the track's median (at 2.5, hopper's angry clip lost
#: 60 of 149 frames to cuts, canon's 23); a hand over the mouth rose to 6.3–7.8× (hopper) and
#: 12–27× (canon). This sits between the two.
ONE_LOOK_LOST_FACTOR = 5.0
#: Frames of recent residuals the lost-track test compares with.
RESIDUAL_HISTORY = 30
#: A landmarker face is the tracked one when its box overlaps the track's by at least this (IoU).
SAME_FACE_IOU = 0.2
#: A face found again within this many frames of its track's last clear fit is judged against
#: that track's level, not taken as the new one: a hand still over the mouth when the landmarker
#: finds the face again does not become the track's level (it was restyled over until it left).
#: A face whose look really changed meanwhile (the light, say) is taken after that long.
REACQUIRE_MEMORY = 60
#: While the face in view is a stranger, the detector looks again every this many frames.
STRANGER_RECHECK = 30
#: With ``tracking="eigen"``, the generic landmarker checks the tracked face every this many
#: frames (and the eigen-tracker restarts from its points); in between the eigen-tracker follows
#: the face alone from its previous fit. Measured on a held-out synthetic passage (rabbit, six
#: pairs): the filter's p50 fell from 6.8 to 4.4 ms and the residual ratio moved from 0.658 to
#: 0.660 (every 10th frame: 0.662). While the track holds, that look runs beside the stream
#: (espace_live.recheck) and its verdict is taken VERDICT_LAG frames later.
CHECK_PERIOD = 5
#: The look started on a check frame is taken this many pushes later. With one, pushes back to
#: back (a file, a batch) waited for the look on the frame after every check (the look takes
#: longer than a push); with two it has two pushes' time. Measured at 640×480 with the shipped
#: model, six alternating runs: push p50 7.72 → 6.10 ms, p99 13.14 → 10.38 ms; the residual ratio
#: on six piper pairs: hopper 0.3378 both, canon 0.4984 → 0.4938. A "keep" then moves the
#: tracker's latest fit by the look's correction of the frame it saw (:meth:`Restyler._settle`).
VERDICT_LAG = 2
#: Each frame's change is the mean of the predictions for it by the two bundles the look-ahead
#: allows: the one centred on it, and the previous one (whose look-ahead slot it was). Measured
#: on the held-out rabbit passage (six pairs): the jitter ratio fell from 1.40 to 1.20 and the
#: residual ratio went from 0.662 to 0.658 (an exponential smoothing of Δy that reached the
#: same jitter lagged and cost 0.668; smoothing y inside the bundle did nothing).
PREVIOUS_BUNDLE_WEIGHT = 0.5
#: The change's gains of a model trained before they were learnt (its texture change was
#: carried at half strength, docs/method.md).
LEGACY_GAINS = {"shape_gain": 1.0, "texture_gain": 0.5}


@dataclass
class RestylerStats:
    """What a Restyler measured (seconds per frame, in push order) and its current state."""

    track_s: Samples = field(default_factory=Samples)
    restyle_s: Samples = field(default_factory=Samples)
    # The synthesis's set-up (restyled points, Δg laid out, clip, mouth interior), then its one
    # pass over the pixels (warp, Δg, soft mask and feathered blend fused: see warp.warp_blend).
    synthesis_s: Samples = field(default_factory=Samples)
    composite_s: Samples = field(default_factory=Samples)
    restarts: int = 0
    # After each push: "search" (no face taken), "verify" (a face being checked), "track" or
    # "stranger" (the face in view is not this person's).
    state: str = "search"
    source_style: str | None = None
    stranger: bool = False
    frames: int = 0
    restyled: int = 0

    def summary(self) -> dict[str, float]:
        def pct(v: Samples, q: float) -> float:
            return v.percentile_ms(q)

        return {
            "track_ms_p50": pct(self.track_s, 50), "track_ms_p99": pct(self.track_s, 99),
            "restyle_ms_p50": pct(self.restyle_s, 50),
            "synthesis_ms_p50": pct(self.synthesis_s, 50),
            "synthesis_ms_p99": pct(self.synthesis_s, 99),
            "composite_ms_p50": pct(self.composite_s, 50),
            "composite_ms_p99": pct(self.composite_s, 99),
            "restarts": self.restarts, "frames": self.frames, "restyled": self.restyled,
        }


@dataclass
class _Entry:
    frame: Frame
    fit: Fit | None
    fade: float  # 0..1 opacity of the effect on this frame
    y: np.ndarray | None = None  # the appearance code, pose by the model's own normalisation
    gain: float = 1.0  # the face's texture gain (appearance.texture_gain)
    pose: np.ndarray | None = None  # (2, 3) reference → image, as y's shape part was taken


class Restyler:
    """Restyle a stream of frames of one person.

    Parameters
    ----------
    model : Model or str or None
        A loaded model, a model folder, or ``None`` for the shipped default.
    style : str
        Target style or mix (``"neutral"``, ``"happy:0.7,neutral:0.3"``).
    source_style : str
        The input's style or mix, or ``"auto"``.
    strength : float
        Scale of the change Δy (0 returns every input frame unchanged).
    lookahead : int, optional
        Frames of look-ahead, 0 ≤ L ≤ bundle − 1 (default (bundle − 1) // 2, the paper's centred
        bundle; 0 is causal).
    absolute : bool
        Output the model's reconstruction of the target (the paper's eq. 13) instead of the
        input plus the change.
    texture_strength : float
        Scale of the texture part of the change, relative to ``strength``. The model's own
        gains (manifest ``restyle``: learnt by cross-validation on the takes) apply on top; a
        model without them is read with the earlier fixed texture gain of 0.5.
    tracking : {"eigen", "landmarks"}
        Where the face's points come from each frame. ``"eigen"``: the eigen-tracker follows the
        face from its previous fit, and every :data:`CHECK_PERIOD` frames (or when its fit looks
        lost or leaves the frame) restarts with a short fit (``face.tracker.JUDGE_ITERATIONS``)
        from the generic landmarker's points (tracking mode). ``"landmarks"``: the landmarker's
        points on every frame. Either way a fit's residual decides "this person or not" and a
        lost track (the model is trained on fitted points, so the residual at the landmarker's
        own points rises with their misregistration).
    baseline : {None, "constant"}
        ``"constant"`` replaces the model's Δy by the difference of the styles' mean y (the
        constant-offset baseline of DESIGN §3.5), through the same synthesis.
    warn : callable, optional
        Receives one-line warnings (default: stderr).
    delta_hook : callable, optional
        A diagnostic seam (``tools/diagnose_restyle.py``): ``delta_hook(frame.index, y, dy)``
        receives each restyled frame's code y (K,) and the change Δy (K,) about to be
        synthesised (after ``strength``), and returns the Δy to synthesise instead. The
        synthesis adds the styles' own pose share for the returned Δy and the frame's y
        (``Model.style_pose``; it moves the face even for a zero Δy when the styles differ).
    inplace : bool
        Write the restyled face into the pushed frame's own array (copying only the face's
        box) instead of a copy of the whole frame. For callers that own their frames and do
        not read them again (``espace-live run`` decodes each frame anew); default False: a
        pushed frame is never changed.

    Attributes
    ----------
    last_fit : Fit or None
        The fit of the frame pushed last (None: no restylable face), for diagnostics.

    Not thread-safe: one Restyler per stream. The exception is the live settings
    (:meth:`set_style`, :meth:`set_source_style`, :meth:`set_strength`, :meth:`bypass`): one
    controller thread may call them beside the stream's thread; :meth:`push` takes a change
    between frames and blends it in over ``control.BLEND_FRAMES`` frames.
    """

    def __init__(
        self,
        model: Model | str | None = None,
        *,
        style: str = "neutral",
        source_style: str = "auto",
        strength: float = 1.0,
        lookahead: int | None = None,
        absolute: bool = False,
        texture_strength: float = 1.0,
        tracking: str = "eigen",
        baseline: str | None = None,
        warn: Callable[[str], None] | None = None,
        delta_hook: Callable[[int, np.ndarray, np.ndarray], np.ndarray] | None = None,
        inplace: bool = False,
    ) -> None:
        self.inplace = bool(inplace)
        self.model = model if isinstance(model, Model) else load_model(model)
        m = self.model
        self.styles = tuple(m.styles)
        self.bundle = int(m.bundle)
        if lookahead is None:
            lookahead = (self.bundle - 1) // 2
        if not 0 <= lookahead <= self.bundle - 1:
            raise UsageError(f"--lookahead must be in 0..{self.bundle - 1}, got {lookahead}")
        if not np.isfinite(strength) or strength < 0:
            raise UsageError(f"strength must be a non-negative number, got {strength}")
        self.lookahead = int(lookahead)
        self.strength = float(strength)
        if not np.isfinite(texture_strength) or texture_strength < 0:
            raise UsageError(f"texture strength must be non-negative, got {texture_strength}")
        self.texture_strength = float(texture_strength)
        self.absolute = bool(absolute)
        if tracking not in ("landmarks", "eigen"):
            raise UsageError(f"tracking must be 'landmarks' or 'eigen', got {tracking!r}")
        self.tracking = tracking
        if baseline not in (None, "constant"):
            raise UsageError(f"baseline must be None or 'constant', got {baseline!r}")
        self.baseline = baseline
        self._delta_hook = delta_hook
        self.last_fit: Fit | None = None
        self._face_box = np.zeros(4, np.float32)
        self.target = parse_mix(style, self.styles)
        self.auto = source_style == "auto"
        self.source = None if self.auto else parse_mix(source_style, self.styles)
        self._warn = warn or (lambda msg: print(f"espace-live: {msg}", file=sys.stderr))
        self.stats = RestylerStats()
        self._identity = self.strength == 0 or (
            self.source is not None and np.allclose(self.source, self.target) and not absolute
        )
        # The identity half of the person check (espace_live.person); None: residual alone.
        self._person: PersonCheck | None = (
            None if self._identity else person_check_for(m, self._warn))
        auto = m.manifest["auto_style"]
        self._estimator = StyleEstimator(len(self.styles), window=int(auto["window"]),
                                         margin=float(auto["margin"]))
        self._entries: collections.deque[_Entry] = collections.deque()
        self._history: collections.deque[_Entry] = collections.deque(maxlen=self.bundle)
        self._landmarker: FaceLandmarker | None = None
        self._tracker: EigenTracker | None = None
        # The periodic look at a tracked face, on its own thread with its own short fit.
        self._check_tracker: EigenTracker | None = None
        self._recheck = Recheck(self._judge)
        self._check_now = False  # the last look asked for the landmarker on this frame
        self._look_age = 0  # pushes begun since the pending look was submitted
        self._ticks_owed = 0  # the person check's frames that passed while a look was pending
        self._checked: Fit | None = None  # the stream's own fit of the frame the look is at
        self._synth: Synthesizer | None = None
        self._synthesis_mesh: SynthesisMesh | None = None
        self._state = "search"
        self._verify: list[float] = []
        self._recent: collections.deque[float] = collections.deque(maxlen=RESIDUAL_HISTORY)
        self._clear_at = -REACQUIRE_MEMORY - 1  # the frame of the track's last clear fit
        training = m.manifest.get("training", {})
        self._typical_residual = float(
            training.get("tracker_residual_median", m.residual_threshold / 6.0)
        )
        self._judge_fitted = m.manifest.get("residual_measure") == "tracker_fit"
        # A model from one neutral take has seen one look of its person: their other moods fit
        # its appearance model worse than its threshold (W009's real moods 4.7–7.8 × the take's
        # median residual against a threshold of 6 ×), so there the identity alone tells who it
        # is, and the residual only tells a lost track (docs/method.md).
        one_look = not bool(training.get("residual_judges_person", True))
        self._residual_judges = self._person is None or not one_look
        self._lost_factor = ONE_LOOK_LOST_FACTOR if one_look else LOST_FACTOR
        self._since_acquire = 0
        self._since_check = 0
        self._warned = False
        self._bundle_buf = np.zeros(self.bundle * m.K, np.float32)
        # The previous bundle's prediction for the frame emitted next (PREVIOUS_BUNDLE_WEIGHT).
        self._ahead = np.zeros(m.K, np.float32)
        self._ahead_source = np.zeros(len(self.styles), np.float32)
        self._ahead_for = -1
        self._emitted = 0
        self._tex = np.zeros((m.appearance.n_pixels, 3), np.float32)
        gains = m.manifest.get("restyle", LEGACY_GAINS)
        self._gain = np.ones(m.K, np.float32)  # the posture block's change is carried as is
        self._gain[: m.appearance.K] = np.float32(gains["texture_gain"])
        self._gain[: m.appearance.Ks] = np.float32(gains["shape_gain"])
        self._style_pose = m.style_pose
        # The head's posture about its running rest, when the model carries it (DESIGN §1).
        self._rest = RunningRest(m.posture) if m.posture is not None else None
        self.control = Control(self.styles, target=self.target, source=self.source,
                               strength=self.strength)

    # -- live settings (one controller thread beside the stream's) -----------------------------

    def set_style(self, mix: Mix) -> None:
        """Change the target style or mix; it blends in from the next frame out."""
        self.control.update(style=mix)

    def set_source_style(self, mix: Mix) -> None:
        """Change the input's style or mix, or ``"auto"``."""
        self.control.update(source=mix)

    def set_strength(self, x: float) -> None:
        """Change the strength (0..4)."""
        self.control.update(strength=x)

    def bypass(self, on: bool = True) -> None:
        """Fade the effect out (``on``) or back in; once out, the input frames come out."""
        self.control.update(bypass=on)

    def _take_control(self) -> None:
        # Between frames: the blended settings for the frame emitted next.
        c = self.control
        c.step()
        self.target, self.strength, self.auto = c.target, c.strength, c.needs_estimate
        self._identity = False  # keep tracking while the output is the input: ready to change

    # -- the public API ------------------------------------------------------------------------

    def push(self, frame: Frame, *, points: np.ndarray | None = None) -> list[Frame]:
        """Add a frame; returns the frames now ready (empty while the look-ahead fills).

        Parameters
        ----------
        frame : Frame
        points : (468, 2) or (n, 2) ndarray, optional
            A diagnostic seam: the face's points (x, y image pixels, e.g. ground truth) used
            instead of tracking; the face is taken to be this person, with no fade-in.
        """
        self._settle()
        self.stats.frames += 1
        if self.control.touched:
            self._take_control()
        if self._identity:
            return [frame]
        if self._person is not None:
            if self._recheck.pending:
                self._ticks_owed += 1  # the look may be reading the check's clock
            else:
                self._person.tick()
        t0 = time.perf_counter()
        if points is None:
            fit = self._track(frame.image)
        else:
            self._ensure_tracking()
            assert self._tracker is not None
            fit = self._tracker.measure(frame.image, points)
            self._since_acquire = FADE_FRAMES
        self.last_fit = fit
        self.stats.state = self._state
        self.stats.track_s.append(time.perf_counter() - t0)
        # Nothing changes while a new face is being checked; once it is, the effect fades in.
        fade = min(1.0, self._since_acquire / FADE_FRAMES) if fit is not None else 0.0
        entry = _Entry(frame, fit, fade)
        if fit is not None and fade > 0:
            # y by the appearance model's own normalisation (pose from the rigid points, gain-
            # normalised texture): the codes the bilinear model was trained on.
            app = self.model.appearance
            # The tracker sampled this texture at these points already (same reference frame).
            tex = fit.texture if fit.texture is not None else sample_texture(
                app.sampler, frame.image, fit.points, out=self._tex
            )
            x, entry.pose = normalise(app, fit.points)
            entry.y = encode_normalised(app, x, tex)
            if self._rest is not None:
                # The head's own pose, as the trainer measured it.
                head = model_head_poses(app, entry.pose, entry.y)
                posture = self._rest.update(head) * self.model.posture_weight
                entry.y = np.concatenate([entry.y, posture.astype(np.float32)])
            entry.gain = float(texture_gain(app, tex))
        self._entries.append(entry)
        out = []
        while len(self._entries) > self.lookahead:
            out.append(self._emit())
        return out

    def flush(self) -> list[Frame]:
        """The frames still held for look-ahead (call once, at the end of the stream)."""
        self._settle(now=True)
        out = []
        while self._entries:
            out.append(self._emit())
        return out

    def prepare(self) -> None:
        """Load the landmarker and the eigen-tracker now rather than on the first frame.

        Building the tracker's model takes a second or more; a live source (a camera) should
        not wait for it with its first frames queued, so ``espace-live run`` calls this before
        opening the input. Idempotent; nothing to do when the Restyler returns its input.
        """
        if self._identity and not self.control.touched:
            return
        with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
            # onnxruntime builds its sessions without the GIL: beside numba's own set-up (where
            # the kernels were not compiled ahead of time), which the main thread pays
            # meanwhile (measured: 0.25–0.3 s of the start-up saved).
            jobs = [pool.submit(self._ensure_landmarker)]
            if self._person is not None:
                jobs.append(pool.submit(self._person.prepare))
            load_kernels()
            self._ensure_tracker()
            for job in jobs:
                job.result()

    # -- tracking ------------------------------------------------------------------------------

    def _ensure_tracking(self) -> None:
        self._ensure_landmarker()
        self._ensure_tracker()

    def _ensure_landmarker(self) -> None:
        if self._landmarker is None:
            self._landmarker = FaceLandmarker(tracking=True, max_faces=4)

    def close(self) -> None:
        """Stop the Restyler's worker threads (the recheck's and the person check's); push
        nothing after this."""
        self._recheck.close()
        if self._person is not None:
            self._person.close()

    def __enter__(self) -> Restyler:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _ensure_tracker(self) -> None:
        if self._tracker is None:
            self._tracker = EigenTracker(self.model.tracker_model,
                                         start_iterations=JUDGE_ITERATIONS)
            self._check_tracker = EigenTracker(self.model.tracker_model,
                                               start_iterations=JUDGE_ITERATIONS)

    def _track(self, image: np.ndarray) -> Fit | None:
        """The face to restyle in this frame, or None (no face, a stranger, a lost track)."""
        self._ensure_tracking()
        assert self._tracker is not None and self._landmarker is not None
        if self._state == "stranger":
            self._since_acquire += 1
            if self._since_acquire < STRANGER_RECHECK:
                return None
            self._state = "search"  # another face may have come into view
            self._landmarker.reset()
        warm = self._follow_alone(image)
        if warm is not None:
            return warm
        # The landmarker decides on this thread now: a pending look must not be using it.
        self._collect()
        self._since_check = 0
        self._check_now = False
        faces = self._landmarker.process(image)
        if not faces:
            self._lose()
            return None
        fit = self._acquire(image, faces) if self._state == "search" else self._follow(image, faces)
        if fit is None:
            return None
        self._since_acquire += 1
        return fit

    def _follow_alone(self, image: np.ndarray) -> Fit | None:
        """The eigen-tracker from its previous fit; None when this frame needs the landmarker
        (no fit to start from, the fit looks lost or has left the frame, or the last look asked
        for it: the landmarker then decides). When a look is due it starts here, beside the
        rest of this frame's work (:meth:`_judge`), and :meth:`_settle` takes its verdict."""
        assert self._tracker is not None
        if (self.tracking != "eigen" or self._state != "track" or not self._tracker.started
                or self._check_now):
            return None
        due = self._since_check >= CHECK_PERIOD - 1
        lost_at = self._lost_at()
        if due:
            # Started first, so that it runs beside all of this frame's own work. A Restyler
            # whose look-ahead is shorter than the verdict's lag hands the frame back before the
            # look is collected (written in place, or reused by the caller): the look needs its
            # own copy. With a longer one the frame is still held when the look is collected.
            self._recheck.submit(image, self._face_box.copy(), lost_at,
                                 copy=self.lookahead < VERDICT_LAG)
            self._look_age = 0
        fit = self._tracker.track(image)
        if (not np.isfinite(fit.residual) or fit.residual > lost_at
                or not _inside(fit.points, image)):
            return None
        self._clear(fit.residual)
        if due:
            self._checked = fit
        self._since_acquire += 1
        self._since_check = 0 if due else self._since_check + 1
        return fit

    def _judge(self, image: np.ndarray, box: np.ndarray, lost_at: float) -> Verdict:
        """The landmarker's look at the tracked face (on the recheck thread): the landmarker,
        the short fit and the person check, which the stream's thread leaves alone until
        :meth:`_settle`."""
        assert self._landmarker is not None and self._check_tracker is not None
        faces = self._landmarker.process(image)
        if not faces:
            return Verdict("again")
        face, overlap = _nearest(box, faces)
        if overlap < SAME_FACE_IOU or not _whole(face, image):
            return Verdict("again")
        fit = self._measure(image, face, self._check_tracker)
        if not np.isfinite(fit.residual) or fit.residual > lost_at:
            return Verdict("again")
        if self._person is not None and not self._person.still(image, face.landmarks):
            return Verdict("stranger")
        return Verdict("keep", fit, np.asarray(face.box, np.float32))

    def _settle(self, *, now: bool = False) -> None:
        """Take the verdict of the look started :data:`VERDICT_LAG` frames before (before
        anything else of this push touches the landmarker, the person check or the tracker);
        ``now``: whatever its age (the stream ends)."""
        if not self._recheck.pending:
            return
        self._look_age += 1
        if self._look_age < VERDICT_LAG and not now:
            return
        verdict = self._collect()
        if verdict is None:
            return
        if verdict.kind == "keep":
            assert (self._tracker is not None and verdict.fit is not None
                    and verdict.box is not None)
            last, checked = self._tracker.last, self._checked
            if last is not None and checked is not None:
                # The look re-anchors the frame it saw; the tracker has followed the face past
                # it since, so it keeps that motion and takes the look's correction.
                moved = last.points + (verdict.fit.points - checked.points)
                self._tracker.resume(replace(last, points=moved.astype(np.float32)))
            else:
                self._tracker.resume(verdict.fit)
            self._face_box = verdict.box
            self._clear(verdict.fit.residual)
        elif verdict.kind == "stranger":
            self._refuse()
        else:
            self._check_now = True

    def _collect(self) -> Verdict | None:
        """The pending look's verdict (waiting for it); the person check's clock then catches
        up with the frames pushed meanwhile."""
        verdict = self._recheck.collect()
        if self._person is not None:
            for _ in range(self._ticks_owed):
                self._person.tick()
        self._ticks_owed = 0
        return verdict

    def _clear(self, residual: float) -> None:
        """A fit the track takes: its residual joins the track's level."""
        self._recent.append(residual)
        self._clear_at = self.stats.frames

    def _lost_at(self) -> float:
        # Against the track's recent level, but never below the person's own level in training:
        # a track acquired on a half-visible face must not make its clear frames look lost.
        # statistics.median, not np.median: the same value, and numpy's imports numpy.ma on
        # its first call (≈ 20 ms of the second frame of every command).
        level = statistics.median(self._recent) if self._recent else float("nan")
        return self._lost_factor * max(float(level), self._typical_residual)

    def _measure(self, image: np.ndarray, face: Face, tracker: EigenTracker | None = None) -> Fit:
        """The short fit from the landmarker's points (its residual judges the face); with
        ``tracking="landmarks"`` the face keeps the landmarker's points. ``tracker``: the one
        to fit with (default the stream's)."""
        tracker = tracker or self._tracker
        assert tracker is not None
        if not self._judge_fitted:
            # A model calibrated at the landmarker's own points (residual_measure
            # "tracker_residual", trainers before the fitted training points): judge there.
            at = tracker.measure(image, face.landmarks)
            if self.tracking == "landmarks":
                return at
            fit = tracker.start(image, face.landmarks)
            return fit if fit.residual < at.residual else at
        fit = tracker.start(image, face.landmarks)
        if not np.isfinite(fit.residual):
            # The short fit collapsed (face.tracker.MAX_SCALE_CHANGE): the landmarker's points
            # and their own residual stand, and the tracker restarts from them next frame.
            tracker.reset()
            return tracker.measure(image, face.landmarks)
        if self.tracking == "landmarks":
            at = tracker.measure(image, face.landmarks)
            fit = replace(at, residual=fit.residual)
        return fit

    def _acquire(self, image: np.ndarray, faces: list[Face]) -> Fit | None:
        """A face (re)appeared: take the one the model fits best, and start checking it."""
        faces = [f for f in faces if _whole(f, image)]
        if faces and self._recent and self.stats.frames - self._clear_at <= REACQUIRE_MEMORY:
            # Back soon after its track was lost: only as clear as that track was (before the
            # person check, whose embedding would be spent on every frame of a covered face).
            lost_at = self._lost_at()
            faces = [f for f in faces[:3] if self._measure(image, f).residual <= lost_at]
        if not faces:
            return None  # only faces cut by the frame's edge, or not yet clear: look again
        if self._person is not None:
            faces = self._person.pick(image, faces)  # only this person's faces, best first
            if not faces:
                if self._person.give_up():
                    self._refuse()
                return None
        fits = [(self._measure(image, f), f) for f in faces[:3]]
        best, face = min(fits, key=lambda fv: fv[0].residual)
        if not np.isfinite(best.residual):
            return None
        self.stats.restarts += 1
        self._state = "verify"
        self._verify = [best.residual]
        self._recent.clear()
        self._clear(best.residual)
        self._since_acquire = 0
        self._face_box = face.box
        self._estimator.reset()
        self._decide_person()
        return best if self._state == "track" else None

    def _follow(self, image: np.ndarray, faces: list[Face]) -> Fit | None:
        """The tracked face in this frame: the one nearest where it was; lost if it fits badly."""
        face, overlap = _nearest(self._face_box, faces)
        if overlap < SAME_FACE_IOU:
            self._lose()
            return self._acquire(image, faces)
        self._face_box = face.box
        if not _whole(face, image):
            # Part of the face is out of the frame: neither judge it nor restyle it.
            self._cut()
            return None
        fit = self._measure(image, face)
        if not np.isfinite(fit.residual) or fit.residual > self._lost_at():
            # A hand over the mouth: cut to the original until the face fits again, then fade in
            # (the person was checked already).
            self._cut()
            return None
        self._clear(fit.residual)
        if self._person is not None and not self._person.still(image, face.landmarks):
            self._refuse()  # someone else is in the tracked place now
            return None
        if self._state == "verify":
            self._verify.append(fit.residual)
            self._decide_person()
            if self._state != "track":
                return None  # not yet known to be this person: leave the frame alone
        return fit

    def _decide_person(self) -> None:
        residual = float(np.min(self._verify))
        if not np.isfinite(residual) or (self._residual_judges
                                          and residual > self.model.residual_threshold):
            if len(self._verify) < VERIFY_FRAMES:
                return  # not yet: keep looking
            self._refuse()
        else:
            self._state = "track"
            self._since_acquire = 0  # the effect fades in from here

    def _refuse(self) -> None:
        """The face in view is not this person: leave frames alone, look again later."""
        self._state = "stranger"
        self._since_acquire = 0
        self.stats.stranger = True
        if self._tracker is not None:
            self._tracker.reset()
        if not self._warned:
            self._warned = True
            self._warn(STRANGER_MESSAGE)

    def _lose(self) -> None:
        self._state = "search" if self._state != "stranger" else "stranger"
        self._cut()

    def _cut(self) -> None:
        """No restyle on this frame; the effect fades in again, the tracker restarts from the
        landmarker (a fit judged lost is no start for the next frame)."""
        self._since_acquire = 0
        if self._tracker is not None:
            self._tracker.reset()
        if self._rest is not None:
            self._rest.reset()
        if self._person is not None:
            self._person.invalidate()

    # -- emitting ------------------------------------------------------------------------------

    def _emit(self) -> Frame:
        entry = self._entries.popleft()
        self._history.append(entry)
        self._emitted += 1
        if entry.y is None:
            return entry.frame
        t0 = time.perf_counter()
        bundle, slot = self._bundle(entry)
        m = self.model
        if self.auto:
            residuals = m.style_residuals(bundle)
            style = self._estimator.update(residuals)
            source = self._estimator.weights(style)
            self.stats.source_style = self.styles[style]
        else:
            source = self.source  # type: ignore[assignment]  # given when not auto
        if self.control.touched:
            source = self.control.source(source)
        assert source is not None
        if (np.allclose(source, self.target) and not self.absolute) or self.strength == 0:
            self.stats.restyle_s.append(time.perf_counter() - t0)
            return entry.frame
        y = entry.y
        if self.baseline == "constant":
            mean_y = m.arrays["style_mean_y"].astype(np.float32)
            dy = self.strength * ((self.target - source).astype(np.float32) @ mean_y)
        else:
            delta, absolute = m.restyle(bundle, source, self.target)
            dy = (absolute[slot] - y if self.absolute
                  else self._averaged(delta, slot, source) * self._gain)
        if self._delta_hook is not None:
            dy = np.asarray(self._delta_hook(entry.frame.index, y, dy), np.float32)
        self.stats.restyle_s.append(time.perf_counter() - t0)
        t1 = time.perf_counter()
        image = self._synthesise(entry, dy, source, bundle)
        assert self._synth is not None
        composite_s = self._synth.last_composite_s
        self.stats.synthesis_s.append(time.perf_counter() - t1 - composite_s)
        self.stats.composite_s.append(composite_s)
        self.stats.restyled += 1
        return replace(entry.frame, image=image)

    def _averaged(self, delta: np.ndarray, slot: int, source: np.ndarray) -> np.ndarray:
        """Δy of the frame in ``slot`` (after ``strength``): averaged with the previous
        bundle's prediction for it when that bundle ended on this frame with the same source
        (only across consecutive restyled frames with the same source)."""
        dy = delta[slot] * np.float32(self.strength)
        same = np.array_equal(self._ahead_source, source)
        if self._ahead_for == self._emitted and same:
            w = np.float32(PREVIOUS_BUNDLE_WEIGHT)
            dy = dy * (1 - w) + self._ahead * (w * np.float32(self.strength))
        np.copyto(self._ahead_source, source)
        if slot + 1 < self.bundle:
            np.copyto(self._ahead, delta[slot + 1])
            self._ahead_for = self._emitted + 1
        return dy

    def _bundle(self, entry: _Entry) -> tuple[np.ndarray, int]:
        """The M-frame bundle around ``entry`` (edge frames repeated) and the entry's slot."""
        m = self.model
        k = m.K
        slot = self.bundle - 1 - self.lookahead
        past = [e for e in list(self._history)[:-1] if e.y is not None][-slot:] if slot else []
        future = [e for e in list(self._entries)[: self.lookahead] if e.y is not None]
        seq: list[Any] = [*past, entry, *future]
        centre = len(past)
        buf = self._bundle_buf
        for i in range(self.bundle):
            j = min(max(i - slot + centre, 0), len(seq) - 1)
            buf[i * k : (i + 1) * k] = seq[j].y
        return buf, slot

    def _synthesise(self, entry: _Entry, dy: np.ndarray, source: np.ndarray,
                    bundle: np.ndarray) -> np.ndarray:
        m = self.model
        fit = entry.fit
        assert fit is not None
        image = entry.frame.image
        if self._synth is None or self._synth.shape != image.shape:
            if self._synthesis_mesh is None:
                self._synthesis_mesh = memoised(build_synthesis_mesh, m.appearance.ref_shape,
                                                head=m.posture is not None)
            self._synth = Synthesizer(self._synthesis_mesh, m.appearance.sampler, image.shape,
                                      mouth=m.mouth_bank)
        assert entry.pose is not None
        ka = m.appearance.K
        dx_ref, dg = delta_to_shape_texture(m.appearance, dy[:ka])
        if self._style_pose is not None and entry.y is not None:
            # Each style's own pose change with its shape (learn.shape_pose): the input's
            # style's taken out, the output's put in. The expression it is held with is the
            # bundle's mean (centred with a look-ahead of 1): the frame's own code carries the
            # tracker's jitter into the whole face's pose (jitter ratio 1.21 against 1.11 on
            # the photographer, the residual ratio the same).
            app = m.appearance
            held = bundle.reshape(self.bundle, -1)[:, : app.Ks].mean(axis=0)
            a = style_pose_change(self._style_pose, held / app.ws, dy[: app.Ks] / app.ws,
                                  source, self.target)
            move = app.pose_generators @ a.astype(np.float32)
            dx_ref = dx_ref + move.reshape(dx_ref.shape)
        linear = entry.pose[:, :2].astype(np.float32)
        dst = fit.points + dx_ref.astype(np.float32) @ linear.T
        head = None
        if m.posture is not None:
            head = head_similarity(dy[ka:] / m.posture_weight, entry.pose, m.posture)
            dst = dst @ head[:, :2].T.astype(np.float32) + head[:, 2].astype(np.float32)
        dg = dg * np.float32(self.texture_strength / entry.gain)
        out, _ = self._synth.render(image, fit.points, dst, entry.pose, dg, opacity=entry.fade,
                                    head=head, out=image if self.inplace else None,
                                    target=self.target)
        return out


def _nearest(box: np.ndarray, faces: list[Face]) -> tuple[Face, float]:
    """The face whose box overlaps ``box`` (x0, y0, x1, y1) most, and that overlap (IoU)."""
    overlap = box_iou(box, np.array([f.box for f in faces]).reshape(-1, 4))
    i = int(np.argmax(overlap))
    return faces[i], float(overlap[i])


def _whole(face: Face, image: np.ndarray) -> bool:
    """Whether the face's landmarks lie inside the frame (a 2-px margin)."""
    return _inside(face.landmarks, image)


def _inside(points: np.ndarray, image: np.ndarray) -> bool:
    """Whether (n, 2) x, y points lie inside the frame (a 2-px margin)."""
    h, w = image.shape[:2]
    lo = points.min(axis=0)
    hi = points.max(axis=0)
    return bool(lo[0] >= 2 and lo[1] >= 2 and hi[0] <= w - 3 and hi[1] <= h - 3)
