"""imulab.core.grades: the study's grade table and free-inertial error table."""

from __future__ import annotations

import json

import numpy as np
import pytest

from imulab.core import earth
from imulab.core.errors import InputError
from imulab.core.grades import (
    BELOW,
    DRIFT_TIMES_S,
    GRADES,
    PUBLISHED_POSITION_ERROR_M,
    classify,
    position_error,
    position_error_terms,
)

D2R = np.pi / 180.0


def grade_error(name, **kw):
    g = GRADES[name]
    return position_error(DRIFT_TIMES_S, accel_bias=g.accel_bias, gyro_bias=g.gyro_bias, vrw=g.vrw, arw=g.arw, **kw)


def test_grade_table_in_si():
    t = GRADES["tactical"]
    assert t.accel_bias == pytest.approx(0.1e-3 * earth.G0)
    assert t.vrw == pytest.approx(0.03 / 60.0)
    assert t.gyro_bias == pytest.approx(1.0 * D2R / 3600.0)
    assert t.arw == pytest.approx(0.05 * D2R / 60.0)
    assert list(GRADES) == ["navigation", "tactical", "industrial", "commercial"]


@pytest.mark.parametrize("name", ["tactical", "industrial", "commercial"])
def test_reproduces_published_table_within_2x(name):
    ours = grade_error(name)
    ratio = ours / np.array(PUBLISHED_POSITION_ERROR_M[name])
    print(name, " ".join(f"{t:g}s:{r:.2f}" for t, r in zip(DRIFT_TIMES_S, ratio)))
    assert np.all((ratio >= 0.5) & (ratio <= 2.0)), ratio


def test_navigation_row_is_inconsistent_as_documented():
    pub = np.array(PUBLISHED_POSITION_ERROR_M["navigation"])
    # 10 s -> 60 s grows 500x in the table; no term grows faster than t^3 (216x).
    assert pub[2] / pub[1] > 6.0**3
    ratio = grade_error("navigation") / pub
    assert ratio[0] < 1.0  # "<1 mm"
    assert ratio[1] == pytest.approx(10.0, rel=0.01)  # 1.0 cm vs the printed 1 mm
    assert np.all((ratio[2:] > 0.8) & (ratio[2:] < 1.0))


def test_terms_match_their_closed_forms():
    # Each term alone, against the integrals in the docstring.
    t = np.array([2.0])
    g = earth.G0
    one = dict(accel_bias=0.0, gyro_bias=0.0, vrw=0.0, arw=0.0)
    assert position_error(t, **{**one, "accel_bias": 1.0}) == pytest.approx(2.0)  # t^2 / 2
    assert position_error(t, **{**one, "gyro_bias": 1.0}) == pytest.approx(g * 8 / 6)  # g t^3 / 6
    assert position_error(t, **{**one, "vrw": 1.0}) == pytest.approx(2**1.5 / np.sqrt(3))
    assert position_error(t, **{**one, "arw": 1.0}) == pytest.approx(g * 2**2.5 / np.sqrt(20))


def test_vrw_term_is_the_sd_of_twice_integrated_white_noise():
    # Monte Carlo of dp = int int a, a white with density N_a: sd must be
    # N_a t^1.5 / sqrt(3); 2000 runs give the sd to 1/sqrt(2*2000) = 1.6 %, so 6 %.
    rng = np.random.default_rng(0)
    fs, T, na = 100.0, 5.0, 0.02
    a = rng.standard_normal((2000, int(T * fs))) * na * np.sqrt(fs)
    v = np.cumsum(a, axis=1) / fs
    p = np.sum(v, axis=1) / fs
    assert np.std(p) == pytest.approx(position_error(T, accel_bias=0, gyro_bias=0, vrw=na, arw=0)[0], rel=0.06)


def test_schuler_model_agrees_early_and_bounds_late():
    g = GRADES["industrial"]
    kw = dict(accel_bias=g.accel_bias, gyro_bias=g.gyro_bias, vrw=g.vrw, arw=g.arw)
    free = position_error([1.0, 10.0, 60.0, 3600.0], **kw)
    sch = position_error([1.0, 10.0, 60.0, 3600.0], model="schuler", **kw)
    # w t = 0.074 at 60 s: the Schuler terms differ from the free ones by
    # (w t)^2 / 12 (accel) and (w t)^2 / 20 (gyro), at most 4.6e-4 here.
    np.testing.assert_allclose(sch[:3], free[:3], rtol=2e-3)
    assert sch[3] < 0.5 * free[3]
    # The accelerometer term is bounded by 2 b / w^2 at every time.
    terms = position_error_terms(np.linspace(0, 20000, 500), model="schuler", **kw)
    w2 = earth.G0 / 6_371_000.0
    assert np.max(terms.accel_bias) <= 2 * g.accel_bias / w2 * (1 + 1e-12)


def test_classify_each_grade_and_the_limiting_criterion():
    for name, g in GRADES.items():
        c = classify(g.accel_bias, g.vrw, g.gyro_bias, g.arw)
        assert c.grade == name
    gx3 = classify(0.04e-3 * earth.G0, 80e-6 * earth.G0, 18 * D2R / 3600, 0.03 * D2R)
    assert gx3.grade == "commercial" and set(gx3.limiting) == {"gyro_bias", "arw"}
    by = {c.criterion: c for c in gx3.criteria}
    assert by["accel_bias"].grade == "tactical" and by["vrw"].grade == "industrial"
    assert "industrial needs <= 10 deg/h" in by["gyro_bias"].detail
    worse = classify(20e-3 * earth.G0, None, None, None)
    assert worse.grade == BELOW and "exceeds the commercial limit" in worse.criteria[0].detail
    assert classify(None, None, None, None).grade is None
    json.dumps(gx3.to_dict())


@pytest.mark.parametrize("kw, field", [
    (dict(accel_bias=-1.0), "accel_bias"),
    (dict(gyro_bias=float("nan")), "gyro_bias"),
    (dict(vrw="fast"), "vrw"),
    (dict(model="round-earth"), "model"),
])
def test_bad_input(kw, field):
    base = dict(accel_bias=0.0, gyro_bias=0.0, vrw=0.0, arw=0.0)
    with pytest.raises(InputError) as e:
        position_error([1.0], **{**base, **kw})
    assert e.value.field == field
    with pytest.raises(InputError) as e:
        position_error([-1.0], **base)
    assert e.value.field == "t"
