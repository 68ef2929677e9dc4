"""Strapdown integration (imulab.core.nav) against truth trajectories.

Truth comes from closed forms (a unit at rest, a level turntable) and from
python-ins' simulator (pyins.sim, a moving vehicle). Tolerances are derived
from the integration's truncation error, or taken relative to python-ins'
own integrator on the same samples (the peer the issue asks us to match).
"""

import json

import numpy as np
import pytest

from imulab.core import earth, nav, transform
from imulab.core.errors import InputError


def _static_samples(lat_deg, alt_m, rph_deg, n):
    mat_bn = transform.mat_from_rph(rph_deg).T
    f = mat_bn @ np.array([0.0, 0.0, -earth.gravity(lat_deg, alt_m)])
    w = mat_bn @ earth.earth_rate_n(lat_deg)
    return np.tile(w, (n, 1)), np.tile(f, (n, 1))


# ---------------------------------------------------------------------------
# Earth model additions
# ---------------------------------------------------------------------------

def test_gravity_somigliana_and_free_air():
    # Somigliana reproduces its defining constants at the equator and the poles.
    assert earth.gravity(0.0) == pytest.approx(earth.GE, abs=1e-12)
    assert earth.gravity(90.0) == pytest.approx(earth.GP, abs=1e-10)
    # Free-air gradient near the surface: 2 g / a (1 + f + m - 2 f sin^2 L) ~ 3.08e-6 s^-2
    # (the vendor model's 3.086e-6 is the usual rounded value).
    grad = (earth.gravity(45.0, 0.0) - earth.gravity(45.0, 100.0)) / 100.0
    assert grad == pytest.approx(3.086e-6, rel=2e-3)


def test_radii_and_rates():
    r_n, r_e = earth.principal_radii(0.0)
    assert r_e == pytest.approx(earth.A)
    assert r_n == pytest.approx(earth.A * (1 - earth.E2))
    r_n, r_e = earth.principal_radii(90.0)
    assert r_n == pytest.approx(r_e)  # both equal a^2 / b at the pole
    w = earth.earth_rate_n(30.0)
    assert np.allclose(w, earth.RATE * np.array([np.cos(np.pi / 6), 0, -0.5]))
    rho = earth.transport_rate_n(0.0, 0.0, [0.0, 10.0, 0.0])
    assert np.allclose(rho, [10.0 / earth.A, 0.0, 0.0])


# ---------------------------------------------------------------------------
# Closed-form truth
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("rph_deg", [(0.0, 0.0, 0.0), (-5.0, 10.0, 110.0), (30.0, -40.0, -150.0)])
def test_stationary(rph_deg):
    lat, lon, alt = 55.0, 37.0, 150.0
    fs = 100.0
    n = 120_000  # 20 min
    w, f = _static_samples(lat, alt, rph_deg, n)
    tr = nav.integrate(w, f, fs, lat_deg=lat, lon_deg=lon, alt_m=alt, velocity_ned=[0, 0, 0], rph_deg=rph_deg)
    assert len(tr) == n and tr.t[-1] == pytest.approx((n - 1) / fs)
    # At rest the mechanization cancels exactly; only round-off is left. Measured, it
    # acts like a bias of ~1e-12 m/s^2 (1e-13 g); the vertical channel turns a bias b
    # into b (cosh(w_s T) - 1) / w_s^2 = 1e6 s^2 x b after 20 min (w_s^2 = 2 g / a),
    # i.e. ~1e-6 m. Bounds are 1000x that.
    d = transform.lla_difference_ned(tr.lat_deg, tr.lon_deg, tr.alt_m, lat, lon, alt)
    assert np.abs(d).max() < 1e-3
    assert np.abs(tr.velocity_ned).max() < 1e-6
    assert np.abs(transform.wrap_deg(tr.rph_deg - np.array(rph_deg))).max() < 1e-8


def test_level_turntable_yaw():
    # Level unit turning about the vertical at 10 deg/s, at rest on the Earth: yaw is
    # psi0 + r t exactly. The linear rate model misses -dt^3/12 w'' per step; here
    # w'' = -r^2 w_h (the horizontal Earth rate turning in the body), an error vector
    # fixed in NED, so it adds up: T dt^2 omega_ie cos(L) r^2 / 12 = 8.1e-9 rad
    # (4.6e-7 deg) of tilt after 600 s. Bound: 1.5x that.
    lat, fs, n = 45.0, 100.0, 60_000
    r = np.deg2rad(10.0)
    t = np.arange(n) / fs
    yaw = np.deg2rad(20.0) + r * t
    c, s = np.cos(yaw), np.sin(yaw)
    w_n = earth.earth_rate_n(lat)
    # body rate = Rz(yaw)^T w_ie^n + (0, 0, r)
    w = np.stack([c * w_n[0] + s * w_n[1], -s * w_n[0] + c * w_n[1], np.full(n, w_n[2] + r)], axis=1)
    f = np.tile([0.0, 0.0, -earth.gravity(lat, 0.0)], (n, 1))
    tr = nav.integrate(w, f, fs, lat_deg=lat, lon_deg=0.0, alt_m=0.0, velocity_ned=[0, 0, 0], rph_deg=[0, 0, 20])
    err = transform.wrap_deg(tr.rph_deg[:, 2] - np.rad2deg(yaw))
    tilt = np.rad2deg(t[-1] * (1 / fs) ** 2 * earth.RATE * np.cos(np.deg2rad(lat)) * r**2 / 12)
    assert np.abs(tr.rph_deg[:, :2]).max() < 1.5 * tilt
    assert np.abs(err).max() < 1e-7
    # That tilt, growing linearly, gives a velocity error g tilt(T) T / 2 (2.4e-5 m/s;
    # T is well inside the 84-min Schuler period).
    assert np.abs(tr.velocity_ned).max() < 1.5 * 9.81 * np.deg2rad(tilt) * t[-1] / 2


def test_constant_velocity_east_along_parallel():
    # Level, heading east at 20 m/s along the parallel: the unit must sense the
    # Coriolis and centripetal terms; we build them from the mechanization's own
    # equations and check that latitude stays and longitude advances v t / (R_E cos L).
    lat, alt, v, fs, n = 40.0, 0.0, 20.0, 50.0, 30_000  # 10 min
    r_n, r_e = earth.principal_radii(lat)
    w_in = earth.earth_rate_n(lat) + earth.transport_rate_n(lat, alt, [0.0, v, 0.0])
    vel = np.array([0.0, v, 0.0])
    # dv/dt = 0 = f_n + g_n - (2 w_ie + w_en) x v
    cor = np.cross(2 * earth.earth_rate_n(lat) + earth.transport_rate_n(lat, alt, vel), vel)
    f_n = cor - np.array([0.0, 0.0, earth.gravity(lat, alt)])
    # Body frame = NED rotated to heading east (yaw 90): the NED frame turns at w_in,
    # so the body (fixed to it) turns at w_in too.
    mat_bn = transform.mat_from_rph([0.0, 0.0, 90.0]).T
    w = np.tile(mat_bn @ w_in, (n, 1))
    f = np.tile(mat_bn @ f_n, (n, 1))
    tr = nav.integrate(w, f, fs, lat_deg=lat, lon_deg=10.0, alt_m=alt, velocity_ned=vel, rph_deg=[0, 0, 90])
    t = tr.t
    lon_true = 10.0 + np.rad2deg(v * t / ((r_e + alt) * np.cos(np.deg2rad(lat))))
    d = transform.lla_difference_ned(tr.lat_deg, tr.lon_deg, tr.alt_m, lat, lon_true, alt)
    # Constant body inputs make the steady state exact up to the O(dt^2) mid-point
    # radii update (12 km travelled, curvature term ~ (v dt)^2 / R: micrometres per step).
    assert np.abs(d[:, :2]).max() < 0.01
    assert np.abs(tr.velocity_ned - vel).max() < 1e-4
    assert np.abs(transform.wrap_deg(tr.rph_deg[:, 2] - 90.0)).max() < 1e-6


# ---------------------------------------------------------------------------
# Moving truth from python-ins' simulator, compared with python-ins' integrator
# ---------------------------------------------------------------------------

def test_moving_vehicle_against_pyins_truth():
    pytest.importorskip("pyins")
    from pyins import sim, strapdown

    fs, total = 100.0, 300.0
    t = np.arange(0.0, total, 1.0 / fs)
    vel = np.zeros((len(t), 3))
    vel[:, 0] = 5.0 + 3.0 * np.sin(2 * np.pi * t / 60.0)
    vel[:, 1] = -3.0 + 3.0 * np.cos(2 * np.pi * t / 60.0)
    rph = np.zeros((len(t), 3))
    rph[:, 0] = 4.0 * np.sin(2 * np.pi * t / 7.0)
    rph[:, 1] = 3.0 * np.sin(2 * np.pi * t / 11.0)
    rph[:, 2] = np.rad2deg(np.arctan2(vel[:, 1], vel[:, 0]))
    # h stays 0, where our gravity model and pyins' (which defines its truth) coincide.
    ref, imu = sim.generate_imu(t, [55.0, 37.0, 0.0], rph, vel, "rate")
    gyro = imu[["gyro_x", "gyro_y", "gyro_z"]].values
    accel = imu[["accel_x", "accel_y", "accel_z"]].values
    r0 = ref.iloc[0]
    tr = nav.integrate(gyro, accel, fs, lat_deg=r0.lat, lon_deg=r0.lon, alt_m=r0.alt,
                       velocity_ned=r0[["VN", "VE", "VD"]].values, rph_deg=r0[["roll", "pitch", "heading"]].values)
    peer = strapdown.Integrator(r0).integrate(strapdown.compute_increments_from_imu(imu, "rate"))

    def errors(lat, lon, alt, v, a):
        d = transform.lla_difference_ned(lat, lon, alt, ref.lat.values, ref.lon.values, ref.alt.values)
        return np.concatenate([np.abs(d).max(0), np.abs(v - ref[["VN", "VE", "VD"]].values).max(0),
                               np.abs(transform.wrap_deg(a - ref[["roll", "pitch", "heading"]].values)).max(0)])

    ours = errors(tr.lat_deg, tr.lon_deg, tr.alt_m, tr.velocity_ned, tr.rph_deg)
    theirs = errors(peer.lat.values, peer.lon.values, peer.alt.values, peer[["VN", "VE", "VD"]].values,
                    peer[["roll", "pitch", "heading"]].values)
    # Absolute: the linear rate model's truncation error on this motion is a few cm
    # in 5 min (python-ins' own test allows 10 m / hour for rate samples).
    assert np.all(ours[:3] < 0.1) and np.all(ours[3:6] < 1e-3) and np.all(ours[6:] < 1e-4)
    # Relative: within 1.5x of python-ins on every component, with a floor at the
    # level where both are round-off.
    assert np.all(ours <= 1.5 * theirs + np.array([1e-4] * 3 + [1e-7] * 3 + [1e-8] * 3))
    # Horizontal error after 300 s at least as small as python-ins' (issue 14):
    # python-ins' linear rate model leaves 3.1 mm here, our cubic one 0.09 mm.
    def horizontal(lat, lon, alt):
        d = transform.lla_difference_ned(lat[-1], lon[-1], alt[-1], ref.lat.values[-1], ref.lon.values[-1],
                                         ref.alt.values[-1])
        return float(np.hypot(d[0], d[1]))
    h_ours = horizontal(tr.lat_deg, tr.lon_deg, tr.alt_m)
    h_peer = horizontal(peer.lat.values, peer.lon.values, peer.alt.values)
    assert h_ours <= h_peer and h_ours < 1e-3


def test_integrate_at_matches_uniform_and_handles_jitter():
    lat, alt = 10.0, 0.0
    w, f = _static_samples(lat, alt, (1.0, 2.0, 3.0), 1000)
    a = nav.integrate(w, f, 200.0, lat_deg=lat, lon_deg=0.0, alt_m=alt, velocity_ned=[0, 0, 0], rph_deg=[1, 2, 3])
    b = nav.integrate_at(np.arange(1000) / 200.0, w, f, lat_deg=lat, lon_deg=0.0, alt_m=alt,
                         velocity_ned=[0, 0, 0], rph_deg=[1, 2, 3])
    assert np.allclose(a.rph_deg, b.rph_deg, atol=1e-12) and np.allclose(a.lat_deg, b.lat_deg, atol=1e-14)
    rng = np.random.default_rng(1)
    tj = np.arange(1000) / 200.0 + rng.uniform(-1e-3, 1e-3, 1000)
    c = nav.integrate_at(tj, w, f, lat_deg=lat, lon_deg=0.0, alt_m=alt, velocity_ned=[0, 0, 0], rph_deg=[1, 2, 3])
    # At rest any time grid is exact.
    assert np.abs(c.velocity_ned).max() < 1e-9
    assert np.allclose(c.t, tj)


def test_trajectory_result_is_frozen_and_json_ready():
    w, f = _static_samples(0.0, 0.0, (0, 0, 0), 5)
    tr = nav.integrate(w, f, 10.0, lat_deg=0.0, lon_deg=0.0, alt_m=0.0, velocity_ned=[0, 0, 0], rph_deg=[0, 0, 0])
    d = tr.to_dict()
    assert set(d) == {"t", "lat_deg", "lon_deg", "alt_m", "velocity_ned", "rph_deg"}
    json.dumps(d)
    assert len(d["velocity_ned"]) == 5 and len(d["velocity_ned"][0]) == 3
    with pytest.raises(Exception):
        tr.t = np.zeros(5)
    with pytest.raises(ValueError):
        tr.lat_deg[0] = 1.0
    assert len(tr.take(slice(None, None, 2))) == 3


@pytest.mark.parametrize("kwargs, field", [
    (dict(lat_deg=91.0), "lat_deg"),
    (dict(lat_deg=-120.0), "lat_deg"),
    (dict(lat_deg=89.9), "lat_deg"),
    (dict(lon_deg=400.0), "lon_deg"),
    (dict(alt_m=-7e6), "alt_m"),
    (dict(alt_m=float("nan")), "alt_m"),
    (dict(velocity_ned=[0, 0]), "velocity_ned"),
    (dict(rph_deg=[0, 90, 0]), "rph_deg"),
    (dict(fs=0.0), "fs"),
    (dict(fs="fast"), "fs"),
])
def test_bad_inputs(kwargs, field):
    w, f = _static_samples(0.0, 0.0, (0, 0, 0), 5)
    args = dict(lat_deg=0.0, lon_deg=0.0, alt_m=0.0, velocity_ned=[0, 0, 0], rph_deg=[0, 0, 0], fs=10.0)
    args.update(kwargs)
    fs = args.pop("fs")
    with pytest.raises(InputError) as e:
        nav.integrate(w, f, fs, **args)
    assert e.value.field == field


def test_bad_samples():
    w, f = _static_samples(0.0, 0.0, (0, 0, 0), 5)
    kw = dict(lat_deg=0.0, lon_deg=0.0, alt_m=0.0, velocity_ned=[0, 0, 0], rph_deg=[0, 0, 0])
    with pytest.raises(InputError, match="shape"):
        nav.integrate(w[:, :2], f, 10.0, **kw)
    with pytest.raises(InputError) as e:
        nav.integrate(w, f[:4], 10.0, **kw)
    assert e.value.field == "accel"
    bad = w.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InputError, match="sample 3"):
        nav.integrate(bad, f, 10.0, **kw)
    with pytest.raises(InputError, match="increase"):
        nav.integrate_at([0.0, 0.1, 0.1, 0.2, 0.3], w, f, **kw)


# ---------------------------------------------------------------------------
# Exactness of the rate-sample increments: closed-form coning and sculling
# motions, compared with the two-sample (linear-rate) algorithm on the same
# samples (nav._step, Savage's two-sample coning/sculling: what python-ins does
# with rate samples) and, when installed, with python-ins itself.
# ---------------------------------------------------------------------------

def _two_sample(gyro, accel, fs, lat, lon, alt, v0, mat_nb0):
    """Final (lat deg, lon deg, alt, v, mat_nb) of the two-sample algorithm (nav._step)."""
    pos = np.array([np.deg2rad(lat), np.deg2rad(lon), alt])
    vel = np.array(v0, dtype=float)
    c = np.array(mat_nb0, dtype=float)
    tmp = [np.empty((3, 3)) for _ in range(3)]
    for k in range(len(gyro) - 1):
        nav._step(pos, vel, c, gyro[k], gyro[k + 1], accel[k], accel[k + 1], 1.0 / fs, *tmp)
    return np.rad2deg(pos[0]), np.rad2deg(pos[1]), pos[2], vel, c


def _angle_between(c1, c2):
    """Angle (rad) of the rotation c1^T c2 (one matrix or a stack)."""
    tr = np.trace(np.swapaxes(c1, -1, -2) @ c2, axis1=-2, axis2=-1)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def _pyins_final(gyro, accel, fs, lat, lon, alt, v0, rph0):
    """python-ins' final position error inputs (None when it is not installed)."""
    try:
        import pandas as pd
        from pyins import strapdown
    except ImportError:
        return None
    t = np.arange(len(gyro)) / fs
    imu = pd.DataFrame(np.hstack([gyro, accel]), index=pd.Index(t, name="time"),
                       columns=["gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"])
    r0 = pd.Series(dict(lat=lat, lon=lon, alt=alt, VN=v0[0], VE=v0[1], VD=v0[2],
                        roll=rph0[0], pitch=rph0[1], heading=rph0[2]))
    out = strapdown.Integrator(r0).integrate(strapdown.compute_increments_from_imu(imu, "rate"))
    last = out.iloc[-1]
    return (float(last.lat), float(last.lon), float(last.alt),
            transform.mat_from_rph([last.roll, last.pitch, last.heading]))


def _coning_motion(fs, total_s):
    """Coning: C_nb(t) = C0 exp([phi(t) x]), phi = beta (0, cos Wt, sin Wt), the unit still on the Earth.

    With |phi| = beta fixed and phi' _|_ phi, the right Jacobian gives the exact body
    rate w_nb = W sin(beta) (0, -sin Wt, cos Wt) - W (1 - cos beta) (1, 0, 0)
    (Savage's coning rates). The unit senses w_nb + C_bn w_ie and C_bn (0, 0, -g).
    The x rate is the coning drift that a rotation vector built from alpha alone
    misses. Returns (lat, lon, alt, gyro, accel, c_nb truth per sample).
    """
    lat, lon, alt = 45.0, 7.0, 0.0
    beta, W = np.deg2rad(1.0), 2 * np.pi * 5.0
    t = np.arange(int(round(total_s * fs)) + 1) / fs
    phi = beta * np.stack([np.zeros_like(t), np.cos(W * t), np.sin(W * t)], axis=1)
    w_nb = np.stack([np.full_like(t, -W * (1 - np.cos(beta))), -W * np.sin(beta) * np.sin(W * t),
                     W * np.sin(beta) * np.cos(W * t)], axis=1)
    c0 = transform.mat_from_rph([10.0, -5.0, 30.0])
    c_nb = np.array([c0 @ transform.mat_from_rotvec(p) for p in phi])
    c_bn = np.swapaxes(c_nb, 1, 2)
    gyro = w_nb + c_bn @ earth.earth_rate_n(lat)
    accel = c_bn @ np.array([0.0, 0.0, -earth.gravity(lat, alt)])
    return lat, lon, alt, gyro, accel, c_nb


def _sculling_motion(fs, total_s):
    """Sculling: roll phi = phi0 sin Wt in phase with an east (body y) oscillation y = A sin Wt.

    A level unit heading north; in the body frame the rotating specific force and
    the rate rectify into a velocity drift that only the sculling (int alpha x f)
    terms cancel. Truth in closed form: v_n = (0, A W cos Wt, 0), a_n = (0, -A W^2 sin Wt, 0),
    f_n = a_n + (2 w_ie + w_en) x v_n - (0, 0, g), w_ib = (phi', 0, 0) + C_bn (w_ie + w_en),
    latitude and height fixed, longitude lon0 + y / ((R_E + h) cos L).
    Returns (lat, lon, alt, gyro, accel, v_n truth per sample, final true longitude).
    """
    lat, lon, alt = 30.0, 20.0, 100.0
    phi0, A, W = np.deg2rad(2.0), 0.05, 2 * np.pi * 4.0
    t = np.arange(int(round(total_s * fs)) + 1) / fs
    phi, dphi = phi0 * np.sin(W * t), phi0 * W * np.cos(W * t)
    ve, ae = A * W * np.cos(W * t), -A * W**2 * np.sin(W * t)
    r_n, r_e = earth.principal_radii(lat)
    L = np.deg2rad(lat)
    w_ie = earth.earth_rate_n(lat)
    w_en = np.stack([ve / (r_e + alt), np.zeros_like(t), -ve * np.tan(L) / (r_e + alt)], axis=1)
    v_n = np.stack([np.zeros_like(t), ve, np.zeros_like(t)], axis=1)
    a_n = np.stack([np.zeros_like(t), ae, np.zeros_like(t)], axis=1)
    f_n = a_n + np.cross(2 * w_ie + w_en, v_n) - np.array([0.0, 0.0, earth.gravity(lat, alt)])
    c, s = np.cos(phi), np.sin(phi)
    c_bn = np.zeros((len(t), 3, 3))  # Rx(phi)^T
    c_bn[:, 0, 0] = 1.0
    c_bn[:, 1, 1], c_bn[:, 1, 2], c_bn[:, 2, 1], c_bn[:, 2, 2] = c, s, -s, c
    gyro = np.stack([dphi, np.zeros_like(t), np.zeros_like(t)], axis=1) + np.einsum("kij,kj->ki", c_bn, w_ie + w_en)
    accel = np.einsum("kij,kj->ki", c_bn, f_n)
    lon_true = lon + np.rad2deg(A * np.sin(W * t[-1]) / ((r_e + alt) * np.cos(L)))
    return lat, lon, alt, gyro, accel, v_n, lon_true


def test_coning_motion_attitude_and_position():
    # The coning motion of _coning_motion; the two-sample algorithm catches its
    # drift to O((W h)^2).
    fs = 200.0
    lat, lon, alt, gyro, accel, c_nb = _coning_motion(fs, 60.0)
    tr = nav.integrate(gyro, accel, fs, lat_deg=lat, lon_deg=lon, alt_m=alt, velocity_ned=[0, 0, 0],
                       rph_deg=transform.rph_from_mat(c_nb[0]))
    att = _angle_between(transform.mat_from_rph(tr.rph_deg[-1]), c_nb[-1])
    d = transform.lla_difference_ned(tr.lat_deg[-1], tr.lon_deg[-1], tr.alt_m[-1], lat, lon, alt)
    la, lo, al, _, c2 = _two_sample(gyro, accel, fs, lat, lon, alt, [0, 0, 0], c_nb[0])
    att2 = _angle_between(c2, c_nb[-1])
    d2 = transform.lla_difference_ned(la, lo, al, lat, lon, alt)
    # The two-sample algorithm's residual coning drift is O(W beta^2 (W h)^2): measured
    # 1.2e-3 rad after 60 s here (python-ins the same), and 6.9 m of horizontal error
    # from the tilt. The cubic rate model's residual is O((W h)^4): measured 5.3e-6 rad
    # and 3.2 cm. Bounds: 1/100 of the two-sample figures (2x margin).
    assert att2 > 1e-6
    assert att < 0.01 * att2
    assert np.hypot(d[0], d[1]) <= np.hypot(d2[0], d2[1])
    peer = _pyins_final(gyro, accel, fs, lat, lon, alt, [0, 0, 0], transform.rph_from_mat(c_nb[0]))
    if peer is not None:
        dp = transform.lla_difference_ned(peer[0], peer[1], peer[2], lat, lon, alt)
        assert att <= _angle_between(peer[3], c_nb[-1])
        assert np.hypot(d[0], d[1]) <= np.hypot(dp[0], dp[1])


def test_sculling_motion_velocity_and_position():
    # The sculling motion of _sculling_motion.
    fs = 200.0
    lat, lon, alt, gyro, accel, v_n, lon_true = _sculling_motion(fs, 60.0)
    tr = nav.integrate(gyro, accel, fs, lat_deg=lat, lon_deg=lon, alt_m=alt, velocity_ned=v_n[0], rph_deg=[0, 0, 0])
    d = transform.lla_difference_ned(tr.lat_deg[-1], tr.lon_deg[-1], tr.alt_m[-1], lat, lon_true, alt)
    dv = np.abs(tr.velocity_ned[-1] - v_n[-1]).max()
    la, lo, al, v2, _ = _two_sample(gyro, accel, fs, lat, lon, alt, v_n[0], np.eye(3))
    d2 = transform.lla_difference_ned(la, lo, al, lat, lon_true, alt)
    dv2 = np.abs(v2 - v_n[-1]).max()
    # Two-sample: residual sculling drift O(phi0 A W^3 (W h)^2): measured 0.087 m/s,
    # 0.11 m horizontal and 2.6 m vertical after 60 s (python-ins the same). The cubic
    # model's residual is O((W h)^4): 2.5e-4 m/s, 1.1 mm and 7.6 mm. Bounds: 1/20.
    assert dv2 > 1e-6
    assert dv < 0.05 * dv2
    assert np.hypot(d[0], d[1]) < 0.05 * np.hypot(d2[0], d2[1]) + 1e-6
    assert abs(d[2]) < 0.05 * abs(d2[2]) + 1e-6
    peer = _pyins_final(gyro, accel, fs, lat, lon, alt, v_n[0], [0.0, 0.0, 0.0])
    if peer is not None:
        dp = transform.lla_difference_ned(peer[0], peer[1], peer[2], lat, lon_true, alt)
        assert np.hypot(d[0], d[1]) <= np.hypot(dp[0], dp[1])


def _rotation_angle(c1, c2):
    """Angle (rad) of c1^T c2 from its skew part, |vee(R - R^T)| / 2 = sin(angle): exact down to
    round-off, where the trace's arccos loses everything below ~1e-8 rad."""
    r = c1.T @ c2
    return float(np.arcsin(min(1.0, 0.5 * np.linalg.norm([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]))))


def test_convergence_order_on_closed_form_coning_and_sculling():
    # The order of the method against closed-form truth, instead of a tolerance
    # picked to pass. The rate samples are interpolated by the cubic through four
    # samples (nav._increments), whose error is O(h^4 d^4w/dt^4), and the coning and
    # sculling integrals of that cubic are exact: the per-step error is O(h^5) and,
    # over a fixed time T = N h, the global error O(h^4). Halving h must divide the
    # error by 2^4 = 16. The two-sample (linear-rate) algorithm that python-ins uses
    # with rate samples (nav._step, Savage's dt^2 / 12 terms) is O(h^2): a ratio of 4.
    # Tolerance on the observed order log2(e(h) / e(h / 2)): +-0.25. The next term
    # of the error expansion is (W h)^2 times the leading one, W h <= 0.31 rad at the
    # coarsest step here, which moves a ratio by at most ~10 % (0.15 in the exponent);
    # the errors are kept 10^3 above round-off (asserted).
    rates = (100.0, 200.0, 400.0)
    att, att2, vel, vel2 = [], [], [], []
    for fs in rates:
        lat, lon, alt, gyro, accel, c_nb = _coning_motion(fs, 20.0)
        tr = nav.integrate(gyro, accel, fs, lat_deg=lat, lon_deg=lon, alt_m=alt, velocity_ned=[0, 0, 0],
                           rph_deg=transform.rph_from_mat(c_nb[0]))
        att.append(_rotation_angle(transform.mat_from_rph(tr.rph_deg[-1]), c_nb[-1]))
        att2.append(_rotation_angle(_two_sample(gyro, accel, fs, lat, lon, alt, [0, 0, 0], c_nb[0])[4], c_nb[-1]))
        lat, lon, alt, gyro, accel, v_n, _ = _sculling_motion(fs, 20.0)
        tr = nav.integrate(gyro, accel, fs, lat_deg=lat, lon_deg=lon, alt_m=alt, velocity_ned=v_n[0],
                           rph_deg=[0, 0, 0])
        vel.append(float(np.abs(tr.velocity_ned[-1] - v_n[-1]).max()))
        vel2.append(float(np.abs(_two_sample(gyro, accel, fs, lat, lon, alt, v_n[0], np.eye(3))[3] - v_n[-1]).max()))
    # round-off after 2000-8000 steps: ~1e-14 rad, ~1e-11 m/s
    assert min(att) > 1e-11 and min(vel) > 1e-8, (att, vel)
    for name, errs, order in (("coning attitude, cubic", att, 4), ("sculling velocity, cubic", vel, 4),
                              ("coning attitude, two-sample", att2, 2), ("sculling velocity, two-sample", vel2, 2)):
        observed = np.log2(np.asarray(errs[:-1]) / np.asarray(errs[1:]))
        assert np.all(np.abs(observed - order) <= 0.25), (name, errs, observed)


# ---------------------------------------------------------------------------
# The batched kernel against its one-step-at-a-time definition
# ---------------------------------------------------------------------------

def _reference_run(dt, gyro, accel, lat, lon, alt, v, c_nb):
    """The navigation loop one step at a time (nav._increments, nav._mechanize, nav._store): what
    nav._integrate_kernel computes in batches."""
    n = len(dt) + 1
    pos = np.array([np.deg2rad(lat), np.deg2rad(lon), alt])
    vel = np.array(v, dtype=float)
    c = np.array(c_nb, dtype=float)
    outs = [np.empty((n, 3)) for _ in range(3)]
    tmp = [np.empty((3, 3)) for _ in range(3)]
    sc = np.array([np.sin(pos[0]), np.cos(pos[0])])
    one = np.empty(6)
    nav._store(0, pos, vel, c, *outs)
    for k in range(n - 1):
        nav._increments(gyro, accel, dt, k, one)
        nav._mechanize(pos, vel, c, *one, dt[k], sc, *tmp)
        nav._store(k + 1, pos, vel, c, *outs)
    return outs


@pytest.mark.parametrize("n", [2, 3, 4, 5, nav._BLOCK + 1, nav._BLOCK + 2, nav._BLOCK + 3, 2 * nav._BLOCK + 7])
@pytest.mark.parametrize("jitter", [False, True])
def test_batched_kernel_equals_the_step_by_step_loop(n, jitter):
    # Batches of nav._BLOCK steps (increments vectorized, then the serial update,
    # then the attitude angles vectorized), first and last steps on their own:
    # the same arithmetic as the plain loop. Position and velocity must agree bit
    # for bit; the attitude angles come from nav._atan2 instead of libm's atan2 /
    # arcsin (within a few ulp; pitch from atan2(-c20, hypot(c21, c22)), which
    # differs from arcsin(-c20) by the matrix's departure from orthonormality,
    # ~n x 1e-16 here). Sizes around the batch edges, uniform and jittered clocks.
    rng = np.random.default_rng(n)
    t = np.arange(n) / 100.0
    if jitter:
        t = t + rng.uniform(-2e-4, 2e-4, n)
    gyro = rng.normal(0.0, 0.3, (n, 3))
    accel = rng.normal(0.0, 1.0, (n, 3)) + [0.0, 0.0, -9.8]
    c_nb = transform.mat_from_rph([3.0, -4.0, 120.0])
    lla, v, rph = _reference_run(np.diff(t), gyro, accel, 47.0, 8.0, 400.0, [3.0, -1.0, 0.1], c_nb)
    tr = nav.integrate_at(t, gyro, accel, lat_deg=47.0, lon_deg=8.0, alt_m=400.0, velocity_ned=[3.0, -1.0, 0.1],
                          mat_nb=c_nb)
    assert np.array_equal(np.c_[tr.lat_deg, tr.lon_deg, tr.alt_m], lla)
    assert np.array_equal(tr.velocity_ned, v)
    assert np.abs(transform.wrap_deg(tr.rph_deg - rph)).max() <= 1e-12
    if not jitter:
        tr2 = nav.integrate(gyro, accel, 100.0, lat_deg=47.0, lon_deg=8.0, alt_m=400.0, velocity_ned=[3.0, -1.0, 0.1],
                            rph_deg=transform.rph_from_mat(c_nb))
        c_rph = transform.mat_from_rph(transform.rph_from_mat(c_nb))
        lla2, v2, _ = _reference_run(np.full(n - 1, 1.0 / 100.0), gyro, accel, 47.0, 8.0, 400.0, [3.0, -1.0, 0.1], c_rph)
        assert np.array_equal(np.c_[tr2.lat_deg, tr2.lon_deg, tr2.alt_m], lla2)
        assert np.array_equal(tr2.velocity_ned, v2)


def test_branch_free_atan2_is_within_3_ulp_of_libm():
    # nav._atan2 (Cephes' rational form after reducing to |u| <= tan(pi/8)): measured
    # within 2.6 ulp of the long-double value where libm is within 0.5 ulp, so within
    # 3 ulp of libm; every octant, the reduction's edge, zeros and huge ratios.
    rng = np.random.default_rng(1)
    a = rng.uniform(-np.pi, np.pi, 200_000)
    y = np.r_[np.sin(a), rng.standard_normal(50_000) * 10.0 ** rng.uniform(-8, 8, 50_000), 1.0, 0.0, 1.0, -1.0]
    x = np.r_[np.cos(a), rng.standard_normal(50_000) * 10.0 ** rng.uniform(-8, 8, 50_000), 1.0 / 0.41421356237309503,
              -1.0, 0.0, 0.0]
    got = np.array([nav._atan2(yi, xi) for yi, xi in zip(y, x)])
    ref = np.arctan2(y, x)
    assert np.all(np.abs(got - ref) <= 3 * np.spacing(np.abs(ref)) + 1e-300)
    assert nav._atan2(0.0, 0.0) == 0.0 and nav._atan2(0.0, -1.0) == np.pi  # yaw in (-180, 180]


def test_mid_step_earth_series_equals_the_closed_forms():
    # nav._mid_earth: 1 / R_E, 1 / R_N and sec(lat) at the mid-step by series from the
    # start of the step. Against the closed forms in long double (19 digits) at the
    # shifted point, over half-steps up to 1e-6 rad and 0.1 m: the series' error must
    # stay at the rounding the double-precision closed forms carry themselves (their
    # error at the start point, measured the same way, plus 1 ulp).
    L = np.longdouble
    a, e2 = L(earth.A), L(earth.E2)

    def exact(lat, h):
        isx = 1 / np.sqrt(1 - e2 * np.sin(lat) ** 2)
        return np.array([1 / (a * isx + h), 1 / (a * (1 - e2) * isx ** 3 + h), 1 / np.cos(lat)])

    rng = np.random.default_rng(2)
    worst_series, worst_closed = np.zeros(3), np.zeros(3)
    for _ in range(3000):
        lat, h = np.deg2rad(rng.uniform(-89.5, 89.5)), rng.uniform(-1000.0, 1e5)
        d, dh = rng.uniform(-1e-6, 1e-6), rng.uniform(-0.1, 0.1)
        sl, cl = np.sin(lat), np.cos(lat)
        isx = 1.0 / np.sqrt(1.0 - earth.E2 * sl * sl)
        start = np.array([1.0 / (earth.A * isx + h), 1.0 / (earth.A * (1.0 - earth.E2) * isx ** 3 + h), 1.0 / cl])
        mid = np.array(nav._mid_earth(sl, cl, sl * sl, isx, start[0], start[1], sl / cl, start[2], d, dh))
        lat_l = np.arctan2(L(sl), L(cl))
        worst_closed = np.maximum(worst_closed, np.abs(start / exact(lat_l, L(h)) - 1).astype(float))
        worst_series = np.maximum(worst_series, np.abs(mid / exact(lat_l + L(d), L(h) + L(dh)) - 1).astype(float))
    assert np.all(worst_series <= worst_closed + 2.0 ** -52), (worst_series, worst_closed)
