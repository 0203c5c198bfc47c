"""Facial styles of the synthetic actor: shape and texture, and how they play with the speech.

A style is a frozen :class:`FaceStyle` of gains. Per frame, every expression channel is a
deterministic function of the passage and its speech (so a style is never a constant offset,
and what it does with a passage can be learnt from the passage):

- per-word latents of the passage (:func:`word_latents`: an intensity and two gestures per
  word, seeded by the word's text and index, shared by every style, seed and ``--as``
  rendering), which each style expresses its own way;
- stress pulses and the pauses between words (brow flashes, knits and nods on stressed
  syllables; happy smiles widest between words; sadness hangs its head in pauses);
- the speech rig: the smile narrows on rounded vowels and protrusion; the jaw's range is
  scaled (anger compresses it, surprise widens it and lifts the brows with it); anger presses
  the lips and raises the chin on closures; the teeth-showing upper-lip raise gives way on
  closures, f/v and rounding.

There is no per-style randomness.
Blinks come from the clip's seed, not the style, so ``--as`` renderings blink together.
Smile values are absolute (0 = no smile); the rig's ``smile`` control is relative to the photo,
which smiles at :data:`PHOTO_SMILE`.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from espace_live.errors import UsageError

from .render import TEXTURES
from .rig import CONTROLS
from .speech import Speech

__all__ = [
    "CHANNELS",
    "FACE_STYLES",
    "PHOTO_SMILE",
    "STYLE_RIG_NAMES",
    "FaceStyle",
    "face_style",
    "posture_track",
    "style_tracks",
    "word_latents",
    "word_values",
]

#: The photo's own smile on the absolute scale.
PHOTO_SMILE = 1.5

#: The style columns of the sidecar's rig after the six speech parameters.
STYLE_RIG_NAMES: tuple[str, ...] = (
    "smile",
    "upper_lip_raise",
    "brow_raise",
    "brow_furrow",
    "brow_inner_raise",
    "eye_close",
    "lower_lid_raise",
    "jaw_range",
    "press",
    "cheek_raise",
    "chin_raise",
    "nostril_flare",
    "head_pitch",
    *(f"tex_{t}" for t in TEXTURES),
)


#: The expression channels a style drives through :class:`FaceStyle`'s gain maps.
CHANNELS: tuple[str, ...] = (
    "smile",  # absolute mouth-corner level (0 = none, the photo smiles at PHOTO_SMILE)
    "cheek",  # cheek raise (negative: the cheeks sag)
    "brow",  # brow raise
    "furrow",  # brows knit
    "inner",  # inner brows up (the sad brow)
    "eye",  # upper lid down (negative: eyes widened)
    "lower_lid",  # squint
    "chin",  # chin raise (mentalis)
    "nostril",  # nostril flare
    "pitch",  # head pitch, chin up (+) / down (−), about 0.1 rad per unit
    "width",  # lip spread around the speech's own
)


def _gains(**kw: float) -> tuple[tuple[str, float], ...]:
    bad = set(kw) - set(CHANNELS)
    if bad:
        raise ValueError(f"unknown channels {sorted(bad)}")
    return tuple(sorted(kw.items()))


@dataclass(frozen=True)
class FaceStyle:
    """One facial style: per-channel gains of the shared signals, and its speech interplay.

    Every channel of :data:`CHANNELS` is, per frame,
    ``level·E + word·G + word2·H + flash·(E − 1) + emph·stress + pause·between`` plus the
    content interactions of :func:`style_tracks`, where ``E`` (mean 1), ``G`` and ``H`` (zero
    mean) are the per-word latents of the passage (:func:`word_latents`, shared by every
    style), ``stress`` the pulses on stressed syllables and ``between`` the pauses between
    words.
    """

    level: tuple[tuple[str, float], ...] = ()
    word: tuple[tuple[str, float], ...] = ()
    word2: tuple[tuple[str, float], ...] = ()
    flash: tuple[tuple[str, float], ...] = ()
    emph: tuple[tuple[str, float], ...] = ()
    pause: tuple[tuple[str, float], ...] = ()
    smile_round: float = 0.6  # share of the smile lost at full rounding
    upper_lip_raise: float = 0.0  # teeth shown as the mouth opens
    jaw_range: float = 1.0
    jaw_base: float = 0.0  # jaw drop held throughout (the mouth hangs open)
    press: float = 0.5  # lip press at full closure (at least 0.5)
    chin_closure: float = 0.0  # chin raise on closures (the lips pressed by the mentalis)
    brow_jaw: float = 0.0  # brow raise per unit of jaw opening (surprise opens the face)
    articulation: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)  # jaw width round prot
    smile_max: float = 2.4  # highest smile the style reaches (a frowning one: 0)
    smile_min: float = -0.3  # deepest frown (corners down) the style reaches
    textures: tuple[float, ...] = (0.0,) * len(TEXTURES)
    #: Head posture per signal: (signal, (log scale, rotation rad, x IOD, y IOD)) with signals
    #: "stress", "pause", "word" and "word2" (see :func:`posture_track`).
    posture: tuple[tuple[str, tuple[float, float, float, float]], ...] = ()

    def gain(self, kind: str, channel: str) -> float:
        """The gain of ``channel`` in the map ``kind`` (level, word, word2, flash, emph, pause)."""
        return dict(getattr(self, kind)).get(channel, 0.0)


# textures: blush, redness, pallor, furrows, nasolabial, forehead
FACE_STYLES: dict[str, FaceStyle] = {
    # Neutral shows what the speaker makes of each word with small brow flashes, nods and lip
    # spread, so the per-word latents can be read from a neutral face too.
    "neutral": FaceStyle(
        level=_gains(brow=0.1),
        word=_gains(brow=0.25, pitch=0.6),
        word2=_gains(smile=-0.4, width=0.15),
        flash=_gains(brow=0.45, pitch=0.3, eye=-0.15),
        emph=_gains(brow=0.3, pitch=-0.25),
        smile_max=0.45,
        posture=(("stress", (0.0, 0.0, 0.0, -0.015)),),
    ),
    "happy": FaceStyle(
        level=_gains(smile=0.75, cheek=0.5, brow=0.2, lower_lid=0.3, pitch=0.1),
        word=_gains(smile=0.5, brow=-0.25, cheek=0.4, pitch=-0.3),
        word2=_gains(width=0.2, pitch=0.3),
        emph=_gains(smile=1.6, brow=1.2, cheek=0.8, pitch=0.7),
        pause=_gains(smile=1.0, cheek=0.6),
        smile_round=0.9,
        upper_lip_raise=1.0,
        jaw_range=0.95,
        articulation=(1.0, 1.5, 0.7, 0.8),
        textures=(1.0, 0.0, 0.0, 0.0, 0.5, 0.0),
        posture=(("stress", (0.015, 0.0, 0.0, -0.06)), ("word", (0.0, 0.04, 0.01, 0.0))),
    ),
    "angry": FaceStyle(
        level=_gains(smile=-0.3, furrow=0.7, lower_lid=1.0, nostril=0.6, chin=0.3, pitch=-0.3,
                     cheek=0.2),
        word=_gains(furrow=0.4, nostril=0.5, pitch=-0.6, chin=0.4),
        word2=_gains(smile=-0.2, width=0.15, nostril=0.3, cheek=0.3),
        emph=_gains(smile=-1.6, furrow=3.2, nostril=1.2, pitch=-0.8, width=0.3),
        upper_lip_raise=0.5,
        jaw_range=0.7,
        press=1.0,
        chin_closure=0.8,
        articulation=(1.0, 1.3, 1.15, 1.2),
        smile_max=0.0,
        smile_min=-0.45,
        textures=(0.0, 1.0, 0.0, 1.0, 0.0, 0.0),
        posture=(("stress", (0.04, 0.0, 0.0, 0.035)), ("word2", (0.0, 0.0, 0.015, 0.0))),
    ),
    "sad": FaceStyle(
        level=_gains(smile=-0.4, inner=0.8, brow=0.1, eye=0.5, chin=0.35, pitch=-0.5),
        word=_gains(inner=0.6, chin=1.0, pitch=-0.6),
        word2=_gains(smile=0.3, width=-0.3, eye=0.35, pitch=0.25),
        emph=_gains(smile=-0.6, brow=0.3, inner=1.8, eye=0.4),
        pause=_gains(smile=-0.25, chin=1.0, pitch=-0.5),
        jaw_range=0.6,
        articulation=(1.0, 0.6, 0.6, 0.6),
        smile_max=0.0,
        smile_min=-0.6,
        textures=(0.0, 0.0, 1.0, 0.0, 0.0, 0.0),
        posture=(("pause", (-0.01, 0.0, 0.0, 0.07)), ("word2", (0.0, -0.035, 0.0, 0.0))),
    ),
    "surprised": FaceStyle(
        level=_gains(smile=0.1, brow=0.7, eye=-0.6, pitch=0.35),
        word=_gains(brow=-0.7, eye=0.35),
        word2=_gains(pitch=-0.95, smile=0.4, width=0.3),
        flash=_gains(pitch=0.7),
        emph=_gains(brow=2.2, eye=-0.8, width=0.4, pitch=0.8),
        jaw_range=1.5,
        jaw_base=0.02,
        brow_jaw=0.5,
        articulation=(1.0, 1.0, 1.25, 1.2),
        smile_max=0.5,
        textures=(0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
        posture=(("stress", (-0.025, 0.0, 0.0, -0.08)),),
    ),
}


def face_style(name: str) -> FaceStyle:
    """The :class:`FaceStyle` called ``name``; UsageError naming the known ones."""
    try:
        return FACE_STYLES[name]
    except KeyError:
        raise UsageError(
            f"unknown style {name!r}; known: {', '.join(sorted(FACE_STYLES))}"
        ) from None


def _smooth(x: np.ndarray, sigma_frames: float) -> np.ndarray:
    if sigma_frames <= 0:
        return x
    r = int(np.ceil(3 * sigma_frames))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_frames) ** 2)
    k /= k.sum()
    return np.convolve(np.pad(x, r, mode="edge"), k, mode="valid")


def blink_track(t: np.ndarray, *, seed: int) -> np.ndarray:
    """Eye closure of blinks (0..1) at times ``t`` (s): every 2–6 s, ≈ 0.2 s long."""
    rng = np.random.default_rng([int(seed), 0xB11])
    out = np.zeros_like(t)
    if len(t) == 0:
        return out
    tb = rng.uniform(0.8, 2.5)
    while tb < t[-1] + 1:
        close, open_ = 0.07, rng.uniform(0.12, 0.18)
        d = t - tb
        out = np.maximum(
            out, np.where(d < 0, np.clip(1 + d / close, 0, 1), np.clip(1 - d / open_, 0, 1))
        )
        tb += rng.uniform(2.0, 6.0)
    return out


def _word_seed(text: str, index: int) -> list[int]:
    return [zlib.crc32(text.strip().lower().encode()), int(index), 0x5EED]


def word_values(words: Sequence[tuple[str, float, float]]) -> np.ndarray:
    """(W, 3) per-word latents (intensity E, gestures G and H) of :func:`word_latents`, one
    row per word, from the words' texts and indices only (standardised over the passage)."""
    z = np.array([np.random.default_rng(_word_seed(w, i)).standard_normal(3)
                  for i, (w, _, _) in enumerate(words)]).reshape(-1, 3)
    if len(z) >= 3:
        # Standardised over the passage: a short passage's few draws would otherwise leave a
        # mean gesture, i.e. a constant offset between styles.
        z = (z - z.mean(0)) / np.maximum(z.std(0), 1e-6)
    vals = np.empty_like(z)
    vals[:, 0] = np.clip(np.exp(0.75 * z[:, 0] - 0.28), 0.2, 2.2)
    vals[:, 1:] = np.clip(z[:, 1:], -2.0, 2.0)
    return vals


def word_latents(
    words: Sequence[tuple[str, float, float]], t: np.ndarray, *, fps: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-word latents of a passage: what the speaker makes of each word, as (T,) tracks.

    Each word's three are drawn from a generator seeded by the word's text and its index in the
    passage, never by the style or the clip seed, so every take of a passage (in any style, any
    seed) and every ``--as`` rendering shares them word for word; each style then expresses
    them its own way (:class:`FaceStyle`). Held through the word and to the middle of the
    gaps around it, eased over ≈ 0.12 s.

    Returns
    -------
    intensity : (T,) ndarray
        Log-normal, mean ≈ 1, within 0.35..1.9: how strongly the word is acted.
    gesture, gesture2 : (T,) ndarray
        Unit normals within ±2: two independent directions of the word's own gestures.
    """
    if len(words) == 0:
        return np.ones(len(t)), np.zeros(len(t)), np.zeros(len(t))
    vals = word_values(words)
    wt = np.array([(a, b) for _, a, b in words], np.float64)
    idx = np.searchsorted(0.5 * (wt[1:, 0] + wt[:-1, 1]), t)
    e, g, h = (_smooth(vals[idx, j], 0.12 * fps) for j in range(3))
    return e, g, h


def speech_context(speech: Speech, t: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Between-words weight and stress emphasis (both 0..1) at times ``t``.

    Returns
    -------
    between : (T,) ndarray
        1 in pauses and between words, 0 inside words (smoothed over ≈ 0.1 s).
    emphasis : (T,) ndarray
        Pulses (≈ 0.15 s) on stressed vowels.
    """
    speaking = np.zeros(len(t))
    for _, a, b in speech.words:
        speaking[(t >= a) & (t < b)] = 1.0
    between = 1.0 - _smooth(speaking, 0.1 * fps)
    emph = np.zeros(len(t))
    for sym, a, b in speech.phonemes:
        if "'" in sym:
            c = 0.5 * (a + b)
            emph = np.maximum(emph, np.exp(-0.5 * ((t - c) / 0.12) ** 2))
    return np.clip(between, 0, 1), emph


def style_tracks(
    name: str,
    speech_rig: np.ndarray,
    speech_names: tuple[str, ...],
    *,
    between: np.ndarray,
    emphasis: np.ndarray,
    blinks: np.ndarray,
    t: np.ndarray,
    words: Sequence[tuple[str, float, float]] = (),
    gain: float = 1.0,
    photo_smile: float = PHOTO_SMILE,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame rig controls, texture weights and sidecar style columns for a style.

    Deterministic in the speech: the same words, timing and speech rig give the same tracks in
    every clip (the clip seed only enters through the blinks).

    Parameters
    ----------
    name : str
        A key of :data:`FACE_STYLES`.
    speech_rig : (T, 6) ndarray
        :func:`~espace_live.synth.visemes.rig_tracks` output with ``speech_names``.
    between, emphasis, blinks : (T,) ndarray
        From :func:`speech_context` and :func:`blink_track`.
    t : (T,) ndarray
        Frame times in seconds.
    words : sequence of (str, float, float)
        The speech's words and spans in seconds (:attr:`Speech.words`): the per-word latents
        (:func:`word_latents`) come from them.
    gain : float
        How strongly the style shows (an actor's own, :attr:`Actor.style_gain`): scales its
        expression channels, textures and its jaw and lip articulation around the speech's own.
    photo_smile : float
        The actor's photo's own smile on the absolute scale (:attr:`Actor.photo_smile`).

    Returns
    -------
    controls : (T, K) float32 ndarray
        In :data:`~espace_live.synth.rig.CONTROLS` order.
    textures : (T, L) float32 ndarray
        In :data:`~espace_live.synth.render.TEXTURES` order.
    style_rig : (T, len(STYLE_RIG_NAMES)) float32 ndarray
    """
    st = face_style(name)
    fps = 1.0 / max(float(np.median(np.diff(t))), 1e-6) if len(t) > 1 else 30.0
    e, g, h = word_latents(words, t, fps=fps)
    col = {n: speech_rig[:, i].astype(np.float64) for i, n in enumerate(speech_names)}
    jaw, width, rnd = col["jaw"], col["lip_width"], col["rounding"]
    prot, clo, llt = col["protrusion"], col["closure"], col["lower_lip_teeth"]
    stress = emphasis - emphasis.mean()
    ch = {
        c: st.gain("level", c) * e
        + st.gain("word", c) * g
        + st.gain("word2", c) * h
        + st.gain("flash", c) * (e - 1.0)
        + st.gain("emph", c) * stress
        + st.gain("pause", c) * between
        for c in CHANNELS
    }
    if gain != 1.0:
        ch = {c: v * gain for c, v in ch.items()}
    # Anger's and sadness's frown deepens with the word's intensity, too (level·E above);
    # the jaw's range is the style's, scaled by how hard the word is acted.
    art = tuple(1.0 + (a - 1.0) * gain for a in st.articulation)
    base_range = 1.0 + (st.jaw_range * st.articulation[0] - 1.0) * gain
    jaw_range = base_range * (1.0 + 0.08 * (e - 1.0) * np.sign(st.jaw_range - 1.0))
    jaw_eff = jaw * jaw_range + st.jaw_base
    # Hyper- or hypo-articulation of the lips: the style scales their speech movements.
    width = 0.5 + (width - 0.5) * art[1]
    width = np.clip(width + ch["width"], 0.0, 1.0)
    rnd = np.clip(rnd * art[2], 0, 1)
    prot = np.clip(prot * art[3], 0, 1)
    narrowing = np.clip(1 - st.smile_round * np.clip(rnd + 0.5 * prot, 0, 1), 0, 1)
    # Bilabial closures press the lips together against the smile and the frown alike.
    relax = 1.0 - 0.35 * clo
    smile = ch["smile"] * relax * (narrowing if st.gain("level", "smile") > 0.5 else 1.0)
    # The teeth show more as the mouth opens, and not on closures, f/v or rounding.
    opening = np.clip(jaw / 0.3, 0, 1)
    ulr = st.upper_lip_raise * gain * opening * (1 - clo) * (1 - llt) * (1 - 0.6 * rnd)
    # Cheeks follow the smile's narrowing on rounded vowels as the corners do.
    cheek = ch["cheek"] * (narrowing if ch["cheek"].mean() > 0 else 1.0)
    brow = ch["brow"] + st.brow_jaw * np.clip(jaw_eff - st.jaw_base, 0, None)
    # The mentalis presses the lips on closures (anger) but lets the jaw open on vowels.
    chin = (ch["chin"] + st.chin_closure * clo) * (1 - np.clip(jaw / 0.4, 0, 1))
    lid = ch["eye"]
    eye = np.clip(lid + blinks * (1 - lid), -0.8, 1.0)
    press = clo * max(st.press, 0.5)
    # Keep every expression within what the face can do.
    smile = np.clip(smile, st.smile_min, st.smile_max)
    ulr = np.clip(ulr, 0.0, 1.2)
    brow = np.clip(brow, -0.3, 1.2)
    furrow = np.clip(ch["furrow"], 0.0, 1.4)
    inner = np.clip(ch["inner"], 0.0, 1.2)
    lower_lid = np.clip(ch["lower_lid"], 0.0, 1.0)
    # A blink over a squint: the lids meet, they do not cross.
    # (the knit brows push the upper lids down as well).
    eye = np.clip(eye, -0.6, 1.0 - 0.4 * lower_lid - 0.25 * furrow)
    cheek = np.clip(cheek, -0.3, 1.2)
    chin = np.clip(chin, 0.0, 1.2)
    nostril = np.clip(ch["nostril"], 0.0, 1.3)
    pitch = np.clip(ch["pitch"], -1.2, 1.0)
    k = {c: np.zeros(len(t)) for c in CONTROLS}
    k["jaw"] = jaw_eff
    k["lip_close"] = jaw_eff * clo
    k["lip_width"] = width - 0.5
    k["rounding"] = rnd
    k["protrusion"] = prot
    k["press"] = press
    k["lip_teeth"] = llt
    k["smile"] = smile - photo_smile
    k["upper_lip_raise"] = ulr
    k["brow_raise"] = brow
    k["brow_furrow"] = furrow
    k["brow_inner_raise"] = inner
    k["eye_close"] = eye
    k["lower_lid_raise"] = lower_lid
    k["cheek_raise"] = cheek
    k["chin_raise"] = chin
    k["nostril_flare"] = nostril
    k["head_pitch"] = pitch
    controls = np.stack([k[c] for c in CONTROLS], 1).astype(np.float32)
    tex = gain * np.asarray(st.textures, np.float64)[None, :] * np.clip(e, 0.5, 1.3)[:, None]
    # Smile folds deepen with the smile itself.
    level = st.gain("level", "smile") * gain
    if level > 0:
        tex[:, TEXTURES.index("nasolabial")] *= np.clip(smile / level, 0, 1.5)
    style_rig = np.concatenate(
        [
            np.stack(
                [smile, ulr, brow, furrow, inner, eye, lower_lid, jaw_range, press, cheek, chin,
                 nostril, pitch],
                1,
            ),
            tex,
        ],
        axis=1,
    ).astype(np.float32)
    return controls, tex.astype(np.float32), style_rig


def posture_track(
    name: str,
    *,
    between: np.ndarray,
    emphasis: np.ndarray,
    t: np.ndarray,
    words: Sequence[tuple[str, float, float]] = (),
    amount: float = 1.0,
) -> np.ndarray:
    """(T, 4) float32 head posture of a style: log scale, rotation (rad), x and y (IOD).

    The head moves with what is said (stressed syllables, pauses, each word's gestures), each
    style its own way (:attr:`FaceStyle.posture`), scaled by the actor's ``amount``
    (:attr:`Actor.posture`). The take's mean is taken out: a posture is the head's motion
    about the take's own rest, not a constant offset between takes (a camera placed anew for
    each take would hide one; DESIGN §1).
    """
    n = len(t)
    out = np.zeros((n, 4), np.float64)
    st = face_style(name)
    if amount == 0.0 or not st.posture or n == 0:
        return out.astype(np.float32)
    fps = 1.0 / max(float(np.median(np.diff(t))), 1e-6) if n > 1 else 30.0
    _, g, h = word_latents(words, t, fps=fps)
    signals = {"stress": emphasis - emphasis.mean(), "pause": between, "word": g, "word2": h}
    for sig, comp in st.posture:
        out += signals[sig][:, None] * np.asarray(comp, np.float64)[None, :]
    out -= out.mean(axis=0)
    return (amount * out).astype(np.float32)
