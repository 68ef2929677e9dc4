"""Accelerometer calibration from static positions: six faces, and an ellipsoid fit.

Error model (docs/conventions.md §3, docs/method.md §2.1)::

    measured = bias + matrix @ true,    matrix = diag(scale) @ misalignment

with a unit-diagonal misalignment (element (i, j): the share of axis j seen by
sensor i). Correction: ``true = inv(matrix) @ (measured - bias)``.

Six faces (:func:`six_face`): the unit rests with each sensor axis up and then
down (labels ``+x -x +y -y +z -z`` name the axis that points UP). With ``u``
the label's up vector the true specific force is ``g u`` (an axis that points
up reads +g), so the face means are ``mean(k) = bias + g matrix u_k``.

Ellipsoid (:func:`ellipsoid_fit`): nine or more static positions in unknown
orientations; only ``|true| = g`` is used.

Everything is SI (m/s^2), or counts when the caller passes counts; the result
is then in counts per m/s^2 (bias in counts).

References
----------
* docs/method.md §2.1 and its sources [9]-[12]: the six-face closed form.
* A. D. Sokal, "Monte Carlo methods in statistical mechanics: foundations and
  new algorithms" (1997), sec. 3: integrated autocorrelation time, automatic
  windowing.
* JCGM 100:2008 (GUM), G.4: Welch-Satterthwaite effective degrees of freedom.
* D. Tedaldi, A. Pretto, E. Menegatti, "A robust and easy to implement method
  for IMU calibration without external equipments", ICRA 2014: the ellipsoid
  (|f| = g) model with an upper-triangular misalignment.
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
from .units import check_accel_units, accel_to_si

fft = lazy("scipy.fft")  # loaded at first use: a server's start never calls it (core/lazy.py)
optimize = lazy("scipy.optimize")  # loaded at first use: a server's start never calls it (core/lazy.py)

__all__ = [
    "GX3_25_ACCEL_BIAS_INSTABILITY",
    "StillnessLimits",
    "FaceSummary",
    "Uncertainty",
    "SixFaceResult",
    "EllipsoidResult",
    "identify_face",
    "six_face",
    "ellipsoid_fit",
]

FACES = earth.FACES
_AXES = "xyz"

#: In-run bias stability of the 3DM-GX3-25 accelerometers (data sheet 0.04 mg),
#: m/s^2, 1 sigma. A drift this slow is invisible inside one face capture but
#: moves each face's mean; it enters the stated uncertainty as a type-B term.
GX3_25_ACCEL_BIAS_INSTABILITY = 0.04e-3 * earth.G0

#: Sokal's window constant: the autocorrelation sum stops at the first lag M
#: with M >= C * tau_int(M) (Sokal 1997, "Monte Carlo methods in statistical
#: mechanics", sec. 3); 5 keeps the truncation bias below exp(-5) for an
#: exponential correlation.
_SOKAL_C = 5.0
#: Floor on the degrees of freedom of a stated sigma (Student-t variance
#: nu/(nu-2) needs nu > 2; 3 caps the inflation at sqrt(3)).
_NU_MIN = 3.0


# --------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------


def _lst(a):
    """JSON-ready: ndarray -> nested lists of float; NaN/inf -> None."""
    a = np.asarray(a, dtype=float)
    if a.ndim == 0:
        v = float(a)
        return v if math.isfinite(v) else None
    return [_lst(x) for x in a]


@dataclass(frozen=True)
class StillnessLimits:
    """Limits a static capture is held to (accelerometer, m/s^2 per axis).

    For counts the limits are scaled by the data's own counts per m/s^2
    (the median face magnitude over g).

    Attributes
    ----------
    noise_std : float
        Largest per-axis sample standard deviation, m/s^2. The GX3-25's white
        noise is 80 ug/sqrt(Hz): 80e-6 g x sqrt(200 Hz) = 1.1 mg = 0.011 m/s^2
        per sample at 200 Hz (0.025 at 1 kHz). A hand-held unit shows the
        physiological tremor (8-12 Hz) of 10-100 mg. 0.05 m/s^2 (5 mg) sits
        4.5x above the sensor at 200 Hz and well below a hand.
    drift : float
        Largest change of the per-axis mean from the first to the last third
        of the capture, m/s^2. 0.02 m/s^2 is a tilt change of 0.12 deg
        (g sin 0.12 deg); a unit that settles or is nudged moves by degrees.
    drift_sigmas : float
        The drift limit is never tighter than this many standard errors of the
        first-minus-last-third difference (from the measured, possibly
        correlated, noise), so a short noisy capture is not a false alarm.
    min_seconds : float
        Shortest capture, s. One second averages the white noise of a GX3-25
        down to 1.1 mg / sqrt(200) = 0.08 mg, below its 0.04 mg x 2 in-run
        stability band, and spans several periods of any hand tremor.
    min_samples : int
        Fewest samples whatever the rate: the drift check compares thirds
        (>= 16 samples each) and the autocorrelation window needs a few tens
        of lags.
    placement_warning_deg : float
        Warn when the faces disagree by more than this placement scatter
        (1 sigma, deg): a lab cube is good to ~0.05 deg, a hand-placed unit on
        a flat table to a few tenths.
    """

    noise_std: float = 0.05
    drift: float = 0.02
    drift_sigmas: float = 5.0
    min_seconds: float = 1.0
    min_samples: int = 50
    placement_warning_deg: float = 1.0

    def to_dict(self) -> dict:
        return {k: float(getattr(self, k)) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class FaceSummary:
    """What one static capture showed.

    Attributes
    ----------
    label : str
        The label it was given (the axis that points up).
    n : int
        Samples.
    mean, std : (3,) arrays
        Per-axis mean and sample standard deviation (data units).
    drift : (3,) array
        Mean of the last third minus mean of the first third.
    expected : (3,) array
        ``bias + matrix @ (g u)``: what the fitted model predicts.
    ideal : (3,) array
        ``g u``: what an ideal sensor would read.
    identified : str
        The label the data show: the axis with the largest |mean - centre|
        and its sign, centre = the mean of the six face means (see
        :func:`identify_face`).
    tilt_deg : float
        Angle between ``mean - centre`` and that axis, deg.
    """

    label: str
    n: int
    mean: np.ndarray
    std: np.ndarray
    drift: np.ndarray
    expected: np.ndarray
    ideal: np.ndarray
    identified: str
    tilt_deg: float

    def to_dict(self) -> dict:
        return {
            "label": self.label,
            "n": int(self.n),
            "mean": _lst(self.mean),
            "std": _lst(self.std),
            "drift": _lst(self.drift),
            "expected": _lst(self.expected),
            "ideal": _lst(self.ideal),
            "identified": self.identified,
            "tilt_deg": float(self.tilt_deg),
        }


@dataclass(frozen=True)
class Uncertainty:
    """1-sigma uncertainties, same shapes as the estimates."""

    bias: np.ndarray
    matrix: np.ndarray
    scale: np.ndarray | None = None
    misalignment: np.ndarray | None = None

    def to_dict(self) -> dict:
        d = {"bias": _lst(self.bias), "matrix": _lst(self.matrix)}
        if self.scale is not None:
            d["scale"] = _lst(self.scale)
        if self.misalignment is not None:
            d["misalignment"] = _lst(self.misalignment)
        return d


@dataclass(frozen=True)
class EllipsoidResult:
    """Bias and upper-triangular matrix from an ellipsoid fit (see :func:`ellipsoid_fit`).

    Attributes
    ----------
    bias : (3,) array
    matrix : (3, 3) array
        Upper triangular ``T`` with a positive diagonal.
    uncertainty : Uncertainty
        1 sigma of ``bias`` and ``matrix`` (NaN, None in JSON, with fewer
        than 10 positions: no residual degrees of freedom).
    residual_rms : float
        RMS of ``|inv(T) (m - b)| - g`` over the positions (data units of g).
    positions : int
    dof : int
        Residual degrees of freedom, ``positions - 9``.
    gravity : float
    checks : tuple of Check
    frame : str
        Which sensor axis defines which frame axis.
    """

    bias: np.ndarray
    matrix: np.ndarray
    uncertainty: Uncertainty
    residual_rms: float
    positions: int
    dof: int
    gravity: float
    checks: tuple = ()
    frame: str = ("z along the z accelerometer's sensitive axis; y perpendicular to it in the plane of the "
                  "y and z sensitive axes; x completes a right-handed frame")

    def correct(self, samples):
        """``true = inv(T) @ (measured - bias)`` in the fit's frame, (n, 3) or (3,)."""
        return _correct(samples, self.bias, self.matrix)

    def to_dict(self) -> dict:
        return {
            "method": "ellipsoid",
            "bias": _lst(self.bias),
            "matrix": _lst(self.matrix),
            "uncertainty": self.uncertainty.to_dict(),
            "residual_rms": float(self.residual_rms),
            "positions": int(self.positions),
            "dof": int(self.dof),
            "gravity": float(self.gravity),
            "checks": [c.to_dict() for c in self.checks],
            "frame": self.frame,
        }


@dataclass(frozen=True)
class SixFaceResult:
    """Six-face accelerometer calibration.

    Attributes
    ----------
    method : str
        ``"closed-form"`` (docs/method.md §2.1) or ``"least-squares"``.
    bias : (3,) array
    matrix : (3, 3) array
        ``diag(scale) @ misalignment``.
    scale : (3,) array
        ``diag(matrix)``.
    misalignment : (3, 3) array
        ``diag(1 / scale) @ matrix`` (unit diagonal).
    uncertainty : Uncertainty
        1 sigma of bias, matrix, scale and misalignment (see :func:`six_face`).
    checks : tuple of Check
    gravity : float
        m/s^2 used for ``g``.
    gravity_source : str or None
        ``"given"``, ``"model"`` or ``"standard"`` (from ``earth.resolve_gravity``).
    faces : dict of label -> FaceSummary
    residual_rms : float
        RMS over faces and axes of ``mean - expected`` (data units).
    placement_deg : float
        Placement scatter of the faces the residuals show (1 sigma, deg).
    correlation_samples : (3,) array
        Integrated autocorrelation time of the within-face noise per axis, in
        samples (1 = white); the effective sample count of a face is n / this.
    dof : float
        Degrees of freedom of the between-face estimate (residual-based).
    ellipsoid : EllipsoidResult or None
        When extra positions were given.
    """

    method: str
    bias: np.ndarray
    matrix: np.ndarray
    scale: np.ndarray
    misalignment: np.ndarray
    uncertainty: Uncertainty
    checks: tuple
    gravity: float
    gravity_source: str | None
    faces: dict
    residual_rms: float
    placement_deg: float = 0.0
    correlation_samples: np.ndarray = field(default_factory=lambda: np.ones(3))
    dof: float = float("inf")
    ellipsoid: EllipsoidResult | None = None

    def correct(self, samples):
        """``true = inv(matrix) @ (measured - bias)`` for (n, 3) or (3,) samples."""
        return _correct(samples, self.bias, self.matrix)

    def to_dict(self) -> dict:
        return {
            "method": self.method,
            "bias": _lst(self.bias),
            "matrix": _lst(self.matrix),
            "scale": _lst(self.scale),
            "misalignment": _lst(self.misalignment),
            "uncertainty": self.uncertainty.to_dict(),
            "checks": [c.to_dict() for c in self.checks],
            "gravity": float(self.gravity),
            "gravity_source": self.gravity_source,
            "faces": {k: v.to_dict() for k, v in self.faces.items()},
            "residual_rms": float(self.residual_rms),
            "placement_deg": float(self.placement_deg),
            "correlation_samples": _lst(self.correlation_samples),
            "dof": _lst(self.dof),
            "ellipsoid": None if self.ellipsoid is None else self.ellipsoid.to_dict(),
        }


def _correct(samples, bias, matrix):
    s = np.asarray(samples, dtype=float)
    return np.linalg.solve(matrix, (s - bias).T).T if s.ndim == 2 else np.linalg.solve(matrix, s - bias)


# --------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------


def _as_samples(value, fld, fs=None, limits=None):
    """(n, 3) finite float array, long enough; InputError naming ``fld`` otherwise."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(fld, "must be a list of [ax, ay, az] rows of numbers") from None
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(fld, f"must be a list of [ax, ay, az] rows (shape (n, 3)); got shape {a.shape}")
    bad = ~np.isfinite(a)
    if bad.any():
        row = int(np.argwhere(bad)[0, 0])
        raise InputError(fld, f"{int(bad.any(axis=1).sum())} rows contain NaN or infinite values (first: row {row}); "
                              "send only valid samples")
    if fs is not None and limits is not None:
        need = max(int(limits.min_samples), int(math.ceil(limits.min_seconds * fs)))
        if a.shape[0] < need:
            raise InputError(fld, f"{a.shape[0]} samples ({a.shape[0] / fs:.2f} s at {fs:g} Hz) is too short; "
                                  f"capture at least {limits.min_seconds:g} s and at least {limits.min_samples} "
                                  f"samples ({need} samples at {fs:g} Hz)")
    return a


def _check_rate(fs):
    try:
        fs = float(fs)
    except (TypeError, ValueError):
        raise InputError("rate_hz", f"must be a number of samples per second; got {fs!r}") from None
    if not (math.isfinite(fs) and fs > 0):
        raise InputError("rate_hz", f"must be a positive sampling rate in Hz; got {fs}")
    return fs


def _check_gravity(g):
    try:
        g = float(g)
    except (TypeError, ValueError):
        raise InputError("gravity", f"must be a number in m/s^2; got {g!r}") from None
    if not (math.isfinite(g) and 9.7 <= g <= 9.9):
        # Surface gravity spans 9.76..9.84 m/s^2 (equator to pole, sea level to 10 km).
        raise InputError("gravity", f"{g} m/s^2 is not a gravity on Earth; give the local value "
                                    "(9.78..9.83 m/s^2) or omit it to use the model")
    return g


def _check_labels(faces):
    if not isinstance(faces, Mapping):
        raise InputError("faces", f"must map each of {' '.join(FACES)} to its samples")
    keys = [str(k) for k in faces]
    missing = [f for f in FACES if f not in keys]
    unknown = [k for k in keys if k not in FACES]
    if missing or unknown:
        parts = []
        if missing:
            parts.append(f"missing {' '.join(missing)}")
        if unknown:
            parts.append(f"unknown {' '.join(repr(u) for u in unknown)}")
        raise InputError("faces", f"{'; '.join(parts)}; send exactly the six faces {' '.join(FACES)} "
                                  "(the label names the axis that points up)")


# --------------------------------------------------------------------------
# Face identification, stillness, noise
# --------------------------------------------------------------------------


def identify_face(mean, offset=None):
    """The label the data show, and the tilt from that axis.

    Parameters
    ----------
    mean : (3,) array
        Mean specific force of a static capture (an axis that points up reads +g).
    offset : (3,) array, optional
        Subtracted first: :func:`six_face` passes the mean of the six face
        means (the bias estimate, whatever the labels), so raw counts with a
        large zero offset (e.g. an unsigned ADC) are identified too.

    Returns
    -------
    label : str
        ``"+x"`` ... ``"-z"``: the axis with the largest |mean - offset| and its sign.
    tilt_deg : float
        Angle between ``mean - offset`` and that axis, deg.
    """
    m = np.asarray(mean, dtype=float)
    if offset is not None:
        m = m - np.asarray(offset, dtype=float)
    a = int(np.argmax(np.abs(m)))
    label = ("+" if m[a] >= 0 else "-") + _AXES[a]
    other = np.delete(m, a)
    # atan2 keeps precision for small tilts, where acos(|m_a|/|m|) would not.
    tilt = math.degrees(math.atan2(float(np.linalg.norm(other)), abs(float(m[a]))))
    return label, tilt


def _face_acov(a, max_lag, mean):
    """Lag products of one de-meaned face: (sum over lags 0..max_lag (max_lag+1, 3), pair counts)."""
    x = (a - mean).T.copy()  # (3, n): FFT along contiguous rows
    n = x.shape[1]
    nfft = fft.next_fast_len(n + max_lag, real=True)  # no wrap-around up to max_lag
    fx = fft.rfft(x, nfft, axis=1)
    prod = fft.irfft(fx.real**2 + fx.imag**2, nfft, axis=1)[:, : max_lag + 1].T
    return prod, n - np.arange(max_lag + 1, dtype=float)


def _noise_from_acov(prod, pairs, n_mean):
    """Per-axis variance and integrated autocorrelation time from pooled lag products.

    The within-face noise of a real unit is not white (the GX3-25's onboard
    moving average, anti-alias filters, slow bias wander), so the variance of
    a face mean is ``var * tau / n``, not ``var / n``: ``n / tau`` is the
    effective sample count. ``tau = 1 + 2 sum_{t=1..M} rho(t)`` from the
    autocovariance pooled over the faces (each face de-meaned, lag t
    normalised by its n - t products), with Sokal's automatic window (the
    smallest M with M >= 5 tau(M)).

    Removing each face's mean biases every lag by -var tau / n, which matters
    when the capture is only a few correlation times long; to first order
    ``E[tau_hat] = tau (1 - (2M + 1 - tau_hat) / n)`` and
    ``E[var_hat] = var (1 - tau / n)``, and both are undone (for white noise
    this is Bessel's n / (n - 1)). Floored at 1: a still sensor's noise is white
    or positively correlated; less is sampling noise.
    """
    acov = prod / pairs[:, None]
    max_lag = acov.shape[0] - 1
    var = acov[0].copy()
    tau = np.ones(3)
    lags = np.arange(1, max_lag + 1)
    for i in range(3):
        if var[i] <= 0:
            continue
        t = 1.0 + 2.0 * np.cumsum(acov[1:, i] / var[i])
        ok = np.nonzero(lags >= _SOKAL_C * t)[0]
        m = int(ok[0]) if ok.size else max_lag - 1
        # Undo the mean-removal bias (at most a factor 2: beyond it the capture
        # is too short for its correlation and the residual term takes over).
        tau[i] = t[m] / max(1.0 - (2 * (m + 1) + 1 - t[m]) / n_mean, 0.5)
    tau = np.maximum(tau, 1.0)
    var = var / np.maximum(1.0 - tau / n_mean, 0.5)
    return var, tau


def _pooled_noise(arrays, means):
    """Per-face and pooled noise.

    Returns ``(each, pooled, std)``: ``(var, tau)`` per face, ``(var, tau)``
    pooled over the faces, and each face's per-axis sample standard deviation.
    See :func:`_noise_from_acov` for the estimator.
    """
    max_lag = max(1, min(a.shape[0] for a in arrays) // 3)
    parts = [_face_acov(a, max_lag, m) for a, m in zip(arrays, means)]
    each = [_noise_from_acov(p, q, a.shape[0]) for (p, q), a in zip(parts, arrays)]
    std = [np.sqrt(p[0] / max(a.shape[0] - 1, 1)) for (p, _), a in zip(parts, arrays)]
    prod = sum(p for p, _ in parts)
    pairs = sum(q for _, q in parts)
    n_mean = sum(a.shape[0] for a in arrays) / len(arrays)
    return each, _noise_from_acov(prod, pairs, n_mean), std


def _stillness(label, a, std, limits, k_units, unit_name, noise_ref):
    """Noise and drift checks for one face; InputError if the unit moved.

    ``noise_ref`` is ``var * tau`` per axis, the median over the faces of each
    face's own estimate (so one face that moved does not loosen its own limit).
    """
    n = a.shape[0]
    third = n // 3
    drift = a[-third:].mean(axis=0) - a[:third].mean(axis=0)
    fld = f"faces.{label}"
    scale_note = "" if k_units == 1.0 else f" ({unit_name}; limits scaled by {k_units:.4g} {unit_name} per m/s^2)"
    noise_lim = limits.noise_std * k_units
    i = int(np.argmax(std))
    if std[i] > noise_lim:
        raise InputError(fld, f"the unit moved during capture ({_AXES[i]} std {std[i]:.4g} > {noise_lim:.4g} "
                              f"{unit_name}{scale_note}); hold it still and retake")
    # Standard error of the difference of two third-means of correlated noise.
    se = np.sqrt(2.0 * noise_ref / max(third, 1))
    drift_lim = np.maximum(limits.drift * k_units, limits.drift_sigmas * se)
    ratio = np.abs(drift) / drift_lim
    j = int(np.argmax(ratio))
    if ratio[j] > 1.0:
        raise InputError(fld, f"the unit moved during capture ({_AXES[j]} mean changed by {abs(drift[j]):.4g} "
                              f"{unit_name} from the first to the last third > {drift_lim[j]:.4g} "
                              f"{unit_name}{scale_note}); hold it still and retake")
    checks = (
        Check("stillness_noise", True, f"largest per-axis std {std[i]:.4g} {unit_name} <= {noise_lim:.4g} "
                                       f"{unit_name}", subject=label, value=float(std[i]), limit=float(noise_lim)),
        Check("stillness_drift", True, f"largest first-to-last-third change {abs(drift[j]):.4g} {unit_name} "
                                       f"<= {drift_lim[j]:.4g} {unit_name}", subject=label,
              value=float(abs(drift[j])), limit=float(drift_lim[j])),
    )
    return std, drift, checks


# --------------------------------------------------------------------------
# Six faces
# --------------------------------------------------------------------------


def _design(gravity):
    """Rows ``[1, g u_k]`` for the faces in ``FACES`` order: ``mean_i(k) = X_k . (b_i, M_i.)``."""
    u = np.array([earth.FACE_UP[f] for f in FACES])
    return np.hstack([np.ones((6, 1)), gravity * u]), u


def _identify_faces(means: np.ndarray, checks: list) -> dict:
    """``{label: (identified label, tilt_deg)}`` of the six face means; an InputError for a face that is not up."""
    idents = {}
    centre = means.mean(axis=0)  # = the bias estimate for any labelling of six distinct faces
    for f, m in zip(FACES, means):
        label, tilt = identify_face(m, centre)
        if label != f:
            raise InputError(f"faces.{f}", f"the data show {label} up (tilt {tilt:.1f} deg from that axis); "
                                           f"turn the unit so {f} points up, or relabel")
        idents[f] = (label, tilt)
        checks.append(Check("face_label", True, f"the data show {label} up, {tilt:.2f} deg from the axis",
                            subject=f, value=tilt))
    return idents


def _face_mean_uncertainty(X, A, u, means, counts, var, tau, matrix, *, beta, g_data):
    """1-sigma :class:`Uncertainty`, placement variance ``t2`` and the least degrees of freedom of a six-face fit.

    ``theta_i = A mean_i`` per sensor axis i (``A`` (4, 6) from the design ``X``,
    ``u`` (6, 3) the up vectors), face-mean variances ``V_ik = s_i^2 tau_i / n_k +
    beta^2 + t^2 P_ik`` with ``t^2`` from the between-face residual, the
    second-order tilt term on the diagonal, Welch-Satterthwaite degrees of
    freedom and the Student-t inflation: the derivation is in :func:`six_face`.
    ``beta`` and ``g_data`` are the bias instability and gravity in the data's
    units (m/s^2 or counts).
    """
    P = 1.0 - np.abs(u)  # (6, 3): face k perpendicular to axis i
    beta2 = beta**2
    V0 = var[None, :] * tau[None, :] / counts[:, None] + beta2  # (6, 3)
    R = np.eye(6) - X @ A
    resid = R @ means  # (6, 3)
    d = np.einsum("kj,kj->j", R, R)  # diag(R'R)
    S = float(np.sum(resid**2))
    c = float(np.sum(d[:, None] * P))
    t2 = max(0.0, (S - float(np.sum(d[:, None] * V0))) / c)
    V = V0 + t2 * P
    # Second order: a face tilted by d reads g cos|d| ~ g (1 - |d|^2 / 2) on its up
    # axis, |d|^2 ~ sigma_t^2 chi2_2, so M_ii is low by sigma_t^2 on average with a
    # spread sigma_t^2 / sqrt(2): mean square 1.5 sigma_t^4 M_ii^2 (sigma_t in rad).
    sig_t2_rad = t2 / g_data**2
    second = np.zeros((3, 4))
    for i in range(3):
        second[i, 1 + i] = 1.5 * sig_t2_rad**2 * matrix[i, i] ** 2

    # Spread of t2 that the placement itself brings: Var(S) of the Gaussian
    # quadratic form (2 sum_i tr((R V_i R')^2)) minus its value without placement.
    def var_s(vv):
        return sum(2.0 * np.trace(((R * vv[:, i]) @ R.T) @ ((R * vv[:, i]) @ R.T)) for i in range(3))

    var_t2 = (var_s(V) - var_s(V0)) / c**2
    cov = np.empty((3, 4, 4))
    dof = np.full((3, 4), np.inf)
    for i in range(3):
        Ci = (A * V[:, i]) @ A.T + np.diag(second[i])
        share = (A**2) @ P[:, i]  # placement share per parameter, per unit t2
        # Welch-Satterthwaite: nu = var^2 / sum(u_c^4 / nu_c), the placement part
        # u_c^2 = share t2 (+ second) with Var(u_c^2) = (share + 2 second / t2)^2 Var(t2).
        with np.errstate(divide="ignore", invalid="ignore"):
            slope = share + np.where(t2 > 0, 2.0 * second[i] / t2, 0.0)
            nu = np.diag(Ci) ** 2 / (slope**2 * var_t2 / 2.0)
        nu = np.where(np.isnan(nu), np.inf, np.maximum(nu, _NU_MIN))
        infl = np.ones(4)
        fin = np.isfinite(nu)
        infl[fin] = np.sqrt(nu[fin] / (nu[fin] - 2.0))  # Student-t standard deviation
        cov[i] = Ci * np.outer(infl, infl)
        dof[i] = nu
    sig_bias = np.sqrt(cov[:, 0, 0])
    sig_matrix = np.sqrt(np.array([np.diag(cov[i])[1:] for i in range(3)]))
    sig_scale = np.diag(sig_matrix).copy()
    sig_mis = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            if i == j:
                continue
            mii, mij = matrix[i, i], matrix[i, j]
            g_ = np.array([-mij / mii**2, 1.0 / mii])  # d(M_ij/M_ii)/d(M_ii, M_ij)
            sub = cov[i][np.ix_([1 + i, 1 + j], [1 + i, 1 + j])]
            sig_mis[i, j] = math.sqrt(max(float(g_ @ sub @ g_), 0.0))
    return (Uncertainty(bias=sig_bias, matrix=sig_matrix, scale=sig_scale, misalignment=sig_mis), t2,
            float(np.min(dof)))


def _extra_ellipsoid(extra, means, fs, limits, units, gravity) -> EllipsoidResult:
    """The :func:`ellipsoid_fit` of the six face means and the ``extra`` positions (errors name ``extra``)."""
    if isinstance(extra, np.ndarray) and extra.ndim == 2 and extra.shape[1] == 3:
        extra = list(extra)
    if not isinstance(extra, Sequence) and not isinstance(extra, np.ndarray):
        raise InputError("extra", "must be a list of static captures ((n, 3) samples) or means ([ax, ay, az])")
    ext = [_position_mean(e, f"extra.{n_}", fs, limits) for n_, e in enumerate(extra)]
    if units is not None:
        ext = [accel_to_si(e, units) for e in ext]
    if len(ext) < 3:
        raise InputError("extra", f"{len(ext)} extra positions + the 6 faces cannot determine the ellipsoid's "
                                  "9 unknowns; add at least 3 (6 or more for a usable uncertainty), or none")
    try:
        return ellipsoid_fit(list(means) + ext, gravity=gravity)
    except InputError as e:
        raise InputError("extra", e.message) from None


def six_face(faces, fs, *, gravity=earth.G0, limits=StillnessLimits(), extra=None, method="closed-form",
             units=None, bias_instability=GX3_25_ACCEL_BIAS_INSTABILITY, gravity_source=None) -> SixFaceResult:
    """Six-face accelerometer calibration with a stated 1-sigma uncertainty.

    Estimate (docs/method.md §2.1 [9]-[12])
        ``"closed-form"``: column j of ``matrix`` is
        ``(mean(j up) - mean(j down)) / (2 g)``; ``bias`` is the mean of the
        three up/down half-sums ``(mean(j up) + mean(j down)) / 2``.
        ``"least-squares"``: ordinary least squares of
        ``sample = bias + matrix @ (g u_k)`` over all samples of all faces,
        which reduces to the face means weighted by their sample counts
        (``theta = (X' N X)^-1 X' N mean``, X rows ``[1, g u_k']``,
        N = diag(n_k)). The six-face design is orthogonal (``X'X =
        diag(6, 2g^2, 2g^2, 2g^2)``), so with equal counts it is exactly the
        closed form. Then ``scale = diag(matrix)`` and ``misalignment =
        diag(1/scale) @ matrix`` (docs/conventions.md §3).

    Uncertainty
        Both estimates are linear in the face means, ``theta_i = A mean_i``
        per sensor axis i, so ``Cov(theta_i) = A V_i A'`` with ``V_i`` the
        diagonal of face-mean variances::

            V_ik = s_i^2 tau_i / n_k + beta^2 + t^2 P_ik

        * ``s_i^2 tau_i / n_k``: within-face noise with the effective sample
          count ``n_k / tau_i`` (``tau_i`` the integrated autocorrelation time
          of the pooled within-face noise, Sokal's window), because the
          GX3-25's scatter is not white and ``std / sqrt(n)`` is too small;
        * ``beta = bias_instability``: bias wander slower than a face capture,
          invisible inside it but moving each face's mean (type B, from the
          data sheet);
        * ``t^2 P_ik``: placement error of the faces. A tilt ``d`` of face k
          changes the true vector by ``g d x u_k``, to first order only on the
          two axes perpendicular to up (``P_ik = 1 - |u_k,i|``), with variance
          ``t^2 = (g sigma_tilt)^2``. ``t^2`` is estimated from the
          between-face residual ``r_i = (I - X A) mean_i`` by moments:
          ``t^2 = max(0, (S - E0[S]) / c)``, ``S = sum_i |r_i|^2``,
          ``E[S] = sum_ik d_k V_ik``, ``d = diag(R'R)``, ``c = sum_ik d_k P_ik``.

        Second order, a tilt also shortens the up axis' reading,
        ``g cos|d| ~ g (1 - |d|^2 / 2)``; with ``|d|^2 ~ sigma_tilt^2 chi2_2``
        the diagonal ``M_ii`` is low by ``sigma_tilt^2`` on average with a
        spread ``sigma_tilt^2 / sqrt(2)``, so ``1.5 sigma_tilt^4 M_ii^2`` (a
        mean square: bias and spread) is added to its variance. It matters
        for a hand-placed unit (2 deg: 1.2e-3 in scale), not on a cube.

        ``t^2`` rests on few degrees of freedom (2 residual per axis, about 5
        effectively), so a sigma built from it is Student-t distributed. The
        degrees of freedom per parameter follow Welch-Satterthwaite,
        ``nu = var^2 / (u^4 / nu_t)`` with ``u^2 = a t^2`` the parameter's
        placement share (``a = sum_k A_pk^2 P_ik``) and ``u^4 / nu_t = a^2
        Var(t^2) / 2``; ``Var(t^2)`` is the spread the placement brings to the
        residual quadratic form, ``(Var(S | V) - Var(S | V0)) / c^2`` with
        ``Var(S | V) = 2 sum_i tr((R V_i R')^2)`` (Gaussian quadratic form),
        which tends to the Satterthwaite dof of the placement structure when
        placement dominates and vanishes with it (the clip at zero already
        errs on the safe side there). The stated sigma is the standard
        deviation of that t distribution, ``sigma sqrt(nu / (nu - 2))`` (nu
        >= 3), so that ``(estimate - truth) / sigma`` has unit RMS: a Monte
        Carlo of the GX3-25 model (tests/core/test_calibration.py) gives
        0.86..1.05 per parameter group (it errs high for the bias, whose error
        shares face errors with the residual). Scale and misalignment follow
        by linear propagation (``misalignment_ij = M_ij / M_ii``, with the
        covariance of ``M_ii`` and ``M_ij``).

    Parameters
    ----------
    faces : mapping of label -> (n, 3) array_like
        Exactly ``+x -x +y -y +z -z`` (the axis that points UP), samples in
        m/s^2 (or counts), unless ``units`` says otherwise.
    fs : float
        Sampling rate, Hz (the API's ``rate_hz``).
    gravity : float
        Local gravity, m/s^2 (resolve it with ``earth.resolve_gravity`` and
        pass its source as ``gravity_source``).
    limits : StillnessLimits
    extra : sequence of (n, 3) arrays or (3,) means, optional
        More static positions in any orientation; with the six faces (at least
        nine in all) an :func:`ellipsoid_fit` is reported as ``ellipsoid``.
    method : {"closed-form", "least-squares"}
    units : {"m/s^2", "g", "counts"} or None
        When given, the faces are raw data in these units: their magnitude is
        checked (``units.check_accel_units``) and they are converted once.
        None: already m/s^2 (or counts), not checked.
    bias_instability : float
        In-run bias stability, m/s^2 1 sigma (default: the GX3-25 data sheet;
        0 for a sensor known to have none, e.g. a simulation without it).
    gravity_source : str, optional
        Recorded in the result.

    Returns
    -------
    SixFaceResult

    Raises
    ------
    InputError
        ``faces`` (missing/unknown labels), ``faces.<label>`` (shape, NaN,
        too short, wrong face up, moved), ``rate_hz``, ``gravity``, ``units``,
        ``method``, ``extra.<i>``.
    """
    if method not in ("closed-form", "least-squares"):
        raise InputError("method", f"unknown method {method!r}; use \"closed-form\" or \"least-squares\"")
    fs = _check_rate(fs)
    gravity = _check_gravity(gravity)
    _check_labels(faces)
    data = {f: _as_samples(faces[f], f"faces.{f}", fs, limits) for f in FACES}
    checks = []
    if units is not None:
        checks.append(check_accel_units(data, units, gravity))
        data = accel_to_si(data, units)

    means = np.array([data[f].mean(axis=0) for f in FACES])
    counts = np.array([data[f].shape[0] for f in FACES], dtype=float)

    # Counts per m/s^2 of the data (1 for SI): limits and the type-B term are in m/s^2.
    norm = float(np.median(np.linalg.norm(means - means.mean(axis=0), axis=1)))
    si_like = units in ("m/s^2", "g") or (units is None and 1 / 1.5 <= norm / gravity <= 1.5)
    k_units = 1.0 if si_like else norm / gravity
    unit_name = "m/s^2" if si_like else "counts"

    idents = _identify_faces(means, checks)
    per_face, (var, tau), stds = _pooled_noise([data[f] for f in FACES], means)
    noise_ref = np.median([v * t for v, t in per_face], axis=0)
    stats = {}
    for n_, f in enumerate(FACES):
        std, drift, c = _stillness(f, data[f], stds[n_], limits, k_units, unit_name, noise_ref)
        stats[f] = (std, drift)
        checks.extend(c)

    X, u = _design(gravity)
    weights = np.ones(6) if method == "closed-form" else counts
    XtW = X.T * weights
    A = np.linalg.solve(XtW @ X, XtW)  # (4, 6): theta_i = A @ means[:, i]
    theta = A @ means  # (4, 3), column i = (b_i, M_i0, M_i1, M_i2)
    bias = theta[0].copy()
    matrix = theta[1:].T.copy()
    if method == "closed-form":
        # The published form, written out (identical to A @ means; kept literal for the reader).
        ix = {f: n for n, f in enumerate(FACES)}
        matrix = np.column_stack([(means[ix["+" + a]] - means[ix["-" + a]]) / (2.0 * gravity) for a in _AXES])
        bias = np.mean([(means[ix["+" + a]] + means[ix["-" + a]]) / 2.0 for a in _AXES], axis=0)
    scale = np.diag(matrix).copy()
    mis = matrix / scale[:, None]

    unc, t2, dof = _face_mean_uncertainty(X, A, u, means, counts, var, tau, matrix,
                                          beta=bias_instability * k_units, g_data=k_units * gravity)
    placement_deg = math.degrees(math.sqrt(t2) / (k_units * gravity))
    checks.append(Check(
        "placement", placement_deg <= limits.placement_warning_deg,
        f"the faces disagree by a placement scatter of {placement_deg:.3f} deg (1 sigma) "
        + ("<=" if placement_deg <= limits.placement_warning_deg else ">")
        + f" {limits.placement_warning_deg:g} deg"
        + ("" if placement_deg <= limits.placement_warning_deg else
           "; rest the unit squarely on a flat surface or use a cube"),
        value=placement_deg, limit=limits.placement_warning_deg, severity="warning"))

    expected = bias[None, :] + gravity * u @ matrix.T
    summaries = {}
    for n_, f in enumerate(FACES):
        std, drift = stats[f]
        summaries[f] = FaceSummary(label=f, n=int(counts[n_]), mean=means[n_], std=std, drift=drift,
                                   expected=expected[n_], ideal=gravity * u[n_], identified=idents[f][0],
                                   tilt_deg=idents[f][1])
    residual_rms = float(np.sqrt(np.mean((means - expected) ** 2)))

    ell = None if extra is None else _extra_ellipsoid(extra, means, fs, limits, units, gravity)

    return SixFaceResult(
        method=method, bias=bias, matrix=matrix, scale=scale, misalignment=mis,
        uncertainty=unc,
        checks=tuple(checks), gravity=gravity, gravity_source=gravity_source, faces=summaries,
        residual_rms=residual_rms, placement_deg=placement_deg, correlation_samples=tau,
        dof=dof, ellipsoid=ell,
    )


# --------------------------------------------------------------------------
# Ellipsoid
# --------------------------------------------------------------------------

_TRIU = np.triu_indices(3)


def _position_mean(value, fld, fs=None, limits=None):
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(fld, "must be (n, 3) samples or an [ax, ay, az] mean of numbers") from None
    if a.ndim == 1:
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise InputError(fld, f"a mean must be three finite numbers [ax, ay, az]; got shape {a.shape}")
        return a
    return _as_samples(a, fld, fs, limits).mean(axis=0)


def _unpack(p):
    T = np.zeros((3, 3))
    T[_TRIU] = p[3:]
    return p[:3], T


def ellipsoid_fit(positions, *, gravity=earth.G0, fs=None, limits=None) -> EllipsoidResult:
    """Bias and an upper-triangular matrix from static positions: ``|true| = g``.

    Model ``m_k = b + T t_k`` with ``|t_k| = g`` for every position k and
    ``T`` upper triangular with a positive diagonal (9 unknowns). Solved by
    Gauss-Newton/Levenberg-Marquardt (``scipy.optimize.least_squares``) on
    the residuals ``r_k = |inv(T) (m_k - b)| - g``, started from an algebraic
    sphere fit (``|m|^2 = 2 m.b + c``, linear).

    Frame
        Row i of ``T`` is sensor i's sensitive axis (times its scale) in the
        fit's frame. Upper triangular means: row z is ``(0, 0, T_zz)``, so the
        frame's z axis IS the z accelerometer's sensitive axis; row y is
        ``(0, T_yy, T_yz)``, so the frame's y axis lies in the plane of the y
        and z sensitive axes, perpendicular to z; x completes the right-handed
        frame. Gravity's magnitude is all the fit uses, so any rotation of the
        true vectors fits equally well: the misalignment of the sensor triad
        relative to the case is not observable without a reference (a cube or
        fixture whose faces define the case axes, as in :func:`six_face`).
        A six-face ``matrix`` M relates to ``T`` by ``M = T Q`` with Q a
        rotation (the RQ decomposition of M).

    Uncertainty
        ``Cov = s^2 (J'J)^-1`` with J the Jacobian of the residuals at the
        solution and ``s^2 = sum r^2 / (K - 9)`` (K positions); the residual
        variance has K - 9 degrees of freedom, so, as in :func:`six_face`, the
        stated sigma is the Student-t standard deviation
        ``sqrt(Cov) * sqrt(nu / (nu - 2))`` (nu = K - 9 >= 3; with 1 or 2 the
        factor for nu = 3; with none, NaN).

    Parameters
    ----------
    positions : sequence of (n, 3) arrays or (3,) means, or a (K, 3) array of means
        At least nine static positions spread over orientations.
    gravity : float
        m/s^2.
    fs, limits : optional
        When given, sample arrays are also held to the minimum capture length.

    Returns
    -------
    EllipsoidResult

    Raises
    ------
    InputError
        ``positions`` (fewer than nine, or not spread enough to determine the
        nine unknowns), ``positions.<k>`` (shape, NaN).
    """
    gravity = _check_gravity(gravity)
    if isinstance(positions, np.ndarray) and positions.ndim == 2:
        positions = list(positions)
    if not isinstance(positions, (Sequence, np.ndarray)):
        raise InputError("positions", "must be a list of static captures ((n, 3) samples) or means")
    m = np.array([_position_mean(p, f"positions.{k}", fs, limits) for k, p in enumerate(positions)])
    K = m.shape[0]
    if K < 9:
        raise InputError("positions", f"{K} positions cannot determine 9 unknowns (bias 3, matrix 6); "
                                      "capture at least 9 (12 or more for a usable uncertainty) in different "
                                      "orientations")
    # Algebraic sphere fit for the start: |m - b|^2 = rho^2  <=>  |m|^2 = 2 m.b + (rho^2 - |b|^2).
    Z = np.hstack([2.0 * m, np.ones((K, 1))])
    sol, *_ = np.linalg.lstsq(Z, np.sum(m**2, axis=1), rcond=None)
    b0 = sol[:3]
    rho = math.sqrt(max(sol[3] + b0 @ b0, 1e-300))
    p0 = np.concatenate([b0, (rho / gravity) * np.eye(3)[_TRIU]])

    def fun(p):
        b, T = _unpack(p)
        v = np.linalg.solve(T, (m - b).T).T
        return np.linalg.norm(v, axis=1) - gravity

    def jac(p):
        # r = |v| - g, v = inv(T)(m - b): dr/db = -w, dr/dT_pq = -w_p v_q, w = inv(T)' v / |v|.
        b, T = _unpack(p)
        v = np.linalg.solve(T, (m - b).T).T
        w = np.linalg.solve(T.T, (v / np.linalg.norm(v, axis=1, keepdims=True)).T).T
        dT = -(w[:, :, None] * v[:, None, :])[:, _TRIU[0], _TRIU[1]]
        return np.hstack([-w, dT])

    res = optimize.least_squares(fun, p0, jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000)
    p = res.x
    b, T = _unpack(p)
    if np.any(np.diag(T) <= 0):
        raise InputError("positions", "the fit did not converge to a valid matrix; spread the positions over "
                                      "all directions (each axis up and down at least)")
    r = fun(p)
    J = jac(p)
    sv = np.linalg.svd(J, compute_uv=False)
    if sv[-1] <= 1e-9 * sv[0]:
        raise InputError("positions", f"the {K} positions do not determine the 9 unknowns (they are too close to "
                                      "one another); spread them over all directions, each axis up and down")
    dof = K - 9
    checks = []
    if dof == 0:
        cov = np.full((9, 9), np.nan)
    else:
        s2 = float(r @ r) / dof
        nu = max(float(dof), _NU_MIN)
        cov = s2 * np.linalg.inv(J.T @ J) * (nu / (nu - 2.0))
    if dof < 3:
        checks.append(Check("positions", False, f"{K} positions leave {dof} degrees of freedom for the "
                                                f"uncertainty; 12 or more give a usable one", value=K, limit=12,
                            severity="warning"))
    sd = np.sqrt(np.diag(cov))
    sig_T = np.zeros((3, 3))
    sig_T[_TRIU] = sd[3:]
    return EllipsoidResult(bias=b, matrix=T, uncertainty=Uncertainty(bias=sd[:3], matrix=sig_T),
                           residual_rms=float(np.sqrt(np.mean(r**2))), positions=K, dof=dof, gravity=gravity,
                           checks=tuple(checks))
