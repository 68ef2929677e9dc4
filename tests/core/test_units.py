"""Unit conversion at the edge and the plausibility of declared units."""

from __future__ import annotations

import numpy as np
import pytest

from imulab.core import earth
from imulab.core.errors import InputError
from imulab.core.units import (
    ACCEL_UNITS,
    GYRO_UNITS,
    accel_to_si,
    check_accel_units,
    check_gyro_units,
    gyro_to_si,
)

RNG = np.random.default_rng(7)
SAMPLES = RNG.normal(0.0, 1.0, (20, 3))


def test_accel_factors_exact():
    np.testing.assert_array_equal(accel_to_si(SAMPLES, "m/s^2"), SAMPLES)
    np.testing.assert_array_equal(accel_to_si(SAMPLES, "g"), SAMPLES * earth.G0)
    # counts pass through: the calibration is then in counts per m/s^2
    np.testing.assert_array_equal(accel_to_si(SAMPLES, "counts"), SAMPLES)


def test_gyro_factors_exact():
    np.testing.assert_array_equal(gyro_to_si(SAMPLES, "rad/s"), SAMPLES)
    np.testing.assert_allclose(gyro_to_si([[180.0, 90.0, -360.0]], "deg/s"), [[np.pi, np.pi / 2, -2 * np.pi]],
                               rtol=1e-15)
    np.testing.assert_array_equal(gyro_to_si(SAMPLES, "counts"), SAMPLES)


def test_conversion_returns_a_copy_and_accepts_lists_and_mappings():
    out = accel_to_si(SAMPLES, "m/s^2")
    out[0, 0] = 1e9
    assert SAMPLES[0, 0] != 1e9
    assert accel_to_si([[1, 0, 0]], "g").dtype == float
    d = accel_to_si({"+x": [[1.0, 0.0, 0.0]], "-x": [[-1.0, 0.0, 0.0]]}, "g")
    np.testing.assert_array_equal(d["+x"], [[earth.G0, 0.0, 0.0]])


@pytest.mark.parametrize("fn, valid", [(accel_to_si, ACCEL_UNITS), (gyro_to_si, GYRO_UNITS)])
def test_unknown_units_named_with_the_options(fn, valid):
    with pytest.raises(InputError) as e:
        fn(SAMPLES, "furlongs")
    assert e.value.field == "units"
    for u in valid:
        assert u in e.value.message


def test_non_numeric_samples_rejected():
    with pytest.raises(InputError) as e:
        accel_to_si([["a", "b", "c"]], "g", field="faces.+x")
    assert e.value.field == "faces.+x"


def _static(norm, n=50):
    up = np.tile([0.0, 0.0, -norm], (n, 1))
    return up + RNG.normal(0.0, 1e-3 * norm, up.shape)


def test_accel_units_plausible_pass():
    c = check_accel_units(_static(9.81), "m/s^2", 9.81)
    assert c.passed and c.name == "units" and abs(c.value - 1.0) < 0.01
    c = check_accel_units(_static(1.0), "g", earth.G0)
    assert c.passed
    # norms and face mappings are accepted too
    assert check_accel_units(np.array([9.7, 9.9, 9.8]), "m/s^2").passed
    assert check_accel_units({"+x": _static(1.0), "-x": _static(1.0)}, "g").passed


def test_g_data_declared_as_si_is_caught():
    with pytest.raises(InputError) as e:
        check_accel_units(_static(1.0), "m/s^2", 9.81)
    assert e.value.field == "units"
    assert '"g"' in e.value.message and "1" in e.value.message


def test_si_data_declared_as_g_is_caught():
    with pytest.raises(InputError) as e:
        check_accel_units(_static(9.81), "g", 9.81)
    assert e.value.field == "units"
    assert '"m/s^2"' in e.value.message


def test_counts_declared_as_si_is_caught():
    with pytest.raises(InputError) as e:
        check_accel_units(_static(2048.0), "m/s^2", 9.81)
    assert '"counts"' in e.value.message


def test_counts_are_not_judged():
    c = check_accel_units(_static(2048.0), "counts")
    assert c.passed and c.severity == "warning"


def test_gyro_units():
    ref = 0.6283185  # 6 rpm, rad/s
    assert check_gyro_units(ref * 1.001, ref, "rad/s").passed
    assert check_gyro_units(np.degrees(ref), ref, "deg/s").passed
    with pytest.raises(InputError) as e:  # deg/s sent as rad/s
        check_gyro_units(np.degrees(ref), ref, "rad/s")
    assert e.value.field == "units" and '"deg/s"' in e.value.message
    with pytest.raises(InputError) as e:  # rad/s sent as deg/s
        check_gyro_units(ref, ref, "deg/s")
    assert '"rad/s"' in e.value.message
    # too slow a reference to judge: a passed warning, not an error
    c = check_gyro_units(5.0, 0.001, "rad/s")
    assert c.passed and c.severity == "warning"
    with pytest.raises(InputError):
        check_gyro_units(1.0, 1.0, "rpm")
