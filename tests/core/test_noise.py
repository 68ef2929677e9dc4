"""imulab.core.noise: recovery of simulated noise terms within their EDF error.

Tolerances: each value comes with sigma, the EDF-weighted mean of its points'
1 / sqrt(2 edf) (an upper bound on the statistical error of a weighted mean of
correlated points). Values must be within 3 sigma of the truth. A 25-seed
Monte Carlo of the same set-ups (run while writing these tests) gave z-score
standard deviations of 0.6 (N), 0.9 (B) and 0.9 (K), so a 3-sigma miss per
axis has a probability well under 1 %; seeds are fixed.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from imulab.core import earth
from imulab.core.errors import InputError
from imulab.core.grades import DRIFT_TIMES_S, classify, position_error
from imulab.core.noise import BI_FACTOR, analyze, model_allan_deviation
from imulab.core.sim import ImuModel, SensorModel, static_capture

D2R = np.pi / 180.0


def record(accel, gyro, fs, seconds, seed):
    rng = np.random.default_rng(seed)
    n = int(round(fs * seconds))
    a = accel.measure(np.zeros((n, 3)), fs, rng)
    g = gyro.measure(np.zeros((n, 3)), fs, rng)
    return np.hstack([a, g])


def within(p, truth, k=3.0):
    assert p.value is not None, p.detail
    assert abs(p.value - truth) <= k * p.sigma, (p.sensor, p.axis, p.name, p.value, truth, p.sigma)


# --------------------------------------------------------------------------- model
def test_model_allan_deviation_is_exact_for_the_simulator():
    # Gauss-Markov closed form against the direct sums (Var A - Cov(A, B)) / m^2.
    fs, sigma, tc = 50.0, 2e-4, 20.0
    phi = np.exp(-1.0 / (fs * tc))
    for m in (1, 2, 7, 50, 400):
        k = np.arange(-(m - 1), m)
        var_a = np.sum((m - np.abs(k)) * phi ** np.abs(k))
        kk = np.arange(1, 2 * m)
        cov = np.sum(np.minimum(kk, 2 * m - kk) * phi**kk)
        direct = sigma**2 * (var_a - cov) / m**2
        model = model_allan_deviation([m / fs], fs, bias_instability=sigma, bias_corr_s=tc)[0] ** 2
        assert model == pytest.approx(direct, rel=1e-9)
    # Random walk: coefficients min(j, 2m - j) on the steps give q^2 (2 m^2 + 1) / (6 m).
    q = 3e-5
    for m in (1, 3, 20):
        j = np.arange(1, 2 * m)
        direct = q**2 * np.sum(np.minimum(j, 2 * m - j) ** 2) / (2 * m**2)
        model = model_allan_deviation([m / fs], fs, random_walk=q * np.sqrt(fs))[0] ** 2
        assert model == pytest.approx(direct, rel=1e-12)


# --------------------------------------------------------------------------- recovery
def test_white_noise_recovery_gx3_levels():
    # The GX3-25 data-sheet densities, white only, 10 min at 200 Hz.
    na, ng = 80e-6 * earth.G0, 0.03 * D2R
    res = analyze(record(SensorModel(white=na), SensorModel(white=ng), 200.0, 600.0, seed=1), 200.0)
    for ax in "xyz":
        within(res.parameter("accel", ax, "vrw"), na)
        within(res.parameter("gyro", ax, "arw"), ng)
        assert res.parameter("gyro", ax, "arw").sigma / ng < 0.01  # EDF ~ 1e5 at the short taus
    # The units people read: 0.03 deg/s/sqrt(Hz) = 1.8 deg/sqrt(h); 80 ug/sqrt(Hz) = 0.0471 m/s/sqrt(h).
    p = res.parameter("gyro", "x", "arw")
    assert p.display_unit == "deg/sqrt(h)" and abs(p.display_value - 1.8) <= 3 * p.display_sigma
    assert res.display["accel"]["vrw"][0] == pytest.approx(na * 60.0, rel=0.02)
    assert res.display["units"]["gyro"]["bias_instability"] == "deg/h"


@pytest.fixture(scope="module")
def long_record():
    # 4 h at 20 Hz. Accelerometers: white 1e-3 + a strong Gauss-Markov bias
    # (sigma 1e-3, T = 100 s), whose Allan curve has a clear flat bottom near
    # 13 s. Gyros: white 1e-3 + a rate random walk 1e-4 (crossing at
    # sqrt(3) N / K = 17 s, +1/2 slope beyond ~50 s, EDF >= 10 up to ~900 s).
    gm = dict(white=1e-3, bias_instability=1e-3, bias_corr_s=100.0)
    rw = dict(white=1e-3, random_walk=1e-4)
    fs = 20.0
    res = analyze(record(SensorModel(**gm), SensorModel(**rw), fs, 4 * 3600.0, seed=7), fs)
    return res, gm, rw, fs


def test_bias_instability_recovery_from_gauss_markov(long_record):
    res, gm, _, fs = long_record
    # What the sim's Gauss-Markov bias gives: the flat bottom (local minimum)
    # of the exact model curve, read the standard way (/ 0.664).
    taus = np.arange(1, 60_000) / fs
    curve = model_allan_deviation(taus, fs, **gm)
    i = np.nonzero((curve[1:-1] < curve[:-2]) & (curve[1:-1] < curve[2:]))[0][0] + 1
    expected = curve[i] / BI_FACTOR
    assert 10.0 < taus[i] < 20.0
    for ax in "xyz":
        p = res.parameter("accel", ax, "bias_instability")
        within(p, expected)
        assert p.sigma / p.value < 0.04
        assert p.display_unit == "mg"
        within(res.parameter("accel", ax, "vrw"), gm["white"])


def test_random_walk_recovery(long_record):
    res, _, rw, _ = long_record
    for ax in "xyz":
        p = res.parameter("gyro", ax, "random_walk")
        within(p, rw["random_walk"])
        assert p.fit_tau_s[0] > 30.0 and p.n_points >= 3
        # The +1/2 line fits within the points' own scatter: chi2 per point
        # ~1 (0.2..1.8 over 25 seeds); 5 would mean the region is not +1/2.
        assert p.chi2_per_point < 5.0
        within(res.parameter("gyro", ax, "arw"), rw["white"])
        # White + random walk have a V-shaped bottom: min at sqrt(3) N / K,
        # value sqrt(2 N K / sqrt(3)); read as B = that / 0.664.
        b = res.parameter("gyro", ax, "bias_instability")
        within(b, np.sqrt(2 * rw["white"] * rw["random_walk"] / np.sqrt(3)) / BI_FACTOR)


def test_quantization_recovery():
    # Angle quantization with LSB q, as IEEE Std 952 models it (the signal
    # dithers the LSB): white angle noise of variance q^2 / 12 on the
    # integrated rate, so Q = q / sqrt(12) and the curve has slope -1 up to
    # tau = 3 Q^2 / N^2 = 2.8 s, then the white rate noise's -1/2.
    fs, q, white = 100.0, 1e-3, 3e-4
    rng = np.random.default_rng(3)
    n = 200_000
    angle = np.cumsum(white * np.sqrt(fs) * rng.standard_normal((n + 1, 6)), axis=0) / fs
    angle += rng.uniform(-q / 2, q / 2, angle.shape)
    rates = np.diff(angle, axis=0) * fs
    res = analyze(rates, fs)
    for ax in "xyz":
        p = res.parameter("gyro", ax, "quantization")
        within(p, q / np.sqrt(12.0))
        assert p.unit == "rad" and p.display_unit == "deg" and p.fit_tau_s[0] == pytest.approx(0.01)
        within(res.parameter("gyro", ax, "arw"), white)


# --------------------------------------------------------------------------- short record
def test_short_record_flags_what_it_cannot_support():
    model = ImuModel.gx3_25(seed=2)
    a, g = static_capture(model, np.eye(3), 200.0, 30.0, np.random.default_rng(4))
    res = analyze(np.hstack([a, g]), 200.0)
    for sensor in ("accel", "gyro"):
        for ax in "xyz":
            white = res.parameter(sensor, ax, "white")
            assert white.supported  # 30 s is plenty for white noise
            for name in ("bias_instability", "random_walk"):
                p = res.parameter(sensor, ax, name)
                assert not p.supported and p.flag == "too_short" and p.value is None
                assert p.needs_record_s > 3 * 30.0 and p.upper_bound > 0
                assert "record at least" in p.detail
    subjects = {f.subject for f in res.flags}
    assert "gyro.z.random_walk" in subjects and "accel.x.bias_instability" in subjects
    flag = next(f for f in res.flags if f.subject == "gyro.z.random_walk")
    assert flag.severity == "warning" and flag.value == pytest.approx(30.0) and flag.limit > 90.0
    # The K upper bound holds the (zero) truth and the B bound is above the real floor.
    assert res.accel["random_walk"] == [None, None, None]
    assert res.grade_inputs["gyro_bias_is_upper_bound"]


def test_needs_record_is_enough_for_the_edf():
    # A record of the stated length reaches EDF >= 10 at the tau the message names.
    res = analyze(record(SensorModel(white=1e-3), SensorModel(white=1e-3), 100.0, 20.0, seed=5), 100.0)
    p = res.parameter("gyro", "x", "random_walk")
    longer = analyze(record(SensorModel(white=1e-3), SensorModel(white=1e-3), 100.0, p.needs_record_s, seed=6), 100.0)
    usable = longer.allan.taus[longer.allan.edf[:, 3] >= 10.0]
    tau_needed = 4 * res.allan.taus[res.allan.edf[:, 3] >= 10.0][-1]
    assert usable[-1] >= 0.9 * tau_needed  # up to the tau grid's spacing


# --------------------------------------------------------------------------- grade and drift
def test_grade_and_predicted_drift_for_a_gx3_25():
    model = ImuModel.gx3_25(seed=1)
    a, g = static_capture(model, np.eye(3), 100.0, 3600.0, np.random.default_rng(3))
    res = analyze(np.hstack([a, g]), 100.0)
    # ARW 1.8 deg/sqrt(h) (<= 2) and a gyro floor ~20 deg/h (> 10): commercial.
    assert res.grade == "commercial"
    gi = res.grade_inputs
    assert res.grade == classify(gi["accel_bias"], gi["vrw"], gi["gyro_bias"], gi["arw"]).grade
    np.testing.assert_allclose(res.predicted_drift_m, position_error(
        DRIFT_TIMES_S, accel_bias=gi["accel_bias"], gyro_bias=gi["gyro_bias"], vrw=gi["vrw"], arw=gi["arw"]))
    assert list(res.drift_times_s) == [1.0, 10.0, 60.0, 600.0, 3600.0]
    d = json.loads(json.dumps(res.to_dict()))
    assert set(d["accel"]) == {"vrw", "bias_instability", "random_walk", "quantization"}
    assert set(d["gyro"]) == {"arw", "bias_instability", "random_walk", "quantization"}
    assert len(d["taus"]) == len(d["gyro_adev"]) and len(d["gyro_adev"][0]) == 3
    k = res.kalibr()
    assert k["gyroscope_noise_density"] == pytest.approx(0.03 * D2R, rel=0.03)
    assert k["update_rate"] == 100.0 and any("upper bound" in n for n in k["notes"])


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("samples, fs, field, words", [
    (np.zeros((100, 3)), 100.0, "samples", "six numbers"),
    (np.zeros((10, 6)), 100.0, "samples", "at least 32"),
    (np.where(np.arange(600).reshape(100, 6) == 77, np.nan, 0.0), 100.0, "samples", "non-finite"),
    ([["a"] * 6] * 40, 100.0, "samples", "six numbers"),
    (np.zeros((100, 6)), -5.0, "rate_hz", "positive"),
])
def test_bad_input(samples, fs, field, words):
    with pytest.raises(InputError) as e:
        analyze(samples, fs)
    assert e.value.field == field and words in e.value.message


def test_nominal_rate_is_the_whole_hz_behind_a_clock_error():
    from imulab.core.noise import nominal_rate_hz

    assert nominal_rate_hz(199.681) == 200.0 and nominal_rate_hz(100.0) == 100.0 and nominal_rate_hz(99.6) == 100.0
    assert nominal_rate_hz(12.5) == 12.5 and nominal_rate_hz(0.3) == 0.3  # far from a whole Hz: as measured
