"""DESIGN §3.5's quality measurements (espace_live.bench.quality) on arrays made here."""

from __future__ import annotations

import numpy as np

from espace_live.bench import quality
from espace_live.face import mesh


def _face(t: int = 6) -> np.ndarray:
    """(t, 468, 2) points of a face 100 px wide around (160, 120), eyes 60 px apart."""
    ref = np.random.default_rng(7).uniform([110, 60], [210, 180], (468, 2))
    ref[mesh.RIGHT_EYE_OUTER], ref[mesh.LEFT_EYE_OUTER] = (130, 100), (190, 100)
    ref[mesh.UPPER_LIP_INNER] = ref[mesh.LOWER_LIP_INNER] = (160, 150)
    return np.repeat(ref[None].astype(np.float64), t, axis=0)


def test_mask_background_and_ratio() -> None:
    lm = _face(1)[0]
    mask = quality.face_mask((240, 320, 3), lm)
    x0, x1 = lm[:, 0].min(), lm[:, 0].max()
    assert mask[120, int(x0) - 3] and not mask[120, int(x0) - 8]
    bg = quality.background(mask)
    assert not bg[120, int(x1) + 20] and bg[120, int(x1) + 40] and not (bg & mask).any()
    rng = np.random.default_rng(0)
    inp = rng.integers(0, 255, (240, 320, 3), np.uint8)
    truth = rng.integers(0, 255, (240, 320, 3), np.uint8)
    half = ((inp.astype(int) + truth) // 2).astype(np.uint8)
    assert quality.residual_ratio([inp], [inp], [truth], [mask]) == 1.0
    assert quality.residual_ratio([truth], [inp], [truth], [mask]) == 0.0
    assert 0.2 < quality.residual_ratio([half], [inp], [truth], [mask]) < 0.3
    out = inp.copy()
    out[mask] = 0  # inside the mask: not background
    assert quality.background_change([out], [inp], [mask]) == 0
    out[5, 5] = inp[5, 5] ^ 0x40
    assert quality.background_change([out], [inp], [mask]) == 0x40


def test_landmark_jitter_and_mouth_measures() -> None:
    truth = _face(40)
    t = np.arange(40)
    truth[:, mesh.LOWER_LIP_INNER, 1] += 6 + 5 * np.sin(t / 3)  # the mouth opens and shuts
    truth[10:13, mesh.LOWER_LIP_INNER] = truth[10:13, mesh.UPPER_LIP_INNER]  # closed on /m/
    camera = np.tile(np.array([[1.0, 0, 0], [0, 1.0, 0]]), (40, 1, 1))
    assert quality.landmark_error(truth, truth) == 0.0
    shifted = truth + np.array([0.0, 0.1 * float(np.asarray(mesh.iod(truth[0])))])
    assert abs(quality.landmark_error(shifted, truth) - 0.1) < 1e-4
    assert abs(quality.subset_error(mesh.subset(shifted), truth) - 0.1) < 1e-4
    noisy = truth + np.random.default_rng(1).normal(0, 0.5, truth.shape)
    assert quality.jitter_ratio(noisy, noisy, camera) == 1.0
    assert quality.jitter_ratio(noisy, truth + 0.01 * noisy, camera) > 1.5
    sidecar = {"phonemes": np.array(["m", "a"]), "phoneme_times": np.array([[10 / 30, 12 / 30],
                                                                           [0.5, 0.6]]),
               "fps": 30.0}
    sync = quality.mouth_sync(truth, truth, sidecar)
    assert sync["corr"] > 0.999 and sync["pbm"] == 1.0 and sync["pbm_count"] == 1
    lost = truth.copy()
    lost[10:13, mesh.LOWER_LIP_INNER, 1] += 12  # the output opens where the truth closes
    assert quality.mouth_sync(lost, truth, sidecar)["pbm"] == 0.0
