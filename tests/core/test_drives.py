"""Demo drives (imulab.core.drives): the study's two paths, truth consistency,
IMU errors, installation errors and NMEA output."""

import json

import numpy as np
import pytest

from imulab.core import drives, earth, mounting, nav, transform
from imulab.core.errors import InputError


def _integrate(d):
    tr = d.truth
    return nav.integrate(d.gyro, d.accel, d.fs, lat_deg=tr.lat_deg[0], lon_deg=tr.lon_deg[0], alt_m=tr.alt_m[0],
                         velocity_ned=tr.velocity_ned[0], rph_deg=tr.rph_deg[0])


def test_demo_paths_match_the_study():
    loop = drives.demo_drive("loop", grade=None)
    slope = drives.demo_drive("slope", grade=None)
    assert loop.t[-1] == pytest.approx(220.0) and slope.t[-1] == pytest.approx(140.0)
    assert loop.initial["yaw_deg"] == -112.0 and slope.initial["yaw_deg"] == 72.0
    assert loop.truth.rph_deg[0, 2] == pytest.approx(-112.0) and slope.truth.rph_deg[0, 2] == pytest.approx(72.0)
    # Level loop: no roll or pitch, four right turns of 90 deg.
    assert np.abs(loop.truth.rph_deg[:, :2]).max() < 1e-9
    yaw = np.rad2deg(np.unwrap(np.deg2rad(loop.truth.rph_deg[:, 2])))
    assert yaw[-1] - yaw[0] == pytest.approx(360.0, abs=1e-6)
    # Sloped path: grades and cross-slopes of a few degrees, a full circle of heading.
    assert 2.5 < np.abs(slope.truth.rph_deg[:, 1]).max() <= 3.0 + 1e-9
    assert 1.5 < np.abs(slope.truth.rph_deg[:, 0]).max() <= 2.5 + 1e-9
    yaw = np.rad2deg(np.unwrap(np.deg2rad(slope.truth.rph_deg[:, 2])))
    assert yaw.max() - yaw.min() == pytest.approx(360.0, abs=1e-6)
    assert np.ptp(slope.truth.alt_m) > 5.0
    # Both start and end at rest, with a rest period for the alignment.
    for d in (loop, slope):
        speed = np.linalg.norm(d.truth.velocity_ned, axis=1)
        assert speed[0] == 0.0 and speed[-1] < 1e-9
        assert np.all(speed[d.t < d.static_s] == 0.0) and d.static_s >= 10.0
    with pytest.raises(InputError):
        drives.demo_drive("figure-eight")


def test_truth_and_samples_are_consistent():
    # Error-free samples integrated by the strapdown must reproduce the truth up to the
    # mechanization's own truncation error, which is O(dt^2): halving dt divides it by 4.
    errs = {}
    for fs in (100.0, 200.0):
        d = drives.demo_drive("slope", grade=None, fs=fs)
        tr = _integrate(d)
        e = transform.lla_difference_ned(tr.lat_deg, tr.lon_deg, tr.alt_m, d.truth.lat_deg, d.truth.lon_deg,
                                         d.truth.alt_m)
        ea = transform.wrap_deg(tr.rph_deg - d.truth.rph_deg)
        errs[fs] = (np.abs(e).max(), np.abs(ea).max(), np.abs(tr.velocity_ned - d.truth.velocity_ned).max())
    for i in range(3):
        assert errs[100.0][i] / errs[200.0][i] == pytest.approx(4.0, rel=0.15)
    assert errs[200.0][0] < 0.05 and errs[200.0][1] < 1e-4 and errs[200.0][2] < 1e-3
    # The level loop has no coning at all: sub-millimetre.
    d = drives.demo_drive("loop", grade=None)
    tr = _integrate(d)
    e = transform.lla_difference_ned(tr.lat_deg, tr.lon_deg, tr.alt_m, d.truth.lat_deg, d.truth.lon_deg,
                                     d.truth.alt_m)
    assert np.abs(e).max() < 1e-3


def test_at_rest_the_unit_senses_gravity_and_earth_rate():
    d = drives.demo_drive("loop", grade=None)
    rest = d.t < d.static_s
    lat = d.initial["lat_deg"]
    mat_bn = transform.mat_from_rph(d.truth.rph_deg[0]).T
    assert np.allclose(d.accel[rest], mat_bn @ [0.0, 0.0, -earth.gravity(lat, d.initial["alt_m"])], atol=1e-12)
    assert np.allclose(d.gyro[rest], mat_bn @ earth.earth_rate_n(lat), atol=1e-15)


def test_imu_errors_follow_the_grade():
    d = drives.demo_drive("loop", grade="tactical", seed=4)
    ideal = drives.demo_drive("loop", grade=None)
    rest = d.t < d.static_s
    n = rest.sum()
    gb = np.array(d.imu_truth["gyro"]["bias"])
    # tactical: 1 deg/h bias (sigma), ARW 0.05 deg/sqrt(h); mean over the rest period
    # has noise ARW / sqrt(T) and a Gauss-Markov part of sigma 0.1 deg/h.
    err = (d.gyro[rest] - ideal.gyro[rest]).mean(axis=0) - gb
    sd = np.hypot(0.05 * np.pi / 180 / 60 / np.sqrt(n / d.fs), 0.1 * np.pi / 180 / 3600)
    assert np.all(np.abs(err) < 4.5 * sd)
    assert d.grade == "tactical"
    assert drives.demo_drive("loop", grade="gx3-25", seed=1).imu_truth["gyro"]["g_sensitivity"]
    with pytest.raises(InputError) as e:
        drives.imu_model("consumer")
    assert e.value.field == "grade"


def test_installation_errors_are_invertible():
    mnt, r = (1.0, -2.0, 3.0), np.array([0.8, -0.3, -0.5])
    d = drives.demo_drive("loop", grade=None, mounting_deg=mnt, lever_arm=r)
    g_b, f_b = mounting.remove_mounting(d.gyro, d.accel, mounting.Mounting(*mnt))
    assert np.allclose(g_b, d.rate_b, atol=1e-12)
    f_cg = mounting.remove_lever_arm(g_b, f_b, d.fs, r, smooth_s=0.0)
    # Central differences of the rate: the raised-sine transitions (2 s) have a second
    # derivative that jumps by d (pi^2 / 2) / ramp^2 = 0.19 rad/s^3 (d = 9 deg/s) at their
    # edges, and a central difference across such a jump errs by up to jump * dt / 4:
    # 2.4e-4 rad/s^2, times |r| = 0.91 m. Bound: 1.5x that.
    jump = np.deg2rad(9.0) * np.pi**2 / 2 / 2.0**2
    assert np.abs(f_cg - d.specific_force_b).max() < 1.5 * jump / d.fs / 4 * np.linalg.norm(r)
    # The lever-arm term itself is far larger than that in the turns.
    assert np.abs(f_b - d.specific_force_b).max() > 0.01


def test_nmea_output():
    pynmea2 = pytest.importorskip("pynmea2")
    d = drives.demo_drive("slope", grade="commercial", seed=2, gps_latency_s=0.08)
    assert len(d.nmea) == 2 * 140
    times = np.array([t for t, _ in d.nmea])
    assert np.all(np.diff(times) >= 0) and times[0] >= d.t[0] and times[-1] <= d.t[-1]
    assert np.allclose(times[::2] - 0.08, np.arange(140))  # 1 Hz epochs, received 80 ms later
    lat, lon, alt = [], [], []
    for t, s in d.nmea:
        m = pynmea2.parse(s, check=True)  # every checksum is valid
        if m.sentence_type == "RMC":
            assert m.status == "A"
            lat.append(m.latitude)
            lon.append(m.longitude)
        else:
            assert m.sentence_type == "GGA" and int(m.gps_qual) == 1
            alt.append(float(m.altitude) + float(m.geo_sep))
    k = np.round(np.arange(140) * d.fs).astype(int)
    e = transform.lla_difference_ned(np.array(lat), np.array(lon), np.array(alt), d.truth.lat_deg[k],
                                     d.truth.lon_deg[k], d.truth.alt_m[k])
    # RMS of 140 draws of sigma 2 m (horizontal) / 3 m (vertical): relative sd of the
    # estimate 1 / sqrt(2 n) = 6 %; 4 sigma -> +-24 %.
    assert np.sqrt(np.mean(e[:, 0] ** 2)) == pytest.approx(2.0, rel=0.24)
    assert np.sqrt(np.mean(e[:, 1] ** 2)) == pytest.approx(2.0, rel=0.24)
    assert np.sqrt(np.mean(e[:, 2] ** 2)) == pytest.approx(3.0, rel=0.24)
    assert drives.rmc_sentence(0.0, 0.0, 0.0, 0.0, 0.0).endswith("*" + drives.nmea_checksum(
        drives.rmc_sentence(0.0, 0.0, 0.0, 0.0, 0.0)[1:-3]))


def test_request_and_dict_are_json_ready():
    d = drives.demo_drive("loop", grade="commercial", seed=0)
    body = d.to_request()
    assert set(body) == {"imu", "nmea", "initial", "static_s"}
    assert body["imu"]["rate_hz"] == 200.0 and len(body["imu"]["samples"][0]) == 7
    assert "yaw_deg" not in body["initial"] and "yaw_deg" in d.to_request(with_yaw=True)["initial"]
    json.dumps(body)
    info = d.to_dict()
    json.dumps(info)
    assert info["n_samples"] == len(d.t) and info["grade"] == "commercial"


def test_bad_segments():
    with pytest.raises(InputError):
        drives.simulate_drive([])
    with pytest.raises(InputError, match="transition"):
        drives.simulate_drive([drives.Segment(1.0)])
    with pytest.raises(InputError, match="negative"):
        drives.simulate_drive([drives.Segment(10.0), drives.Segment(10.0, accel=-1.0)])
