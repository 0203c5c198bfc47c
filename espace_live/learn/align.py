"""Audio alignment of takes: RASTA-PLP features and DTW (DESIGN §1, "Training columns").

Each take is aligned to the reference take by its audio. The features follow Dan Ellis's rastamat
(``rastaplp.m`` and the functions it calls) stage by stage; the alignment is a dynamic time warp
with the symmetric2 step pattern of the R ``dtw`` package inside a slanted Sakoe-Chiba band. The
audio path is then turned into a correspondence of video frames, and the training column of a
reference frame is the mean of the take's frames matched to it.

Layouts differ from rastamat's on purpose: time is the first axis everywhere here (rastamat puts
frames in columns), so a spectrogram is ``(T, n_bins)`` and a band spectrum ``(T, n_bands)``.
"""

from __future__ import annotations

from math import gcd

import numpy as np
from scipy.signal import resample_poly

from espace_live.errors import UsageError
from espace_live.kernels import kernel

#: Every feature is computed at this rate, so features of takes recorded at different rates compare.
FEATURE_SAMPLE_RATE = 16000

#: rastamat's RASTA filter: FIR numerator -[-2..2]/10 and a single pole.
RASTA_NUMERATOR = np.array([0.2, 0.1, 0.0, -0.1, -0.2])
RASTA_POLE = 0.94

#: rastamat's postaud compresses with this exponent (not exactly 1/3).
CUBE_ROOT_EXPONENT = 0.33


# --------------------------------------------------------------------------------------------
# RASTA-PLP, stage by stage


def hz_to_bark(f: np.ndarray | float) -> np.ndarray:
    """Hynek Hermansky's Bark scale, ``6·asinh(f/600)`` (rastamat ``hz2bark``)."""
    return 6.0 * np.arcsinh(np.asarray(f, dtype=np.float64) / 600.0)


def bark_to_hz(z: np.ndarray | float) -> np.ndarray:
    """Inverse of :func:`hz_to_bark` (rastamat ``bark2hz``)."""
    return 600.0 * np.sinh(np.asarray(z, dtype=np.float64) / 6.0)


def bark_band_count(sample_rate: int) -> int:
    """rastamat's default band count, one band per Bark up to Nyquist plus one (17 at 8 kHz)."""
    return int(np.ceil(hz_to_bark(sample_rate / 2.0))) + 1


def bark_filterbank(n_fft: int, sample_rate: int, n_bands: int | None = None) -> np.ndarray:
    """Critical-band weights of rastamat's ``fft2barkmx`` (width 1, 0 Hz to Nyquist).

    Band centres are evenly spaced in Bark from 0 to Nyquist; each band is a trapezoid in dB:
    flat within ±0.5 Bark of its centre, rising 10 dB per Bark below and falling 25 dB per Bark
    above.

    Parameters
    ----------
    n_fft : int
        FFT length; the weights cover its ``n_fft // 2 + 1`` non-negative bins.
    sample_rate : int
        Sample rate in Hz.
    n_bands : int, optional
        Number of bands; default :func:`bark_band_count`.

    Returns
    -------
    (n_bands, n_fft // 2 + 1) ndarray
        Weights; ``weights @ power_bins`` integrates one frame into critical bands.
    """
    if n_bands is None:
        n_bands = bark_band_count(sample_rate)
    if n_bands < 2:
        raise UsageError(f"need at least 2 Bark bands, got {n_bands}")
    nyq_bark = float(hz_to_bark(sample_rate / 2.0))
    step = nyq_bark / (n_bands - 1)
    bin_bark = hz_to_bark(np.arange(n_fft // 2 + 1) * sample_rate / n_fft)
    mids = np.arange(n_bands)[:, None] * step
    lo = bin_bark[None, :] - mids - 0.5
    hi = bin_bark[None, :] - mids + 0.5
    return np.asarray(10.0 ** np.minimum(0.0, np.minimum(hi, -2.5 * lo)))


def power_spectrum(
    samples: np.ndarray, *, sample_rate: int, win_s: float = 0.025, hop_s: float = 0.010
) -> np.ndarray:
    """Framed power spectrum as rastamat's ``powspec`` (Hann window, dither), frames centred.

    Samples are scaled by 32768 as rastamat does (its values treat samples as 16-bit integers) and
    ``win`` is added to every bin (rastamat's expected power of one-LSB dither, which keeps
    silence out of log 0). Unlike rastamat the signal is padded with ``win // 2`` zeros at both
    ends, so frame t is centred at sample ``t·hop`` rather than ``t·hop + win/2``.

    Returns
    -------
    (T, n_fft // 2 + 1) ndarray
        ``T = 1 + len(samples) // hop``; ``n_fft`` is the power of two at or above the window.
    """
    win = round(win_s * sample_rate)
    hop = round(hop_s * sample_rate)
    if win < 2 or hop < 1:
        raise UsageError(f"window {win_s} s and hop {hop_s} s are too short at {sample_rate} Hz")
    n_fft = 1 << int(np.ceil(np.log2(win)))
    # MATLAB's hanning(N): the symmetric Hann window without its zero end points.
    window = 0.5 * (1.0 - np.cos(2.0 * np.pi * np.arange(1, win + 1) / (win + 1)))
    half = win // 2
    padded = np.concatenate(
        [np.zeros(half), np.asarray(samples, np.float64) * 32768.0, np.zeros(win - half)]
    )
    n_frames = 1 + len(samples) // hop
    frames = np.lib.stride_tricks.sliding_window_view(padded, win)[: n_frames * hop : hop]
    spec = np.abs(np.fft.rfft(frames * window, n=n_fft, axis=1)) ** 2
    return np.asarray(spec + win)


def rasta_filter(log_spectrum: np.ndarray) -> np.ndarray:
    """rastamat's ``rastafilt``: the RASTA band-pass along time, per band.

    ``H(z) = (0.2 + 0.1 z⁻¹ − 0.1 z⁻³ − 0.2 z⁻⁴) / (1 − 0.94 z⁻¹)`` on each band's log energy.
    rastamat's start-up rule, which this reproduces exactly: frames 0–3 only fill the FIR state and
    are output as 0 (log 1); from frame 4 the full filter runs with the FIR history of frames 0–3
    and no IIR history. Because the numerator sums to 0, a constant offset of the log spectrum is
    removed exactly from frame 4 on (there is no transient).

    Parameters
    ----------
    log_spectrum : (T, n_bands) ndarray
        Log critical-band energies, time first.

    Returns
    -------
    (T, n_bands) ndarray
    """
    x = np.asarray(log_spectrum, dtype=np.float64)
    out = np.zeros_like(x)
    n = x.shape[0]
    if n <= 4:
        return out
    b = RASTA_NUMERATOR
    # FIR part on frames 4.. with their full history (x[n-4..n] always exists there).
    fir = b[0] * x[4:] + b[1] * x[3:-1] + b[2] * x[2:-2] + b[3] * x[1:-3] + b[4] * x[: n - 4]
    _pole_filter(fir, RASTA_POLE, out[4:])
    return out


@kernel()
def _pole_filter(x: np.ndarray, pole: float, out: np.ndarray) -> None:
    # y[t] = x[t] + pole * y[t-1], y[-1] = 0; a loop over frames, vectorised over bands.
    acc = np.zeros(x.shape[1])
    for t in range(x.shape[0]):
        for k in range(x.shape[1]):
            acc[k] = x[t, k] + pole * acc[k]
            out[t, k] = acc[k]


def postaud(band_spectrum: np.ndarray, *, max_freq: float) -> np.ndarray:
    """rastamat's ``postaud``: equal-loudness weighting, cube-root compression, edge bands.

    Band centres are spaced evenly in Bark from 0 to ``max_freq`` (rastaplp passes Nyquist);
    the weight is Hermansky's equal-loudness curve
    ``(f²/(f² + 1.6e5))² · (f² + 1.44e6)/(f² + 9.61e6)``; compression is ``^0.33``. The first and
    last bands are unreliable and are replaced by their neighbours.

    Parameters
    ----------
    band_spectrum : (T, n_bands) ndarray
        Critical-band power, time first.
    max_freq : float
        Frequency in Hz of the top band centre.

    Returns
    -------
    (T, n_bands) ndarray
    """
    x = np.asarray(band_spectrum, dtype=np.float64)
    n_bands = x.shape[1]
    fsq = bark_to_hz(np.linspace(0.0, float(hz_to_bark(max_freq)), n_bands)) ** 2
    eql = (fsq / (fsq + 1.6e5)) ** 2 * ((fsq + 1.44e6) / (fsq + 9.61e6))
    z = (x * eql) ** CUBE_ROOT_EXPONENT
    z[:, 0] = z[:, 1]
    z[:, -1] = z[:, -2]
    return np.asarray(z)


def levinson(r: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Levinson-Durbin recursion, one autocorrelation per row (MATLAB ``levinson``).

    Parameters
    ----------
    r : (T, L) ndarray
        Autocorrelations ``r[:, 0..order]`` (further lags ignored); ``L > order``.
    order : int
        Model order p.

    Returns
    -------
    a : (T, p + 1) ndarray
        Prediction polynomials ``1 + a₁z⁻¹ + … + a_p z⁻ᵖ`` (``a[:, 0] == 1``).
    e : (T,) ndarray
        Prediction error power.
    """
    r = np.asarray(r, dtype=np.float64)
    if r.ndim != 2 or r.shape[1] <= order:
        raise UsageError(f"levinson needs (T, >{order}) autocorrelations, got {r.shape}")
    a = np.zeros((r.shape[0], order + 1))
    a[:, 0] = 1.0
    e = r[:, 0].copy()
    for k in range(1, order + 1):
        acc = r[:, k] + np.einsum("tj,tj->t", a[:, 1:k], r[:, k - 1 : 0 : -1])
        refl = -acc / e
        a[:, 1:k] = a[:, 1:k] + refl[:, None] * a[:, k - 1 : 0 : -1]
        a[:, k] = refl
        e = e * (1.0 - refl * refl)
    return a, e


def dolpc(spectrum: np.ndarray, order: int = 8) -> np.ndarray:
    """rastamat's ``dolpc``: an all-pole model of each frame's spectrum, scaled by its gain.

    The autocorrelation is the inverse DFT of the spectrum mirrored about Nyquist (bands are taken
    as samples from 0 to Nyquist); Levinson gives ``a`` and the error ``e``; the result is ``a/e``.

    Parameters
    ----------
    spectrum : (T, n_bands) ndarray
        Power spectrum samples from 0 to Nyquist, time first.
    order : int
        Model order.

    Returns
    -------
    (T, order + 1) ndarray
        ``a / e`` per frame.
    """
    x = np.asarray(spectrum, dtype=np.float64)
    n_bands = x.shape[1]
    mirrored = np.concatenate([x, x[:, n_bands - 2 : 0 : -1]], axis=1)
    r = np.fft.ifft(mirrored, axis=1).real[:, :n_bands]
    a, e = levinson(r, order)
    return np.asarray(a / e[:, None])


def lpc_to_cepstrum(a: np.ndarray, n_out: int | None = None) -> np.ndarray:
    """rastamat's ``lpc2cep``: cepstrum of the all-pole model ``1/A(z)`` with gain ``1/a₀``.

    ``c₀ = −log a₀``; with ``a`` normalised by ``a₀``,
    ``cₙ = −(aₙ + (1/n) Σ_{m=1}^{n−1} (n − m) a_m c_{n−m})`` (``aₙ = 0`` beyond the order).

    Parameters
    ----------
    a : (T, p + 1) ndarray
        Polynomials as from :func:`dolpc`.
    n_out : int, optional
        Number of cepstra; default ``p + 1``.

    Returns
    -------
    (T, n_out) ndarray
    """
    a = np.asarray(a, dtype=np.float64)
    n_in = a.shape[1]
    if n_out is None:
        n_out = n_in
    c = np.zeros((a.shape[0], n_out))
    c[:, 0] = -np.log(a[:, 0])
    an = np.zeros((a.shape[0], max(n_in, n_out)))
    an[:, :n_in] = a / a[:, :1]
    for n in range(1, n_out):
        acc = np.zeros(a.shape[0])
        for m in range(1, n):
            acc += (n - m) * an[:, m] * c[:, n - m]
        c[:, n] = -(an[:, n] + acc / n)
    return c


def lifter(cepstra: np.ndarray, exponent: float = 0.6) -> np.ndarray:
    """rastamat's ``lifter`` with a positive exponent: ``c_n · n^exponent`` (``c₀`` unchanged)."""
    c = np.asarray(cepstra, dtype=np.float64)
    weights = np.concatenate([[1.0], np.arange(1, c.shape[1], dtype=np.float64) ** exponent])
    return np.asarray(c * weights)


def rasta_plp(
    samples: np.ndarray,
    *,
    sample_rate: int,
    order: int = 8,
    hop_s: float = 0.010,
    win_s: float = 0.025,
) -> np.ndarray:
    """RASTA-PLP cepstra of a mono signal, after rastamat's ``rastaplp(x, 16000, 1, order)``.

    The signal is first resampled to 16 kHz (``scipy.signal.resample_poly``) so that takes at any
    rate give comparable features (21 Bark bands). Stages: :func:`power_spectrum`,
    :func:`bark_filterbank`, log, :func:`rasta_filter`, exp, :func:`postaud`, :func:`dolpc`,
    :func:`lpc_to_cepstrum` (``order + 1`` cepstra), :func:`lifter` (exponent 0.6).
    Frames 0–3 are those of a flat unit spectrum for every input (rastamat's RASTA start-up).

    Parameters
    ----------
    samples : (N,) ndarray
        Mono audio; floats in [−1, 1] (integer arrays are read as 16-bit PCM).
    sample_rate : int
        Rate of ``samples`` in Hz.
    order : int
        PLP model order.
    hop_s, win_s : float
        Frame step and window length in seconds.

    Returns
    -------
    (T, order + 1) float64 ndarray
        Cepstra; frame t is centred at ``t · hop_s`` seconds, ``T = 1 + N' // hop`` where N' is
        the length at 16 kHz.
    """
    x = np.asarray(samples)
    if x.ndim != 1 or x.size == 0:
        raise UsageError(f"rasta_plp needs a non-empty mono (N,) signal, got shape {x.shape}")
    if sample_rate <= 0:
        raise UsageError(f"sample rate must be positive, got {sample_rate}")
    if order < 1:
        raise UsageError(f"PLP order must be at least 1, got {order}")
    x = x / 32768.0 if np.issubdtype(x.dtype, np.integer) else x.astype(np.float64)
    if sample_rate != FEATURE_SAMPLE_RATE:
        g = gcd(FEATURE_SAMPLE_RATE, int(sample_rate))
        x = resample_poly(x, FEATURE_SAMPLE_RATE // g, int(sample_rate) // g)
    sr = FEATURE_SAMPLE_RATE
    pspec = power_spectrum(x, sample_rate=sr, win_s=win_s, hop_s=hop_s)
    n_fft = (pspec.shape[1] - 1) * 2
    bands = pspec @ bark_filterbank(n_fft, sr).T
    if order >= bands.shape[1]:
        raise UsageError(f"PLP order {order} needs more than {bands.shape[1]} bands")
    bands = np.exp(rasta_filter(np.log(bands)))
    post = postaud(bands, max_freq=sr / 2.0)
    cep = lpc_to_cepstrum(dolpc(post, order), order + 1)
    return lifter(cep, 0.6)


# --------------------------------------------------------------------------------------------
# DTW


def band_limits(n: int, m: int, band: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Per-row column range of the slanted band (inclusive), widened so the end is reachable.

    Cell (i, j) is inside when ``|j − i·s| ≤ w`` with ``s = (m − 1)/(n − 1)`` and
    ``w = max(band·(m − 1), s/2, 1/2)``: in normalised time, ``|j/(m−1) − i/(n−1)| ≤ band``.
    The floor ``s/2`` makes consecutive rows' ranges touch and ``1/2`` keeps every row
    non-empty, which together guarantee a path from (0, 0) to (n − 1, m − 1).

    Returns
    -------
    lo, hi : (n,) int64 ndarray
        First and last allowed column of each row; ``band=None`` (or ≥ 1) allows every column.
    """
    if band is not None and not band >= 0:
        raise UsageError(f"DTW band must be a non-negative fraction, got {band}")
    if band is None or band >= 1.0 or n == 1 or m == 1:
        return np.zeros(n, np.int64), np.full(n, m - 1, np.int64)
    slope = (m - 1) / (n - 1)
    w = max(band * (m - 1), slope / 2.0, 0.5)
    centre = np.arange(n) * slope
    # A tiny margin keeps cells exactly on the band edge inside despite rounding.
    lo = np.clip(np.ceil(centre - w - 1e-9), 0, m - 1).astype(np.int64)
    hi = np.clip(np.floor(centre + w + 1e-9), 0, m - 1).astype(np.int64)
    return lo, hi


@kernel()
def _dtw_kernel(
    a: np.ndarray, bt: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, float]:
    n, d = a.shape
    m = bt.shape[1]
    width = 0
    for i in range(n):
        width = max(width, hi[i] - lo[i] + 1)
    inf = np.inf
    # Two accumulated-cost rows suffice, indexed by column + 1 so that index 0 is a permanent
    # inf sentinel for j = -1 and out-of-band neighbours read inf without a range test. The step
    # taken into each cell is kept for the backtrack in band-compressed form, [i, j - lo[i]].
    g_prev = np.full(m + 1, inf)
    g_cur = np.full(m + 1, inf)
    dist = np.empty(width)
    step = np.zeros((n, width), np.int8)
    for i in range(n):
        li = lo[i]
        w = hi[i] - li + 1
        # Distances of row i, k outer so the inner loop runs over contiguous slices (which
        # numba vectorises; indexing the 2-D arrays directly there is twice as slow).
        seg = dist[:w]
        seg[:] = 0.0
        for k in range(d):
            aik = a[i, k]
            brow = bt[k, li : li + w]
            for jj in range(w):
                diff = aik - brow[jj]
                seg[jj] += diff * diff
        for jj in range(w):
            seg[jj] = np.sqrt(seg[jj])
        # g_cur still holds row i - 2: clear it so cells outside row i's band read inf.
        if i >= 2:
            g_cur[lo[i - 2] + 1 : hi[i - 2] + 2] = inf
        start = 0
        if i == 0:
            g_cur[1] = seg[0]
            start = 1
        for jj in range(start, w):
            j = li + jj
            dj = seg[jj]
            # symmetric2: diagonal weight 2, horizontal and vertical weight 1; ties go to the
            # first of diagonal, horizontal, vertical (the R dtw package's order, strict <).
            best = g_prev[j] + 2.0 * dj
            how = 1
            c = g_cur[j] + dj
            if c < best:
                best = c
                how = 2
            c = g_prev[j + 1] + dj
            if c < best:
                best = c
                how = 3
            g_cur[j + 1] = best
            step[i, jj] = how
        g_prev, g_cur = g_cur, g_prev
    total = float(g_prev[m])
    rev = np.empty((n + m - 1, 2), np.int64)
    i, j, count = n - 1, m - 1, 0
    while True:
        rev[count, 0] = i
        rev[count, 1] = j
        count += 1
        if i == 0 and j == 0:
            break
        how = step[i, j - lo[i]]
        if how == 1:
            i -= 1
            j -= 1
        elif how == 2:
            j -= 1
        else:
            i -= 1
    path = np.empty((count, 2), np.int64)
    for t in range(count):
        path[t, 0] = rev[count - 1 - t, 0]
        path[t, 1] = rev[count - 1 - t, 1]
    return path, total


def dtw(a: np.ndarray, b: np.ndarray, *, band: float | None = 0.1) -> tuple[np.ndarray, float]:
    """Dynamic time warping of two feature sequences (symmetric2 steps, slanted band).

    Local cost is the Euclidean distance between frames. The accumulated cost is
    ``g(i, j) = min(g(i−1, j−1) + 2d, g(i, j−1) + d, g(i−1, j) + d)`` with ``g(0, 0) = d(0, 0)``,
    as the R ``dtw`` package's ``symmetric2``; its normalised distance is ``cost / (N + M)``.

    Parameters
    ----------
    a : (N, D) ndarray
        First sequence (rows are frames).
    b : (M, D) ndarray
        Second sequence.
    band : float or None
        Half-width of the band around the diagonal from (0, 0) to (N − 1, M − 1), as a fraction
        of the length (see :func:`band_limits`); None for no band.

    Returns
    -------
    path : (L, 2) int64 ndarray
        Pairs (i, j), row index into ``a`` then into ``b``, from (0, 0) to (N − 1, M − 1), each
        step advancing i, j or both by one.
    cost : float
        Accumulated weighted cost of the path.
    """
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1] or len(a) == 0 or len(b) == 0:
        raise UsageError(f"dtw needs (N, D) and (M, D) features, got {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise UsageError("dtw features must be finite")
    lo, hi = band_limits(len(a), len(b), band)
    path, cost = _dtw_kernel(a, np.ascontiguousarray(b.T), lo, hi)
    return path, float(cost)


def normalize_features(features: np.ndarray) -> np.ndarray:
    """Mean and variance normalisation per dimension over one take (constant dimensions → 0)."""
    x = np.asarray(features, dtype=np.float64)
    std = x.std(axis=0)
    return np.asarray((x - x.mean(axis=0)) / np.where(std > 1e-12, std, 1.0))


def align_takes(
    features_ref: np.ndarray,
    features_take: np.ndarray,
    *,
    band: float | None = 0.1,
    normalize: bool = False,
) -> tuple[np.ndarray, float]:
    """Align a take's audio features to the reference take's by DTW.

    Parameters
    ----------
    features_ref : (N, D) ndarray
        Reference take's features (e.g. :func:`rasta_plp`).
    features_take : (M, D) ndarray
        The other take's features, same feature rate.
    band : float or None
        DTW band, as :func:`dtw`.
    normalize : bool
        Normalise mean and variance per take first (:func:`normalize_features`). Off by default:
        RASTA already removes a channel or level difference, and per-take statistics shift when
        the takes' tempo or pauses differ (a take that lingers in one sound weights its mean
        towards it), which biases the path.

    Returns
    -------
    path : (L, 2) int64 ndarray
        Pairs (reference feature frame, take feature frame).
    cost : float
        DTW cost (:func:`dtw`).
    """
    ref = normalize_features(features_ref) if normalize else features_ref
    take = normalize_features(features_take) if normalize else features_take
    return dtw(ref, take, band=band)


# --------------------------------------------------------------------------------------------
# From an audio path to training columns


def _nearest(x: np.ndarray) -> np.ndarray:
    # Round half up, not half to even: both takes must resolve a tie the same way.
    return np.floor(np.asarray(x) + 0.5).astype(np.int64)


def frame_map(
    path: np.ndarray,
    *,
    hop_s: float,
    fps_take: float,
    fps_ref: float,
    n_frames_take: int,
    n_frames_ref: int,
    audio_offset_ref: float = 0.0,
    audio_offset_take: float = 0.0,
) -> np.ndarray:
    """Turn an audio-feature DTW path into a correspondence of video frames, by time.

    Feature frame i of a take is at ``audio_offset + i·hop_s`` seconds and video frame c at
    ``c / fps`` (both relative to the take's first video frame). Every path pair maps to the
    pair of nearest video frames; pairs that fall outside either video are dropped. A reference
    frame that no pair reaches (past the end of the audio, or when the hop exceeds the frame
    period) takes the matches of its nearest feature frame, clipped into the take's video.

    Parameters
    ----------
    path : (L, 2) int ndarray
        (reference feature frame, take feature frame) pairs, as from :func:`align_takes`.
    hop_s : float
        Feature frame step in seconds.
    fps_take, fps_ref : float
        Video frame rates.
    n_frames_take, n_frames_ref : int
        Video frame counts.
    audio_offset_ref, audio_offset_take : float
        Audio start relative to the first video frame, seconds.

    Returns
    -------
    (P, 2) int64 ndarray
        Unique (reference video frame, take video frame) pairs sorted by reference frame then take
        frame; every reference frame 0 … n_frames_ref − 1 occurs at least once.
    """
    path = np.asarray(path)
    if path.ndim != 2 or path.shape[1] != 2 or len(path) == 0:
        raise UsageError(f"frame_map needs an (L, 2) path, got shape {path.shape}")
    if min(n_frames_take, n_frames_ref) < 1 or min(fps_take, fps_ref, hop_s) <= 0:
        raise UsageError("frame_map needs positive frame counts, rates and hop")
    ref_t = audio_offset_ref + path[:, 0] * hop_s
    take_t = audio_offset_take + path[:, 1] * hop_s
    ref_v = _nearest(ref_t * fps_ref)
    take_v = _nearest(take_t * fps_take)
    inside = (ref_v >= 0) & (ref_v < n_frames_ref) & (take_v >= 0) & (take_v < n_frames_take)
    pairs = [np.stack([ref_v[inside], take_v[inside]], axis=1)]
    missing = np.setdiff1d(np.arange(n_frames_ref), ref_v[inside])
    if missing.size:
        visited = np.unique(path[:, 0])
        wanted = (missing / fps_ref - audio_offset_ref) / hop_s
        for c, want in zip(missing, wanted, strict=True):
            i = visited[np.argmin(np.abs(visited - want))]
            f = np.clip(_nearest(take_t[path[:, 0] == i] * fps_take), 0, n_frames_take - 1)
            pairs.append(np.stack([np.full(len(f), c), f], axis=1))
    return np.unique(np.concatenate(pairs), axis=0)


def content_time_map(ct_ref: np.ndarray, ct_take: np.ndarray) -> np.ndarray:
    """The ground-truth alignment (DESIGN §3.5, "oracle"): frames matched by content time.

    Each take frame goes to the reference frame whose content time is nearest, and each
    reference frame nobody reached takes the take frame nearest to it.

    Parameters
    ----------
    ct_ref, ct_take : (T_r,) and (T_s,) ndarray
        Position in the spoken text (seconds of the reference tempo) of every frame,
        non-decreasing (the synthetic sidecars' ``content_time``).

    Returns
    -------
    (P, 2) int64 ndarray
        Unique (reference frame, take frame) pairs, as :func:`frame_map` returns them.
    """
    ref = np.asarray(ct_ref, np.float64)
    take = np.asarray(ct_take, np.float64)
    if ref.ndim != 1 or take.ndim != 1 or not len(ref) or not len(take):
        raise UsageError("content_time_map needs two non-empty (T,) arrays")

    def nearest(sorted_x: np.ndarray, q: np.ndarray) -> np.ndarray:
        i = np.clip(np.searchsorted(sorted_x, q), 1, len(sorted_x) - 1)
        left = np.abs(q - sorted_x[i - 1]) <= np.abs(sorted_x[i] - q)
        return np.where(left, i - 1, i) if len(sorted_x) > 1 else np.zeros(len(q), np.int64)

    to_ref = nearest(ref, take)
    pairs = [np.stack([to_ref, np.arange(len(take))], axis=1)]
    missing = np.setdiff1d(np.arange(len(ref)), to_ref)
    if missing.size:
        pairs.append(np.stack([missing, nearest(take, ref[missing])], axis=1))
    return np.unique(np.concatenate(pairs).astype(np.int64), axis=0)


def identity_map(n: int) -> np.ndarray:
    """(n, 2) int64 frame pairs of a take with itself (the reference, or frames made from it),
    as :func:`frame_map`."""
    return np.stack([np.arange(n)] * 2, axis=1)


def linear_stretch_map(n_take: int, n_ref: int) -> np.ndarray:
    """The linear-stretch baseline: a take mapped to the reference by one uniform time scale.

    With ``r = (n_take − 1)/(n_ref − 1)`` (first frames and last frames correspond), reference
    frame c is matched to take frame ``round(c·r)`` and take frame f to reference frame
    ``round(f/r)`` (halves round up); the union is many-to-one like a DTW frame map.

    Returns
    -------
    (P, 2) int64 ndarray
        Unique (reference frame, take frame) pairs, as :func:`frame_map`.
    """
    if n_take < 1 or n_ref < 1:
        raise UsageError(f"frame counts must be positive, got {n_take} and {n_ref}")
    if n_ref == 1 or n_take == 1:
        ref = np.repeat(np.arange(n_ref), n_take)
        take = np.tile(np.arange(n_take), n_ref)
        return np.unique(np.stack([ref, take], axis=1), axis=0)
    r = (n_take - 1) / (n_ref - 1)
    c = np.arange(n_ref)
    f = np.arange(n_take)
    pairs = np.concatenate(
        [np.stack([c, _nearest(c * r)], axis=1), np.stack([_nearest(f / r), f], axis=1)]
    )
    return np.unique(pairs, axis=0)


def columns_for_reference(path_frames: np.ndarray, y_take: np.ndarray, n_ref: int) -> np.ndarray:
    """The take's column for each reference frame: the mean of y over the frames matched to it.

    Parameters
    ----------
    path_frames : (P, 2) int ndarray
        Unique (reference frame, take frame) pairs, as from :func:`frame_map` or
        :func:`linear_stretch_map`.
    y_take : (T_s, K) ndarray
        Per-frame configuration vectors of the take. A NaN row (no face) makes every column it
        is averaged into NaN, so the caller can leave those bundles out.
    n_ref : int
        Number of reference frames.

    Returns
    -------
    (n_ref, K) ndarray
        Row c is the mean of ``y_take[f]`` over the pairs (c, f).
    """
    pf = np.asarray(path_frames)
    y = np.asarray(y_take, dtype=np.float64)
    if pf.ndim != 2 or pf.shape[1] != 2 or y.ndim != 2:
        raise UsageError(f"need (P, 2) pairs and (T, K) y, got {pf.shape} and {y.shape}")
    if pf.size and (
        pf[:, 0].min() < 0
        or pf[:, 0].max() >= n_ref
        or pf[:, 1].min() < 0
        or pf[:, 1].max() >= len(y)
    ):
        raise UsageError("frame pairs fall outside the reference or the take")
    counts = np.bincount(pf[:, 0], minlength=n_ref)
    if (counts == 0).any():
        raise UsageError(f"{int((counts == 0).sum())} reference frames have no matched take frame")
    sums = np.zeros((n_ref, y.shape[1]))
    np.add.at(sums, pf[:, 0], y[pf[:, 1]])
    return np.asarray(sums / counts[:, None])
