"""Synthetic clips with ground truth: the Python API behind ``espace-live synth``.

:func:`render_clip` speaks a text in a style (:mod:`.speech`), turns the phonemes into mouth
tracks (:mod:`.visemes`), adds the style's face (:mod:`.styles`), moves the camera
(:mod:`.camera`, :mod:`.scenarios`), renders every frame (:mod:`.render`) and writes an H.264
video with the speech as AAC, and beside it the sidecar of DESIGN §3.3 (``clip.npz``; strings
as numpy unicode arrays, so ``np.load(allow_pickle=False)`` reads it). Each ``--as`` style is
rendered from the same speech, camera, drift and noise into ``clip.as_STYLE.mp4`` + ``.npz``.
:func:`frames_for` gives the raw frames without encoding (tests and benchmarks).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from espace_live.errors import OutputError, UsageError

from .actors import DEFAULT_ACTOR, get_actor
from .passages import DEFAULT_PASSAGE, get_passage
from .render import Renderer
from .rig import load_rig
from .scenarios import Plan, plan_scenario, visible_fraction
from .speech import Speech, content_time_at, speak_styled
from .styles import (
    STYLE_RIG_NAMES,
    blink_track,
    face_style,
    posture_track,
    speech_context,
    style_tracks,
)
from .visemes import rig_tracks

__all__ = ["Take", "frames_for", "make_take", "render_clip", "sidecar_path"]

#: Video after the last phoneme (the speech's own trailing silence is kept).
_TAIL_S = 0.3


@dataclass(frozen=True, eq=False)
class Take:
    """Everything shared by a clip and its ``--as`` renderings."""

    speech: Speech
    fps: float
    size: tuple[int, int]
    seed: int
    scenario: str
    n_frames: int
    times: np.ndarray  # (T,) s from the first audio sample
    speech_rig: np.ndarray  # (T, 6)
    speech_names: tuple[str, ...]
    content_time: np.ndarray  # (T,)
    between: np.ndarray
    emphasis: np.ndarray
    blinks: np.ndarray
    plan: Plan
    noise_sigma: float
    actor: str = DEFAULT_ACTOR


def make_take(
    *,
    style: str = "neutral",
    passage: str | None = None,
    text: str | None = None,
    seed: int = 0,
    size: tuple[int, int] = (640, 480),
    fps: float = 30.0,
    scenario: str = "talk",
    noise_sigma: float = 2.0,
    actor: str | None = None,
) -> Take:
    """Speak the text in ``style`` and plan the clip (no frames rendered yet)."""
    face_style(style)
    act = get_actor(actor)
    if fps <= 0:
        raise UsageError(f"fps must be positive, got {fps}")
    w, h = int(size[0]), int(size[1])
    if w < 32 or h < 32 or w % 2 or h % 2:
        raise UsageError(f"size must be even and at least 32x32, got {w}x{h}")
    if text is None:
        text = get_passage(passage or DEFAULT_PASSAGE)
    if not text.strip():
        raise UsageError("the text to speak is empty")
    speech = speak_styled(text, style=style, seed=seed)
    last = speech.phonemes[-1][2] if speech.phonemes else 0.0
    duration = max(speech.duration, last + _TAIL_S)
    n = max(math.ceil(duration * fps), 1)
    times = np.arange(n, dtype=np.float64) / fps
    srig, names = rig_tracks(speech, fps=fps, n_frames=n, t0=0.0)
    between, emphasis = speech_context(speech, times, fps)
    rig = load_rig(act.name)
    plan = plan_scenario(scenario, rig, n, fps=fps, size=(w, h), seed=seed,
                         face_height=act.face_height, centre=act.centre)
    return Take(
        speech=speech,
        fps=float(fps),
        size=(w, h),
        seed=int(seed),
        scenario=scenario,
        n_frames=n,
        times=times,
        speech_rig=srig,
        speech_names=names,
        content_time=content_time_at(speech, times),
        between=between,
        emphasis=emphasis,
        blinks=blink_track(times, seed=seed),
        plan=plan,
        noise_sigma=float(noise_sigma),
        actor=act.name,
    )


def take_style_tracks(take: Take, style: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The style tracks of a take rendered in ``style`` (:func:`styles.style_tracks` of its
    speech, pauses, emphasis, blinks and word timing, as the take's actor plays it)."""
    act = get_actor(take.actor)
    return style_tracks(
        style,
        take.speech_rig,
        take.speech_names,
        between=take.between,
        emphasis=take.emphasis,
        blinks=take.blinks,
        t=take.times,
        words=take.speech.words,
        gain=act.gain(style),
        photo_smile=act.photo_smile,
    )


def take_posture(take: Take, style: str) -> np.ndarray:
    """(T, 4) float32 head posture of a take rendered in ``style`` (:func:`posture_track`)."""
    return posture_track(style, between=take.between, emphasis=take.emphasis, t=take.times,
                         words=take.speech.words, amount=get_actor(take.actor).posture)


def frames_for(take: Take, style: str) -> Iterator[tuple[np.ndarray, np.ndarray, bool, np.ndarray]]:
    """Render a take in ``style``.

    Yields
    ------
    frame : (H, W, 3) uint8 ndarray
        RGB; an internal buffer, valid until the next frame.
    landmarks : (468, 2) float32 ndarray
        Ground truth, output pixels, x, y.
    visible : bool
    style_rig : (len(STYLE_RIG_NAMES),) float32 ndarray
    """
    rig = load_rig(take.actor)
    controls, textures, srig = take_style_tracks(take, style)
    posture = take_posture(take, style)
    ren = Renderer(rig, size=take.size, noise_sigma=take.noise_sigma, seed=take.seed)
    plan = take.plan
    for i in range(take.n_frames):
        cam = plan.camera[i]
        occluded: list[np.ndarray] = []
        overlay = None
        if plan.overlay is not None:
            overlay = _overlay_for(plan.overlay, ren.landmarks(controls[i], cam, posture[i]), i,
                                   occluded)

        frame, lm = ren.render(
            controls[i], textures[i], cam, gain=float(plan.gain[i]), index=i, overlay=overlay,
            posture=posture[i],
        )
        occ = occluded[0] if occluded else None
        vis = plan.actor_shown and visible_fraction(lm, take.size, occ) >= 0.9
        yield frame, lm, bool(vis), srig[i]


def _overlay_for(
    draw: Callable[[np.ndarray, np.ndarray, int], np.ndarray | None],
    landmarks: np.ndarray,
    index: int,
    occluded: list[np.ndarray],
) -> Callable[[np.ndarray], None]:
    """The renderer's overlay hook for one frame; occluder masks go to ``occluded``."""

    def overlay(frame: np.ndarray) -> None:
        mask = draw(frame, landmarks, index)
        if mask is not None:
            occluded.append(mask)

    return overlay


def sidecar_path(video: str | Path) -> Path:
    """``clip.mp4`` → ``clip.npz``."""
    return Path(video).with_suffix(".npz")


def _as_path(out: Path, style: str) -> Path:
    return out.with_name(f"{out.stem}.as_{style}{out.suffix}")


def _write_audio(container: Any, ast: Any, speech: Speech) -> None:
    import av

    chunk = ast.codec_context.frame_size or 1024
    samples = np.ascontiguousarray(speech.samples, np.float32)
    fmt = ast.codec_context.format.name
    for start in range(0, len(samples), chunk):
        block = samples[start : start + chunk]
        if len(block) < chunk:
            block = np.concatenate([block, np.zeros(chunk - len(block), np.float32)])
        data = (block * 32767).astype(np.int16) if fmt.startswith("s16") else block
        af = av.AudioFrame.from_ndarray(data[None, :], format=fmt, layout="mono")
        af.sample_rate = speech.sample_rate
        af.pts = start
        af.time_base = Fraction(1, speech.sample_rate)
        for pkt in ast.encode(af):
            container.mux(pkt)
    for pkt in ast.encode(None):
        container.mux(pkt)


def _encode(
    path: Path, take: Take, style: str, *, crf: int, preset: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[int, int]]:
    import av

    w, h = take.size
    rate = Fraction(take.fps).limit_denominator(1001)
    T = take.n_frames
    lms = np.empty((T, 468, 2), np.float32)
    vis = np.empty(T, bool)
    srig = np.empty((T, len(STYLE_RIG_NAMES)), np.float32)
    try:
        container = av.open(str(path), "w")
    except (OSError, av.error.FFmpegError) as exc:
        raise OutputError(f"cannot write {path}: {exc}") from None
    with container:
        vs = container.add_stream("libx264", rate=rate)
        vs.width, vs.height, vs.pix_fmt = w, h, "yuv420p"
        vs.time_base = 1 / rate
        vs.codec_context.time_base = 1 / rate
        vs.options = {"crf": str(crf), "preset": preset}
        speech = take.speech
        ast = container.add_stream("aac", rate=speech.sample_rate)
        ast.layout = "mono"
        for i, (frame, lm, v, sr) in enumerate(frames_for(take, style)):
            lms[i], vis[i], srig[i] = lm, v, sr
            vf = av.VideoFrame.from_ndarray(frame, format="rgb24")
            vf.pts = i
            vf.time_base = 1 / rate
            for pkt in vs.encode(vf):
                container.mux(pkt)
        for pkt in vs.encode():
            container.mux(pkt)
        _write_audio(container, ast, speech)
    # Timestamps as the file stores them.
    with av.open(str(path)) as c:
        st = c.streams.video[0]
        pts = sorted(int(p.pts) for p in c.demux(st) if p.pts is not None)
        base = st.time_base or Fraction(1, 1)
        tb = (base.numerator, base.denominator)
    pts_arr = np.asarray(pts, np.int64)
    if len(pts_arr) != T:
        pts_arr = np.round(np.arange(T) / take.fps * tb[1] / tb[0]).astype(np.int64)
    return lms, vis, srig, pts_arr, tb


def _write_sidecar(
    path: Path,
    take: Take,
    style: str,
    lms: np.ndarray,
    vis: np.ndarray,
    srig: np.ndarray,
    pts: np.ndarray,
    tb: tuple[int, int],
) -> None:
    names = tuple(take.speech_names) + STYLE_RIG_NAMES
    sp = take.speech
    np.savez_compressed(
        path,
        landmarks=lms,
        visible=vis,
        pts=pts,
        time_base=np.array(tb, np.int64),
        fps=np.float64(take.fps),
        style=np.array(style),
        content_time=take.content_time.astype(np.float64),
        phonemes=sp.phoneme_symbols.astype(str),
        phoneme_times=sp.phoneme_times,
        rig=np.concatenate([take.speech_rig, srig], axis=1).astype(np.float32),
        rig_names=np.array(names, dtype=str),
        camera=take.plan.camera.astype(np.float32),
        text=np.array(sp.text),
        audio_offset=np.float64(0.0),
        words=np.array([w[0] for w in sp.words], dtype=str),
        word_times=np.array([(w[1], w[2]) for w in sp.words], np.float64).reshape(-1, 2),
        speech_style=np.array(sp.style),
        scenario=np.array(take.scenario),
        seed=np.int64(take.seed),
        actor=np.array(take.actor),
        posture=take_posture(take, style),
    )


def render_clip(
    out_path: str | Path,
    *,
    style: str = "neutral",
    passage: str | None = None,
    text: str | None = None,
    seed: int = 0,
    size: tuple[int, int] = (640, 480),
    fps: float = 30.0,
    scenario: str = "talk",
    as_styles: Sequence[str] = (),
    noise_sigma: float = 2.0,
    crf: int = 18,
    preset: str = "veryfast",
    actor: str | None = None,
) -> list[Path]:
    """Write a synthetic clip and its sidecar, and one more pair per ``as_styles`` entry.

    Parameters
    ----------
    out_path : path
        The video (container from the extension, e.g. ``.mp4``); the sidecar is beside it with
        the extension ``.npz``; ``--as`` clips are ``stem.as_STYLE.ext``.
    style : str
        Speech and face style of the take.
    passage, text : str, optional
        A passage name (default ``alice``) or any text.
    seed : int
        Seeds prosody, camera, drift, blinks, expression envelopes and noise.
    size : (W, H)
    fps : float
    scenario : str
        One of :data:`~espace_live.synth.scenarios.SCENARIOS`.
    as_styles : sequence of str
        Further face styles rendered on the same take.
    noise_sigma : float
        Sensor noise in grey levels.
    crf : int
        libx264 constant rate factor.
    preset : str
        libx264 preset.
    actor : str, optional
        A name of :data:`~espace_live.synth.actors.ACTORS` (default the astronaut).

    Returns
    -------
    list of Path
        Every video written, the main one first.
    """
    out = Path(out_path)
    for s in as_styles:
        face_style(s)
    if not out.parent.exists():
        raise OutputError(f"cannot write {out}: no such directory {out.parent}")
    take = make_take(
        style=style,
        passage=passage,
        text=text,
        seed=seed,
        size=size,
        fps=fps,
        scenario=scenario,
        noise_sigma=noise_sigma,
        actor=actor,
    )
    written = []
    for s, path in [(style, out)] + [(s, _as_path(out, s)) for s in dict.fromkeys(as_styles)]:
        lms, vis, srig, pts, tb = _encode(path, take, s, crf=crf, preset=preset)
        _write_sidecar(sidecar_path(path), take, s, lms, vis, srig, pts, tb)
        written.append(path)
    return written
