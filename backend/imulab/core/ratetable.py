"""Gyroscope calibration on a rate table (docs/method.md §2.2, refs [13], [14]).

Two estimators share one input, a list of :class:`Case` captures:

* the study's method, per CW/CCW pair at the same tilt and rate::

      bias = (w_cw + w_ccw) / 2,        gain_k = (w_ccw - w_cw)_k / (2 Omega u_k)

  on the axis ``k`` with the larger reference; an axis' scale factor is the mean
  of its gains (docs/method.md §2.2; the study's tables 8 and 9);
* the full model by least squares over all case means (docs/conventions.md §3)::

      mean_c = bias + matrix @ reference_c [+ G @ (g u_c)] + e_c,
      matrix = diag(scale) @ misalignment,

  with 1-sigma uncertainties from the residual noise (see :func:`rate_table`).

Geometry and signs are docs/conventions.md §5's: up in the sensor frame for a unit at roll
phi, pitch theta is ``u = (sin theta, -sin phi cos theta, -cos phi cos theta)``;
the table rate is ``+Omega u`` counter-clockwise seen from above, ``-Omega u``
clockwise, ``Omega = 2 pi rpm / 60``. With a latitude, Earth's vertical rate
``omega_ie sin(lat) u`` is part of the reference; its horizontal part turns with
the table and averages out over whole revolutions only.

Notes on the study's reference table (docs/method.md §2.2)
----------------------------------------------------
The level values are ``Omega`` (1 and 6 rpm printed from the truncated
``0.10471975``). The printed 85-deg values are *not* ``sin/cos(85 deg) Omega``:
at every rate they equal ``Omega sin(a)`` and ``Omega cos(a)`` with
``a = 84.998078 deg`` (1.48349633 rad, 85 deg less 6.9 arcsec); their norm is
``Omega`` to 3e-9, so it is a tilt slightly short of 85 deg, not a rate error.
The nearest simple cause is a degree-to-radian factor of 0.0174529 (pi/180 =
0.01745329 with a digit dropped: 1.4834965 rad), which matches the tilted values
to 1e-7 and z to 2e-6 relative, though not every printed digit. The text's own
"0.62592759 and 0.05476155" at 6 rpm are exactly 85 deg. This module uses the
contract's exact geometry: the printed table is met to 3e-6 (tilted axis) and
3.8e-4 (z) relative.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from . import earth
from .checks import Check
from .errors import InputError
from .lazy import lazy

sp_fft = lazy("scipy.fft")  # loaded at first use: a server's start never calls it (core/lazy.py)

__all__ = [
    "DIRECTIONS",
    "STANDARD_RPM",
    "STANDARD_TILTS",
    "Case",
    "standard_cases",
    "table_rate",
    "reference_rate",
    "rate_table",
    "study_method",
    "RateTableResult",
    "RateTableUncertainty",
    "CaseResult",
    "PairResult",
    "StudyReport",
]

DIRECTIONS = ("cw", "ccw")
AXES = ("x", "y", "z")
#: The study's table rates (rpm).
STANDARD_RPM = (1.0, 6.0, 12.0, 18.0)
#: The study's three mountings as (roll_deg, pitch_deg): level, rolled 85, pitched 85.
STANDARD_TILTS = ((0.0, 0.0), (85.0, 0.0), (0.0, 85.0))
#: Fewest samples per case we average (the noise estimate needs some length).
MIN_SAMPLES = 50
#: In-run bias stability of the 3DM-GX3-25 gyros, rad/s 1 sigma (data sheet: 18 deg/h).
GX3_25_GYRO_BIAS_INSTABILITY = 18.0 * math.pi / 180.0 / 3600.0

_D2R = math.pi / 180.0
# Relative singular value (of the column-scaled design) under which a direction
# counts as not determined: a condition number above 1e6.
_RANK_TOL = 1e-6


# --------------------------------------------------------------------------- geometry

def table_rate(rpm) -> float:
    """``Omega = 2 pi rpm / 60`` in rad/s."""
    return 2.0 * math.pi * float(rpm) / 60.0


def _check_direction(direction, fld="direction"):
    if direction not in DIRECTIONS:
        raise InputError(fld, f"unknown direction {direction!r}; use 'ccw' (counter-clockwise seen from above) or 'cw'")


def _check_rpm(rpm, fld="rpm"):
    try:
        v = float(rpm)
    except (TypeError, ValueError):
        raise InputError(fld, f"rpm must be a number, not {rpm!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise InputError(fld, f"rpm must be a positive table rate, got {rpm!r}; give the speed and set the sense with 'direction'")
    return v


def reference_rate(roll_deg, pitch_deg, rpm, direction, latitude_deg=None) -> np.ndarray:
    """True rate of a rate-table case in the sensor frame (rad/s), docs/conventions.md §5.

    ``reference = (+-Omega + omega_ie sin(lat)) u`` with ``u`` the sensor-frame up
    vector (:func:`imulab.core.earth.up_vector`), ``+`` for ``"ccw"``, ``-`` for
    ``"cw"``, ``Omega = 2 pi rpm / 60``; the Earth term only with a latitude
    (its horizontal part averages out over whole revolutions and is left out).

    Parameters
    ----------
    roll_deg, pitch_deg : float
        Mounting of the unit on the table.
    rpm : float
        Table speed, > 0.
    direction : {"ccw", "cw"}
        Seen from above; ccw is a positive right-handed turn about up.
    latitude_deg : float, optional
        Adds Earth's vertical rate.

    Returns
    -------
    (3,) ndarray

    Examples
    --------
    >>> reference_rate(0, 0, 6, "ccw")      # level: z points down
    array([ 0.        , -0.        , -0.62831853])
    """
    _check_direction(direction)
    omega = table_rate(_check_rpm(rpm))
    sign = 1.0 if direction == "ccw" else -1.0
    w = sign * omega
    if latitude_deg is not None:
        w += earth.RATE * math.sin(float(latitude_deg) * _D2R)
    return w * earth.up_vector(roll_deg, pitch_deg)


# --------------------------------------------------------------------------- input

@dataclass(frozen=True)
class Case:
    """One rate-table capture: mounting, table speed and sense, gyro samples.

    Attributes
    ----------
    roll_deg, pitch_deg : float
    rpm : float
    direction : {"ccw", "cw"}
    samples : (n, 3) array or None
        Gyro output in rad/s (None for a case that is only a specification, as
        :func:`standard_cases` gives).
    """

    roll_deg: float
    pitch_deg: float
    rpm: float
    direction: str
    samples: np.ndarray | None = field(default=None, compare=False, hash=False, repr=False)

    def with_samples(self, samples) -> "Case":
        """The same case carrying ``samples``."""
        return Case(self.roll_deg, self.pitch_deg, self.rpm, self.direction, samples)

    def reference(self, latitude_deg=None) -> np.ndarray:
        """:func:`reference_rate` of this case."""
        return reference_rate(self.roll_deg, self.pitch_deg, self.rpm, self.direction, latitude_deg)

    @property
    def label(self) -> str:
        return f"{_mount_label(self.roll_deg, self.pitch_deg)}, {_fmt(self.rpm)} rpm {self.direction}"


def _fmt(x) -> str:
    return f"{float(x):g}"


def _mount_label(roll_deg, pitch_deg) -> str:
    if roll_deg == 0 and pitch_deg == 0:
        return "level"
    if pitch_deg == 0:
        return f"rolled {_fmt(roll_deg)} deg"
    if roll_deg == 0:
        return f"pitched {_fmt(pitch_deg)} deg"
    return f"roll {_fmt(roll_deg)} pitch {_fmt(pitch_deg)} deg"


def standard_cases() -> list[Case]:
    """The study's 24 cases (docs/method.md §2.2), without samples.

    Order: level, rolled 85 deg, pitched 85 deg; within each 1, 6, 12, 18 rpm;
    within each cw then ccw.
    """
    return [Case(r, p, rpm, d) for (r, p) in STANDARD_TILTS for rpm in STANDARD_RPM for d in DIRECTIONS]


def _as_case(c, i) -> Case:
    if isinstance(c, Case):
        return c
    if isinstance(c, Mapping):
        missing = [k for k in ("roll_deg", "pitch_deg", "rpm", "direction", "samples") if k not in c]
        if missing:
            raise InputError(f"cases[{i}].{missing[0]}", "missing: every case needs its roll, pitch, rate, direction and "
                                                          "samples (roll_deg, pitch_deg, rpm, direction, samples)")
        return Case(c["roll_deg"], c["pitch_deg"], c["rpm"], c["direction"], c["samples"])
    raise InputError(f"cases[{i}]", "expected a case with its roll, pitch, rate, direction and samples "
                                     "(roll_deg, pitch_deg, rpm, direction, samples)")


def _finite_number(v, fld, what):
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise InputError(fld, f"{what} must be a number, not {v!r}") from None
    if not math.isfinite(x):
        raise InputError(fld, f"{what} must be finite, got {v!r}")
    return x


def _validate_case(c: Case, i: int):
    f = f"cases[{i}]"
    roll = _finite_number(c.roll_deg, f + ".roll_deg", "roll")
    pitch = _finite_number(c.pitch_deg, f + ".pitch_deg", "pitch")
    if not -180.0 <= roll <= 180.0:
        raise InputError(f + ".roll_deg", f"roll {roll:g} deg is outside -180..180 deg")
    if not -90.0 <= pitch <= 90.0:
        raise InputError(f + ".pitch_deg", f"pitch {pitch:g} deg is outside -90..90 deg; express the mounting as roll and pitch")
    _check_direction(c.direction, f + ".direction")
    rpm = _check_rpm(c.rpm, f + ".rpm")
    if c.samples is None:
        raise InputError(f + ".samples", "missing; send the gyro samples [[wx, wy, wz], ...] of this case")
    try:
        s = np.asarray(c.samples, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f + ".samples", "must be a list of [wx, wy, wz] rows of numbers") from None
    if s.ndim != 2 or s.shape[1] != 3:
        raise InputError(f + ".samples", f"expected rows of [wx, wy, wz] (shape (n, 3)), got shape {s.shape}")
    if s.shape[0] < MIN_SAMPLES:
        raise InputError(f + ".samples", f"{s.shape[0]} samples are too few to average; capture at least {MIN_SAMPLES} (e.g. 10 s at 200 Hz)")
    bad = ~np.isfinite(s)
    if bad.any():
        row = int(np.argmax(bad.any(axis=1)))
        raise InputError(f + ".samples", f"sample row {row} is not finite (NaN or infinity); drop the bad records or retake the case")
    return roll, pitch, rpm, s


# --------------------------------------------------------------------------- results

@dataclass(frozen=True)
class CaseResult:
    """Per-case figures, in the order the cases were given.

    ``reference`` is the true rate (rad/s); ``mean`` the measured mean;
    ``residual`` = mean - model; ``sigma`` the 1-sigma noise of the mean
    (within-case, effective-sample-count corrected); ``revolutions`` the turns
    made during the capture; ``earth_leak`` the bound on the horizontal Earth
    rate left in the mean (rad/s); ``unsteady`` the estimated low-frequency table
    rate wobble (rad/s).
    """

    index: int
    roll_deg: float
    pitch_deg: float
    rpm: float
    direction: str
    n: int
    reference: np.ndarray
    mean: np.ndarray
    residual: np.ndarray
    sigma: np.ndarray
    revolutions: float
    earth_leak: float
    unsteady: float

    def to_dict(self) -> dict:
        return {
            "index": self.index,
            "roll_deg": float(self.roll_deg),
            "pitch_deg": float(self.pitch_deg),
            "rpm": float(self.rpm),
            "direction": self.direction,
            "n": int(self.n),
            "reference": _list(self.reference),
            "mean": _list(self.mean),
            "residual": _list(self.residual),
            "sigma": _list(self.sigma),
            "revolutions": float(self.revolutions),
            "earth_leak": float(self.earth_leak),
            "unsteady": float(self.unsteady),
        }


@dataclass(frozen=True)
class PairResult:
    """One CW/CCW pair (the study's method).

    ``axis`` is the sensor axis with the larger reference; ``gain`` =
    ``(w_ccw - w_cw)_k / (2 Omega u_k)``; ``bias`` = ``(w_cw + w_ccw) / 2`` (less
    the Earth vertical rate when a latitude is given); ``gain_sigma`` its
    1-sigma noise; ``cw`` and ``ccw`` index the cases.
    """

    roll_deg: float
    pitch_deg: float
    rpm: float
    axis: str
    gain: float
    bias: np.ndarray
    cw: int
    ccw: int
    gain_sigma: float

    def to_dict(self) -> dict:
        return {
            "roll_deg": float(self.roll_deg),
            "pitch_deg": float(self.pitch_deg),
            "rpm": float(self.rpm),
            "axis": self.axis,
            "gain": float(self.gain),
            "bias": _list(self.bias),
            "cw": int(self.cw),
            "ccw": int(self.ccw),
            "gain_sigma": float(self.gain_sigma),
        }


@dataclass(frozen=True)
class StudyReport:
    """The study's tables 8 and 9: bias per pair with the mean, gain per pair with
    the per-axis mean (the scale factor); an axis without a pair has ``None``."""

    bias_rows: tuple  # of (label, (3,) bias)
    mean_bias: np.ndarray
    gain_rows: tuple  # of (label, axis, rpm, gain)
    scale: tuple  # 3 floats or None

    def to_dict(self) -> dict:
        return {
            "bias": [{"case": lab, "bias": _list(b)} for lab, b in self.bias_rows],
            "mean_bias": _list(self.mean_bias),
            "gain": [{"case": lab, "axis": ax, "rpm": float(rpm), "gain": float(g)} for lab, ax, rpm, g in self.gain_rows],
            "scale": [None if s is None else float(s) for s in self.scale],
        }


@dataclass(frozen=True)
class RateTableUncertainty:
    """1-sigma uncertainties, same shapes as the estimates (rad/s or dimensionless)."""

    bias: np.ndarray
    matrix: np.ndarray
    scale: np.ndarray
    misalignment: np.ndarray
    g_sensitivity: np.ndarray | None = None

    def to_dict(self) -> dict:
        d = {"bias": _list(self.bias), "matrix": _list(self.matrix), "scale": _list(self.scale),
             "misalignment": _list(self.misalignment)}
        d["g_sensitivity"] = None if self.g_sensitivity is None else _list(self.g_sensitivity)
        return d


@dataclass(frozen=True)
class RateTableResult:
    """Gyroscope calibration from rate-table cases.

    Attributes
    ----------
    bias : (3,) rad/s
        With ``g_sensitivity`` estimated: the bias at zero specific force
        (docs/conventions.md §3's model). Otherwise the bias with 1 g along ``bias_up`` (the
        mean up direction of the cases), which is what the data determine.
    matrix, scale, misalignment
        ``matrix = diag(scale) @ misalignment`` (unit diagonal).
    uncertainty : RateTableUncertainty
    g_sensitivity : (3, 3) or None
        rad/s per m/s^2; None when the cases do not determine it
        (``g_sensitivity_note`` says why).
    bias_up : (3,) or None
    unobservable : tuple of str
        Parameters the cases leave undetermined.
    between_case_sigma : (3,) rad/s
        Scatter of case means beyond their own noise (slow bias wander, leaks),
        folded into the uncertainties.
    dof : int
        Redundant cases (cases - determined parameters per axis).
    cases, pairs, study, checks
    """

    bias: np.ndarray
    matrix: np.ndarray
    scale: np.ndarray
    misalignment: np.ndarray
    uncertainty: RateTableUncertainty
    g_sensitivity: np.ndarray | None
    g_sensitivity_note: str
    bias_up: np.ndarray | None
    unobservable: tuple
    between_case_sigma: np.ndarray
    residual_rms: np.ndarray
    dof: int
    cases: tuple
    pairs: tuple
    study: StudyReport | None
    checks: tuple
    fs: float
    latitude_deg: float | None
    gravity: float

    @property
    def passed(self) -> bool:
        """True when no error-severity check failed."""
        return all(c.passed or c.severity != "error" for c in self.checks)

    def to_dict(self) -> dict:
        """JSON-ready; keys follow docs/contract.md §2.2's gyro-calibrations response."""
        return {
            "bias": _list(self.bias),
            "matrix": _list(self.matrix),
            "scale": _list(self.scale),
            "misalignment": _list(self.misalignment),
            "uncertainty": self.uncertainty.to_dict(),
            "g_sensitivity": None if self.g_sensitivity is None else _list(self.g_sensitivity),
            "g_sensitivity_note": self.g_sensitivity_note,
            "bias_up": None if self.bias_up is None else _list(self.bias_up),
            "unobservable": list(self.unobservable),
            "between_case_sigma": _list(self.between_case_sigma),
            "residual_rms": _list(self.residual_rms),
            "dof": int(self.dof),
            "cases": [c.to_dict() for c in self.cases],
            "pairs": [p.to_dict() for p in self.pairs],
            "study": None if self.study is None else self.study.to_dict(),
            "checks": [c.to_dict() for c in self.checks],
            "rate_hz": float(self.fs),
            "latitude_deg": None if self.latitude_deg is None else float(self.latitude_deg),
            "gravity": float(self.gravity),
        }


def _list(a):
    return np.asarray(a, dtype=float).tolist()


# --------------------------------------------------------------------------- noise

def _tau_int(x):
    """Integrated autocorrelation time (Geyer's initial positive sequence).

    ``x`` is (k, 3, n): k triads of n samples (time last, contiguous).
    ``var(mean) = gamma_0 tau / n`` for a stationary series, so ``n / tau`` is
    the effective sample count; ``tau = -1 + 2 sum_m (rho_2m + rho_2m+1)``
    summed while the pair sums stay positive (Geyer 1992, Statist. Sci. 7, 473).
    White noise gives about 1. Lags stop at ``max(64, n / 8)``: correlation
    longer than that is slow wander, which the between-case term takes.
    Returns ``(gamma_0, tau)``, each (k, 3).
    """
    n = x.shape[-1]
    lags = min(n, max(64, n // 8))
    x = x - x.mean(axis=-1, keepdims=True)
    nfft = sp_fft.next_fast_len(n + lags, real=True)  # no circular wrap up to `lags`
    f = sp_fft.rfft(x, nfft, axis=-1)
    acov = sp_fft.irfft(f.real**2 + f.imag**2, nfft, axis=-1)[..., :lags] / n
    g0 = acov[..., 0]
    m = (lags - 1) // 2
    pairs = acov[..., 0 : 2 * m : 2] + acov[..., 1 : 2 * m + 1 : 2]
    # Sum up to the first non-positive pair: a cumulative product of the signs.
    keep = np.cumprod(pairs > 0, axis=-1, dtype=bool)
    s = np.where(keep, pairs, 0.0).sum(axis=-1)
    safe = np.where(g0 > 0, g0, 1.0)
    tau = np.where(g0 > 0, (2.0 * s - g0) / safe, 1.0)
    return g0, np.clip(tau, 1.0 / n, n)


def _perp_basis(up):
    """(k, 3, 3): for each up vector the rows ``u, e1, e2`` (orthonormal)."""
    a = np.where(np.abs(up[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    e1 = np.cross(up, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(up, e1)
    return np.stack([up, e1, e2], axis=1)


def _unsteadiness(x, up, n_blocks=20):
    """Low-frequency table-rate wobble along ``u`` and the level it can be told from.

    ``x`` is (k, 3, n). Each capture is cut into blocks; the variance of the
    block means along ``u`` beyond what the sensor's own noise gives
    (per-sample variance along ``u`` times the noise colour seen on the two
    perpendicular axes, over the block length) is the table's. Returns
    ``(wobble, floor)`` in rad/s, each (k,); ``floor`` is the wobble that a
    5-sigma chance fluctuation of the block variance would fake.
    """
    k, _, n = x.shape
    b = int(min(n_blocks, n // 10))
    if b < 4:
        return np.zeros(k), np.full(k, np.inf)
    length = n // b
    proj = np.matmul(_perp_basis(up), x[..., : b * length])  # (k, 3, b * length)
    blocks = proj.reshape(k, 3, b, length).mean(axis=-1)
    var_block = blocks.var(axis=-1, ddof=1)
    var_sample = proj.var(axis=-1, ddof=1)
    ref = var_sample[:, 1:] / length
    colour = np.divide(var_block[:, 1:], ref, out=np.ones_like(ref), where=ref > 0)
    expected = var_sample[:, 0] / length * np.maximum(1.0, colour.mean(axis=1))
    wobble = np.sqrt(np.maximum(0.0, var_block[:, 0] - expected))
    floor = np.sqrt(5.0 * expected * math.sqrt(2.0 / (b - 1)))
    return wobble, floor


def _case_stats(samples, up):
    """Means, within-case variance of the mean, wobble and its floor per case.

    Cases of equal length are processed together (one FFT for the lot).
    """
    k = len(samples)
    means, v_within = np.empty((k, 3)), np.empty((k, 3))
    wobble, floor = np.empty(k), np.empty(k)
    groups: dict = {}
    for i, s in enumerate(samples):
        groups.setdefault(s.shape[0], []).append(i)
    for n, idx in groups.items():
        x = np.empty((len(idx), 3, n))
        for j, i in enumerate(idx):
            x[j] = samples[i].T
        means[idx] = x.mean(axis=-1)
        g0, tau = _tau_int(x)
        v_within[idx] = g0 * tau / n
        wobble[idx], floor[idx] = _unsteadiness(x, up[idx])
    return means, v_within, wobble, floor


# --------------------------------------------------------------------------- observability

def _svd_rank(x):
    """Column-scaled SVD: ``(u, s, vt, scale, rank)`` with ``x = u s vt diag(scale)``."""
    norms = np.linalg.norm(x, axis=0)
    scale = np.where(norms > 0, norms, 1.0)
    u, s, vt = np.linalg.svd(x / scale, full_matrices=False)
    rank = int(np.sum(s > _RANK_TOL * max(s[0], 1e-300)))
    return u, s, vt, scale, rank


def _direction_text(v):
    v = v / np.linalg.norm(v)
    if v[np.argmax(np.abs(v))] < 0:
        v = -v
    return "(" + ", ".join(f"{c:.3f}" for c in v) + ")"


def _unobservable_matrix_message(ref):
    """Plain words for a case set whose reference rates miss a direction."""
    _, s, vt = np.linalg.svd(ref, full_matrices=False)
    k = int(np.sum(s > _RANK_TOL * max(s[0], 1e-300)))
    null = vt[k:]
    # Null directions along sensor axes name the scales that are lost.
    axes = [a for j, a in enumerate(AXES) if np.linalg.norm(null @ np.eye(3)[j]) > 1 - 1e-9]
    if len(axes) == null.shape[0]:
        lost = " and ".join(axes)
        what = f"{lost} scale unknown (matrix column{'s' if len(axes) > 1 else ''} {', '.join(axes)})"
        where = f"no case turns the unit about {lost}"
        return (f"{what}: {where}; add cases with the unit rolled and pitched (the study uses level, "
                f"rolled 85 deg and pitched 85 deg)")
    along = " and ".join(_direction_text(v) for v in null)
    return (f"the matrix along {along} is unknown: the reference rates span only {k} of 3 directions; add cases "
            f"that turn the unit about it (the study uses level, rolled 85 deg and pitched 85 deg)")


# --------------------------------------------------------------------------- main

def _checked_inputs(cases, fs, latitude_deg, gravity):
    """``fs``, ``latitude_deg``, ``gravity`` checked and ``cases`` as :class:`Case` (InputErrors name the field)."""
    fs = _finite_number(fs, "rate_hz", "rate_hz")
    if fs <= 0:
        raise InputError("rate_hz", f"sample rate must be positive, got {fs:g} Hz")
    if latitude_deg is not None:
        latitude_deg = _finite_number(latitude_deg, "latitude_deg", "latitude")
        if abs(latitude_deg) > 90:
            raise InputError("latitude_deg", f"latitude {latitude_deg:g} deg is outside -90..90")
    gravity = _finite_number(gravity, "gravity", "gravity")
    if gravity <= 0:
        raise InputError("gravity", f"gravity must be positive, got {gravity:g} m/s^2")
    if isinstance(cases, (str, bytes)) or not isinstance(cases, Sequence) or len(cases) == 0:
        raise InputError("cases", "no cases; send the 24 standard cases (1, 6, 12, 18 rpm, cw and ccw, level, rolled 85 and pitched 85 deg)")
    cases = [_as_case(c, i) for i, c in enumerate(cases)]
    return fs, latitude_deg, gravity, cases


def _g_observability(x0, ref, up, gravity):
    """Whether the cases determine G: ``mode`` "full", "partial" (bias at the mean up) or "none" (G not modelled),
    the design used, its :func:`_svd_rank`, the note for the result, what is unobservable and the mean up."""
    ones = x0[:, :1]
    x_full = np.hstack([ones, ref, gravity * up])
    uu, ss, vt, colscale, rank = _svd_rank(x_full)
    u_mean = up.mean(axis=0)
    unobservable: tuple = ()
    if rank == 7:
        mode = "full"
        g_note = "estimated: the cases put gravity along four or more directions off one plane"
    else:
        null = (vt[rank:] / colscale).T  # null space in parameter coordinates (7, d)
        null = null / np.linalg.norm(null, axis=0)
        lam_bias = np.concatenate([[1.0], np.zeros(3), gravity * u_mean])
        m_free = np.abs(null[1:4]).max() < _RANK_TOL  # the matrix is untouched by the null space
        b_free = np.abs(lam_bias @ null).max() < _RANK_TOL * np.linalg.norm(lam_bias)  # bias at u_mean estimable
        n_dirs = _distinct_directions(up)
        if m_free and b_free:
            mode = "partial"
            w = _plane_normal(up)
            wtxt = "" if w is None else " for w = (" + ", ".join(f"{c:.3f}" for c in w) + ")"
            g_note = (f"not observable: the cases put gravity along only {n_dirs} direction{'s' if n_dirs != 1 else ''}, "
                      f"all on one plane of up vectors, so each axis' bias is confounded with G @ w{wtxt} "
                      f"(w . u = 1 on every case); bias is given with 1 g along the cases' mean up direction "
                      f"(bias_up). Add a case with gravity off that plane (e.g. upside down: roll 180 deg) to estimate G")
        else:
            mode = "none"
            x_full = x0
            uu, ss, vt, colscale, rank = _svd_rank(x_full)
            g_note = ("not observable and confounded with the matrix (each mounting at a single rate and sense); "
                      "G is not modelled and its effect stays in the residuals")
        unobservable = ("g_sensitivity",)
    return mode, x_full, (uu, ss, vt, colscale, rank), g_note, unobservable, u_mean


def _misalignment_sigma(matrix, scale, m_cov):
    """1 sigma of ``misalignment_ij = M_ij / M_ii`` by the delta method from each row's covariance ``m_cov[i]``."""
    mis_sigma = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            if i != j:
                grad = np.zeros(3)
                grad[j] = 1.0 / scale[i]
                grad[i] = -matrix[i, j] / scale[i] ** 2
                mis_sigma[i, j] = math.sqrt(max(0.0, grad @ m_cov[i] @ grad))
    return mis_sigma


def _pair_results(pairs, up, ref, means, var_case, rolls, pitches, rpms) -> tuple:
    """The study's per-pair figures: gain and bias of each cw/ccw pair on the axis nearest the turning axis."""
    pair_results = []
    for icw, iccw in pairs:
        k = int(np.argmax(np.abs(up[iccw])))
        dref = ref[iccw, k] - ref[icw, k]  # 2 Omega u_k (the Earth term cancels)
        gain = (means[iccw, k] - means[icw, k]) / dref
        pb = 0.5 * (means[icw] + means[iccw]) - 0.5 * (ref[icw] + ref[iccw])
        g_sig = math.sqrt(var_case[icw, k] + var_case[iccw, k]) / abs(dref)
        pair_results.append(PairResult(rolls[iccw], pitches[iccw], rpms[iccw], AXES[k], float(gain), pb, icw, iccw, g_sig))
    return tuple(pair_results)


def rate_table(cases, fs, *, latitude_deg=None, gravity=earth.G0, units=None, require_pairs=True,
               steady_limit=0.01, symmetry_limit_ppm=2000.0, nonlinearity_limit_ppm=2000.0,
               residual_limit=4.0, bias_instability=GX3_25_GYRO_BIAS_INSTABILITY) -> RateTableResult:
    """Calibrate a gyro triad from rate-table cases (docs/method.md §2.2, docs/conventions.md §5).

    Full model (least squares over the case means ``m_c``, one row per axis i)::

        m_c,i = b_i + sum_j M_ij r_c,j + sum_j G_ij g u_c,j + e_c,i

    with ``r_c`` the reference rate (:func:`reference_rate`). Each case mean is
    one observation; the design ``[1, r_c, g u_c]`` is the same for the three
    axes. Observability comes from the column-scaled design's singular values
    (a direction below 1e-6 of the largest, i.e. a condition number above 1e6,
    counts as undetermined):

    * ``[1, r]`` deficient (the rates miss a direction, or no cw/ccw contrast):
      InputError naming what is lost;
    * ``[1, r, g u]`` deficient: G is not determined. Every case's gravity lies
      along its ``u``; with the study's three mountings only three directions
      occur, and for the ``w`` with ``w . u_c = 1`` on all of them (24 standard
      cases: ``w = ((1-c)/s, -(1-c)/s, -1) = (0.916, -0.916, -1)``, c, s =
      cos, sin 85 deg) ``b + G g u`` is unchanged by ``b -> b + d``,
      ``G -> G - d w^T / g``: bias and ``G @ w`` are confounded, one combination
      per axis. Then G's determined part stays in the fit (so it does not bias
      the residuals) and ``bias`` is reported at the cases' mean up direction
      ``bias_up`` (``b + G g u_mean``, an estimable combination; for the balanced
      standard set it is the study's mean bias). A fourth gravity direction off
      that plane (e.g. upside down, roll 180 deg) makes G observable.

    Uncertainty (per axis, sandwich form for ordinary least squares)::

        v_c   = gamma_0,c tau_c / n_c                  within-case noise of m_c
        tau^2 = max(0, (e^T e - sum_c (1 - h_c) v_c) / (C - p))   between-case
        Cov(beta) = X^+ diag(v_c + tau^2) X^+T

    ``tau_c`` is the integrated autocorrelation time of the case's samples
    (effective sample count ``n_c / tau_c``, Geyer's estimator), ``h_c`` the
    leverages, ``p`` the rank. ``tau^2`` takes what the within-case noise cannot
    explain: slow bias wander (constant within a short case, different between
    cases), Earth-rate leaks, table errors. Misalignment uncertainties follow by
    the delta method from the row covariance.

    Bias wander slower than the whole run (the Gauss-Markov bias of a MEMS
    gyro has a correlation time of minutes, a 24-case run lasts about one)
    shifts every case mean alike: the residuals cannot see it, and it moves
    ``bias`` (only: a common shift of the means is absorbed by the intercept,
    so ``matrix`` is unchanged). Of the stationary bias variance
    ``beta^2`` (``bias_instability``, type B from the data sheet, as in
    :func:`imulab.core.calibration.six_face`) the part that varied between
    cases is already in ``tau^2``; the rest is common to the run::

        Var(bias_i) += max(0, beta^2 - tau_i^2)

    Without ``latitude_deg`` Earth's vertical rate (``omega_ie sin(lat) u``, up
    to 7.3e-5 rad/s) is not in the reference; being along ``u`` like gravity,
    it then lands in the bias at ``bias_up`` or, when G is estimated, in G (as
    ``omega_v / g`` on the diagonal).

    The study's report (``study``: bias and gain per pair, mean bias, per-axis
    scale = mean gain) and the checks come with the result: table rate steady
    per case (error), Earth-rate leak of partial turns, studentized residuals,
    CW/CCW symmetry and scale nonlinearity per axis (warnings).

    Parameters
    ----------
    cases : sequence of Case (or mappings with the same keys)
        Samples in rad/s (convert deg/s at the edge).
    fs : float
        Sample rate (Hz), the API's ``rate_hz``.
    latitude_deg : float, optional
        Adds Earth's vertical rate to the references.
    gravity : float
        m/s^2, for the g-sensitivity regressor.
    units : str, optional
        What the caller declared the samples to be ("rad/s" or "deg/s"); only
        used to word the unit-mismatch error.
    require_pairs : bool
        Raise when a case has no cw/ccw partner (the study's report needs them).
    steady_limit : float
        Largest low-frequency table-rate wobble, relative to Omega (1 %).
    symmetry_limit_ppm, nonlinearity_limit_ppm : float
        CW/CCW gain asymmetry and gain spread across rates allowed beyond noise.
        2000 ppm is about twice the spread of the study's own GX3-25 gains
        (1.0010 to 1.0021).
    residual_limit : float
        Largest studentized case residual before a warning.
    bias_instability : float
        In-run bias stability, rad/s 1 sigma (default: the GX3-25 data sheet;
        0 for a sensor known to have none, e.g. a simulation without it).

    Returns
    -------
    RateTableResult

    Raises
    ------
    InputError
        Field named as the API spells it (``cases[3].direction``, ``rate_hz``,
        ``units``, ``cases``).
    """
    fs, latitude_deg, gravity, cases = _checked_inputs(cases, fs, latitude_deg, gravity)

    n_cases = len(cases)
    checked = [_validate_case(c, i) for i, c in enumerate(cases)]
    rolls, pitches, rpms, samples = (list(v) for v in zip(*checked))
    dirs = [c.direction for c in cases]

    up = np.array([earth.up_vector(r, p) for r, p in zip(rolls, pitches)])
    omega = np.array([table_rate(v) for v in rpms])
    sign = np.array([1.0 if d == "ccw" else -1.0 for d in dirs])
    w_vert = earth.RATE * math.sin(latitude_deg * _D2R) if latitude_deg is not None else 0.0
    ref = (sign * omega + w_vert)[:, None] * up
    counts = np.array([s.shape[0] for s in samples])
    means, v_within, wobble, wobble_floor = _case_stats(samples, up)

    _plausibility(means, ref, rpms, dirs, units)

    # ---- observability
    ones = np.ones((n_cases, 1))
    x0 = np.hstack([ones, ref])
    _, _, _, _, rank0 = _svd_rank(x0)
    if rank0 < 4:
        if np.linalg.matrix_rank(ref, tol=_RANK_TOL * np.abs(ref).max()) < 3:
            raise InputError("cases", _unobservable_matrix_message(ref))
        raise InputError("cases", "bias and matrix are confounded: every mounting turns one way at one rate; "
                                  "add the opposite direction (cw/ccw pairs) or a second rate")
    observed = _g_observability(x0, ref, up, gravity)
    mode, x_full, (uu, ss, vt, colscale, rank), g_note, unobservable, u_mean = observed

    # ---- least squares on the case means, pseudo-inverse of the determined part
    ur, sr, vr = uu[:, :rank], ss[:rank], vt[:rank]
    pinv = (vr.T / sr) @ ur.T / colscale[:, None]  # (p, C): beta = pinv @ y
    beta = pinv @ means  # (p, 3)
    resid = means - x_full @ beta
    lev = np.sum(ur**2, axis=1)
    dof = n_cases - rank
    if dof > 0:
        tau2 = np.maximum(0.0, (np.sum(resid**2, axis=0) - ((1.0 - lev)[:, None] * v_within).sum(axis=0)) / dof)
    else:
        tau2 = np.zeros(3)
    var_case = v_within + tau2  # (C, 3)
    cov = np.einsum("pc,ci,qc->ipq", pinv, var_case, pinv)  # per axis (3, p, p)

    matrix = beta[1:4].T.copy()
    if mode == "full":
        lam = np.zeros(7)
        lam[0] = 1.0
        g_sens = beta[4:7].T.copy()
        g_sigma = np.sqrt(np.maximum(0.0, np.einsum("ijj->ij", cov[:, 4:7, 4:7])))
        bias_up = None
    else:
        lam = np.zeros(x_full.shape[1])
        lam[0] = 1.0
        if mode == "partial":
            lam[4:7] = gravity * u_mean
        g_sens, g_sigma, bias_up = None, None, u_mean
    bias = lam @ beta
    common = np.maximum(0.0, float(bias_instability) ** 2 - tau2)  # run-long bias wander (docstring)
    bias_sigma = np.sqrt(np.maximum(0.0, np.einsum("p,ipq,q->i", lam, cov, lam)) + common)
    m_cov = cov[:, 1:4, 1:4]  # (3 rows i, 3, 3) covariance of row i of the matrix
    matrix_sigma = np.sqrt(np.maximum(0.0, np.einsum("ijj->ij", m_cov)))
    scale = np.diag(matrix).copy()
    misalignment = matrix / scale[:, None]
    mis_sigma = _misalignment_sigma(matrix, scale, m_cov)
    uncertainty = RateTableUncertainty(bias_sigma, matrix_sigma, np.diag(matrix_sigma).copy(), mis_sigma, g_sigma)

    # ---- per-case figures
    revolutions = omega * counts / fs / (2.0 * math.pi)
    w_horiz = earth.RATE * (math.cos(latitude_deg * _D2R) if latitude_deg is not None else 1.0)
    leak = w_horiz * np.abs(np.sinc(revolutions))  # |mean of a turning vector| = w_h |sin(pi N) / (pi N)|
    sigma_case = np.sqrt(v_within)
    case_results = tuple(
        CaseResult(i, rolls[i], pitches[i], rpms[i], dirs[i], int(counts[i]), ref[i], means[i], resid[i],
                   sigma_case[i], float(revolutions[i]), float(leak[i]), float(wobble[i]))
        for i in range(n_cases)
    )

    pairs = _pairs(rolls, pitches, rpms, dirs, require_pairs)
    pair_results = _pair_results(pairs, up, ref, means, var_case, rolls, pitches, rpms)
    study = _study_report(pair_results) if pair_results else None

    checks = _checks(case_results, pair_results, v_within, var_case, lev, omega, wobble, wobble_floor, leak, sigma_case,
                     latitude_deg, steady_limit, symmetry_limit_ppm, nonlinearity_limit_ppm, residual_limit, dof)

    return RateTableResult(
        bias=bias, matrix=matrix, scale=scale, misalignment=misalignment, uncertainty=uncertainty,
        g_sensitivity=g_sens, g_sensitivity_note=g_note, bias_up=bias_up, unobservable=unobservable,
        between_case_sigma=np.sqrt(tau2), residual_rms=np.sqrt(np.mean(resid**2, axis=0)), dof=int(dof),
        cases=case_results, pairs=pair_results, study=study, checks=tuple(checks), fs=fs,
        latitude_deg=latitude_deg, gravity=gravity,
    )


def _distinct_directions(up):
    dirs = []
    for u in up:
        if not any(np.linalg.norm(u - d) < 1e-9 for d in dirs):
            dirs.append(u)
    return len(dirs)


def _plane_normal(up):
    """``w`` with ``w . u = 1`` for every case's up vector, when one exists (least squares)."""
    w, *_ = np.linalg.lstsq(up, np.ones(len(up)), rcond=None)
    return w if np.allclose(up @ w, 1.0, atol=1e-9) else None


def _plausibility(means, ref, rpms, dirs, units):
    """Unit mix-ups, a table that did not turn, a swapped sense, a wrong rpm."""
    ratio = (means * ref).sum(axis=1) / (ref * ref).sum(axis=1)  # ~ gain, ~1 expected
    med = float(np.median(ratio))
    k = 180.0 / math.pi
    if abs(med / k - 1.0) < 0.2:
        say = 'send units "deg/s"' if units in (None, "rad/s") else "check the conversion"
        raise InputError("units", f"the measured rates are {med:.1f} times the table's (e.g. case 0: "
                                  f"{np.linalg.norm(means[0]):.4g} vs {np.linalg.norm(ref[0]):.4g} rad/s): the samples "
                                  f"look like deg/s{' declared as rad/s' if units == 'rad/s' else ''}; {say}")
    if abs(med * k - 1.0) < 0.2:
        say = 'send units "rad/s"' if units in (None, "deg/s") else "check the conversion"
        raise InputError("units", f"the measured rates are {med:.4f} times the table's (e.g. case 0: "
                                  f"{np.linalg.norm(means[0]):.4g} vs {np.linalg.norm(ref[0]):.4g} rad/s): the samples "
                                  f"look like rad/s{' declared as deg/s' if units == 'deg/s' else ''} (converted twice); {say}")
    for i, r in enumerate(ratio):
        exp = np.linalg.norm(ref[i])
        if abs(r) < 0.2:
            raise InputError(f"cases[{i}].samples", f"the unit was not turning: {abs(r) * exp:.4g} rad/s along the table "
                                                    f"axis vs {exp:.4g} expected at {_fmt(rpms[i])} rpm; start the table and retake")
        if r < -0.5:
            other = "ccw" if dirs[i] == "cw" else "cw"
            raise InputError(f"cases[{i}].direction", f"the unit turned the other way: the rate is opposite to the "
                                                      f"{dirs[i]} reference ({r:.3f} of it); the table ran {other}, or the "
                                                      f"mounting's roll/pitch sign is wrong")
        if not 0.5 <= r <= 2.0:
            raise InputError(f"cases[{i}].rpm", f"the measured rate is {r:.3f} times the reference at {_fmt(rpms[i])} rpm "
                                                f"({abs(r) * exp:.4g} vs {exp:.4g} rad/s); check the table speed and the mounting")


def _pairs(rolls, pitches, rpms, dirs, require):
    """Match each cw case with a ccw case at the same tilt and rate, in order."""
    groups: dict = {}
    for i, key in enumerate(zip(rolls, pitches, rpms)):
        key = tuple(round(v, 9) for v in key)
        groups.setdefault(key, {"cw": [], "ccw": []})[dirs[i]].append(i)
    out = []
    for key, g in groups.items():
        for a, b in zip(g["cw"], g["ccw"]):
            out.append((a, b))
        n = min(len(g["cw"]), len(g["ccw"]))
        for d in ("cw", "ccw"):
            for i in g[d][n:]:
                if require:
                    other = "ccw" if d == "cw" else "cw"
                    raise InputError(f"cases[{i}]", f"this {d} case ({_mount_label(key[0], key[1])}, {_fmt(key[2])} rpm) "
                                                    f"has no {other} partner at the same tilt and rate; the study's report "
                                                    f"pairs every cw case with a ccw case: add the {other} case")
    out.sort(key=lambda p: min(p))
    return out


def _study_report(pairs) -> StudyReport:
    bias_rows = tuple((f"{_mount_label(p.roll_deg, p.pitch_deg)}, {_fmt(p.rpm)} rpm", p.bias) for p in pairs)
    mean_bias = np.mean([p.bias for p in pairs], axis=0)
    gain_rows = tuple((f"{_mount_label(p.roll_deg, p.pitch_deg)}, {_fmt(p.rpm)} rpm", p.axis, p.rpm, p.gain) for p in pairs)
    scale = tuple(
        float(np.mean([p.gain for p in pairs if p.axis == a])) if any(p.axis == a for p in pairs) else None for a in AXES
    )
    return StudyReport(bias_rows, mean_bias, gain_rows, scale)


def study_method(cases, fs, *, latitude_deg=None) -> StudyReport:
    """The study's closed form alone (docs/method.md §2.2): pair biases and gains.

    The same validation as :func:`rate_table`, complete cw/ccw pairs required.
    Samples in rad/s.
    """
    return rate_table(cases, fs, latitude_deg=latitude_deg, require_pairs=True).study


# The words of a check count cases from 1, as a procedure's steps do; `subject`
# keeps the 0-based field path of the request (cases[0] is case 1).
def _checks(cases, pairs, v_within, var_case, lev, omega, wobble, wobble_floor, leak, sigma_case, latitude_deg,
            steady_limit, symmetry_limit_ppm, nonlinearity_limit_ppm, residual_limit, dof):
    out = []
    # Table rate steady, per case (a capture-quality check, like stillness per face).
    for c in cases:
        lim = max(steady_limit * omega[c.index], wobble_floor[c.index])
        ok = wobble[c.index] <= lim
        out.append(Check(
            "table_steady", bool(ok),
            (f"case {c.index + 1} ({Case(c.roll_deg, c.pitch_deg, c.rpm, c.direction).label}): table rate wobble "
             f"{wobble[c.index]:.3g} rad/s ({wobble[c.index] / omega[c.index] * 100:.2f} % of the rate) "
             f"{'<=' if ok else '>'} {lim:.3g} rad/s" + ("" if ok else "; wait until the table is at speed and retake")),
            subject=f"cases[{c.index}]", value=float(wobble[c.index]), limit=float(lim), severity="error"))

    # Earth rate left in the means of partial revolutions: a warning when it is
    # more than a tenth of the case's own noise (and more than a thousandth of
    # the horizontal rate, i.e. not a whole number of turns to 0.1 %).
    w_h = float(np.max(leak / np.maximum(np.abs(np.sinc([c.revolutions for c in cases])), 1e-300)))
    lims = np.maximum(0.1 * sigma_case.min(axis=1), 1e-3 * w_h)
    worst = int(np.argmax(leak / lims))
    ok = bool(np.all(leak <= lims))
    c = cases[worst]
    where = f"at {latitude_deg:g} deg latitude" if latitude_deg is not None else "latitude unknown: bound"
    need = 60.0 / c.rpm
    out.append(Check(
        "earth_rate_leak", ok,
        (f"case {worst + 1} ({_fmt(c.rpm)} rpm): {c.revolutions:.2f} revolutions; the horizontal Earth rate ({where}) "
         f"leaks up to {leak[worst]:.2g} rad/s ({leak[worst] * 180 / math.pi * 3600:.2g} deg/h) into the mean, "
         f"{'within' if ok else 'more than'} {lims[worst]:.2g} rad/s (a tenth of the case's noise)"
         + ("" if ok else f"; capture whole revolutions (multiples of {need:g} s at {_fmt(c.rpm)} rpm)")),
        subject=f"cases[{worst}]", value=float(leak[worst]), limit=float(lims[worst]), severity="warning"))

    # Studentized residuals (mean - model over its noise, leverage-corrected).
    if dof > 0:
        # Externally studentized: the between-case variance is re-estimated
        # without the case tested, so one bad case cannot hide by inflating it.
        res = np.array([c.residual for c in cases])
        h = np.minimum(lev, 1.0 - 1e-12)[:, None]
        tau2 = var_case[0] - v_within[0]
        if dof > 1:
            rss = np.sum(res**2, axis=0)
            expl = np.sum((1.0 - h) * v_within, axis=0)
            tau2 = np.maximum(0.0, (rss - res**2 / (1.0 - h) - (expl - (1.0 - h) * v_within)) / (dof - 1))
        # Floor at rounding level (1e-12 of the rate) so noise-free input tests nothing.
        floor = (1e-12 * np.array([np.linalg.norm(c.reference) for c in cases]))[:, None] ** 2
        den = np.sqrt(np.maximum(v_within + tau2, floor) * (1.0 - h))
        z = res / den
        i, k = np.unravel_index(int(np.argmax(np.abs(z))), z.shape)
        ok = bool(np.abs(z).max() <= residual_limit)
        out.append(Check(
            "residuals", ok,
            (f"largest case residual: case {i + 1} axis {AXES[k]}, {cases[i].residual[k]:.3g} rad/s = "
             f"{abs(z[i, k]):.2f} sigma {'<=' if ok else '>'} {residual_limit:g}"
             + ("" if ok else "; that case does not fit the others: check its rpm, direction and mounting, or retake")),
            subject=f"cases[{i}]", value=float(abs(z[i, k])), limit=float(residual_limit), severity="warning"))
    else:
        out.append(Check("residuals", True, "no redundant case: residuals are zero by construction and the "
                                            "uncertainty holds within-case noise only", severity="warning"))

    # CW/CCW symmetry and nonlinearity, per axis. Both hold a systematic effect
    # against the cases' own noise (within-case variance only: the between-case
    # scatter would contain the very effect tested).
    for a in AXES:
        k = AXES.index(a)
        ps = [p for p in pairs if p.axis == a]
        if not ps:
            continue
        sym = _asymmetry(ps, cases, v_within, k)
        if sym is not None:
            asym, sig = sym
            lim = max(symmetry_limit_ppm * 1e-6, 3.0 * sig)
            ok = abs(asym) <= lim
            out.append(Check(
                "cw_ccw_symmetry", bool(ok),
                (f"axis {a}: gain for positive minus negative rates {asym * 1e6:.0f} ppm (from the pair half-sums "
                 f"growing with the rate), {'within' if ok else 'beyond'} {lim * 1e6:.0f} ppm "
                 f"({symmetry_limit_ppm:g} ppm or 3 sigma of noise)"),
                subject=a, value=float(abs(asym) * 1e6), limit=float(lim * 1e6), severity="warning"))
        if len({p.rpm for p in ps}) >= 2:
            gains = np.array([p.gain for p in ps])
            sig = np.array([math.sqrt(v_within[p.cw, k] + v_within[p.ccw, k])
                            / abs(cases[p.ccw].reference[k] - cases[p.cw].reference[k]) for p in ps])
            hi, lo = int(np.argmax(gains)), int(np.argmin(gains))
            spread = float(gains[hi] - gains[lo])
            floor = 3.0 * math.hypot(sig[hi], sig[lo])
            lim = max(nonlinearity_limit_ppm * 1e-6, floor)
            ok = spread <= lim
            out.append(Check(
                "scale_nonlinearity", bool(ok),
                (f"axis {a}: gains {gains.min():.6f} to {gains.max():.6f} over {_fmt(min(p.rpm for p in ps))} to "
                 f"{_fmt(max(p.rpm for p in ps))} rpm, spread {spread * 1e6:.0f} ppm "
                 f"{'<=' if ok else '>'} {lim * 1e6:.0f} ppm ({nonlinearity_limit_ppm:g} ppm or 3 sigma of noise)"),
                subject=a, value=spread * 1e6, limit=lim * 1e6, severity="warning"))
    return out


def _asymmetry(pairs, cases, v_within, k):
    """Gain for positive minus gain for negative rates on axis k, with its sigma.

    A gyro with gains ``g+`` and ``g-`` reads ``b + g+ r`` and ``b - g- r`` for
    rates ``+r`` and ``-r``, so a pair's half-sum is ``b + (g+ - g-) r / 2``:
    per mounting, the half-sums along k are regressed (weighted) on
    ``r = |Omega u_k|``; ``2 x slope`` is the asymmetry. The mountings' slopes
    are combined by inverse variance. None when no mounting has two rates.
    """
    groups: dict = {}
    for p in pairs:
        groups.setdefault((p.roll_deg, p.pitch_deg), []).append(p)
    num = den = 0.0
    for ps in groups.values():
        if len({p.rpm for p in ps}) < 2:
            continue
        r = np.array([abs(cases[p.ccw].reference[k] - cases[p.cw].reference[k]) / 2.0 for p in ps])
        h = np.array([p.bias[k] for p in ps])
        var = np.array([(v_within[p.cw, k] + v_within[p.ccw, k]) / 4.0 for p in ps])
        w = 1.0 / np.maximum(var, 1e-30)  # noise-free input: equal weights
        rb = np.sum(w * r) / np.sum(w)
        sxx = np.sum(w * (r - rb) ** 2)
        slope = np.sum(w * (r - rb) * h) / sxx
        var_a = 4.0 / sxx  # var(2 slope)
        num += 2.0 * slope / var_a
        den += 1.0 / var_a
    if den == 0.0:
        return None
    return num / den, math.sqrt(1.0 / den)
