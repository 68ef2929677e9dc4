"""imulab.core.denoise: Butterworth = scipy, FIR alignment, wavelet SNR gain, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import signal as sps

from imulab.core.denoise import (
    STUDY_WAVELETS,
    THRESHOLD_MODES,
    THRESHOLD_RULES,
    butterworth,
    compare_wavelets,
    denoise,
    fir,
    noise_reduction,
    snr_db,
    wavelet,
)
from imulab.core.errors import InputError

FS = 200.0


def inertial_like(seed, seconds=60.0, fs=FS):
    """A vehicle's yaw rate (rad/s): a slow weave plus six smooth turns.

    Turns are raised-cosine rate pulses of 2-5 s (most power below 1 Hz),
    the weave 0.3 and 0.9 Hz: bandwidth about 1 Hz at 200 Hz sampling.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * fs)) / fs
    y = 0.05 * np.sin(2 * np.pi * 0.3 * t + 1.0) + 0.03 * np.sin(2 * np.pi * 0.9 * t)
    for _ in range(6):
        t0, dur, amp = rng.uniform(2, seconds - 8), rng.uniform(2, 5), rng.uniform(-0.4, 0.4)
        s = (t >= t0) & (t < t0 + dur)
        y[s] += amp * 0.5 * (1 - np.cos(2 * np.pi * (t[s] - t0) / dur))
    return y, rng


def at_snr(clean, rng, snr=3.05):
    """clean + white noise at the study's input SNR (3.05 dB)."""
    sigma = np.sqrt(np.mean(clean**2) / 10 ** (snr / 10))
    return clean + sigma * rng.standard_normal(clean.shape), sigma


# --------------------------------------------------------------------------- Butterworth
@pytest.mark.parametrize("order, cutoff", [(1, 5.0), (2, 10.0), (4, 2.0), (8, 30.0)])
def test_butterworth_equals_scipy(order, cutoff):
    x = np.random.default_rng(order).standard_normal((3000, 3)) + [0.0, 9.8, -0.2]
    b, a = sps.butter(order, cutoff, fs=FS)
    causal = butterworth(x, FS, cutoff, order, zero_phase=False)
    np.testing.assert_allclose(causal.filtered, sps.lfilter(b, a, x, axis=0), rtol=1e-12, atol=1e-12)
    zp = butterworth(x[:, 1], FS, cutoff, order, zero_phase=True)
    np.testing.assert_allclose(zp.filtered, sps.filtfilt(b, a, x[:, 1]), rtol=1e-12, atol=1e-12)
    assert zp.delay_s == 0.0 and causal.delay_s > 0.0


def test_butterworth_delay_is_what_the_signal_shows():
    # The study's filter (order 2, 10 Hz, 200 Hz). A 0.5 Hz sine comes out
    # later by the phase delay at 0.5 Hz; at DC the group delay of an order-2
    # Butterworth is sqrt(2) / (2 pi fc) = 22.5 ms (analog value; bilinear
    # warping at fc / fs = 0.05 changes it by < 2 %).
    f0 = 0.5
    t = np.arange(int(20 * FS)) / FS
    r = butterworth(np.sin(2 * np.pi * f0 * t), FS, 10.0, 2, delay_freq_hz=f0)
    assert r.group_delay_s == pytest.approx(np.sqrt(2) / (2 * np.pi * 10.0), rel=0.02)
    late = t > 5.0  # past the start transient
    shifted = np.sin(2 * np.pi * f0 * (t - r.phase_delay_s))
    assert np.max(np.abs(r.filtered[late] - shifted[late])) < 1e-3  # |H(0.5 Hz)| = 1 - 2e-7
    dc = butterworth(np.ones(10), FS, 10.0, 2)
    assert dc.phase_delay_s == pytest.approx(dc.group_delay_s)


# --------------------------------------------------------------------------- FIR
def test_fir_delay_compensated_output_is_aligned():
    t = np.arange(4000) / FS
    x = np.sin(2 * np.pi * 1.0 * (t - 0.37))  # a delayed 1 Hz sine
    r = fir(x, FS, cutoff_hz=10.0, numtaps=101)
    assert r.delay_s == 0.0 and r.inherent_delay_s == pytest.approx(50 / FS)
    # Hamming passband ripple is ~0.02 dB (0.2 %), and odd-reflected ends keep
    # the edges within that as well.
    assert np.max(np.abs(r.filtered - x)) < 5e-3
    lags = np.arange(-20, 21)
    xc = [np.dot(r.filtered[100:-100], np.roll(x, k)[100:-100]) for k in lags]
    assert lags[int(np.argmax(xc))] == 0
    causal = fir(x, FS, cutoff_hz=10.0, numtaps=101, compensate=False)
    np.testing.assert_allclose(causal.filtered, sps.lfilter(r.params["taps"], [1.0], x), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(causal.filtered[200:], x[150:-50], atol=5e-3)  # late by 50 samples
    assert np.allclose(r.params["taps"], sps.firwin(101, 10.0, window="hamming", fs=FS))


def test_fir_two_dimensional_and_default_taps():
    x = np.random.default_rng(1).standard_normal((2000, 3))
    r = fir(x, FS, 10.0)
    assert r.params["numtaps"] == 133  # 3.3 fs / (fc / 2) = 132 -> odd
    for j in range(3):
        np.testing.assert_allclose(r.filtered[:, j], fir(x[:, j], FS, 10.0).filtered, atol=1e-12)


# --------------------------------------------------------------------------- wavelets
@pytest.fixture(scope="module")
def study_case():
    clean, rng = inertial_like(seed=0)
    noisy, sigma = at_snr(clean, rng)
    return clean, noisy, sigma


def test_wavelet_beats_the_input_snr_by_the_derived_margin(study_case):
    clean, noisy, _ = study_case
    # Margin. For white noise an orthonormal DWT to level L puts a share
    # 2^-L of the noise energy in the approximation; with the universal
    # threshold sigma sqrt(2 ln n) (n = 12000: 4.3 sigma) a pure-noise detail
    # coefficient survives with probability ~1e-5, so the residual noise is
    # ~2^-L of the input's and the gain is ~3.01 L dB, minus the motion lost
    # with the thresholded details. The level is chosen from the signal:
    # bandwidth ~1 Hz -> L = floor(log2(200 / 4)) = 5, 15 dB ideal. We require
    # at least 3 L - 3 dB (3 dB allowance for the distortion), i.e. 12 dB.
    table = compare_wavelets(clean, noisy, FS, STUDY_WAVELETS)
    assert table.input_snr_db == pytest.approx(3.05, abs=0.1)
    for w, level, gain in zip(table.wavelets, table.levels, table.gain_db):
        assert level == 5
        assert gain >= 3.0 * level - 3.0, (w, gain)
    print(" ".join(f"{w}:{s:.1f}" for w, s in zip(table.wavelets, table.snr_db)))
    # As in the study, Symlets / Daubechies of higher order beat Haar (db1 = sym1).
    snr = dict(zip(table.wavelets, table.snr_db))
    assert snr["sym8"] > snr["db1"] and snr["db8"] > snr["sym1"] and snr["sym1"] == snr["db1"]
    json.dumps(table.to_dict())


@pytest.mark.parametrize("rule", THRESHOLD_RULES)
@pytest.mark.parametrize("mode", THRESHOLD_MODES)
def test_every_rule_and_mode_denoises(study_case, rule, mode):
    clean, noisy, sigma = study_case
    r = wavelet(noisy, FS, "sym8", threshold=mode, rule=rule)
    assert snr_db(clean, r.filtered) - snr_db(clean, noisy) >= 3.0 * r.params["level"] - 3.0
    # The per-level MAD finds the white noise at the finest level (MAD of
    # 6000 coefficients: sd ~ 1.6 %; the motion adds a little).
    assert r.params["sigma_per_level"][0] == pytest.approx(sigma, rel=0.06)


def test_wavelet_level_from_bandwidth_and_given():
    x = np.random.default_rng(2).standard_normal(4096)
    assert wavelet(x, FS, "db4", bandwidth_hz=1.0).params["level"] == 5  # 200 / 2^6 = 3.1 Hz >= 2 x 1 Hz
    assert wavelet(x, FS, "db4", bandwidth_hz=10.0).params["level"] == 2
    r = wavelet(x, FS, "db4", level=3, threshold="hard", rule="bayes")
    assert r.params["level"] == 3 and len(r.params["threshold_per_level"]) == 3
    two = wavelet(np.column_stack([x, 2 * x]), FS, "db4", level=3)
    np.testing.assert_allclose(two.filtered[:, 0], wavelet(x, FS, "db4", level=3).filtered, atol=1e-12)


def test_hard_and_soft_thresholds_follow_6_and_7():
    # With level 1 and a known threshold, the detail coefficients must be
    # exactly [6] (keep or zero) and [7] (shrink by lambda).
    import pywt

    x = np.random.default_rng(3).standard_normal(1024)
    for mode in THRESHOLD_MODES:
        r = wavelet(x, FS, "db1", level=1, threshold=mode)
        lam = r.params["threshold_per_level"][0]
        ca, cd = pywt.dwt(x, "db1")
        ref = np.where(np.abs(cd) > lam, cd if mode == "hard" else np.sign(cd) * (np.abs(cd) - lam), 0.0)
        np.testing.assert_allclose(pywt.dwt(r.filtered, "db1")[1], ref, atol=1e-12)


def test_sure_threshold_is_the_risk_minimiser():
    from imulab.core.denoise import _sure_threshold

    rng = np.random.default_rng(6)
    noise = rng.standard_normal(4000)
    # Sparse level (pure noise): the hybrid rule falls back to universal.
    assert _sure_threshold(noise, 1.0) == pytest.approx(np.sqrt(2 * np.log(4000)))
    # Dense level: SURE's threshold minimises Stein's risk of soft thresholding,
    # n - 2 #{|z| <= t} + sum min(z^2, t^2), checked by brute force.
    d = noise + rng.choice([-3.0, 3.0], 4000)
    t = _sure_threshold(d, 1.0)
    grid = np.sort(np.abs(d))
    risk = [4000 - 2 * np.sum(np.abs(d) <= g) + np.sum(np.minimum(d**2, g**2)) for g in grid]
    assert t == pytest.approx(grid[int(np.argmin(risk))]) and t < np.sqrt(2 * np.log(4000))


# --------------------------------------------------------------------------- no reference
def test_noise_reduction_without_reference_matches_the_filters_noise_gain(study_case):
    clean, noisy, sigma = study_case
    # For a linear filter the white-noise power gain is known exactly from its
    # response; the measured figure must equal it (0.1 dB: the Welch ratio
    # P_out / P_in of a linear filter is |H|^2 up to leakage).
    b, a = sps.butter(2, 2.0, fs=FS)
    w, h = sps.freqz(b, a, worN=100_000, fs=FS)
    zero_phase_gain = -10 * np.log10(np.trapezoid(np.abs(h) ** 4, w) / (FS / 2))
    r = butterworth(noisy, FS, 2.0, 2, zero_phase=True)
    nr = noise_reduction(noisy, r.filtered, FS)
    assert nr.noise_reduction_db == pytest.approx(zero_phase_gain, abs=0.1)
    taps = np.asarray(fir(noisy, FS, 2.0).params["taps"])
    nr_fir = noise_reduction(noisy, fir(noisy, FS, 2.0).filtered, FS)
    assert nr_fir.noise_reduction_db == pytest.approx(-10 * np.log10(np.sum(taps**2)), abs=0.1)
    # The input noise level from the finest Haar details (MAD): sd ~ 1.2 % for
    # 6000 pairs, plus the motion's share of the pair differences.
    assert nr.sigma_in == pytest.approx(sigma, rel=0.05)
    # Above the ~1 Hz motion band the zero-phase filter passes |H|^4 of the
    # white floor: ~20 dB on average over 1..100 Hz; 15 dB leaves room for
    # the motion's own power just above the band.
    assert nr.hf_attenuation_db > 15.0 and 0.5 < nr.band_hz < 2.0
    json.dumps(nr.to_dict())


# --------------------------------------------------------------------------- dispatch + errors
def test_denoise_dispatch_uses_the_api_spelling():
    x = np.random.default_rng(4).standard_normal(500)
    r = denoise(x, FS, "butterworth", order=2, cutoff_hz=10.0, zero_phase=False)
    b, a = sps.butter(2, 10.0, fs=FS)
    np.testing.assert_allclose(r.filtered, sps.lfilter(b, a, x), rtol=1e-12, atol=1e-12)
    assert denoise(x, FS, "wavelet", wavelet="sym4", level=2, threshold="hard").params["level"] == 2
    d = json.loads(json.dumps(r.to_dict()))
    assert len(d["filtered"]) == 500 and d["params"]["order"] == 2


@pytest.mark.parametrize("call, field, words", [
    (lambda x: denoise(x, FS, "kalman"), "method", "butterworth, fir, wavelet"),
    (lambda x: denoise(x, FS, "butterworth", order=2), "cutoff_hz", "needs a cut-off frequency"),
    (lambda x: denoise(x, FS, "fir", cutoff_hz=5.0, order=3), "order", "not a parameter of fir"),
    (lambda x: wavelet(x, FS, "db99"), "wavelet", "sym2..sym20"),
    (lambda x: wavelet(x, FS, "sym8", threshold="medium"), "threshold", "soft, hard"),
    (lambda x: wavelet(x, FS, "sym8", rule="minimax"), "rule", "universal, sure, bayes"),
    (lambda x: wavelet(x, FS, "sym8", level=40), "level", "from 1 to"),
    (lambda x: wavelet(x[:10], FS, "sym8"), "signal", "too few"),
    (lambda x: butterworth(x, FS, 100.0), "cutoff_hz", "Nyquist"),
    (lambda x: butterworth(x, FS, 150.0), "cutoff_hz", "fs/2 = 100 Hz"),
    (lambda x: butterworth(x, FS, -1.0), "cutoff_hz", "positive"),
    (lambda x: fir(x, FS, 120.0), "cutoff_hz", "Nyquist"),
    (lambda x: butterworth(x, FS, 10.0, order=0), "order", "from 1 to 8"),
    (lambda x: butterworth(x, FS, 10.0, order=12), "order", "from 1 to 8"),
    (lambda x: butterworth(x, FS, 10.0, order=2.5), "order", "integer"),
    (lambda x: butterworth(x, FS, 0.2, order=8), "order", "numerically unstable"),
    (lambda x: butterworth(x[:8], FS, 10.0, zero_phase=True), "signal", "at least 10"),
    (lambda x: butterworth(np.where(np.arange(x.size) == 7, np.nan, x), FS, 10.0), "signal", "non-finite"),
    (lambda x: butterworth(np.where(np.arange(x.size) == 3, np.inf, x), FS, 10.0), "signal", "sample 3"),
    (lambda x: butterworth(x, 0.0, 10.0), "rate_hz", "positive"),
    (lambda x: fir(x, FS, 10.0, numtaps=100), "numtaps", "odd"),
    (lambda x: fir(x[:50], FS, 10.0, numtaps=101), "signal", "at least 101"),
    (lambda x: fir(x, FS, 10.0, numtaps=31, window="wobbly"), "window", "hamming"),
])
def test_bad_input(call, field, words):
    x = np.random.default_rng(5).standard_normal(1000)
    with pytest.raises(InputError) as e:
        call(x)
    assert e.value.field == field, e.value
    assert words in e.value.message, e.value.message



@pytest.mark.parametrize("family", STUDY_WAVELETS)
def test_noise_reduction_is_not_negative_for_a_prefiltered_sensor(family):
    # Regression: a sensor whose output is already averaged over 3 samples
    # (as the GX3-25's on-board filter) has a spectral zero at fs/3 = 66.7 Hz;
    # the unclipped ratio P_filtered / P_raw there reached ~1e5 and every
    # family scored -20..-11 dB although each one removes noise.
    rng = np.random.default_rng(1)
    x = 9.8 + sps.lfilter(np.ones(3) / 3, [1.0], 0.01 * rng.standard_normal(12000))
    r = wavelet(x, FS, family)
    nr = noise_reduction(x, r.filtered, FS)
    assert nr.noise_reduction_db > 0.0
    # Clipped at 1, the transfer can only lower the noise bandwidth.
    nr_identity = noise_reduction(x, x.copy(), FS)
    assert nr_identity.noise_reduction_db == pytest.approx(0.0, abs=1e-9)
