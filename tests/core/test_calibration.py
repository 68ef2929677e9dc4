"""Six-face calibration and ellipsoid fit against simulated truth (imulab.core.sim)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import rq
from scipy.ndimage import uniform_filter1d
from scipy.spatial.transform import Rotation

from imulab.core import calibration as cal
from imulab.core import earth, sim
from imulab.core.checks import Check
from imulab.core.errors import InputError

FS = 100.0
SECONDS = 2.0  # short captures keep the Monte Carlo fast; >= StillnessLimits.min_seconds


def _unit(seed=1, noise=True):
    return sim.ImuModel.gx3_25(seed=seed, noise=noise)


def _faces(model, seed=0, fs=FS, seconds=SECONDS, **kw):
    return sim.six_face_captures(model, fs, seconds, np.random.default_rng(seed), **kw)


def _white_only(model):
    """The GX3-25 model with its white noise but no bias instability."""
    return sim.ImuModel(accel=replace(model.accel, bias_instability=0.0), gyro=model.gyro)


# --------------------------------------------------------------------------
# Exact recovery
# --------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["closed-form", "least-squares"])
def test_noise_free_recovery_exact(method):
    m = _unit(3, noise=False)
    r = cal.six_face(_faces(m), FS, method=method)
    a = m.accel
    # Noise-free data satisfy the model exactly; only rounding remains.
    np.testing.assert_allclose(r.bias, a.bias, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.matrix, a.matrix, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.scale, a.scale, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.misalignment, a.misalignment, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.matrix, np.diag(r.scale) @ r.misalignment, rtol=0, atol=1e-15)
    assert r.method == method
    assert r.residual_rms < 1e-12 and r.placement_deg < 1e-4


def test_noise_free_counts_give_counts_per_si():
    m = _unit(4, noise=False)
    lsb = 9.80665 / 4096.0  # a 12-bit, +-8 g style scale: counts = (m/s^2) / lsb
    # +2048 counts: a zero offset of half a g (an unsigned ADC), still identified
    faces = {k: v / lsb + 2048.0 for k, v in _faces(m).items()}
    r = cal.six_face(faces, FS, units="counts")
    # exact to rounding, relative to the size of the numbers (~420 counts per m/s^2)
    np.testing.assert_allclose(r.matrix, m.accel.matrix / lsb, rtol=0, atol=1e-12 / lsb)
    np.testing.assert_allclose(r.bias, m.accel.bias / lsb + 2048.0, rtol=0, atol=1e-12 / lsb)
    assert any(c.name == "units" and c.severity == "warning" for c in r.checks)


def test_g_input_converted_once():
    m = _unit(5, noise=False)
    faces_g = {k: v / earth.G0 for k, v in _faces(m).items()}
    r = cal.six_face(faces_g, FS, units="g")
    np.testing.assert_allclose(r.matrix, m.accel.matrix, rtol=0, atol=1e-12)
    c = next(c for c in r.checks if c.name == "units")
    assert c.passed and c.severity == "error"


def test_correct_inverts_the_model_and_to_dict_is_json():
    m = _unit(6, noise=False)
    r = cal.six_face(_faces(m), FS)
    g_u = earth.G0 * np.array([earth.FACE_UP[f] for f in cal.FACES])
    measured = m.accel.deterministic(g_u)
    np.testing.assert_allclose(r.correct(measured), g_u, rtol=0, atol=1e-11)
    np.testing.assert_allclose(r.correct(measured[0]), g_u[0], rtol=0, atol=1e-11)
    d = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert np.shape(d["matrix"]) == (3, 3) and np.shape(d["uncertainty"]["misalignment"]) == (3, 3)
    assert set(d["uncertainty"]) == {"bias", "matrix", "scale", "misalignment"}
    assert set(d["faces"]) == set(cal.FACES)
    f = d["faces"]["+x"]
    assert f["identified"] == "+x" and f["n"] == int(FS * SECONDS)
    np.testing.assert_allclose(f["ideal"], [earth.G0, 0, 0])
    np.testing.assert_allclose(f["expected"], f["mean"], atol=1e-12)


# --------------------------------------------------------------------------
# Closed form and least squares
# --------------------------------------------------------------------------


def test_least_squares_equals_closed_form_with_equal_counts():
    faces = _faces(_unit(7), tilt_error_deg=0.05)
    a = cal.six_face(faces, FS, method="closed-form")
    b = cal.six_face(faces, FS, method="least-squares")
    # X'X = diag(6, 2g^2, 2g^2, 2g^2): the same linear map of the face means.
    np.testing.assert_allclose(b.bias, a.bias, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.matrix, a.matrix, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.uncertainty.matrix, a.uncertainty.matrix, rtol=1e-9)


def test_least_squares_is_ols_over_all_samples():
    rng = np.random.default_rng(8)
    m = _unit(8)
    faces = {}
    for i, f in enumerate(cal.FACES):  # unequal lengths: 2..4.5 s
        a, _ = sim.static_capture(m, sim.face_attitude(f), FS, 2.0 + 0.5 * i, rng)
        faces[f] = a
    r = cal.six_face(faces, FS, method="least-squares")
    rows = np.vstack([np.tile(np.r_[1.0, earth.G0 * earth.FACE_UP[f]], (len(faces[f]), 1)) for f in cal.FACES])
    y = np.vstack([faces[f] for f in cal.FACES])
    theta, *_ = np.linalg.lstsq(rows, y, rcond=None)
    np.testing.assert_allclose(r.bias, theta[0], rtol=0, atol=1e-10)
    np.testing.assert_allclose(r.matrix, theta[1:].T, rtol=0, atol=1e-12)
    cf = cal.six_face(faces, FS, method="closed-form")
    assert np.abs(cf.bias - r.bias).max() > 1e-7  # unequal counts: really a different weighting


# --------------------------------------------------------------------------
# Monte Carlo: is the stated sigma honest?
# --------------------------------------------------------------------------

RUNS = 200


#: Monte Carlo cases: (white noise only?, placement error sigma in deg).
CASES = {
    # the full GX3-25 noise (white + bias instability) and a lab cube's placement error
    "gx3-25": (False, 0.05),
    # white noise only, perfect placement
    "white": (True, 0.0),
}


def _normalised_errors(case, runs=RUNS, filt=None, tilt_deg=None):
    white_only, tilt = CASES[case]
    tilt = tilt if tilt_deg is None else tilt_deg
    z = {"bias": [], "matrix": [], "scale": [], "misalignment": [], "naive_bias": []}
    off = ~np.eye(3, dtype=bool)
    for r in range(runs):
        m = _unit(1000 + r)
        m = _white_only(m) if white_only else m
        bi = m.accel.bias_instability  # what the data sheet would tell the caller
        faces = _faces(m, seed=r, tilt_error_deg=tilt)
        if filt:
            faces = {k: uniform_filter1d(v, filt, axis=0, mode="nearest") for k, v in faces.items()}
        res = cal.six_face(faces, FS, bias_instability=bi)
        a, u = m.accel, res.uncertainty
        z["bias"].append((res.bias - a.bias) / u.bias)
        z["matrix"].append(((res.matrix - a.matrix) / u.matrix).ravel())
        z["scale"].append((res.scale - a.scale) / u.scale)
        z["misalignment"].append((res.misalignment - a.misalignment)[off] / u.misalignment[off])
        # std / sqrt(n) per face, propagated to the mean of six faces
        naive = np.sqrt(sum(v.std(axis=0, ddof=1) ** 2 / len(v) for v in faces.values()) / 36.0)
        z["naive_bias"].append((res.bias - a.bias) / naive)
    return {k: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for k, v in z.items()}


# Tolerance: an RMS of N = 200 independent unit-variance normalised errors has a
# sampling error of 1/sqrt(2N) = 5 %; the Student-t tails of a sigma resting on
# ~5 degrees of freedom roughly double that, and the estimator is knowingly
# conservative by up to ~15 % (the placement variance is clipped at zero, and
# the bias error shares face errors with the residual it is judged by). 0.7..1.3
# leaves room for both while still failing a sigma that is naive about
# correlated noise (std/sqrt(n): RMS 1.2 with the bias instability, ~4 with an
# onboard moving average, 13 with placement error) or double-counts.
RMS_RANGE = (0.7, 1.3)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["gx3-25", "white"])
def test_monte_carlo_sigma_is_honest(case):
    rms = _normalised_errors(case)
    print(case, {k: round(v, 3) for k, v in rms.items()})
    for group in ("bias", "matrix", "scale", "misalignment"):
        assert RMS_RANGE[0] <= rms[group] <= RMS_RANGE[1], (case, group, rms)


@pytest.mark.slow
def test_monte_carlo_correlated_noise():
    # The GX3-25 averages onboard: a 10-sample moving average makes the within-
    # face scatter correlated over ~10 samples (tau = 10). std/sqrt(n) then
    # understates the bias sigma ~sqrt(10) = 3x; the effective count n/tau does not.
    rms = _normalised_errors("gx3-25", runs=100, filt=10, tilt_deg=0.0)
    print({k: round(v, 3) for k, v in rms.items()})
    for group in ("bias", "matrix", "scale", "misalignment"):
        assert RMS_RANGE[0] <= rms[group] <= RMS_RANGE[1], (group, rms)
    assert rms["naive_bias"] > 2.0


def test_correlation_time_measured():
    m = _white_only(_unit(9))
    faces = _faces(m, fs=200.0, seconds=10.0)
    r = cal.six_face(faces, 200.0, bias_instability=0.0)
    np.testing.assert_allclose(r.correlation_samples, 1.0, atol=0.2)  # white: tau = 1
    smooth = {k: uniform_filter1d(v, 15, axis=0, mode="nearest") for k, v in faces.items()}
    r = cal.six_face(smooth, 200.0, bias_instability=0.0)
    # A 15-sample moving average of white noise has tau = 15; the estimate's
    # relative error over 6 x 2000 samples is ~sqrt(2 (2M + 1) / N) ~ 15 %.
    assert np.all(np.abs(r.correlation_samples - 15.0) < 0.35 * 15.0), r.correlation_samples


def test_placement_error_is_seen_and_warned():
    m = _unit(10)
    r = cal.six_face(_faces(m, tilt_error_deg=0.3), FS)
    assert 0.1 < r.placement_deg < 0.6  # one run, 6 faces: the estimate is within a factor 2 or so
    hand = cal.six_face(_faces(m, seed=1, tilt_error_deg=3.0), FS)
    c = next(c for c in hand.checks if c.name == "placement")
    assert not c.passed and c.severity == "warning" and "deg" in c.detail


# --------------------------------------------------------------------------
# Gravity
# --------------------------------------------------------------------------


def test_local_gravity_model():
    g, source = earth.resolve_gravity(lat_deg=60.0, alt_m=300.0)
    assert source == "model" and abs(g - earth.gravity_vendor(60.0, 300.0)) == 0
    m = _unit(11, noise=False)
    faces = sim.six_face_captures(m, FS, SECONDS, np.random.default_rng(0), gravity=g)
    r = cal.six_face(faces, FS, gravity=g, gravity_source=source)
    np.testing.assert_allclose(r.matrix, m.accel.matrix, rtol=0, atol=1e-12)
    assert r.gravity == g and r.gravity_source == "model"
    assert r.to_dict()["gravity_source"] == "model"
    # The standard value instead of the local one scales the matrix by g_local / G0.
    r0 = cal.six_face(faces, FS, gravity=earth.G0)
    np.testing.assert_allclose(r0.scale, m.accel.scale * g / earth.G0, rtol=1e-12)


def test_standard_gravity_default():
    g, source = earth.resolve_gravity()
    assert (g, source) == (earth.G0, "standard")
    r = cal.six_face(_faces(_unit(12)), FS)
    assert r.gravity == earth.G0 and r.gravity_source is None


# --------------------------------------------------------------------------
# Face identification
# --------------------------------------------------------------------------


@pytest.mark.parametrize("face", cal.FACES)
def test_identify_face(face):
    label, tilt = cal.identify_face(earth.G0 * earth.FACE_UP[face])
    assert label == face and tilt == 0.0
    mat = sim.face_attitude(face)
    tilted = sim.mat_ns_from_rph(np.deg2rad(7.0), 0.0, 0.0) @ mat if face[1] != "x" else \
        sim.mat_ns_from_rph(0.0, np.deg2rad(7.0), 0.0) @ mat
    f = tilted.T @ np.array([0.0, 0.0, -earth.G0])
    label, tilt = cal.identify_face(f)
    assert label == face and abs(tilt - 7.0) < 1e-9


def test_identified_labels_in_result():
    r = cal.six_face(_faces(_unit(13)), FS)
    for f, s in r.faces.items():
        assert s.identified == f and 0 <= s.tilt_deg < 10
    checks = [c for c in r.checks if c.name == "face_label"]
    assert [c.subject for c in checks] == list(cal.FACES) and all(c.passed for c in checks)


def test_swapped_faces_rejected():
    faces = _faces(_unit(14))
    faces["+x"], faces["-x"] = faces["-x"], faces["+x"]
    with pytest.raises(InputError) as e:
        cal.six_face(faces, FS)
    assert e.value.field == "faces.+x"
    assert "the data show -x up" in e.value.message and "turn the unit so +x points up" in e.value.message


def test_wrong_face_rejected():
    faces = _faces(_unit(15))
    faces["+z"] = faces["+y"]
    with pytest.raises(InputError) as e:
        cal.six_face(faces, FS)
    assert e.value.field == "faces.+z" and "+y up" in e.value.message and "relabel" in e.value.message


# --------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------


def _err(faces, fs=FS, **kw) -> InputError:
    with pytest.raises(InputError) as e:
        cal.six_face(faces, fs, **kw)
    return e.value


def test_missing_and_unknown_labels():
    faces = _faces(_unit(16))
    del faces["-y"]
    e = _err(faces)
    assert e.field == "faces" and "missing -y" in e.message
    faces = _faces(_unit(16))
    faces["x+"] = faces.pop("+x")
    e = _err(faces)
    assert e.field == "faces" and "missing +x" in e.message and "unknown 'x+'" in e.message
    assert _err([[0, 0, 9.8]]).field == "faces"


def test_too_few_samples():
    faces = _faces(_unit(17))
    faces["+y"] = faces["+y"][:60]  # 0.6 s at 100 Hz
    e = _err(faces)
    assert e.field == "faces.+y"
    assert "60 samples" in e.message and "at least 1 s" in e.message and "100 samples" in e.message
    # at a low rate the sample floor binds: 40 samples at 20 Hz is 2 s but < 50
    faces20 = {k: v[:40] for k, v in _faces(_unit(17)).items()}
    e = _err(faces20, fs=20.0)
    assert "at least 50 samples" in e.message


def test_wrong_shape_and_non_numbers():
    faces = _faces(_unit(18))
    faces["-z"] = faces["-z"][:, :2]
    e = _err(faces)
    assert e.field == "faces.-z" and "(n, 3)" in e.message and "(200, 2)" in e.message
    faces["-z"] = [["a", "b", "c"]] * 200
    assert _err(faces).field == "faces.-z"
    faces["-z"] = np.zeros(600)
    assert _err(faces).field == "faces.-z"


def test_nan_rejected():
    faces = _faces(_unit(19))
    faces["+x"] = faces["+x"].copy()
    faces["+x"][17, 2] = np.nan
    faces["+x"][18, 0] = np.inf
    e = _err(faces)
    assert e.field == "faces.+x" and "2 rows" in e.message and "row 17" in e.message


def test_rate_gravity_method_validated():
    faces = _faces(_unit(20))
    for fs in (0.0, -100.0, float("nan"), "fast"):
        assert _err(faces, fs=fs).field == "rate_hz"
    assert _err(faces, gravity=1.0).field == "gravity"
    assert _err(faces, method="magic").field == "method"


def test_moving_unit_tremor_rejected():
    faces = _faces(_unit(21))
    t = np.arange(len(faces["+y"])) / FS
    # A hand's 10 Hz physiological tremor, 0.3 m/s^2 amplitude (30 mg).
    faces["+y"] = faces["+y"] + 0.3 * np.sin(2 * np.pi * 10.0 * t)[:, None] * np.array([1.0, 0.2, 0.5])
    e = _err(faces)
    assert e.field == "faces.+y" and "moved" in e.message and "hold it still and retake" in e.message
    assert "std" in e.message and "> 0.05" in e.message


def test_moving_unit_drift_rejected():
    m = _unit(22)
    faces = _faces(m)
    n = len(faces["-x"])
    # The unit settles: it tilts by 0.4 deg about z during the capture.
    ang = np.deg2rad(np.linspace(0.0, 0.4, n))
    faces["-x"] = faces["-x"] + earth.G0 * np.column_stack([np.zeros(n), np.sin(ang), np.zeros(n)])
    e = _err(faces)
    assert e.field == "faces.-x" and "mean changed by" in e.message and "hold it still and retake" in e.message


def test_still_faces_report_stillness_checks():
    r = cal.six_face(_faces(_unit(23)), FS)
    for name in ("stillness_noise", "stillness_drift"):
        cs = [c for c in r.checks if c.name == name]
        assert [c.subject for c in cs] == list(cal.FACES)
        for c in cs:
            assert isinstance(c, Check) and c.passed and c.value <= c.limit and c.limit > 0


def test_units_implausible():
    m = _unit(24)
    faces_g = {k: v / earth.G0 for k, v in _faces(m).items()}
    e = _err(faces_g, units="m/s^2")
    assert e.field == "units" and '"g"' in e.message
    e = _err(_faces(m), units="g")
    assert e.field == "units" and '"m/s^2"' in e.message
    assert _err(_faces(m), units="mg").field == "units"


# --------------------------------------------------------------------------
# Ellipsoid
# --------------------------------------------------------------------------


def _upper_triangular_truth(matrix):
    """``matrix = T Q``: T upper triangular with a positive diagonal, Q a rotation."""
    t, q = rq(matrix)
    d = np.diag(np.sign(np.diag(t)))
    return t @ d, d @ q


def _random_positions(m, rng, k=24, seconds=1.0):
    out = []
    for _ in range(k):
        mat_ns = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
        a, _ = sim.static_capture(m, mat_ns, FS, seconds, rng)
        out.append(a)
    return out


def test_ellipsoid_noise_free_exact():
    m = _unit(30, noise=False)
    t_true, q = _upper_triangular_truth(m.accel.matrix)
    pos = _random_positions(m, np.random.default_rng(0), k=12)
    e = cal.ellipsoid_fit(pos, gravity=earth.G0)
    np.testing.assert_allclose(e.bias, m.accel.bias, rtol=0, atol=1e-9)
    np.testing.assert_allclose(e.matrix, t_true, rtol=0, atol=1e-10)
    assert np.allclose(np.tril(e.matrix, -1), 0.0) and e.dof == 3
    # T's frame: the corrected vectors are the true ones rotated by Q, |.| = g.
    np.testing.assert_allclose(np.linalg.norm(e.correct(np.array([p.mean(axis=0) for p in pos])), axis=1),
                               earth.G0, rtol=1e-10)
    json.dumps(e.to_dict(), allow_nan=False)


@pytest.mark.slow
def test_ellipsoid_recovers_truth_within_sigma():
    # 100 units x 24 random orientations of 1 s each. Normalised errors of the 9
    # parameters: RMS within the same band as the six-face Monte Carlo (here
    # sigma has 15 degrees of freedom, so the tails are close to Gaussian).
    z = []
    for r in range(100):
        m = _unit(2000 + r)
        t_true, _ = _upper_triangular_truth(m.accel.matrix)
        e = cal.ellipsoid_fit(_random_positions(m, np.random.default_rng(r)), gravity=earth.G0)
        iu = np.triu_indices(3)
        z.append(np.r_[(e.bias - m.accel.bias) / e.uncertainty.bias,
                       (e.matrix - t_true)[iu] / e.uncertainty.matrix[iu]])
    rms = float(np.sqrt(np.mean(np.square(z))))
    print("ellipsoid RMS", rms)
    assert RMS_RANGE[0] <= rms <= RMS_RANGE[1]
    assert np.max(np.abs(z)) < 6.0


def test_six_face_with_extra_positions():
    m = _unit(31)
    rng = np.random.default_rng(3)
    faces = _faces(m)
    extra = _random_positions(m, rng, k=6, seconds=SECONDS)
    r = cal.six_face(faces, FS, extra=extra)
    assert r.ellipsoid is not None and r.ellipsoid.positions == 12
    t_true, _ = _upper_triangular_truth(m.accel.matrix)
    err = np.abs(r.ellipsoid.matrix - t_true)[np.triu_indices(3)]
    assert np.all(err < 6 * r.ellipsoid.uncertainty.matrix[np.triu_indices(3)])
    assert r.to_dict()["ellipsoid"]["method"] == "ellipsoid"
    # means are accepted as extra positions too
    r2 = cal.six_face(faces, FS, extra=[p.mean(axis=0) for p in extra])
    np.testing.assert_allclose(r2.ellipsoid.matrix, r.ellipsoid.matrix, rtol=0, atol=1e-12)


def test_ellipsoid_bad_input():
    m = _unit(32)
    pos = _random_positions(m, np.random.default_rng(4), k=8)
    with pytest.raises(InputError) as e:
        cal.ellipsoid_fit(pos)
    assert e.value.field == "positions" and "at least 9" in e.value.message
    same = [pos[0]] * 12
    with pytest.raises(InputError) as e:
        cal.ellipsoid_fit(same)
    assert e.value.field == "positions" and "spread" in e.value.message
    bad = pos + [np.full((100, 3), np.nan)]
    with pytest.raises(InputError) as e:
        cal.ellipsoid_fit(bad)
    assert e.value.field == "positions.8"
    faces = _faces(m)
    with pytest.raises(InputError) as e:
        cal.six_face(faces, FS, extra=[[1.0, 2.0]])
    assert e.value.field == "extra.0"
