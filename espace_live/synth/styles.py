"""Facial styles of the synthetic actor: shape and texture, and how they play with the speech.

A style is a frozen :class:`FaceStyle` of base levels. Per frame they are modulated by the
speech and by a slow intensity envelope, as in real faces (so a style is never a constant
offset):

- a smile is widest between words and in pauses and narrows on rounded vowels and protrusion;
- the jaw's range is scaled (anger compresses it, surprise widens it), and anger presses the
  lips on closures;
- brows rise (happy, surprised) or knit tighter (angry) on stressed syllables;
- the teeth-showing upper-lip raise gives way on closures and rounding;
- every word brings its own zero-mean gesture of the mouth corners, the lip spread and the
  brows, drawn per style, so two styles differ word by word and not by a constant offset;
- an expression intensity envelope (a seeded smooth random process per style) varies the whole
  expression over seconds.

Blinks come from the clip's seed, not the style, so ``--as`` renderings blink together.
Smile values are absolute (0 = no smile); the rig's ``smile`` control is relative to the photo,
which smiles at :data:`PHOTO_SMILE`.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from espace_live.errors import UsageError

from .render import TEXTURES
from .rig import CONTROLS
from .speech import Speech

__all__ = [
    "FACE_STYLES",
    "PHOTO_SMILE",
    "STYLE_RIG_NAMES",
    "FaceStyle",
    "face_style",
    "style_tracks",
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
    *(f"tex_{t}" for t in TEXTURES),
)


@dataclass(frozen=True)
class FaceStyle:
    """Base levels of one facial style (see the module docstring for the modulations)."""

    smile: float = 0.0
    smile_pause: float = 0.0  # extra smile between words
    smile_round: float = 0.6  # share of the smile lost at full rounding
    upper_lip_raise: float = 0.0
    brow_raise: float = 0.0
    brow_emph: float = 0.0  # extra brow raise on stressed syllables
    brow_furrow: float = 0.0
    furrow_emph: float = 0.0
    brow_inner_raise: float = 0.0
    inner_emph: float = 0.0  # extra inner-brow raise on stressed syllables
    eye_close: float = 0.0
    eye_emph: float = 0.0  # extra eye closing (negative: widening) on stressed syllables
    lower_lid: float = 0.0
    jaw_range: float = 1.0
    press: float = 0.5  # lip press at full closure (at least 0.5)
    drift: float = 0.2  # depth of the slow intensity envelope (0..1)
    smile_emph: float = 0.0  # extra smile on stressed syllables
    articulation: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)  # jaw width round prot
    word_shape: float = 1.2  # gamma shape of the per-word intensity (0: none)
    corner_word: float = 0.0  # sd of the per-word mouth-corner gesture (smile scale)
    width_word: float = 0.0  # sd of the per-word lip spread gesture
    brow_word: float = 0.0  # sd of the per-word brow gesture (raise, knit or inner raise)
    width_emph: float = 0.0  # lip spread on stressed syllables
    jaw_base: float = 0.0  # jaw drop held throughout (the mouth hangs open)
    smile_max: float = 0.0  # highest smile of a style that barely smiles (smile <= 0.5)
    smile_min: float = -0.3  # deepest frown (corners down) the style reaches
    textures: tuple[float, ...] = (0.0,) * len(TEXTURES)


# textures: blush, redness, pallor, furrows, nasolabial, forehead
FACE_STYLES: dict[str, FaceStyle] = {
    "neutral": FaceStyle(
        brow_raise=0.1,
        brow_emph=0.3,
        drift=0.15,
        word_shape=0.0,
        corner_word=0.45,
        width_word=0.15,
        smile_max=0.45,
        brow_word=0.25,
    ),
    "happy": FaceStyle(
        smile=1.2,
        smile_pause=0.7,
        smile_round=0.9,
        smile_emph=1.4,
        upper_lip_raise=1.0,
        brow_raise=0.3,
        brow_emph=1.2,
        lower_lid=0.3,
        jaw_range=0.95,
        press=0.5,
        drift=0.3,
        articulation=(1.0, 1.5, 0.7, 0.8),
        corner_word=0.35,
        width_word=0.15,
        brow_word=0.25,
        textures=(1.0, 0.0, 0.0, 0.0, 0.5, 0.0),
    ),
    "angry": FaceStyle(
        smile=-0.45,
        smile_emph=-1.6,
        upper_lip_raise=0.5,
        brow_furrow=0.7,
        furrow_emph=3.2,
        lower_lid=1.0,
        jaw_range=0.7,
        press=1.0,
        drift=0.3,
        articulation=(1.0, 1.3, 1.15, 1.2),
        corner_word=0.35,
        width_word=0.15,
        width_emph=0.3,
        brow_word=0.3,
        smile_min=-0.45,
        textures=(0.0, 1.0, 0.0, 1.0, 0.0, 0.0),
    ),
    "sad": FaceStyle(
        smile=-0.5,
        smile_emph=-0.6,
        brow_raise=0.1,
        brow_emph=0.3,
        brow_inner_raise=1.0,
        inner_emph=1.8,
        eye_close=0.55,
        eye_emph=0.4,
        jaw_range=0.5,
        press=0.5,
        drift=0.3,
        articulation=(1.0, 0.6, 0.6, 0.6),
        word_shape=1.0,
        corner_word=0.35,
        width_word=0.2,
        brow_word=0.25,
        smile_min=-0.6,
        textures=(0.0, 0.0, 1.0, 0.0, 0.0, 0.0),
    ),
    "surprised": FaceStyle(
        smile=0.1,
        smile_max=0.5,
        brow_raise=0.8,
        brow_emph=2.6,
        eye_close=-0.6,
        eye_emph=-0.8,
        jaw_range=1.5,
        press=0.5,
        drift=0.3,
        articulation=(1.0, 1.0, 1.25, 1.2),
        corner_word=0.5,
        width_word=0.2,
        width_emph=0.4,
        brow_word=0.3,
        jaw_base=0.02,
        textures=(0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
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


def _envelope(t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A smooth zero-mean process of unit-ish sd (a few slow sinusoids)."""
    f = rng.uniform(0.08, 0.45, 4)
    ph = rng.uniform(0, 2 * np.pi, 4)
    a = rng.uniform(0.6, 1.0, 4)
    z = (a[:, None] * np.sin(2 * np.pi * f[:, None] * t[None] + ph[:, None])).sum(0)
    return z / np.sqrt(0.5 * (a**2).sum())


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


def word_intensity(
    word_times: np.ndarray, t: np.ndarray, rng: np.random.Generator, *, shape: float, fps: float
) -> np.ndarray:
    """(T,) expression intensity drawn per word from a gamma of mean 1, held through the word
    (and to the middle of the gaps around it), smoothed over ≈ 0.1 s."""
    wt = np.asarray(word_times, np.float64).reshape(-1, 2)
    vals = rng.gamma(shape, 1.0 / shape, len(wt))
    mids = 0.5 * (wt[1:, 0] + wt[:-1, 1])
    return _smooth(np.minimum(vals, 2.0)[np.searchsorted(mids, t)], 0.1 * fps)


def word_gesture(
    word_times: np.ndarray, t: np.ndarray, rng: np.random.Generator, *, fps: float
) -> np.ndarray:
    """(T,) zero-mean gesture drawn per word from a unit normal, held through the word, eased
    over ≈ 0.12 s (a face moves its mouth corners and lips word by word, not only per style)."""
    wt = np.asarray(word_times, np.float64).reshape(-1, 2)
    vals = np.clip(rng.standard_normal(len(wt)), -2.0, 2.0)
    if len(wt) == 0:
        return np.zeros(len(t))
    mids = 0.5 * (wt[1:, 0] + wt[:-1, 1])
    return _smooth(vals[np.searchsorted(mids, t)], 0.12 * fps)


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
    seed: int,
    word_times: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame rig controls, texture weights and sidecar style columns for a style.

    Parameters
    ----------
    name : str
        A key of :data:`FACE_STYLES`.
    speech_rig : (T, 6) ndarray
        :func:`~espace_live.synth.visemes.rig_tracks` output with ``speech_names``.
    between, emphasis, blinks : (T,) ndarray
        From :func:`speech_context` and :func:`blink_track`.
    t : (T,) ndarray
        Frame times in seconds (for the intensity envelope).
    seed : int
        Clip seed (with the style name, seeds the envelope and the per-word intensities).
    word_times : (W, 2) ndarray, optional
        Word spans in seconds: the expression's intensity is drawn per word (gamma, mean 1),
        so it flares on some words and fades on others, as acted expressions do.

    Returns
    -------
    controls : (T, K) float32 ndarray
        In :data:`~espace_live.synth.rig.CONTROLS` order.
    textures : (T, L) float32 ndarray
        In :data:`~espace_live.synth.render.TEXTURES` order.
    style_rig : (T, len(STYLE_RIG_NAMES)) float32 ndarray
    """
    st = face_style(name)
    rng = np.random.default_rng([int(seed), zlib.crc32(name.encode())])
    # Expressions come and go: a bounded slow envelope around 1.
    e = np.clip(1.0 + 2.0 * st.drift * _envelope(t, rng), 0.3, 2.0)
    fps = 1.0 / max(float(np.median(np.diff(t))), 1e-6) if len(t) > 1 else 30.0
    words = np.zeros((0, 2)) if word_times is None else np.asarray(word_times, np.float64)
    has_words = len(words) > 0
    if has_words and st.word_shape > 0:
        e = e * word_intensity(words, t, rng, shape=st.word_shape, fps=fps)
    e = np.clip(e, 0.2, 1.7)
    col = {n: speech_rig[:, i].astype(np.float64) for i, n in enumerate(speech_names)}
    jaw, width, rnd = col["jaw"], col["lip_width"], col["rounding"]
    prot, clo, llt = col["protrusion"], col["closure"], col["lower_lip_teeth"]
    jaw_range = st.jaw_range * st.articulation[0] * np.exp(0.3 * st.drift * _envelope(t, rng))
    # Word-by-word gestures of the mouth corners and the lip spread, each style its own draw:
    # the difference between two styles then changes with every word, not only in level.
    corner_g = np.zeros(len(t))
    width_g = np.zeros(len(t))
    brow_g = np.zeros(len(t))
    if has_words:
        corner_g = word_gesture(words, t, rng, fps=fps)
        width_g = word_gesture(words, t, rng, fps=fps)
        brow_g = word_gesture(words, t, rng, fps=fps)
    stress = emphasis - emphasis.mean()
    jaw_eff = jaw * jaw_range + st.jaw_base
    # Hyper- or hypo-articulation of the lips: the style scales their speech movements.
    width = 0.5 + (width - 0.5) * st.articulation[1]
    width = np.clip(width + st.width_word * width_g + st.width_emph * stress, 0.0, 1.0)
    rnd = np.clip(rnd * st.articulation[2], 0, 1)
    prot = np.clip(prot * st.articulation[3], 0, 1)
    narrowing = np.clip(1 - st.smile_round * np.clip(rnd + 0.5 * prot, 0, 1), 0, 1)
    # Bilabial closures press the lips together against the smile (orbicularis oris).
    relax = 1.0 - 0.35 * clo
    # Stress moves the corners around the style's level (up in joy, down in anger).
    smile = (
        st.smile * e
        + st.smile_pause * between * e
        + st.smile_emph * stress
        + st.corner_word * corner_g
    )
    # (A frown gives way as the lips press together, too.)
    smile = smile * relax * (narrowing if st.smile > 0 else 1.0)
    # The teeth show more as the mouth opens, and not on closures, f/v or rounding.
    opening = np.clip(jaw / 0.3, 0, 1)
    ulr = st.upper_lip_raise * opening * (1 - clo) * (1 - llt) * (1 - 0.6 * rnd)
    # Gestures on stressed syllables move around the style's level (brow flashes and knits).
    # The per-word brow gesture goes to the style's own brow action.
    g_brow = st.brow_word * brow_g
    brow = st.brow_raise * e + st.brow_emph * stress
    furrow = st.brow_furrow * e + st.furrow_emph * stress
    inner = st.brow_inner_raise * e + st.inner_emph * stress
    if st.brow_inner_raise > 0:
        inner = inner + g_brow
    elif st.brow_furrow > 0:
        furrow = furrow + g_brow
    else:
        brow = brow + g_brow
    lid = st.eye_close * e + st.eye_emph * stress
    eye = np.clip(lid + blinks * (1 - lid), -0.8, 1.0)
    lower_lid = st.lower_lid * e
    press = clo * max(st.press, 0.5)
    # Keep every expression within what the face can do.
    # A frowning style never smiles (a neutral one barely): stress and word gestures deepen its
    # corners and lift them no further than smile_max; the frown stays within smile_min.
    smile = np.clip(smile, st.smile_min, 2.4 if st.smile > 0.5 else st.smile_max)
    ulr = np.clip(ulr, 0.0, 1.2)
    brow = np.clip(brow, -0.3, 1.2)
    furrow = np.clip(furrow, 0.0, 1.4)
    inner = np.clip(inner, 0.0, 1.2)
    eye = np.clip(eye, -0.6, 1.0)
    lower_lid = np.clip(lower_lid, 0.0, 1.0)
    k = {c: np.zeros(len(t)) for c in CONTROLS}
    k["jaw"] = jaw_eff
    k["lip_close"] = jaw_eff * clo
    k["lip_width"] = width - 0.5
    k["rounding"] = rnd
    k["protrusion"] = prot
    k["press"] = press
    k["lip_teeth"] = llt
    k["smile"] = smile - PHOTO_SMILE
    k["upper_lip_raise"] = ulr
    k["brow_raise"] = brow
    k["brow_furrow"] = furrow
    k["brow_inner_raise"] = inner
    k["eye_close"] = eye
    k["lower_lid_raise"] = lower_lid
    controls = np.stack([k[c] for c in CONTROLS], 1).astype(np.float32)
    tex = np.asarray(st.textures, np.float64)[None, :] * np.minimum(e, 1.3)[:, None]
    # Smile folds deepen with the smile itself.
    if st.smile > 0:
        tex[:, TEXTURES.index("nasolabial")] *= np.clip(smile / st.smile, 0, 1.5)
    style_rig = np.concatenate(
        [
            np.stack([smile, ulr, brow, furrow, inner, eye, lower_lid, jaw_range, press], 1),
            tex,
        ],
        axis=1,
    ).astype(np.float32)
    return controls, tex.astype(np.float32), style_rig
