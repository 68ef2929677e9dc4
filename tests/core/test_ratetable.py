"""Rate-table gyro calibration against the study's numbers and the simulator's truth."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from imulab.core import earth, sim
from imulab.core import ratetable as rt
from imulab.core.errors import InputError

D2R = math.pi / 180.0
G0 = earth.G0
LAT = 45.0

# The study's reference rates (rad/s) at 1 | 6 | 12 | 18 rpm (docs/method.md §2.2).
STUDY_LEVEL_Z = [0.10471975, 0.62831850, 1.25663706, 1.88495559]
STUDY_TILTED = [0.10432095, 0.62592575, 1.25185150, 1.87777725]
STUDY_TILTED_Z = [0.00913043, 0.05478256, 0.10956512, 0.16434768]


def extended_cases():
    """The 24 standard cases plus the unit upside down (roll 180): a 4th gravity direction."""
    return rt.standard_cases() + [rt.Case(180.0, 0.0, rpm, d) for rpm in rt.STANDARD_RPM for d in rt.DIRECTIONS]


def capture(model, specs, rng, *, fs=200.0, seconds=10.0, lat=None, jitter=0.0):
    """Simulated gyro samples for each case; ``seconds`` may be a function of rpm.

    The table's start heading is random per case (nobody aligns it), so the
    horizontal Earth rate left by partial revolutions is random too.
    """
    out = []
    for c in specs:
        sec = seconds(c.rpm) if callable(seconds) else seconds
        _, g = sim.rate_table_capture(model, c.roll_deg, c.pitch_deg, c.rpm, c.direction, fs=fs, seconds=sec, rng=rng,
                                      lat_deg=lat, yaw0_deg=rng.uniform(0.0, 360.0), rate_jitter=jitter)
        out.append(c.with_samples(g))
    return out


def whole_turns(rpm):
    """Capture length giving whole revolutions and whole samples at 100 Hz."""
    return {1.0: 60.0, 6.0: 10.0, 12.0: 5.0, 18.0: 10.0}[rpm]


# --------------------------------------------------------------------------- reference rates

def test_reference_rate_reproduces_the_study_table():
    """The study's printed reference rates, to 1e-3 relative (issue 3)."""
    for i, rpm in enumerate(rt.STANDARD_RPM):
        level = rt.reference_rate(0, 0, rpm, "ccw")
        rolled = rt.reference_rate(85, 0, rpm, "ccw")
        pitched = rt.reference_rate(0, 85, rpm, "ccw")
        assert abs(level[2]) == pytest.approx(STUDY_LEVEL_Z[i], rel=1e-3)
        assert abs(rolled[1]) == pytest.approx(STUDY_TILTED[i], rel=1e-3)
        assert abs(rolled[2]) == pytest.approx(STUDY_TILTED_Z[i], rel=1e-3)
        assert abs(pitched[0]) == pytest.approx(STUDY_TILTED[i], rel=1e-3)
        assert abs(pitched[2]) == pytest.approx(STUDY_TILTED_Z[i], rel=1e-3)
        # Exactly 85 deg meets the printed table far inside 1e-3: 3e-6 and 3.8e-4.
        assert abs(rolled[1]) / STUDY_TILTED[i] - 1 < 4e-6
        assert abs(abs(rolled[2]) / STUDY_TILTED_Z[i] - 1) < 4e-4
    # The text's own 6 rpm figures are sin/cos(85 deg) Omega (to 3e-7 relative).
    r = rt.reference_rate(85, 0, 6, "ccw")
    assert abs(r[1]) == pytest.approx(0.62592759, rel=3e-8)
    assert abs(r[2]) == pytest.approx(0.05476155, rel=4e-7)


def test_study_85_deg_values_are_a_tilt_of_84_998_deg():
    """The printed tilted values are Omega sin(a), Omega cos(a) with a = 84.998078 deg.

    Finding, recorded in the ratetable module docstring: the norm of each
    printed (tilted, z) pair is Omega to 3e-9 and the angle is the same at all
    rates, so the study's 85 deg was 85 deg less 6.9 arcsec (1.48349633 rad).
    """
    rpm = np.array(rt.STANDARD_RPM[1:])  # 6-18 rpm carry enough digits; 1 rpm agrees to 5e-5 deg
    omega = 2 * np.pi * rpm / 60
    tilt, z = np.array(STUDY_TILTED[1:]), np.array(STUDY_TILTED_Z[1:])
    np.testing.assert_allclose(np.hypot(tilt, z) / omega, 1.0, atol=1e-8)
    a = np.arctan2(tilt, z)
    np.testing.assert_allclose(np.degrees(a), 84.998078, atol=2e-6)
    # The printed digits follow from that angle (8 decimals: half a unit is 5e-9).
    np.testing.assert_allclose(omega * np.sin(1.48349633), tilt, atol=2e-8)
    np.testing.assert_allclose(omega * np.cos(1.48349633), z, atol=2e-8)


def test_reference_rate_signs_and_earth():
    # ccw = positive about up; level z points down, so the z gyro reads -Omega.
    om = 2 * np.pi * 6 / 60
    np.testing.assert_allclose(rt.reference_rate(0, 0, 6, "ccw"), [0, 0, -om], atol=1e-15)
    np.testing.assert_allclose(rt.reference_rate(0, 0, 6, "cw"), [0, 0, om], atol=1e-15)
    # Pitched nose up 85 deg: x points almost up.
    assert rt.reference_rate(0, 85, 6, "ccw")[0] == pytest.approx(om * math.sin(85 * D2R))
    # Rolled right 85 deg: y points almost down... u_y = -sin(roll).
    assert rt.reference_rate(85, 0, 6, "ccw")[1] == pytest.approx(-om * math.sin(85 * D2R))
    wv = earth.RATE * math.sin(LAT * D2R)
    np.testing.assert_allclose(rt.reference_rate(85, 0, 6, "cw", LAT),
                               (-om + wv) * earth.up_vector(85, 0), rtol=1e-14)


def test_standard_cases():
    cases = rt.standard_cases()
    assert len(cases) == 24
    assert len({(c.roll_deg, c.pitch_deg, c.rpm, c.direction) for c in cases}) == 24
    assert {(c.roll_deg, c.pitch_deg) for c in cases} == {(0, 0), (85, 0), (0, 85)}
    assert {c.rpm for c in cases} == {1, 6, 12, 18}
    assert all(c.samples is None for c in cases)


# --------------------------------------------------------------------------- noise-free truth

def test_exact_recovery_noise_free_standard_cases():
    """24 cases, whole revolutions, Earth rate on: matrix exact, bias at the mean up exact."""
    model = sim.ImuModel.gx3_25(seed=3, noise=False)
    cases = capture(model, rt.standard_cases(), np.random.default_rng(1), fs=100.0, seconds=whole_turns, lat=LAT)
    res = rt.rate_table(cases, 100.0, latitude_deg=LAT)
    g = model.gyro
    np.testing.assert_allclose(res.matrix, g.matrix, atol=1e-11)
    np.testing.assert_allclose(res.scale, g.scale, atol=1e-11)
    np.testing.assert_allclose(res.misalignment, g.misalignment, atol=1e-11)
    # G is not observable with three mountings: the bias holds with 1 g along bias_up.
    assert res.g_sensitivity is None and res.unobservable == ("g_sensitivity",)
    assert "w = (0.916, -0.916, -1.000)" in res.g_sensitivity_note
    np.testing.assert_allclose(res.bias_up, np.mean([earth.up_vector(r, p) for r, p in rt.STANDARD_TILTS], axis=0))
    np.testing.assert_allclose(res.bias, g.bias + g.g_sensitivity @ (G0 * res.bias_up), atol=1e-13)
    np.testing.assert_allclose([c.residual for c in res.cases], 0.0, atol=1e-12)
    assert all(c.passed for c in res.checks), [c.detail for c in res.checks if not c.passed]
    # The study's method on the same data: a pair's gain is (M u)_k / u_k (the
    # misalignment enters through cot 85 deg on the tilted cases) and its bias
    # b + G g u (+ (M - I) omega_v u left from the Earth term, < 1e-7).
    for p in res.pairs:
        u = earth.up_vector(p.roll_deg, p.pitch_deg)
        k = "xyz".index(p.axis)
        assert p.gain == pytest.approx((g.matrix @ u)[k] / u[k], abs=1e-11)
        wv = earth.RATE * math.sin(LAT * D2R)
        np.testing.assert_allclose(p.bias, g.bias + g.g_sensitivity @ (G0 * u) + (g.matrix - np.eye(3)) @ (wv * u),
                                   atol=1e-13)
    assert [p.axis for p in res.pairs] == ["z"] * 4 + ["y"] * 4 + ["x"] * 4
    scale_study = [np.mean([p.gain for p in res.pairs if p.axis == a]) for a in "xyz"]
    np.testing.assert_allclose(res.study.scale, scale_study)
    np.testing.assert_allclose(res.study.mean_bias, np.mean([p.bias for p in res.pairs], axis=0))
    # Balanced design: the study's mean bias is the least-squares bias, but for
    # the Earth term the study's subtraction leaves, (M - I) omega_v u_mean.
    wv = earth.RATE * math.sin(LAT * D2R)
    np.testing.assert_allclose(res.study.mean_bias, res.bias + (g.matrix - np.eye(3)) @ (wv * res.bias_up), atol=1e-13)


def test_exact_recovery_noise_free_with_g_sensitivity():
    """With the unit also upside down, bias (at zero g), matrix and G are all exact."""
    model = sim.ImuModel.gx3_25(seed=4, noise=False)
    cases = capture(model, extended_cases(), np.random.default_rng(2), fs=100.0, seconds=whole_turns, lat=LAT)
    res = rt.rate_table(cases, 100.0, latitude_deg=LAT)
    g = model.gyro
    assert res.unobservable == () and res.bias_up is None
    np.testing.assert_allclose(res.bias, g.bias, atol=1e-13)
    np.testing.assert_allclose(res.matrix, g.matrix, atol=1e-11)
    np.testing.assert_allclose(res.g_sensitivity, g.g_sensitivity, atol=1e-13)


# --------------------------------------------------------------------------- Monte Carlo

def _monte_carlo(specs, runs, seed):
    """z = (estimate - truth) / stated sigma, per parameter group, over ``runs`` units.

    Each run: a fresh random GX3-25 (with its noise: white 0.03 deg/s/sqrt(Hz),
    18 deg/h Gauss-Markov bias, table jitter 0.1 %), Earth rate at 45 deg with a
    random table heading, 2 s per case (short so the test is fast; 1 rpm then
    makes 1/30 of a turn and leaks the horizontal Earth rate, which the
    between-case term must absorb).
    """
    rng = np.random.default_rng(seed)
    z = {"bias": [], "scale": [], "misalignment": [], "matrix": [], "g_sensitivity": []}
    off = ~np.eye(3, dtype=bool)
    for k in range(runs):
        model = sim.ImuModel.gx3_25(seed=10_000 + seed + k)
        cases = capture(model, specs, rng, fs=200.0, seconds=2.0, lat=LAT, jitter=1e-3)
        res = rt.rate_table(cases, 200.0, latitude_deg=LAT)
        g, u = model.gyro, res.uncertainty
        if res.g_sensitivity is None:
            bias_true = g.bias + g.g_sensitivity @ (G0 * res.bias_up)
        else:
            bias_true = g.bias
            z["g_sensitivity"].append(((res.g_sensitivity - g.g_sensitivity) / u.g_sensitivity).ravel())
        z["bias"].append((res.bias - bias_true) / u.bias)
        z["scale"].append((res.scale - g.scale) / u.scale)
        z["misalignment"].append(((res.misalignment - g.misalignment)[off] / u.misalignment[off]))
        z["matrix"].append(((res.matrix - g.matrix) / u.matrix).ravel())
    return {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in z.items() if v}


def test_monte_carlo_sigmas_are_honest():
    """RMS of (estimate - truth) / sigma per group within 0.7..1.3 (issue 3: "within 30 %").

    Tolerance: with 200 runs and 3-9 values per group, the RMS itself scatters
    by about 1/sqrt(2 x 200 x 3) = 3 % (more, as a run's values are
    correlated); the sigmas come from ~17 redundant cases, so an honest sigma
    gives an RMS of sqrt(nu / (nu - 2)) ~ 1.06, and the effective-sample-count
    estimator runs ~5 % high on white noise. 0.7..1.3 holds all of that and
    still fails a sigma off by a third. Measured (seed 0): about 0.92-0.96.
    """
    rms = _monte_carlo(rt.standard_cases(), runs=200, seed=0)
    assert set(rms) == {"bias", "scale", "misalignment", "matrix"}
    for name, v in rms.items():
        assert 0.7 <= v <= 1.3, (name, v, rms)


def _continuous_run(model, specs, rng, fs, seconds):
    """The cases of one run on one unit, its noise continuous across them (one bias wander, as on a device).

    A Gauss-Markov bias with a correlation time of minutes barely moves over a
    run of 24 short cases: it shifts every case mean alike (the simulators
    stream it so, ``devices.simulators._Noise``), unlike :func:`capture`, which
    draws each case afresh.
    """
    n = int(round(seconds * fs))
    noise = model.gyro.measure(np.zeros((n * len(specs), 3)), fs, rng) - model.gyro.bias
    quiet = model.without_noise()
    out = []
    for k, c in enumerate(specs):
        _, g = sim.rate_table_capture(quiet, c.roll_deg, c.pitch_deg, c.rpm, c.direction, fs=fs, seconds=seconds)
        out.append(c.with_samples(g + noise[k * n:(k + 1) * n]))
    return out


def test_monte_carlo_bias_sigma_holds_the_run_long_bias_wander():
    """Issue 18: a vehicle IMU's rate-table bias came out 3-4 sigma from the simulator's truth.

    One continuous run (5 s per case at 100 Hz, the 18 deg/h Gauss-Markov bias
    of 100 s correlation time carried across the cases): the within-case noise
    of the bias is ~10 deg/h, the common bias wander 18 deg/h. Without the
    ``bias_instability`` term the bias RMS z was 1.66 (measured, 150 runs); with
    it 1.09. Tolerance 0.8..1.25: the RMS of 450 values scatters by ~3.5 %,
    and the term's ``max(0, beta^2 - tau^2)`` runs a little high when tau^2
    comes out low. The matrix is untouched by a common shift (RMS 0.94).
    The truth of the bias is at ``bias_up`` (G is not observable here).
    """
    rng = np.random.default_rng(18)
    zb, zm = [], []
    for k in range(150):
        model = sim.ImuModel.gx3_25(seed=20_000 + k)
        res = rt.rate_table(_continuous_run(model, rt.standard_cases(), rng, 100.0, 5.0), 100.0)
        g = model.gyro
        zb.append((res.bias - (g.bias + g.g_sensitivity @ (G0 * res.bias_up))) / res.uncertainty.bias)
        zm.append(((res.matrix - g.matrix) / res.uncertainty.matrix).ravel())
    rms_b, rms_m = float(np.sqrt(np.mean(np.square(zb)))), float(np.sqrt(np.mean(np.square(zm))))
    assert 0.8 <= rms_b <= 1.25, (rms_b, rms_m)
    assert 0.8 <= rms_m <= 1.2, (rms_b, rms_m)
    quiet = rt.rate_table(_continuous_run(sim.ImuModel.gx3_25(seed=1), rt.standard_cases(), rng, 100.0, 5.0), 100.0,
                          bias_instability=0.0)
    assert np.all(quiet.uncertainty.bias < 0.9 * rt.GX3_25_GYRO_BIAS_INSTABILITY)  # 0: no such term


def test_monte_carlo_sigmas_are_honest_with_g_sensitivity():
    """The same with the upside-down cases, where G is estimated (100 runs: RMS scatter ~5 %)."""
    rms = _monte_carlo(extended_cases(), runs=100, seed=1)
    assert set(rms) == {"bias", "scale", "misalignment", "matrix", "g_sensitivity"}
    for name, v in rms.items():
        assert 0.7 <= v <= 1.3, (name, v, rms)


def test_study_method_on_simulated_data():
    """The study's closed form against truth, with noise: each gain within 4 sigma of
    (M u)_k / u_k, and the per-axis scale within 4 sigma of the mean of those."""
    model = sim.ImuModel.gx3_25(seed=5)
    cases = capture(model, rt.standard_cases(), np.random.default_rng(3), lat=LAT)
    report = rt.study_method(cases, 200.0, latitude_deg=LAT)
    res = rt.rate_table(cases, 200.0, latitude_deg=LAT)
    g = model.gyro
    expect = {}
    for p in res.pairs:
        u = earth.up_vector(p.roll_deg, p.pitch_deg)
        k = "xyz".index(p.axis)
        want = (g.matrix @ u)[k] / u[k]
        assert abs(p.gain - want) <= 4 * p.gain_sigma, (p, want)
        expect.setdefault(p.axis, []).append((want, p.gain_sigma))
    for j, a in enumerate("xyz"):
        want = np.mean([w for w, _ in expect[a]])
        sig = math.sqrt(sum(s**2 for _, s in expect[a])) / len(expect[a])
        assert abs(report.scale[j] - want) <= 4 * sig
    assert [row[0] for row in report.bias_rows][:2] == ["level, 1 rpm", "level, 6 rpm"]
    assert len(report.gain_rows) == 12
    d = report.to_dict()
    assert set(d) == {"bias", "mean_bias", "gain", "scale"}


# --------------------------------------------------------------------------- checks

def _quiet_cases(seed=6, **kw):
    model = sim.ImuModel.gx3_25(seed=seed)
    return model, capture(model, rt.standard_cases(), np.random.default_rng(seed), **kw)


def _check(res, name, subject=None):
    found = [c for c in res.checks if c.name == name and (subject is None or c.subject == subject)]
    assert found, name
    return found


def test_earth_rate_leak_warning():
    """10 s at 1 rpm is 1/6 of a turn: the horizontal Earth rate leaks ~omega cos(lat) sinc(1/6)."""
    _, cases = _quiet_cases(lat=LAT)
    res = rt.rate_table(cases, 200.0, latitude_deg=LAT)
    (c,) = _check(res, "earth_rate_leak")
    assert not c.passed and c.severity == "warning"
    assert c.value == pytest.approx(earth.RATE * math.cos(LAT * D2R) * np.sinc(1 / 6), rel=1e-9)
    assert "multiples of 60 s" in c.detail
    leaks = {case.rpm: case.earth_leak for case in res.cases}
    assert leaks[6.0] < 1e-18 and leaks[12.0] < 1e-18  # whole turns
    # With whole turns everywhere there is nothing to warn about.
    _, cases = _quiet_cases(lat=LAT, fs=100.0, seconds=whole_turns)
    (c,) = _check(rt.rate_table(cases, 100.0, latitude_deg=LAT), "earth_rate_leak")
    assert c.passed


def test_table_steady_check_catches_a_spin_up():
    """A capture whose first 40 % ran at 75 % speed fails; table jitter (white, 0.1 %) does not."""
    model, cases = _quiet_cases(jitter=1e-3)
    res = rt.rate_table(cases, 200.0)
    assert all(c.passed for c in _check(res, "table_steady"))
    c5 = cases[5]  # level 12 rpm ccw
    rng = np.random.default_rng(9)
    _, slow = sim.rate_table_capture(model, 0, 0, 9.0, "ccw", fs=200.0, seconds=4.0, rng=rng)
    _, fast = sim.rate_table_capture(model, 0, 0, 12.0, "ccw", fs=200.0, seconds=6.0, rng=rng)
    cases[5] = c5.with_samples(np.vstack([slow, fast]))
    res = rt.rate_table(cases, 200.0)
    (bad,) = _check(res, "table_steady", "cases[5]")
    assert not bad.passed and bad.severity == "error" and "retake" in bad.detail
    assert not res.passed
    others = [c for c in _check(res, "table_steady") if c.subject != "cases[5]"]
    assert all(c.passed for c in others)


def _distort(cases, bias, fn):
    """Rescale each case's rate about the bias by fn(case)."""
    return [c.with_samples(bias + (c.samples - bias) * fn(c)) for c in cases]


def test_symmetry_and_nonlinearity_checks():
    model = sim.ImuModel.gx3_25(seed=7, noise=False)
    cases = capture(model, rt.standard_cases(), np.random.default_rng(4), fs=100.0, seconds=whole_turns)
    res = rt.rate_table(cases, 100.0)
    assert all(c.passed for c in res.checks)
    b = model.gyro.bias
    # 0.4 % more gain for ccw than cw: the half-sums grow with the rate.
    asym = rt.rate_table(_distort(cases, b, lambda c: 1.004 if c.direction == "ccw" else 1.0), 100.0)
    for c in _check(asym, "cw_ccw_symmetry"):
        # |g+ - g-| = 4000 ppm on every axis (ccw is the positive rate on x, the
        # negative one on y and z, so the sign differs).
        assert not c.passed and c.value == pytest.approx(4000.0, rel=0.02)
    # 0.5 % more gain at 18 rpm only: the gain spread across rates is 5000 ppm.
    nonlin = rt.rate_table(_distort(cases, b, lambda c: 1.005 if c.rpm == 18 else 1.0), 100.0)
    for c in _check(nonlin, "scale_nonlinearity"):
        assert not c.passed and c.value == pytest.approx(5000.0, rel=0.02)


def test_residual_check_flags_a_mislabelled_case():
    """12 rpm captured but 12.5 rpm declared on one case (4 %: passes the plausibility
    test, fails the fit); the clean set passes."""
    _, cases = _quiet_cases(seed=8)
    (c,) = _check(rt.rate_table(cases, 200.0), "residuals")
    assert c.passed
    cases = _replace(cases, 5, rpm=12.5)
    (c,) = _check(rt.rate_table(cases, 200.0, require_pairs=False), "residuals")
    assert not c.passed and c.subject == "cases[5]" and "retake" in c.detail


# --------------------------------------------------------------------------- output

def test_to_dict_matches_the_contract():
    _, cases = _quiet_cases(lat=LAT)
    d = rt.rate_table(cases, 200.0, latitude_deg=LAT).to_dict()
    json.dumps(d, allow_nan=False)
    for k in ("bias", "matrix", "scale", "misalignment", "uncertainty", "cases", "pairs", "checks"):
        assert k in d
    assert set(d["uncertainty"]) >= {"bias", "matrix", "scale", "misalignment"}
    assert len(d["cases"]) == 24 and len(d["pairs"]) == 12
    case = d["cases"][3]
    assert {"roll_deg", "pitch_deg", "rpm", "direction", "reference", "mean", "residual"} <= set(case)
    assert case["rpm"] == 6.0 and case["direction"] == "ccw" and len(case["reference"]) == 3
    pair = d["pairs"][0]
    assert {"roll_deg", "pitch_deg", "rpm", "axis", "gain", "bias"} <= set(pair)
    assert pair["axis"] in ("x", "y", "z")
    assert {"name", "passed", "detail", "severity"} <= set(d["checks"][0])


def test_cases_as_mappings_and_order_kept():
    _, cases = _quiet_cases()
    rev = cases[::-1]
    as_dicts = [dict(roll_deg=c.roll_deg, pitch_deg=c.pitch_deg, rpm=c.rpm, direction=c.direction,
                     samples=c.samples.tolist()) for c in rev]
    a, b = rt.rate_table(rev, 200.0), rt.rate_table(as_dicts, 200.0)
    np.testing.assert_allclose(a.matrix, b.matrix)
    assert [c.rpm for c in a.cases] == [c.rpm for c in rev]


# --------------------------------------------------------------------------- bad input

def _err(cases, match_field, match_text=None, **kw):
    with pytest.raises(InputError) as e:
        rt.rate_table(cases, kw.pop("fs", 200.0), **kw)
    assert e.value.field == match_field, e.value
    if match_text:
        assert match_text in e.value.message, e.value.message
    return e.value


@pytest.fixture(scope="module")
def good():
    return _quiet_cases(seed=11, seconds=3.0)[1]


def _replace(cases, i, **kw):
    c = cases[i]
    fields = dict(roll_deg=c.roll_deg, pitch_deg=c.pitch_deg, rpm=c.rpm, direction=c.direction, samples=c.samples)
    fields.update(kw)
    out = list(cases)
    out[i] = rt.Case(**fields)
    return out


def test_bad_direction_and_rpm(good):
    _err(_replace(good, 3, direction="clockwise"), "cases[3].direction", "'ccw'")
    _err(_replace(good, 2, rpm=0), "cases[2].rpm", "positive")
    _err(_replace(good, 2, rpm=-6), "cases[2].rpm")
    _err(_replace(good, 2, rpm=float("nan")), "cases[2].rpm")
    with pytest.raises(InputError) as e:
        rt.reference_rate(0, 0, 6, "up")
    assert e.value.field == "direction"


def test_bad_samples(good):
    s = good[1].samples.copy()
    s[17, 1] = np.nan
    e = _err(_replace(good, 1, samples=s), "cases[1].samples", "row 17")
    assert "not finite" in e.message
    _err(_replace(good, 1, samples=good[1].samples[:, :2]), "cases[1].samples", "shape")
    _err(_replace(good, 1, samples=good[1].samples[:10]), "cases[1].samples", "too few")
    _err(_replace(good, 1, samples=None), "cases[1].samples", "missing")
    _err(_replace(good, 1, samples=[[1, 2, "a"]] * 60), "cases[1].samples")
    _err(_replace(good, 1, pitch_deg=95), "cases[1].pitch_deg")
    _err([], "cases")
    _err(good, "rate_hz", fs=0.0)
    _err([{"roll_deg": 0, "pitch_deg": 0, "rpm": 6, "direction": "cw"}], "cases[0].samples", "missing")


def test_unobservable_case_sets(good):
    level = [c for c in good if c.roll_deg == 0 and c.pitch_deg == 0]
    e = _err(level, "cases", "x and y scale unknown")
    assert "rolled and pitched" in e.message
    no_level = [c for c in good if not (c.roll_deg == 0 and c.pitch_deg == 0)]
    _err(no_level, "cases", "span only 2 of 3 directions")
    one_way = [c for c in good if c.direction == "ccw" and c.rpm == 6]
    _err(one_way, "cases", "confounded", require_pairs=False)


def test_incomplete_pairs(good):
    e = _err(good[:-1], "cases[22]", "no ccw partner")
    assert "pitched 85 deg, 18 rpm" in e.message
    # Without the study's report the rest still determines the model.
    res = rt.rate_table(good[:-1], 200.0, require_pairs=False)
    assert len(res.pairs) == 11


def test_units_mixups(good):
    """deg/s sent as rad/s, and rad/s converted as if deg/s."""
    deg = [c.with_samples(c.samples / D2R) for c in good]
    e = _err(deg, "units", "look like deg/s", units="rad/s")
    assert 'send units "deg/s"' in e.message and "57.3" in e.message
    twice = [c.with_samples(c.samples * D2R) for c in good]
    e = _err(twice, "units", "look like rad/s", units="deg/s")
    assert 'send units "rad/s"' in e.message


def test_not_turning_and_swapped_direction(good):
    still = good[6].samples - good[6].samples.mean(axis=0) + 0.003  # bias only: the table did not turn
    e = _err(_replace(good, 6, samples=still), "cases[6].samples", "not turning")
    assert "start the table" in e.message
    _err(_replace(good, 6, direction="ccw" if good[6].direction == "cw" else "cw"), "cases[6].direction", "other way")
    e = _err(_replace(good, 6, rpm=good[6].rpm * 3), "cases[6].rpm", "check the table speed")



def test_check_words_count_cases_from_one():
    """The procedure's steps say "case 1 of 24": a check about cases[5] must say case 6."""
    import re

    _, cases = _quiet_cases(lat=LAT)
    res = rt.rate_table(cases, 200.0, latitude_deg=LAT)
    named = 0
    for c in res.checks:
        m = re.search(r"\bcase (\d+)\b", c.detail)
        if m and (c.subject or "").startswith("cases["):
            named += 1
            assert int(m.group(1)) == int(c.subject[6:].split("]")[0]) + 1, (c.subject, c.detail)
    assert named >= 24  # table_steady on every case, plus the leak and residual checks
