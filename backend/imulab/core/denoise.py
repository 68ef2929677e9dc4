"""Noise removal before mechanization: Butterworth, FIR and wavelet denoising.

The study's first remedy (docs/method.md §1): remove the
high-frequency part of the sensor output, keeping the vehicle's own motion.

* Digital filter [1]: y(n) = sum_k b_k x(n - k) - sum_k a_k y(n - k).
  :func:`butterworth` is an IIR low-pass (the study's: order 2, 10 Hz at
  200 Hz), causal (``scipy.signal.lfilter`` from a zero initial state, with the
  phase lag that brings) or zero-phase (``scipy.signal.filtfilt``, forward and
  backward, offline). :func:`fir` is a window-design linear-phase FIR (a_k = 0,
  ``scipy.signal.firwin``) whose constant delay of (numtaps - 1) / 2 samples is
  compensated so the output lines up with the input.
* Wavelet multi-resolution denoising [2]-[5] (:func:`wavelet`): decompose
  over L levels, threshold the detail coefficients (hard [6] or soft [7]),
  reconstruct. Thresholds per level from a MAD noise estimate and the
  universal, SURE or Bayes rule.
* Cut-off rule: 2 to 5 times the highest frequency of the vehicle's motion;
  too low a cut-off (or too many wavelet levels) removes real dynamics.
* Filtering changes the apparent bias and scale factor: compute calibrations
  from data passed through the same filter navigation will use.

Every function returns a frozen :class:`FilterResult` with the filtered signal,
the delay the filter adds (group and phase delay, s) and the parameters used.
:func:`snr_db`, :func:`compare_wavelets` (the study's table 2 when the clean
signal is known) and :func:`noise_reduction` (when it is not) measure the
effect. Bad input raises :class:`~imulab.core.errors.InputError` with the API's
field names (``signal``, ``rate_hz``, ``cutoff_hz``, ``order``, ...).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .lazy import lazy

pywt = lazy("pywt")  # loaded at first use: a server's start never calls it (core/lazy.py)
sps = lazy("scipy.signal")  # loaded at first use: a server's start never calls it (core/lazy.py)

__all__ = [
    "FilterResult",
    "butterworth",
    "fir",
    "wavelet",
    "denoise",
    "snr_db",
    "compare_wavelets",
    "WaveletComparison",
    "noise_reduction",
    "NoiseReduction",
    "estimate_bandwidth",
    "METHODS",
    "THRESHOLD_MODES",
    "THRESHOLD_RULES",
    "STUDY_WAVELETS",
    "BUTTERWORTH_ORDERS",
]

METHODS = ("butterworth", "fir", "wavelet")
THRESHOLD_MODES = ("soft", "hard")
THRESHOLD_RULES = ("universal", "sure", "bayes")
NOISE_ESTIMATES = ("level", "finest")
#: Orders accepted by :func:`butterworth`. The contract's causal filter is
#: lfilter on the transfer function (b, a), whose coefficients lose accuracy
#: as the order grows; 8 is where low cut-offs at IMU rates still hold.
BUTTERWORTH_ORDERS = (1, 8)
#: The wavelets of the study's comparison (docs/method.md §1) plus one of
#: each other family it names. "sym1" is the Haar wavelet (= db1); PyWavelets
#: names symlets from sym2, so sym1 is accepted as an alias of db1.
STUDY_WAVELETS = ("db1", "db4", "db8", "sym1", "sym4", "sym8", "sym10", "coif3", "bior3.5")
_ALIASES = {"sym1": "db1", "haar": "db1"}
# the study's published output SNR (dB) at 3.05 dB input, for reference in reports
STUDY_SNR_DB = {"db1": 23.45, "db4": 22.68, "db8": 23.17, "sym1": 23.96, "sym4": 25.20, "sym8": 26.86, "sym10": 26.87}


@dataclass(frozen=True)
class FilterResult:
    """A filtered signal and what the filter did to it.

    Attributes
    ----------
    method : str
        "butterworth", "fir" or "wavelet".
    filtered : ndarray
        Same shape as the input.
    fs : float
        Sample rate, Hz.
    delay_s : float
        Delay of the output relative to the input as returned: the group
        delay at ``delay_freq_hz`` for a causal filter, 0 for zero-phase,
        delay-compensated FIR and wavelet results.
    group_delay_s, phase_delay_s : float
        Group delay -d(phase)/d(omega) and phase delay -phase/omega of the
        filter as applied, at ``delay_freq_hz`` (at DC both are the limit).
    delay_freq_hz : float
        Frequency the delays are quoted at.
    inherent_delay_s : float
        The filter's own group delay before any compensation (a real-time
        filter would impose it: FIR (numtaps - 1) / 2 / fs; 0 for wavelets,
        which are offline only).
    params : dict
        The parameters used (including any chosen automatically).
    notes : tuple of str
    """

    method: str
    filtered: np.ndarray
    fs: float
    delay_s: float
    group_delay_s: float
    phase_delay_s: float
    delay_freq_hz: float
    inherent_delay_s: float
    params: dict
    notes: tuple = field(default_factory=tuple)

    def to_dict(self) -> dict:
        return {
            "method": self.method,
            "filtered": self.filtered.tolist(),
            "rate_hz": float(self.fs),
            "delay_s": float(self.delay_s),
            "group_delay_s": float(self.group_delay_s),
            "phase_delay_s": float(self.phase_delay_s),
            "delay_freq_hz": float(self.delay_freq_hz),
            "inherent_delay_s": float(self.inherent_delay_s),
            "params": _plain(self.params),
            "notes": list(self.notes),
        }


def _plain(v):
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return v.item()
    return v


# --------------------------------------------------------------------------- validation
def _rate(fs):
    try:
        fs = float(fs)
    except (TypeError, ValueError):
        raise InputError("rate_hz", f"sample rate must be a number of Hz, got {fs!r}") from None
    if not np.isfinite(fs) or fs <= 0:
        raise InputError("rate_hz", f"sample rate must be a positive number of Hz, got {fs}")
    return fs


def _signal(x, fs, axis, min_samples=2, why="a filter"):
    fs = _rate(fs)
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError("signal", "the signal must be a list of numbers (or of rows of numbers)") from None
    if arr.ndim == 0 or arr.ndim > 2:
        raise InputError("signal", f"the signal must have shape (n,) or (n, k), got {arr.shape}")
    if not -arr.ndim <= axis < arr.ndim:
        raise InputError("axis", f"axis {axis} does not exist for a signal of shape {arr.shape}")
    n = arr.shape[axis]
    bad = ~np.isfinite(arr)
    if bad.any():
        first = int(np.argwhere(bad)[0][0])
        raise InputError("signal", f"{int(bad.sum())} non-finite value(s) (NaN or inf), the first at sample {first}; "
                                   "remove or interpolate them before filtering")
    if n < min_samples:
        raise InputError("signal", f"{n} samples is too few for {why}: at least {min_samples} are needed")
    return arr, fs, n


def _cutoff(cutoff_hz, fs):
    try:
        c = float(cutoff_hz)
    except (TypeError, ValueError):
        raise InputError("cutoff_hz", f"cut-off must be a number of Hz, got {cutoff_hz!r}") from None
    nyq = fs / 2.0
    if not np.isfinite(c) or c <= 0:
        raise InputError("cutoff_hz", f"cut-off must be a positive frequency below the Nyquist frequency "
                                      f"{nyq:g} Hz, got {c}")
    if c >= nyq:
        raise InputError("cutoff_hz", f"cut-off {c:g} Hz is at or above the Nyquist frequency fs/2 = {nyq:g} Hz; "
                                      f"choose 2 to 5 times the vehicle's highest motion frequency, below {nyq:g} Hz "
                                      "(the study used 10 Hz at 200 Hz)")
    return c


def _delays(b, a, fs, f_hz):
    """Group and phase delay (s) of the filter (b, a) at f_hz."""
    w = np.array([max(float(f_hz), 0.0)])
    _, gd = sps.group_delay((b, a), w=w, fs=fs)
    gd_s = float(gd[0]) / fs
    if f_hz <= 0:
        return gd_s, gd_s
    _, h = sps.freqz(b, a, worN=w, fs=fs)
    ph = float(np.unwrap(np.angle(np.concatenate([[1.0 + 0j], h])))[-1])
    return gd_s, -ph / (2.0 * np.pi * f_hz)


# --------------------------------------------------------------------------- Butterworth
def butterworth(x, fs, cutoff_hz, order=2, zero_phase=False, *, axis=0, delay_freq_hz=0.0) -> FilterResult:
    """Butterworth low-pass, causal or zero-phase (docs/method.md §1 [1]).

    The causal filter is exactly ``scipy.signal.lfilter(b, a, x, axis)`` from a
    zero initial state, with ``b, a = scipy.signal.butter(order, cutoff_hz,
    fs=fs)``; the zero-phase one is ``scipy.signal.filtfilt(b, a, x, axis)``
    (odd padding of 3 (order + 1) samples; the magnitude is squared, so the
    cut-off becomes the -6 dB point).

    Parameters
    ----------
    x : array_like, shape (n,) or (n, k)
        Samples (filtered along ``axis``).
    fs : float
        Sample rate, Hz.
    cutoff_hz : float
        -3 dB frequency, 0 < cutoff_hz < fs / 2.
    order : int, optional
        1 to 8 (:data:`BUTTERWORTH_ORDERS`); the study used 2.
    zero_phase : bool, optional
        False: causal (real time, delays the signal); True: forward-backward.
    axis : int, optional
    delay_freq_hz : float, optional
        Frequency at which the delays are quoted (0 = DC).

    Returns
    -------
    FilterResult
        For the causal filter ``delay_s`` is the group delay at
        ``delay_freq_hz`` (at DC, for order 2, sqrt(2) / (2 pi f_c) for a
        cut-off well below Nyquist: 22.5 ms at 10 Hz).
    """
    lo, hi = BUTTERWORTH_ORDERS
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not lo <= order <= hi:
        raise InputError("order", f"Butterworth order must be an integer from {lo} to {hi}, got {order!r}")
    order = int(order)
    if not isinstance(zero_phase, (bool, np.bool_)):
        raise InputError("zero_phase", f"the zero-phase choice must be true or false, got {zero_phase!r} (zero_phase)")
    pad = 3 * (order + 1)
    arr, fs, n = _signal(x, fs, axis, min_samples=(pad + 1) if zero_phase else 2,
                         why=f"a zero-phase order-{order} Butterworth (filtfilt pads {pad} samples)")
    c = _cutoff(cutoff_hz, fs)
    b, a = sps.butter(order, c, btype="low", fs=fs)
    # The contract's filter is lfilter on (b, a); at high order and a cut-off
    # far below Nyquist the rounded coefficients no longer describe a stable
    # unit-gain low-pass. Refuse rather than return garbage.
    if np.max(np.abs(np.roots(a))) >= 1.0 - 1e-9 or abs(np.sum(b) / np.sum(a) - 1.0) > 1e-6:
        raise InputError("order", f"order {order} at {c:g} Hz with fs {fs:g} Hz is numerically unstable in "
                                  "transfer-function form; lower the order or raise the cut-off")
    f_ref = float(delay_freq_hz)
    if zero_phase:
        y = sps.filtfilt(b, a, arr, axis=axis)
        gd = pd = 0.0
        notes = ("zero-phase (forward-backward): no delay, offline only; the magnitude is squared "
                 f"(-6 dB at {c:g} Hz)",)
        delay = 0.0
        inherent = _delays(b, a, fs, f_ref)[0]
    else:
        y = sps.lfilter(b, a, arr, axis=axis)
        gd, pd = _delays(b, a, fs, f_ref)
        delay = gd
        inherent = gd
        notes = (f"causal: the output lags the input by {gd * 1e3:.3g} ms (group delay at {f_ref:g} Hz)",)
    return FilterResult("butterworth", y, fs, delay_s=delay, group_delay_s=gd, phase_delay_s=pd,
                        delay_freq_hz=f_ref, inherent_delay_s=inherent,
                        params={"order": order, "cutoff_hz": c, "zero_phase": bool(zero_phase),
                                "b": b.tolist(), "a": a.tolist()}, notes=notes)


# --------------------------------------------------------------------------- FIR
def fir(x, fs, cutoff_hz, numtaps=None, window="hamming", *, transition_hz=None, compensate=True, axis=0,
        delay_freq_hz=0.0) -> FilterResult:
    """Linear-phase FIR low-pass by the window method, delay compensated.

    Taps ``h = scipy.signal.firwin(numtaps, cutoff_hz, window=window, fs=fs)``
    (a_k = 0 in [1]; symmetric, so the delay is (numtaps - 1) / 2 samples at
    every frequency). With ``compensate`` the output is shifted back by that
    delay so it lines up with the input: y[i] = sum_k h[k] x[i + D - k], D =
    (numtaps - 1) / 2, with the ends extended by odd reflection (as filtfilt
    does) instead of zeros. This is non-causal: in real time the output would
    lag by D / fs (``inherent_delay_s``). Without ``compensate`` it is the
    causal ``lfilter(h, 1, x)`` from a zero state.

    Parameters
    ----------
    x : array_like, shape (n,) or (n, k)
    fs : float
    cutoff_hz : float
        -6 dB frequency of the window design, 0 < cutoff_hz < fs / 2.
    numtaps : int, optional
        Odd number of taps >= 3 (odd: an integer delay). Default: the Hamming
        estimate 3.3 fs / transition_hz, rounded up to odd.
    window : str, optional
        Any window scipy.signal.get_window knows without parameters.
    transition_hz : float, optional
        Transition width for the default numtaps; default cutoff_hz / 2.
    compensate : bool, optional
    axis : int, optional
    delay_freq_hz : float, optional

    Returns
    -------
    FilterResult
    """
    fs_f = _rate(fs)
    c = _cutoff(cutoff_hz, fs_f)
    if numtaps is None:
        tw = c / 2.0 if transition_hz is None else float(transition_hz)
        if not np.isfinite(tw) or tw <= 0:
            raise InputError("transition_hz", f"transition width must be a positive number of Hz, got {transition_hz}")
        numtaps = int(np.ceil(3.3 * fs_f / tw)) | 1
    if isinstance(numtaps, bool) or not isinstance(numtaps, (int, np.integer)) or numtaps < 3 or numtaps % 2 == 0:
        raise InputError("numtaps", f"numtaps must be an odd integer >= 3 (odd gives a whole-sample delay), "
                                    f"got {numtaps!r}")
    numtaps = int(numtaps)
    arr, fs, n = _signal(x, fs, axis, min_samples=numtaps, why=f"an FIR of {numtaps} taps")
    try:
        h = sps.firwin(numtaps, c, window=window, fs=fs)
    except (ValueError, TypeError) as e:
        raise InputError("window", f"unknown window {window!r} ({e}); use e.g. 'hamming', 'hann', 'blackman', "
                                   "'bartlett', 'boxcar' or ('kaiser', beta)") from None
    d = (numtaps - 1) // 2
    inherent = d / fs
    ax = axis % arr.ndim
    if compensate:
        xm = np.moveaxis(arr, ax, 0)
        head = 2.0 * xm[:1] - xm[d:0:-1]
        tail = 2.0 * xm[-1:] - xm[-2:-d - 2:-1]
        xp = np.concatenate([head, xm, tail], axis=0)
        hk = h.reshape((-1,) + (1,) * (xp.ndim - 1))
        y = np.moveaxis(sps.fftconvolve(xp, hk, mode="valid", axes=0), 0, ax)
        delay, gd, pd = 0.0, 0.0, 0.0
        notes = (f"delay of {d} samples ({inherent * 1e3:.3g} ms) compensated: the output lines up with the input; "
                 "a real-time filter would lag by that much",)
    else:
        y = sps.lfilter(h, [1.0], arr, axis=axis)
        delay = gd = pd = inherent
        notes = (f"causal: linear phase, the output lags by {d} samples ({inherent * 1e3:.3g} ms)",)
    return FilterResult("fir", y, fs, delay_s=delay, group_delay_s=gd, phase_delay_s=pd,
                        delay_freq_hz=float(delay_freq_hz), inherent_delay_s=inherent,
                        params={"cutoff_hz": c, "numtaps": numtaps, "window": window, "compensate": bool(compensate),
                                "taps": h.tolist()}, notes=notes)


# --------------------------------------------------------------------------- wavelet
def _wavelet_name(name):
    if not isinstance(name, str):
        raise InputError("wavelet", f"wavelet must be a name such as 'sym8', got {name!r}")
    key = name.strip().lower()
    real = _ALIASES.get(key, key)
    if real not in pywt.wavelist(kind="discrete"):
        fams = []
        for fam in ("db", "sym", "coif", "bior", "rbio"):
            members = pywt.wavelist(fam)
            fams.append(f"{members[0]}..{members[-1]}")
        raise InputError("wavelet", f"unknown wavelet {name!r}; use a discrete wavelet: {', '.join(fams)}, haar, "
                                    "dmey (sym1 = db1 = haar)")
    return real


def estimate_bandwidth(x, fs, *, axis=0, above_floor_db=10.0):
    """Highest frequency (Hz) where the signal stands out of its noise floor.

    Welch PSD (segments of up to 4096 samples); the floor is the median PSD
    over the top half of the band (fs/4 .. fs/2), where an IMU's motion has no
    power; the bandwidth is the highest frequency whose PSD exceeds the floor
    by ``above_floor_db``. For (n, k) input, the widest column. Returns the
    lowest resolved frequency when nothing stands out.
    """
    arr = np.moveaxis(np.asarray(x, dtype=float), axis, 0)
    cols = arr.reshape(arr.shape[0], -1)
    nper = int(min(cols.shape[0], 4096))
    f, p = sps.welch(cols, fs=fs, nperseg=nper, axis=0)
    top = f >= fs / 4.0
    floor = np.median(p[top], axis=0)
    out = f[1] if len(f) > 1 else fs / 2.0
    for j in range(cols.shape[1]):
        above = np.nonzero(p[:, j] > floor[j] * 10 ** (above_floor_db / 10.0))[0]
        if above.size:
            out = max(out, float(f[above[-1]]))
    return float(out)


def _sure_threshold(d, sigma):
    """SureShrink threshold (Donoho & Johnstone 1995) with the hybrid rule.

    Minimises Stein's unbiased risk of soft thresholding the normalised
    coefficients z = d / sigma: SURE(t) = n - 2 #{|z| <= t} + sum min(z^2, t^2);
    when the level is sparse (sum(z^2 - 1) / n <= log2(n)^1.5 / sqrt(n)) the
    universal threshold sqrt(2 ln n) is used instead.
    """
    z = np.sort(np.abs(d) / sigma)
    n = z.size
    universal = np.sqrt(2.0 * np.log(max(n, 2)))
    eta = (np.sum(z**2) - n) / n
    if eta <= np.log2(max(n, 2)) ** 1.5 / np.sqrt(n):
        return universal * sigma
    z2 = z**2
    k = np.arange(1, n + 1)
    risk = n - 2.0 * k + np.cumsum(z2) + (n - k) * z2
    t = z[int(np.argmin(risk))]
    return float(min(t, universal) * sigma)


def wavelet(x, fs, wavelet="sym8", level=None, threshold="soft", rule="universal", *, bandwidth_hz=None,
            noise_estimate="level", mode="symmetric", axis=0) -> FilterResult:
    """Wavelet multi-resolution denoising (docs/method.md §1 [2]-[7]).

    ``coeffs = pywt.wavedec(x, wavelet, level)``; each detail level j is
    thresholded, hard [6] (y = x if |x| > lambda_j else 0) or soft [7]
    (y = sign(x) (|x| - lambda_j) if |x| > lambda_j else 0); the approximation
    is kept; ``pywt.waverec`` rebuilds the signal.

    Noise per level: sigma_j = median(|d_j|) / 0.6745 (MAD, robust to the few
    large coefficients of the motion), or the finest level's value for all
    levels (``noise_estimate="finest"``, Donoho-Johnstone for white noise).
    Threshold rules: "universal" lambda_j = sigma_j sqrt(2 ln n) (VisuShrink,
    n the signal length); "sure" SureShrink per level (hybrid with universal
    on sparse levels); "bayes" BayesShrink lambda_j = sigma_j^2 / sigma_x,j
    with sigma_x,j = sqrt(max(mean(d_j^2) - sigma_j^2, 0)) (all coefficients
    removed when sigma_x,j = 0).

    Level: given, or the deepest level whose approximation band
    [0, fs / 2^(L+1)] still holds twice the vehicle's bandwidth (the study's
    2-5x rule, lower end): L = floor(log2(fs / (4 bandwidth_hz))), with the
    bandwidth given or estimated from the signal (:func:`estimate_bandwidth`);
    clipped to 1 .. pywt.dwt_max_level. Too large a level removes motion.

    Parameters
    ----------
    x : array_like, shape (n,) or (n, k)
    fs : float
    wavelet : str, optional
        Discrete wavelet name (db1..db38, sym2..sym20, coif1..coif17,
        bior*, rbio*, haar, dmey; "sym1" = db1).
    level : int, optional
    threshold : {"soft", "hard"}, optional
    rule : {"universal", "sure", "bayes"}, optional
    bandwidth_hz : float, optional
        Highest frequency of the vehicle's motion.
    noise_estimate : {"level", "finest"}, optional
    mode : str, optional
        Signal extension mode of PyWavelets.
    axis : int, optional

    Returns
    -------
    FilterResult
        ``delay_s`` 0: the analysis-synthesis pair has no net delay (offline).
        ``params`` holds the level, how it was chosen, and the per-level
        sigma and threshold (finest level first).
    """
    name = _wavelet_name(wavelet)
    if threshold not in THRESHOLD_MODES:
        raise InputError("threshold", f"unknown threshold mode {threshold!r}; use one of {', '.join(THRESHOLD_MODES)}")
    if rule not in THRESHOLD_RULES:
        raise InputError("rule", f"unknown threshold rule {rule!r}; use one of {', '.join(THRESHOLD_RULES)}")
    if noise_estimate not in NOISE_ESTIMATES:
        raise InputError("noise_estimate", f"unknown noise estimate {noise_estimate!r}; use one of "
                                           f"{', '.join(NOISE_ESTIMATES)}")
    if mode not in pywt.Modes.modes:
        raise InputError("mode", f"unknown extension mode {mode!r}; use one of {', '.join(pywt.Modes.modes)}")
    w = pywt.Wavelet(name)
    arr, fs, n = _signal(x, fs, axis, min_samples=w.dec_len, why=f"a {name} decomposition")
    max_level = pywt.dwt_max_level(n, w.dec_len)
    if max_level < 1:
        raise InputError("signal", f"{n} samples is too few for one level of {name} (needs {w.dec_len})")
    notes = []
    if name != wavelet:
        notes.append(f"{wavelet} is {name}")
    if level is None:
        if bandwidth_hz is None:
            bw = estimate_bandwidth(arr, fs, axis=axis)
            how = f"bandwidth {bw:.3g} Hz estimated from the signal (10 dB above its noise floor)"
        else:
            bw = float(bandwidth_hz)
            if not np.isfinite(bw) or bw <= 0 or bw >= fs / 2:
                raise InputError("bandwidth_hz", f"bandwidth must be between 0 and fs/2 = {fs / 2:g} Hz, got {bandwidth_hz}")
            how = f"bandwidth {bw:.3g} Hz given"
        lv = int(np.floor(np.log2(fs / (4.0 * bw))))
        level_used = int(min(max(lv, 1), max_level))
        notes.append(f"level {level_used}: approximation band 0..{fs / 2 ** (level_used + 1):.3g} Hz holds twice the "
                     f"{how}")
    else:
        if isinstance(level, bool) or not isinstance(level, (int, np.integer)) or not 1 <= level <= max_level:
            raise InputError("level", f"level must be an integer from 1 to {max_level} for {n} samples of {name}, "
                                      f"got {level!r}")
        level_used = int(level)
        bw = None
    ax = axis % arr.ndim
    xm = np.moveaxis(arr, ax, 0)
    cols = xm.reshape(n, -1)
    out = np.empty_like(cols)
    sigmas, lambdas = [], []
    for j in range(cols.shape[1]):
        coeffs = pywt.wavedec(cols[:, j], w, mode=mode, level=level_used)
        details = coeffs[1:][::-1]  # finest first
        sig_finest = np.median(np.abs(details[0])) / 0.6745
        sj, lj = [], []
        for d in details:
            s = np.median(np.abs(d)) / 0.6745 if noise_estimate == "level" else sig_finest
            if s <= 0:
                lam = 0.0
            elif rule == "universal":
                lam = s * np.sqrt(2.0 * np.log(n))
            elif rule == "sure":
                lam = _sure_threshold(d, s)
            else:
                sx = np.sqrt(max(np.mean(d**2) - s**2, 0.0))
                lam = s**2 / sx if sx > 0 else float(np.max(np.abs(d)))
            sj.append(float(s))
            lj.append(float(lam))
        new = [coeffs[0]] + [pywt.threshold(d, lam, mode=threshold) for d, lam in zip(details, lj)][::-1]
        out[:, j] = pywt.waverec(new, w, mode=mode)[:n]
        sigmas.append(sj)
        lambdas.append(lj)
    y = np.moveaxis(out.reshape(xm.shape), 0, ax)
    if arr.ndim == 1:
        sigmas, lambdas = sigmas[0], lambdas[0]
    notes.append("offline (non-causal): no net delay")
    return FilterResult("wavelet", y, fs, delay_s=0.0, group_delay_s=0.0, phase_delay_s=0.0, delay_freq_hz=0.0,
                        inherent_delay_s=0.0,
                        params={"wavelet": name, "level": level_used, "threshold": threshold, "rule": rule,
                                "noise_estimate": noise_estimate, "mode": mode, "bandwidth_hz": bw,
                                "sigma_per_level": sigmas, "threshold_per_level": lambdas},
                        notes=tuple(notes))


# --------------------------------------------------------------------------- dispatch
def denoise(x, fs, method, **params) -> FilterResult:
    """One entry point with the API's spelling (``POST /api/denoise``).

    ``method`` "butterworth" (``order``, ``cutoff_hz``, ``zero_phase``),
    "fir" (``cutoff_hz``, ``numtaps``, ``window``) or "wavelet"
    (``wavelet``, ``level``, ``threshold``, ``rule``, ``bandwidth_hz``).
    """
    funcs = {"butterworth": butterworth, "fir": fir, "wavelet": wavelet}
    if method not in funcs:
        raise InputError("method", f"unknown method {method!r}; use one of {', '.join(METHODS)}")
    allowed = {
        "butterworth": {"order", "cutoff_hz", "zero_phase", "delay_freq_hz"},
        "fir": {"cutoff_hz", "numtaps", "window", "transition_hz", "compensate", "delay_freq_hz"},
        "wavelet": {"wavelet", "level", "threshold", "rule", "bandwidth_hz", "noise_estimate", "mode"},
    }[method]
    extra = set(params) - allowed
    if extra:
        raise InputError(sorted(extra)[0], f"not a parameter of {method}; it takes {', '.join(sorted(allowed))}")
    if method in ("butterworth", "fir") and params.get("cutoff_hz") is None:
        raise InputError("cutoff_hz", f"{method} needs a cut-off frequency, 2 to 5 times the vehicle's highest motion "
                                      "frequency (the study used 10 Hz at 200 Hz)")
    params = {k: v for k, v in params.items() if v is not None}
    return funcs[method](x, fs, **params)


# --------------------------------------------------------------------------- measures
def snr_db(clean, noisy):
    """Signal-to-noise ratio (dB): 10 log10(sum clean^2 / sum (noisy - clean)^2).

    The noise is everything that differs from the clean signal (for a
    filtered signal: residual noise plus distortion of the signal).
    """
    c = np.asarray(clean, dtype=float)
    y = np.asarray(noisy, dtype=float)
    if c.shape != y.shape:
        raise InputError("signal", f"clean and noisy signals differ in shape: {c.shape} vs {y.shape}")
    err = np.sum((y - c) ** 2)
    if err == 0:
        return float("inf")
    return float(10.0 * np.log10(np.sum(c**2) / err))


@dataclass(frozen=True)
class WaveletComparison:
    """Output SNR of several wavelets on one signal (the study's table 2)."""

    input_snr_db: float
    wavelets: tuple
    levels: tuple
    snr_db: tuple
    rmse: tuple
    threshold: str
    rule: str

    @property
    def gain_db(self) -> tuple:
        return tuple(s - self.input_snr_db for s in self.snr_db)

    @property
    def best(self) -> str:
        return self.wavelets[int(np.argmax(self.snr_db))]

    def to_dict(self) -> dict:
        return {
            "input_snr_db": float(self.input_snr_db),
            "threshold": self.threshold,
            "rule": self.rule,
            "best": self.best,
            "rows": [{"wavelet": w, "level": int(lv), "snr_db": float(s), "gain_db": float(s - self.input_snr_db),
                      "rmse": float(r), "study_snr_db": STUDY_SNR_DB.get(w)}
                     for w, lv, s, r in zip(self.wavelets, self.levels, self.snr_db, self.rmse)],
        }


def compare_wavelets(clean, noisy, fs, families=STUDY_WAVELETS, *, level=None, threshold="soft", rule="universal",
                     bandwidth_hz=None, noise_estimate="level") -> WaveletComparison:
    """Denoise ``noisy`` with each wavelet and score it against ``clean``.

    Same level for every wavelet when given; otherwise each is chosen as in
    :func:`wavelet`. Returns output SNR (dB, :func:`snr_db`) and RMSE per
    wavelet, and the input SNR, as in the study's comparison (docs/method.md
    section 1: input 3.05 dB, outputs 22.7 to 26.9 dB).
    """
    c = np.asarray(clean, dtype=float)
    y = np.asarray(noisy, dtype=float)
    if c.shape != y.shape:
        raise InputError("signal", f"clean and noisy signals differ in shape: {c.shape} vs {y.shape}")
    if not families:
        raise InputError("families", f"give at least one wavelet, e.g. {', '.join(STUDY_WAVELETS)}")
    rows = []
    for fam in families:
        r = wavelet(y, fs, fam, level=level, threshold=threshold, rule=rule, bandwidth_hz=bandwidth_hz,
                    noise_estimate=noise_estimate)
        rows.append((fam, r.params["level"], snr_db(c, r.filtered), float(np.sqrt(np.mean((r.filtered - c) ** 2)))))
    return WaveletComparison(input_snr_db=snr_db(c, y), wavelets=tuple(r[0] for r in rows),
                             levels=tuple(r[1] for r in rows), snr_db=tuple(r[2] for r in rows),
                             rmse=tuple(r[3] for r in rows), threshold=threshold, rule=rule)


@dataclass(frozen=True)
class NoiseReduction:
    """What a filter removed, measured without a clean reference.

    Attributes
    ----------
    sigma_in : float
        Input noise sigma, MAD of the finest Haar details
        (median(|x[2i] - x[2i+1]|) / sqrt(2) / 0.6745; white noise assumed).
    removed_rms : float
        rms of (raw - filtered).
    band_hz : float
        Motion bandwidth used (given or estimated).
    hf_attenuation_db : float
        10 log10 of the mean PSD ratio raw / filtered above ``band_hz``.
    noise_reduction_db : float
        Estimated reduction of white input noise: 10 log10((fs / 2) / ENBW),
        with ENBW = integral of min(P_filtered / P_raw, 1) df, the equivalent
        noise bandwidth of the measured power transfer (Welch). Exact for a
        linear filter when the signal lies inside its pass band.
    freq_hz, psd_raw, psd_filtered : ndarray
        The spectra (first column when several), for plotting.
    """

    sigma_in: float
    removed_rms: float
    band_hz: float
    hf_attenuation_db: float
    noise_reduction_db: float
    freq_hz: np.ndarray
    psd_raw: np.ndarray
    psd_filtered: np.ndarray

    def to_dict(self) -> dict:
        return {
            "sigma_in": float(self.sigma_in),
            "removed_rms": float(self.removed_rms),
            "band_hz": float(self.band_hz),
            "hf_attenuation_db": float(self.hf_attenuation_db),
            "noise_reduction_db": float(self.noise_reduction_db),
            "freq_hz": self.freq_hz.tolist(),
            "psd_raw": self.psd_raw.tolist(),
            "psd_filtered": self.psd_filtered.tolist(),
        }


def noise_reduction(raw, filtered, fs, *, band_hz=None, axis=0) -> NoiseReduction:
    """Measured noise reduction of a filter when no clean signal is known.

    Parameters
    ----------
    raw, filtered : array_like, same shape
    fs : float
    band_hz : float, optional
        The motion bandwidth; default estimated from ``raw``.
    axis : int, optional

    Returns
    -------
    NoiseReduction
    """
    x, fs, n = _signal(raw, fs, axis, min_samples=16, why="a spectrum")
    y, _, _ = _signal(filtered, fs, axis, min_samples=16, why="a spectrum")
    if x.shape != y.shape:
        raise InputError("filtered", f"raw and filtered signals differ in shape: {x.shape} vs {y.shape}")
    xm = np.moveaxis(x, axis, 0).reshape(n, -1)
    ym = np.moveaxis(y, axis, 0).reshape(n, -1)
    pairs = xm[1:2 * (n // 2):2] - xm[0:2 * (n // 2):2]
    sigma = float(np.median(np.median(np.abs(pairs), axis=0) / np.sqrt(2.0) / 0.6745))
    removed = float(np.sqrt(np.mean((xm - ym) ** 2)))
    bw = estimate_bandwidth(xm, fs) if band_hz is None else float(band_hz)
    nper = int(min(n, 4096))
    f, px = sps.welch(xm, fs=fs, nperseg=nper, axis=0)
    _, py = sps.welch(ym, fs=fs, nperseg=nper, axis=0)
    px1, py1 = px.mean(axis=1), py.mean(axis=1)
    tiny = np.finfo(float).tiny
    above = f > bw
    hf = float(10.0 * np.log10(np.mean(px1[above]) / max(np.mean(py1[above]), tiny))) if above.any() else 0.0
    # Clipped at 1 (the docstring's min(., 1)): a wavelet threshold leaves
    # spectral leakage where the raw PSD is tiny, and an unclipped ratio there
    # (2e5 near 66 Hz in a measured case) made the "reduction" negative.
    ratio = np.minimum(py1 / np.maximum(px1, tiny), 1.0)
    enbw = float(np.trapezoid(ratio, f))
    red = float(10.0 * np.log10((fs / 2.0) / max(enbw, tiny)))
    return NoiseReduction(sigma_in=sigma, removed_rms=removed, band_hz=bw, hf_attenuation_db=hf,
                          noise_reduction_db=red, freq_hz=f, psd_raw=px[:, 0], psd_filtered=py[:, 0])
