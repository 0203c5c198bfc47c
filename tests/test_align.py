"""Tests of espace_live.learn.align: RASTA-PLP stage by stage, DTW, and frame maps."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.signal import lfilter

from espace_live.errors import UsageError
from espace_live.learn import align

# ------------------------------------------------------------------------------------------
# RASTA-PLP stages


def test_band_counts_follow_rastamat():
    assert align.bark_band_count(8000) == 17
    assert align.bark_band_count(16000) == 21


def test_bark_filterbank_one_band_by_hand():
    # 16 kHz, 512-point FFT, 21 bands: hz2bark(8000) = 6·asinh(40/3) = 19.70891, so band
    # centres are 0.985445 Bark apart. Bin 0 (0 Hz, 0 Bark) lies 0.985445 Bark below band 1's
    # centre, 0.485445 Bark beyond its flat top: 10^-0.485445 = 0.327005 (10 dB per Bark).
    wts = align.bark_filterbank(512, 16000)
    assert wts.shape == (21, 257)
    assert wts[1, 0] == pytest.approx(0.327005, abs=2e-6)
    # Band 0 is centred on 0 Hz: bin 0 is on its flat top.
    assert wts[0, 0] == 1.0
    # Bin 32 is 1000 Hz = 6·asinh(5/3) = 7.702774 Bark; band 8's centre is 7.883562 Bark, within
    # 0.5 Bark: weight 1. Band 9 (8.869008 Bark) is 1.166234 above it: 10^-0.666234 = 0.215658.
    # Band 7 (6.898117 Bark) is 0.804657 below it, so the bin is 0.304657 above its top:
    # 10^-(2.5·0.304657) = 0.173124 (25 dB per Bark on the high side).
    assert wts[8, 32] == 1.0
    assert wts[9, 32] == pytest.approx(0.215658, rel=1e-5)
    assert wts[7, 32] == pytest.approx(0.173124, rel=1e-5)


def test_bark_filterbank_slopes_in_db():
    wts = align.bark_filterbank(512, 16000)
    bark = align.hz_to_bark(np.arange(257) * 16000 / 512)
    mid = 10 * align.hz_to_bark(8000.0) / 20
    db = 10 * np.log10(wts[10])
    below = bark < mid - 0.5
    above = bark > mid + 0.5
    np.testing.assert_allclose(db[below], 10 * (bark[below] - (mid - 0.5)), atol=1e-3)
    np.testing.assert_allclose(db[above], -25 * (bark[above] - (mid + 0.5)), atol=1e-3)
    assert np.all(db[~below & ~above] == 0)


def _rastamat_rasta(x):
    """rastafilt.m's two passes with scipy: FIR state from frames 0–3, zeros out there."""
    b = [0.2, 0.1, 0.0, -0.1, -0.2]
    out = np.zeros_like(x)
    for k in range(x.shape[1]):
        _, zf = lfilter(b, [1.0], x[:4, k], zi=np.zeros(4))
        out[4:, k], _ = lfilter(b, [1.0, -0.94], x[4:, k], zi=zf)
    return out


def test_rasta_filter_matches_lfilter_with_rastamat_state():
    rng = np.random.default_rng(1)
    x = rng.standard_normal((40, 3)) + 5.0
    np.testing.assert_allclose(align.rasta_filter(x), _rastamat_rasta(x), rtol=1e-12, atol=1e-12)


def test_rasta_filter_short_sequence_by_hand():
    x = np.array([1.0, 2.0, 4.0, 8.0, 16.0, 32.0])[:, None]
    y = align.rasta_filter(x)[:, 0]
    # Frames 0-3 are zero (rastamat's start-up); then y4 = .2·16 + .1·8 − .1·2 − .2·1 and
    # y5 = .2·32 + .1·16 − .1·4 − .2·2 + .94·y4.
    y4 = 3.2 + 0.8 - 0.2 - 0.2
    assert y[:4].tolist() == [0.0, 0.0, 0.0, 0.0]
    assert y[4] == pytest.approx(y4)
    assert y[5] == pytest.approx(6.4 + 1.6 - 0.4 - 0.4 + 0.94 * y4)


def test_rasta_removes_constant_offset_after_start_up():
    rng = np.random.default_rng(2)
    x = rng.standard_normal((200, 21))
    offset = rng.standard_normal(21) * 10
    # The numerator sums to 0 and frames 0-3 give the FIR its full history: exact from frame 4.
    np.testing.assert_allclose(align.rasta_filter(x + offset), align.rasta_filter(x), atol=1e-9)
    # Plain lfilter from rest would carry a decaying transient of the offset instead.
    plain = lfilter(align.RASTA_NUMERATOR, [1, -0.94], x + offset, axis=0)
    assert np.abs(plain - lfilter(align.RASTA_NUMERATOR, [1, -0.94], x, axis=0))[4:20].max() > 0.1


def test_levinson_recovers_ar_coefficients_from_exact_autocorrelation():
    # AR(2): x_t = 1.2 x_{t-1} - 0.5 x_{t-2} + e_t, var(e) = 2. Yule-Walker by hand:
    # rho1 = 1.2/1.5 = 0.8, rho2 = 1.2·0.8 − 0.5 = 0.46, r0 = 2 / (1 − 1.2·0.8 + 0.5·0.46).
    r0 = 2.0 / (1 - 1.2 * 0.8 + 0.5 * 0.46)
    r = np.array([[r0, 0.8 * r0, 0.46 * r0]])
    a, e = align.levinson(r, 2)
    np.testing.assert_allclose(a[0], [1.0, -1.2, 0.5], atol=1e-12)
    assert e[0] == pytest.approx(2.0)


def test_dolpc_recovers_ar_process_from_its_spectrum():
    a_true = np.array([1.0, -1.2, 0.5])
    gain = 2.0
    omega = np.linspace(0, np.pi, 513)
    response = np.polyval(a_true[::-1], np.exp(-1j * omega))  # Σ a_k e^{-jωk}
    spectrum = gain / np.abs(response) ** 2
    y = align.dolpc(spectrum[None, :], 8)[0]
    e = 1.0 / y[0]
    np.testing.assert_allclose(y / y[0], np.r_[a_true, np.zeros(6)], atol=1e-9)
    assert e == pytest.approx(gain, rel=1e-9)


def test_lpc_to_cepstrum_of_one_pole():
    # log(1 / (1 − p z⁻¹)) = Σ pⁿ/n z⁻ⁿ; a gain e adds log e to c0 (dolpc stores a/e).
    p, e = 0.7, 3.0
    a = np.zeros((1, 9))
    a[0, :2] = [1.0, -p]
    c = align.lpc_to_cepstrum(a / e)[0]
    n = np.arange(1, 9)
    np.testing.assert_allclose(c[1:], p**n / n, rtol=1e-12)
    assert c[0] == pytest.approx(np.log(e))


def test_lifter_weights():
    c = np.ones((2, 5))
    np.testing.assert_allclose(align.lifter(c, 0.6)[0], [1, 1, 2**0.6, 3**0.6, 4**0.6])


def test_postaud_edges_and_weighting():
    x = np.ones((1, 21))
    y = align.postaud(x, max_freq=8000.0)[0]
    fsq = align.bark_to_hz(np.linspace(0, align.hz_to_bark(8000.0), 21)) ** 2
    eql = (fsq / (fsq + 1.6e5)) ** 2 * (fsq + 1.44e6) / (fsq + 9.61e6)
    np.testing.assert_allclose(y[1:-1], eql[1:-1] ** 0.33)
    assert y[0] == y[1] and y[-1] == y[-2]


def _speech_like(seconds, sample_rate, seed=0, noise=1e-4):
    """Harmonic tones with moving formant-like emphasis and pauses: enough for PLP and DTW."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * sample_rate)) / sample_rate
    f0 = 120 + 30 * np.sin(2 * np.pi * 0.7 * t)
    phase = 2 * np.pi * np.cumsum(f0) / sample_rate
    formant = 500 + 1500 * (0.5 + 0.5 * np.sin(2 * np.pi * 1.3 * t))
    x = np.zeros_like(t)
    for h in range(1, 30):
        amp = np.exp(-((h * f0 - formant) ** 2) / (2 * 300.0**2))
        x += amp * np.sin(h * phase)
    envelope = 0.5 + 0.5 * np.sin(2 * np.pi * 2.1 * t) ** 2
    return 0.05 * x * envelope + noise * rng.standard_normal(len(t))


def test_rasta_plp_shape_and_first_four_frames():
    x1 = _speech_like(1.0, 16000, seed=0)
    x2 = 3.0 * _speech_like(1.0, 16000, seed=1)[::-1].copy()
    f1 = align.rasta_plp(x1, sample_rate=16000)
    f2 = align.rasta_plp(x2, sample_rate=16000)
    assert f1.shape == (1 + 16000 // 160, 9) and f1.dtype == np.float64
    # Rule: RASTA outputs log 1 in frames 0-3, so those frames are the PLP of a flat unit
    # band spectrum, whatever the input.
    flat = align.postaud(np.ones((1, 21)), max_freq=8000.0)
    expected = align.lifter(align.lpc_to_cepstrum(align.dolpc(flat, 8)), 0.6)[0]
    for f in (f1, f2):
        np.testing.assert_allclose(f[:4], np.tile(expected, (4, 1)), rtol=1e-12)
    assert not np.allclose(f1[4:], f2[4:])


def test_rasta_plp_is_comparable_across_sample_rates():
    # The same band-limited signal synthesised at 16, 44.1 and 48 kHz gives nearly the same
    # features: every take is resampled to 16 kHz first.
    f16 = align.rasta_plp(_speech_like(1.0, 16000, noise=0), sample_rate=16000)
    spread = f16[10:-10].std(axis=0)
    for rate in (44100, 48000):
        f = align.rasta_plp(_speech_like(1.0, rate, noise=0), sample_rate=rate)
        assert f.shape == f16.shape
        assert np.all(np.abs(f - f16)[10:-10].mean(axis=0) < 0.05 * spread)


def test_rasta_plp_ignores_gain_after_start_up():
    # A gain is a constant offset of the log spectrum, which RASTA removes (dither aside).
    x = _speech_like(1.0, 16000)
    f1 = align.rasta_plp(x, sample_rate=16000)
    f2 = align.rasta_plp(4.0 * x, sample_rate=16000)
    assert np.abs(f1[20:] - f2[20:]).max() < 0.05 * np.abs(f1[20:]).max()


def test_rasta_plp_rejects_bad_input():
    with pytest.raises(UsageError):
        align.rasta_plp(np.zeros((10, 2)), sample_rate=16000)
    with pytest.raises(UsageError):
        align.rasta_plp(np.zeros(0), sample_rate=16000)


# ------------------------------------------------------------------------------------------
# DTW


def _in_band(n, m, band):
    lo, hi = align.band_limits(n, m, band)
    return lambda i, j: lo[i] <= j <= hi[i]


def _brute_dp(a, b, band):
    """symmetric2 DP in plain Python, same tie order (diagonal, horizontal, vertical)."""
    n, m = len(a), len(b)
    ok = _in_band(n, m, band)
    d = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))
    g = np.full((n, m), np.inf)
    how = {}
    for i in range(n):
        for j in range(m):
            if not ok(i, j):
                continue
            if i == j == 0:
                g[0, 0] = d[0, 0]
                continue
            options = []
            if i > 0 and j > 0 and ok(i - 1, j - 1):
                options.append((g[i - 1, j - 1] + 2 * d[i, j], (i - 1, j - 1)))
            if j > 0 and ok(i, j - 1):
                options.append((g[i, j - 1] + d[i, j], (i, j - 1)))
            if i > 0 and ok(i - 1, j):
                options.append((g[i - 1, j] + d[i, j], (i - 1, j)))
            best = min(options, key=lambda o: o[0])  # min keeps the first of equals
            g[i, j] = best[0]
            how[i, j] = best[1]
    path = [(n - 1, m - 1)]
    while path[-1] != (0, 0):
        path.append(how[path[-1]])
    return np.array(path[::-1]), g[n - 1, m - 1]


def _exhaustive(a, b, band):
    """Minimum over every monotone path, enumerated (tiny inputs only)."""
    n, m = len(a), len(b)
    ok = _in_band(n, m, band)
    d = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))
    best = (np.inf, None)

    def walk(i, j, cost, path):
        nonlocal best
        if (i, j) == (n - 1, m - 1):
            if cost < best[0]:
                best = (cost, list(path))
            return
        for di, dj, w in ((1, 1, 2), (0, 1, 1), (1, 0, 1)):
            ii, jj = i + di, j + dj
            if ii < n and jj < m and ok(ii, jj):
                path.append((ii, jj))
                walk(ii, jj, cost + w * d[ii, jj], path)
                path.pop()

    walk(0, 0, d[0, 0], [(0, 0)])
    return np.array(best[1]), best[0]


@pytest.mark.parametrize("band", [None, 0.3, 0.1, 0.0])
@pytest.mark.parametrize("shape", [(12, 17), (17, 12), (15, 15), (1, 6), (6, 1)])
def test_dtw_equals_brute_force_dp(shape, band):
    rng = np.random.default_rng(hash((shape, band)) % 2**32)
    a = rng.standard_normal((shape[0], 3))
    b = rng.standard_normal((shape[1], 3))
    path, cost = align.dtw(a, b, band=band)
    ref_path, ref_cost = _brute_dp(a, b, band)
    assert cost == pytest.approx(ref_cost, rel=1e-12)
    np.testing.assert_array_equal(path, ref_path)
    assert path.dtype == np.int64 and path.shape[1] == 2


@pytest.mark.parametrize("band", [None, 0.25])
def test_dtw_equals_exhaustive_search(band):
    rng = np.random.default_rng(7)
    for n, m in itertools.product((4, 6), (5, 7)):
        a = rng.standard_normal((n, 2))
        b = rng.standard_normal((m, 2))
        path, cost = align.dtw(a, b, band=band)
        ref_path, ref_cost = _exhaustive(a, b, band)
        assert cost == pytest.approx(ref_cost, rel=1e-12)
        np.testing.assert_array_equal(path, ref_path)


def test_dtw_band_is_widened_to_reach_the_end():
    # A narrow band on a very unequal pair still yields a valid path from corner to corner.
    rng = np.random.default_rng(3)
    a = rng.standard_normal((10, 2))
    b = rng.standard_normal((80, 2))
    path, cost = align.dtw(a, b, band=0.0)
    assert np.isfinite(cost)
    assert tuple(path[0]) == (0, 0) and tuple(path[-1]) == (9, 79)
    steps = np.diff(path, axis=0)
    assert set(map(tuple, steps)) <= {(1, 1), (0, 1), (1, 0)}


def _chirp_features(t):
    """Smooth 4-dim features of content time t with a chirp, non-repeating."""
    phi = 2 * np.pi * (0.4 * t + 0.05 * t**2)
    return np.stack([np.cos(phi), np.sin(phi), np.cos(0.37 * phi + 1), np.sin(1.9 * phi)], axis=1)


def test_dtw_recovers_a_nonlinear_time_warp():
    hop = 0.01
    n_ref = 800
    t_ref = np.arange(n_ref) * hop
    duration = t_ref[-1]
    # The take runs through the same content on a warped clock (fast ends, slow middle).
    n_take = 950
    u = np.linspace(0, 1, n_take)
    warp = duration * (u + 0.12 * np.sin(2 * np.pi * u))
    ref = _chirp_features(t_ref)
    take = _chirp_features(warp)
    path, _ = align.dtw(ref, take, band=0.15)
    # For each take frame, the true reference frame is warp/hop.
    truth = warp / hop
    matched = np.zeros(n_take)
    for j in range(n_take):
        matched[j] = path[path[:, 1] == j, 0].mean()
    assert np.abs(matched - truth).max() <= 1.0


def test_dtw_rejects_mismatched_features():
    with pytest.raises(UsageError):
        align.dtw(np.zeros((3, 2)), np.zeros((4, 3)))
    with pytest.raises(UsageError):
        align.dtw(np.full((3, 2), np.nan), np.zeros((4, 2)))


def test_alignment_of_rasta_plp_features_of_stretched_audio():
    # The same "utterance" at two tempos: a sequence of steady vowel-like segments.
    sr = 16000
    rng = np.random.default_rng(5)
    formants = rng.uniform(400, 2500, size=12)

    def utterance(durations):
        parts = []
        for f, dur in zip(formants, durations, strict=True):
            t = np.arange(int(dur * sr)) / sr
            x = sum(
                np.exp(-((h * 130 - f) ** 2) / (2 * 200.0**2)) * np.sin(2 * np.pi * h * 130 * t)
                for h in range(1, 30)
            )
            parts.append(0.05 * x)
        return np.concatenate(parts), np.cumsum(np.r_[0, durations])

    d_ref = rng.uniform(0.15, 0.3, size=12)
    d_take = d_ref * rng.uniform(0.7, 1.4, size=12)
    x_ref, b_ref = utterance(d_ref)
    x_take, b_take = utterance(d_take)
    path, _ = align.align_takes(
        align.rasta_plp(x_ref, sample_rate=sr), align.rasta_plp(x_take, sample_rate=sr), band=0.2
    )
    # Segment boundaries (away from the ends) of the take map to those of the reference.
    for tb, rb in zip(b_take[2:-2], b_ref[2:-2], strict=True):
        j = round(tb / 0.01)
        i = path[path[:, 1] == j, 0].mean()
        assert abs(i * 0.01 - rb) < 0.025


# ------------------------------------------------------------------------------------------
# Frame maps and columns


def test_frame_map_identity_path_at_equal_rates():
    hop, fps = 0.01, 25.0
    n_audio = 400  # 4 s
    path = np.stack([np.arange(n_audio), np.arange(n_audio)], axis=1)
    pf = align.frame_map(
        path, hop_s=hop, fps_take=fps, fps_ref=fps, n_frames_take=100, n_frames_ref=100
    )
    # Frame c = 0.04·c s; audio frames within ±0.02 s fall on the same video frame both sides.
    np.testing.assert_array_equal(pf, np.stack([np.arange(100), np.arange(100)], axis=1))


def test_frame_map_covers_every_reference_frame_and_is_many_to_one():
    hop = 0.01
    # Take spoken twice as slowly: take audio frame 2i matches reference audio frame i.
    n = 300
    path = np.concatenate(
        [[[0, 0]], np.stack([np.repeat(np.arange(1, n), 2), np.arange(1, 2 * n - 1)], axis=1)]
    )
    pf = align.frame_map(
        path, hop_s=hop, fps_take=30.0, fps_ref=30.0, n_frames_take=180, n_frames_ref=95
    )  # reference video a little longer than its audio
    assert set(pf[:, 0]) == set(range(95))
    # Reference frame 45 (1.5 s) matches take frames around 3.0 s (90): about two of them.
    matched = pf[pf[:, 0] == 45, 1]
    assert matched.min() >= 89 and matched.max() <= 91 and len(matched) >= 2
    # The frames past the end of the audio take the last audio frame's match.
    assert pf[pf[:, 0] == 94, 1].max() == 179


def test_columns_for_reference_is_the_mean_of_matched_frames():
    y = np.arange(12, dtype=float).reshape(6, 2)
    pairs = np.array([[0, 0], [0, 1], [1, 2], [2, 3], [2, 4], [2, 5]])
    cols = align.columns_for_reference(pairs, y, 3)
    np.testing.assert_allclose(cols, [y[:2].mean(0), y[2], y[3:].mean(0)])
    with pytest.raises(UsageError):
        align.columns_for_reference(pairs[:3], y, 4)


def test_columns_for_reference_propagates_missing_faces():
    y = np.ones((4, 2))
    y[2] = np.nan
    cols = align.columns_for_reference(np.array([[0, 0], [0, 1], [1, 2], [1, 3]]), y, 2)
    assert np.isfinite(cols[0]).all() and np.isnan(cols[1]).all()


def test_linear_stretch_map():
    pf = align.linear_stretch_map(7, 4)  # r = 2: c -> 2c, f -> round(f/2), halves up
    np.testing.assert_array_equal(pf, [[0, 0], [1, 1], [1, 2], [2, 3], [2, 4], [3, 5], [3, 6]])
    cols = align.columns_for_reference(pf, np.arange(7.0)[:, None], 4)
    np.testing.assert_allclose(cols[:, 0], [0.0, 1.5, 3.5, 5.5])
    same = align.linear_stretch_map(5, 5)
    np.testing.assert_array_equal(same, np.stack([np.arange(5)] * 2, axis=1))
    slower = align.linear_stretch_map(10, 4)  # every take frame is used, every c is covered
    assert set(slower[:, 0]) == set(range(4)) and set(slower[:, 1]) == set(range(10))


def test_frame_map_honours_audio_offsets():
    # The reference's audio starts 2 video frames (0.08 s at 25 fps) after its first frame.
    path = np.stack([np.arange(300), np.arange(300)], axis=1)
    pf = align.frame_map(
        path,
        hop_s=0.01,
        fps_take=25.0,
        fps_ref=25.0,
        n_frames_take=80,
        n_frames_ref=80,
        audio_offset_ref=0.08,
    )
    assert set(pf[:, 0]) == set(range(80))
    # The audio (3 s) covers reference frames 2 … 77 (3.07 s).
    covered = pf[(pf[:, 0] >= 2) & (pf[:, 0] <= 77)]
    assert np.all(np.abs(covered[:, 0] - covered[:, 1] - 2) <= 1)
    assert np.mean(covered[:, 0] - covered[:, 1] == 2) > 0.9
    # Frames before the audio starts take the first audio frame's match, frames after it the
    # last one's (2.99 s, take frame 75).
    np.testing.assert_array_equal(pf[pf[:, 0] < 2], [[0, 0], [1, 0]])
    np.testing.assert_array_equal(pf[pf[:, 0] > 77], [[78, 75], [79, 75]])
