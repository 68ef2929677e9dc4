"""IMU error model with known truth, and captures made from it.

The simulator is the project's source of truth: every estimator is tested by
simulating a unit whose parameters are known, then checking that the estimate
and its stated uncertainty agree with them.

Model, per sensor triad (docs/conventions.md §3)::

    measured = quantize(saturate(bias + b_gm(t) + b_rw(t) + matrix @ true
                                 [+ G @ specific_force] + white(t)))

with ``matrix = diag(scale) @ misalignment``,

* ``white``: white noise of density ``white`` (units/sqrt(Hz)); the per-sample
  sigma is ``white * sqrt(fs)`` (angle / velocity random walk, N of the Allan
  curve at tau = 1 s);
* ``b_gm``: first-order Gauss-Markov bias, stationary sigma
  ``bias_instability``, correlation time ``bias_corr_s`` (the flat part of the
  Allan curve);
* ``b_rw``: bias random walk with density ``random_walk`` (units/sqrt(s)), the
  +1/2 slope of the Allan curve (K at tau = 3 s);
* ``quantize``: rounding to ``quantization`` (LSB, 0 = off);
* ``saturate``: clipping to +-``saturation``.

Everything is SI: accelerometers in m/s^2, gyroscopes in rad/s.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from . import earth, transform
from .lazy import lazy

sps = lazy("scipy.signal")  # loaded at first use: a server's start never calls it (core/lazy.py)

__all__ = [
    "SensorModel",
    "ImuModel",
    "mat_ns_from_rph",
    "face_attitude",
    "static_capture",
    "six_face_captures",
    "rate_table_capture",
    "ThermalModel",
    "lag_profile",
    "thermal_run",
]


def _vec(x, n=3):
    a = np.asarray(x, dtype=float)
    if a.shape == ():
        a = np.full(n, float(a))
    return a


@dataclass(frozen=True)
class SensorModel:
    """Deterministic and stochastic errors of one sensor triad (SI units).

    Parameters
    ----------
    bias : (3,) array
        Constant bias (m/s^2 or rad/s).
    scale : (3,) array
        Scale factors (1 = ideal).
    misalignment : (3, 3) array
        Unit-diagonal misalignment; (i, j) is the share of axis j seen by sensor i.
    g_sensitivity : (3, 3) array or None
        Gyroscope g-sensitivity, rad/s per m/s^2 (None for accelerometers).
    white : float or (3,) array
        White-noise density, units/sqrt(Hz).
    bias_instability : float or (3,) array
        Stationary sigma of the Gauss-Markov bias, units.
    bias_corr_s : float
        Correlation time of the Gauss-Markov bias, s.
    random_walk : float or (3,) array
        Bias random-walk density, units/sqrt(s).
    quantization : float
        Output resolution (LSB), units; 0 disables.
    saturation : float
        Output range (+-), units; inf disables.
    """

    bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    misalignment: np.ndarray = field(default_factory=lambda: np.eye(3))
    g_sensitivity: np.ndarray | None = None
    white: float | np.ndarray = 0.0
    bias_instability: float | np.ndarray = 0.0
    bias_corr_s: float = 100.0
    random_walk: float | np.ndarray = 0.0
    quantization: float = 0.0
    saturation: float = np.inf

    def __post_init__(self):
        m = np.asarray(self.misalignment, dtype=float)
        if m.shape != (3, 3) or not np.allclose(np.diag(m), 1.0):
            raise ValueError("misalignment must be 3x3 with a unit diagonal")
        object.__setattr__(self, "bias", _vec(self.bias))
        object.__setattr__(self, "scale", _vec(self.scale))
        object.__setattr__(self, "misalignment", m)
        if self.g_sensitivity is not None:
            object.__setattr__(self, "g_sensitivity", np.asarray(self.g_sensitivity, dtype=float))

    @property
    def matrix(self) -> np.ndarray:
        """``diag(scale) @ misalignment``."""
        return np.diag(self.scale) @ self.misalignment

    def deterministic(self, true, specific_force=None):
        """Noise-free output for true inputs of shape (n, 3)."""
        out = self.bias + np.asarray(true, dtype=float) @ self.matrix.T
        if self.g_sensitivity is not None and specific_force is not None:
            out = out + np.asarray(specific_force, dtype=float) @ self.g_sensitivity.T
        return out

    def measure(self, true, fs, rng, specific_force=None):
        """Simulated output for true inputs (n, 3) sampled at ``fs`` Hz."""
        true = np.atleast_2d(np.asarray(true, dtype=float))
        n = true.shape[0]
        out = self.deterministic(true, specific_force)
        white = _vec(self.white)
        if np.any(white > 0):
            out = out + rng.standard_normal((n, 3)) * (white * np.sqrt(fs))
        bi = _vec(self.bias_instability)
        if np.any(bi > 0):
            # Exact discretisation of the Gauss-Markov process, started stationary.
            phi = np.exp(-1.0 / (fs * self.bias_corr_s))
            drive = rng.standard_normal((n, 3)) * (bi * np.sqrt(1.0 - phi**2))
            drive[0] = rng.standard_normal(3) * bi
            out = out + sps.lfilter([1.0], [1.0, -phi], drive, axis=0)
        rw = _vec(self.random_walk)
        if np.any(rw > 0):
            out = out + np.cumsum(rng.standard_normal((n, 3)) * (rw / np.sqrt(fs)), axis=0)
        if np.isfinite(self.saturation):
            out = np.clip(out, -self.saturation, self.saturation)
        if self.quantization > 0:
            out = np.round(out / self.quantization) * self.quantization
        return out

    def truth(self) -> dict:
        """The true parameters as plain lists (for APIs and JSON)."""
        d = {
            "bias": self.bias.tolist(),
            "scale": self.scale.tolist(),
            "misalignment": self.misalignment.tolist(),
            "matrix": self.matrix.tolist(),
        }
        if self.g_sensitivity is not None:
            d["g_sensitivity"] = self.g_sensitivity.tolist()
        return d


def _random_misalignment(rng, sigma):
    m = np.eye(3) + rng.normal(0.0, sigma, (3, 3))
    np.fill_diagonal(m, 1.0)
    return m


@dataclass(frozen=True)
class ImuModel:
    """An accelerometer triad and a gyroscope triad."""

    accel: SensorModel = field(default_factory=SensorModel)
    gyro: SensorModel = field(default_factory=SensorModel)

    @classmethod
    def ideal(cls) -> "ImuModel":
        return cls()

    @classmethod
    def gx3_25(cls, seed=None, *, noise=True) -> "ImuModel":
        """A random unit in the range of a 3DM-GX3-25 (data sheet and the study).

        Accelerometer bias a few tens of mg, scale within 1 %, misalignment
        ~0.2 deg; gyro bias ~0.2 deg/s, scale within 0.3 %. Noise: accel
        80 ug/sqrt(Hz), gyro 0.03 deg/s/sqrt(Hz), bias instability 0.04 mg and
        18 deg/h (the data sheet's in-run stability).
        """
        rng = np.random.default_rng(seed)
        d2r = np.pi / 180.0
        accel = SensorModel(
            bias=rng.normal(0.0, 0.03 * earth.G0, 3),
            scale=1.0 + rng.normal(0.0, 0.004, 3),
            misalignment=_random_misalignment(rng, 0.2 * d2r),
            white=80e-6 * earth.G0 if noise else 0.0,
            bias_instability=0.04e-3 * earth.G0 if noise else 0.0,
            bias_corr_s=200.0,
            saturation=5.0 * earth.G0,
        )
        gyro = SensorModel(
            bias=rng.normal(0.0, 0.2 * d2r, 3),
            scale=1.0 + rng.normal(0.0, 0.001, 3),
            misalignment=_random_misalignment(rng, 0.2 * d2r),
            g_sensitivity=rng.normal(0.0, 0.002 * d2r, (3, 3)),  # 0.1 deg/s/g order
            white=0.03 * d2r if noise else 0.0,
            bias_instability=18.0 * d2r / 3600.0 if noise else 0.0,
            bias_corr_s=100.0,
            saturation=300.0 * d2r,
        )
        return cls(accel=accel, gyro=gyro)

    def without_noise(self) -> "ImuModel":
        quiet = dict(white=0.0, bias_instability=0.0, random_walk=0.0, quantization=0.0)
        return ImuModel(accel=replace(self.accel, **quiet), gyro=replace(self.gyro, **quiet))

    def measure(self, specific_force, rate, fs, rng):
        """Simulated (accel, gyro) outputs for true specific force and rate (n, 3)."""
        a = self.accel.measure(specific_force, fs, rng)
        g = self.gyro.measure(rate, fs, rng, specific_force=specific_force)
        return a, g

    def truth(self) -> dict:
        return {"accel": self.accel.truth(), "gyro": self.gyro.truth()}


def mat_ns_from_rph(roll, pitch, yaw):
    """Rotation sensor -> NED from roll, pitch, yaw in radians (Z-Y-X).

    Broadcasts over arrays; returns shape (..., 3, 3). The radian spelling of
    :func:`imulab.core.transform.mat_from_rph`.
    """
    rph = np.stack(np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (roll, pitch, yaw))), axis=-1)
    return transform.mat_from_rph(np.rad2deg(rph))


#: Roll and pitch (deg) that put each six-face label's axis up.
FACE_RP = {"+x": (0.0, 90.0), "-x": (0.0, -90.0), "+y": (-90.0, 0.0), "-y": (90.0, 0.0), "+z": (180.0, 0.0), "-z": (0.0, 0.0)}


def _small_rotation(rng, sigma_rad):
    """A random rotation of about sigma_rad per axis (Rodrigues)."""
    v = rng.normal(0.0, sigma_rad, 3)
    ang = np.linalg.norm(v)
    if ang == 0:
        return np.eye(3)
    k = v / ang
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(ang) * kx + (1 - np.cos(ang)) * kx @ kx


def face_attitude(face, yaw_deg=0.0, tilt_error_deg=0.0, rng=None):
    """``mat_ns`` for a unit resting with ``face`` up (plus a random placement error)."""
    roll, pitch = FACE_RP[face]
    m = mat_ns_from_rph(np.deg2rad(roll), np.deg2rad(pitch), np.deg2rad(yaw_deg))
    if tilt_error_deg > 0:
        m = _small_rotation(rng or np.random.default_rng(), np.deg2rad(tilt_error_deg)) @ m
    return m


def _earth_rate_n(lat_deg):
    lat = np.deg2rad(lat_deg)
    return earth.RATE * np.array([np.cos(lat), 0.0, -np.sin(lat)])


def static_capture(model, mat_ns, fs, seconds, rng, *, gravity=earth.G0, lat_deg=None):
    """Accel and gyro samples (n, 3) of a unit at rest with attitude ``mat_ns``.

    True specific force is ``mat_sn @ (0, 0, -g)``; true rate is Earth rate
    resolved in the sensor frame when ``lat_deg`` is given, else zero.
    """
    n = int(round(seconds * fs))
    mat_sn = np.asarray(mat_ns).T
    f = mat_sn @ np.array([0.0, 0.0, -gravity])
    w = mat_sn @ _earth_rate_n(lat_deg) if lat_deg is not None else np.zeros(3)
    return model.measure(np.tile(f, (n, 1)), np.tile(w, (n, 1)), fs, rng)


def six_face_captures(model, fs=200.0, seconds=10.0, rng=None, *, gravity=earth.G0, tilt_error_deg=0.0, lat_deg=None):
    """Accelerometer captures for the six faces: ``{label: (n, 3) array}``.

    ``tilt_error_deg`` is the sigma of a random placement error per face (a lab
    cube is good to ~0.05 deg; a hand-held unit to a few degrees).
    """
    rng = rng if rng is not None else np.random.default_rng()
    out = {}
    for face in earth.FACES:
        mat_ns = face_attitude(face, tilt_error_deg=tilt_error_deg, rng=rng)
        out[face], _ = static_capture(model, mat_ns, fs, seconds, rng, gravity=gravity, lat_deg=lat_deg)
    return out


def rate_table_capture(model, roll_deg, pitch_deg, rpm, direction, fs=200.0, seconds=10.0, rng=None, *,
                       gravity=earth.G0, lat_deg=None, yaw0_deg=0.0, rate_jitter=0.0):
    """Accel and gyro samples of a unit on a rate table (docs/conventions.md §5's case geometry).

    The unit sits at roll/pitch on the table; the table turns about the local
    vertical at ``rpm``, ``direction`` "ccw" (positive about up) or "cw".
    Earth rate (full vector, so its horizontal part turns with the table) is
    included when ``lat_deg`` is given. ``rate_jitter`` is a relative sigma of
    table-rate wobble (0 = perfect table).

    Returns
    -------
    accel, gyro : (n, 3) arrays
    """
    if direction not in ("cw", "ccw"):
        raise ValueError(f"direction must be 'cw' or 'ccw', not {direction!r}")
    rng = rng if rng is not None else np.random.default_rng()
    n = int(round(seconds * fs))
    t = np.arange(n) / fs
    sign = 1.0 if direction == "ccw" else -1.0
    omega = 2.0 * np.pi * rpm / 60.0
    table_rate = sign * omega * (1.0 + rate_jitter * rng.standard_normal(n)) if rate_jitter else np.full(n, sign * omega)
    # ccw seen from above = positive about up = negative about NED down: yaw decreases.
    yaw = np.deg2rad(yaw0_deg) - np.concatenate([[0.0], np.cumsum(table_rate[:-1]) / fs])
    mat_ns = mat_ns_from_rph(np.deg2rad(roll_deg), np.deg2rad(pitch_deg), yaw)
    mat_sn = np.swapaxes(mat_ns, -1, -2)
    u = earth.up_vector(roll_deg, pitch_deg)
    w = table_rate[:, None] * u[None, :]
    if lat_deg is not None:
        w = w + mat_sn @ _earth_rate_n(lat_deg)
    f = np.tile(gravity * u, (n, 1))
    return model.measure(f, w, fs, rng)


# --------------------------------------------------------------------------- thermal
@dataclass(frozen=True)
class ThermalModel:
    """Bias and scale against the sensor's own (die) temperature, and its thermal lags.

    ``bias_i(T) = bias_i + sum_{k>=1} c_ik (T - reference_c)^k`` (the constant
    term is the :class:`SensorModel` bias), ``scale_i(T) = scale_i (1 + sum_k
    s_ik (T - reference_c)^k)``. The chamber air reaches the case through a
    first-order lag ``tau_case_s`` and the sensor die through a second one
    ``tau_sensor_s``; the unit's temperature sensors sit on the boards (the
    case temperature), so during a ramp the bias lags the reading: that is
    the hysteresis a too-fast ramp shows.

    Arrays are (3, 4): rows x, y, z; columns k = 0..3 (column 0 unused, zero).
    """

    reference_c: float = 25.0
    accel_poly: np.ndarray = field(default_factory=lambda: np.zeros((3, 4)))
    gyro_poly: np.ndarray = field(default_factory=lambda: np.zeros((3, 4)))
    accel_scale_poly: np.ndarray = field(default_factory=lambda: np.zeros((3, 4)))
    gyro_scale_poly: np.ndarray = field(default_factory=lambda: np.zeros((3, 4)))
    tau_case_s: float = 600.0
    tau_sensor_s: float = 60.0

    @classmethod
    def gx3_25(cls, seed=None, *, scale=True) -> "ThermalModel":
        """A random unit: accel ~0.1 mg/C, gyro ~0.01 deg/s/C, curvature and a cubic term; scale ~50 ppm/C."""
        rng = np.random.default_rng(seed)
        g, d2r = earth.G0, np.pi / 180.0
        a = np.zeros((3, 4))
        w = np.zeros((3, 4))
        a[:, 1:] = rng.normal(0.0, 1.0, (3, 3)) * np.array([0.1e-3, 2e-6, 3e-8]) * g
        w[:, 1:] = rng.normal(0.0, 1.0, (3, 3)) * np.array([0.01, 2e-4, 3e-6]) * d2r
        sa = np.zeros((3, 4))
        if scale:
            sa[:, 1] = rng.normal(0.0, 50e-6, 3)
            sa[:, 2] = rng.normal(0.0, 0.5e-6, 3)
        return cls(accel_poly=a, gyro_poly=w, accel_scale_poly=sa)

    def offsets(self, temperature_c) -> tuple[np.ndarray, np.ndarray]:
        """Bias change from the reference (accel, gyro), each (n, 3)."""
        dt = np.atleast_1d(np.asarray(temperature_c, dtype=float)) - self.reference_c
        p = dt[:, None] ** np.arange(4)[None, :]
        return p @ np.asarray(self.accel_poly).T, p @ np.asarray(self.gyro_poly).T

    def scale_change(self, temperature_c) -> tuple[np.ndarray, np.ndarray]:
        """Relative scale change (accel, gyro), each (n, 3)."""
        dt = np.atleast_1d(np.asarray(temperature_c, dtype=float)) - self.reference_c
        p = dt[:, None] ** np.arange(4)[None, :]
        return p @ np.asarray(self.accel_scale_poly).T, p @ np.asarray(self.gyro_scale_poly).T

    def bias_poly(self, model: "ImuModel") -> dict:
        """docs/contract.md's ``truth.thermal`` (§2.4): total bias polynomials c_0..c_3 about ``reference_c``,
        and the relative scale-change polynomials (``accel_scale_poly``, ``gyro_scale_poly``; c_0 = 0)."""
        a = np.array(self.accel_poly, dtype=float)
        w = np.array(self.gyro_poly, dtype=float)
        a[:, 0] += model.accel.bias
        w[:, 0] += model.gyro.bias
        # The relative scale changes too (c_0 = 0): what a face's reading adds, ``s(T) g u``.
        return {"reference_c": float(self.reference_c), "accel_bias_poly": a.tolist(), "gyro_bias_poly": w.tolist(),
                "accel_scale_poly": np.asarray(self.accel_scale_poly, dtype=float).tolist(),
                "gyro_scale_poly": np.asarray(self.gyro_scale_poly, dtype=float).tolist()}

    def apparent_accel_bias(self, model: "ImuModel", temperature_c, up, gravity=earth.G0) -> np.ndarray:
        """What a fit with nominal gravity removed sees on one face: ``b(T) + (M(T) - I) g u``."""
        da, _ = self.offsets(temperature_c)
        sa, _ = self.scale_change(temperature_c)
        f = gravity * np.asarray(up, dtype=float)
        m = model.accel.matrix
        mf = (m @ f)[None, :] * (1.0 + sa)
        return model.accel.bias + da + mf - f


def lag_profile(air_c, dt_s, tau_s, start_c=None) -> np.ndarray:
    """First-order lag of a sampled temperature (exact for piecewise-constant input)."""
    air = np.asarray(air_c, dtype=float)
    a = 1.0 - np.exp(-dt_s / tau_s)
    y0 = air[0] if start_c is None else start_c
    y, _ = sps.lfilter([a], [1.0, -(1.0 - a)], air, zi=[(1.0 - a) * y0])
    return y


def thermal_run(model: "ImuModel", thermal: ThermalModel, setpoints_c, *, fs=100.0, ramp_c_min=1.0,
                soak_s=1800.0, capture_s=300.0, start_c=None, face="-z", rng=None, gravity=earth.G0,
                temperature_lsb_c=0.0806, temperature_noise_c=0.02, continuous=False):
    """Captures of a unit at rest in a chamber visiting ``setpoints_c``.

    The air ramps at ``ramp_c_min`` to each setpoint and holds; the last
    ``capture_s`` of each ``soak_s`` hold is captured (``continuous``: the
    whole run is one capture). Returns a list of dicts with ``face``,
    ``samples`` (n, 6), ``temperature_c`` (the board reading: case temperature
    plus noise, quantised to the 0xD1 code step) and ``die_c`` (the truth the
    bias follows).
    """
    rng = rng if rng is not None else np.random.default_rng()
    up = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0),
          "+z": (0, 0, 1), "-z": (0, 0, -1)}[face]
    u = np.asarray(up, dtype=float)
    sp = [float(s) for s in setpoints_c]
    t0 = sp[0] if start_c is None else float(start_c)
    # air profile at 1 s, capture windows
    air, windows, cur = [], [], t0
    for s in sp:
        n_ramp = int(abs(s - cur) / ramp_c_min * 60.0)
        air.extend(np.linspace(cur, s, n_ramp, endpoint=False).tolist())
        start = len(air)
        air.extend([s] * int(soak_s))
        windows.append((start + int(soak_s - capture_s), start + int(soak_s)))
        cur = s
    air = np.asarray(air)
    case = lag_profile(air, 1.0, thermal.tau_case_s, t0)
    die = lag_profile(case, 1.0, thermal.tau_sensor_s, t0)
    if continuous:
        windows = [(0, len(air))]
    out = []
    f_true = gravity * u
    for (a0, a1) in windows:
        n = int((a1 - a0) * fs)
        ts = a0 + np.arange(n) / fs
        die_s = np.interp(ts, np.arange(len(air)), die)
        case_s = np.interp(ts, np.arange(len(air)), case)
        acc, gyr = model.measure(np.tile(f_true, (n, 1)), np.zeros((n, 3)), fs, rng)
        da, dg = thermal.offsets(die_s)
        sa, sg = thermal.scale_change(die_s)
        acc = acc + da + sa * (model.accel.matrix @ f_true)[None, :]
        gyr = gyr + dg
        reading = case_s + rng.normal(0.0, temperature_noise_c, n)
        if temperature_lsb_c > 0:
            reading = np.round(reading / temperature_lsb_c) * temperature_lsb_c
        out.append({"face": face, "samples": np.hstack([acc, gyr]), "temperature_c": reading, "die_c": die_s})
    return out
