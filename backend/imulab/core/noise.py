"""Noise parameters of an IMU from the Allan deviation of a static record.

The reading of the curve is the standard one (IEEE Std 952-1997 annex C;
docs/formats.md §3), per axis:

===================  ============  ======================================
term                 slope         value
===================  ============  ======================================
quantization Q       -1            line sqrt(3) Q / tau, read at tau = sqrt(3)
white noise N        -1/2          line N / sqrt(tau), read at tau = 1 s
                                   (ARW for gyros, VRW for accelerometers)
bias instability B   0 (flat)      minimum of the flat part / 0.664
                                   (0.664 = sqrt(2 ln 2 / pi))
random walk K        +1/2          line K sqrt(tau / 3), read at tau = 3 s
===================  ============  ======================================

How each is fitted
------------------
Only points with at least ``edf_min`` (10) equivalent degrees of freedom are
used (1-sigma relative error of a point <= 1 / sqrt(2 edf) = 22 %). The local
log-log slope is a least-squares slope over +-0.3 decade. Regions, in tau
order: Q is fitted over the leading run of taus whose slope is steeper than
-3/4, N over the first run of slopes within 0.2 of -1/2, the flat part is the
first run of |slope| <= 1/4 after that, and K is fitted over the first run of
slopes within 0.2 of +1/2 after the flat part; a line needs a run of at least
three points. The lines are fitted jointly,
AVAR = 3 Q^2 / tau^2 + N^2 / tau + K^2 tau / 3 over the union of their
regions, by non-negative least squares on the points' relative residuals
(weights edf / 2), so that a line is not inflated near a bend by its
neighbour. B is the minimum over the flat part, refined by a weighted
parabola in log-log through the points within +-0.3 decade of the lowest
point, over 0.664. (A first-order Gauss-Markov bias, as the simulator makes,
gives a hump rather than a floor; its flat part is read the same way, and the
rising side of the hump, which mimics a random walk of density
sigma sqrt(2 / T), is read as K when it has a +1/2 slope.)

Uncertainty: overlapping taus share data, so the points' errors are
positively correlated. A point where a line carries the share f of the
Allan variance gives that line's value to 1 / (f sqrt(2 edf)) (relative);
the reported 1-sigma relative error is the weighted mean of these over the
line's region (weights edf f^2), which is the error of a weighted mean of
perfectly correlated points and therefore an upper bound on the statistical
error (for B, read off a parabola, the same average with f = 1, an
approximation). Quality: ``residual_rms`` is the rms of the points' relative
(log) residuals from the line (for B from the parabola) and
``chi2_per_point`` the mean of 2 edf residual^2: about 1 when the line fits
within the points' own noise; a few is usual because correlated points all
lean the same way, and tens mean the region is not really of that slope.

When the record cannot support a term, the term is not given a value but
flagged ``too_short`` with an upper bound (the line must lie below the curve
everywhere) and ``needs_record_s``: the record whose longest tau with EDF >=
edf_min reaches where the term would show (B: 3 times the longest usable tau,
so that the minimum is bracketed; K: 4 times, where a random walk at the
upper bound would be twice the floor).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from . import earth
from .allan import AllanResult, _local_slopes, allan_deviation, edf_greenhall
from .checks import Check
from .errors import InputError
from .grades import DRIFT_TIMES_S, Classification, classify, position_error
from .lazy import lazy

optimize = lazy("scipy.optimize")  # loaded at first use: a server's start never calls it (core/lazy.py)

__all__ = [
    "NoiseParameter",
    "NoiseAnalysis",
    "analyze",
    "axis_parameters",
    "model_allan_deviation",
    "record_needed_s",
    "BI_FACTOR",
    "EDF_MIN",
]

#: sqrt(2 ln 2 / pi): the flat floor of flicker rate noise, in units of B.
BI_FACTOR = float(np.sqrt(2.0 * np.log(2.0) / np.pi))
#: Least EDF for a point of the curve to be used in a fit.
EDF_MIN = 10.0
_SLOPE_TOL = 0.2
_MIN_LINE_POINTS = 3  # a line needs three points (0.2 decade at 10 taus per decade)
_WINDOW_DEX = 0.3
_D2R = np.pi / 180.0
AXES = ("x", "y", "z")

# name -> (nominal slope, tau where read, SI unit per sensor, display per sensor)
_SPEC = {
    "white": (-0.5, 1.0),
    "bias_instability": (0.0, None),
    "random_walk": (0.5, 3.0),
    "quantization": (-1.0, float(np.sqrt(3.0))),
}
_UNITS = {
    ("gyro", "white"): ("rad/sqrt(s)", "deg/sqrt(h)", 60.0 / _D2R),
    ("gyro", "bias_instability"): ("rad/s", "deg/h", 3600.0 / _D2R),
    ("gyro", "random_walk"): ("rad/s/sqrt(s)", "deg/h/sqrt(h)", 3600.0 * 60.0 / _D2R),
    ("gyro", "quantization"): ("rad", "deg", 1.0 / _D2R),
    ("accel", "white"): ("m/s/sqrt(s)", "m/s/sqrt(h)", 60.0),
    ("accel", "bias_instability"): ("m/s^2", "mg", 1e3 / earth.G0),
    ("accel", "random_walk"): ("m/s^2/sqrt(s)", "mg/sqrt(h)", 60.0 * 1e3 / earth.G0),
    ("accel", "quantization"): ("m/s", "m/s", 1.0),
}


def _public_name(sensor, name):
    """docs/contract.md §2.3's key: white noise is "arw" for gyros and "vrw" for accels."""
    if name == "white":
        return "arw" if sensor == "gyro" else "vrw"
    return name


@dataclass(frozen=True)
class NoiseParameter:
    """One noise term of one axis, read from its Allan deviation.

    Attributes
    ----------
    name : str
        "arw" / "vrw" (white noise), "bias_instability", "random_walk" or
        "quantization".
    sensor, axis : str
        "accel" or "gyro"; "x", "y" or "z".
    supported : bool
        The record supports a value (else see ``flag``).
    value, sigma : float or None
        Value and its 1-sigma uncertainty (an upper bound, see module notes), SI.
    upper_bound : float or None
        When not supported: the value cannot exceed this (SI).
    unit : str
        SI unit of value, sigma and upper_bound.
    display_unit : str
        The unit people read (deg/sqrt(h), deg/h, m/s/sqrt(h), mg, ...).
    display_value, display_sigma, display_upper_bound : float or None
        The same figures in ``display_unit``.
    slope : float
        Nominal log-log slope of the term's line.
    tau_read_s : float or None
        Where the line is read (1 s, 3 s, sqrt(3) s; the minimum for B).
    fit_tau_s : tuple of float or None
        (first, last) tau of the points fitted.
    n_points : int
    residual_rms, chi2_per_point : float or None
        Quality of the fit (module notes).
    flag : str or None
        None, "too_short" (the record cannot show the term) or
        "not_identified" (no part of the curve has the term's slope).
    needs_record_s : float or None
        Record length that would support the term (``too_short`` only).
    detail : str
        Plain-language account with the numbers.
    """

    name: str
    sensor: str
    axis: str
    supported: bool
    value: float | None
    sigma: float | None
    upper_bound: float | None
    unit: str
    display_unit: str
    display_value: float | None
    display_sigma: float | None
    display_upper_bound: float | None
    slope: float
    tau_read_s: float | None
    fit_tau_s: tuple | None
    n_points: int
    residual_rms: float | None
    chi2_per_point: float | None
    flag: str | None
    needs_record_s: float | None
    detail: str

    def line(self, taus) -> np.ndarray | None:
        """Allan deviation of this term alone at ``taus`` (None without a value)."""
        if self.value is None:
            return None
        return _line(self.kind, self.value, np.asarray(taus, dtype=float))

    @property
    def kind(self) -> str:
        return "white" if self.name in ("arw", "vrw") else self.name

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in (
            "name", "sensor", "axis", "supported", "value", "sigma", "upper_bound", "unit", "display_unit",
            "display_value", "display_sigma", "display_upper_bound", "slope", "tau_read_s", "n_points",
            "residual_rms", "chi2_per_point", "flag", "needs_record_s", "detail")}
        d["fit_tau_s"] = list(self.fit_tau_s) if self.fit_tau_s is not None else None
        for k, v in d.items():
            if isinstance(v, (np.floating, np.integer)):
                d[k] = v.item()
        return d


def _line(kind, value, taus):
    if kind == "white":
        return value / np.sqrt(taus)
    if kind == "quantization":
        return np.sqrt(3.0) * value / taus
    if kind == "random_walk":
        return value * np.sqrt(taus / 3.0)
    return np.full_like(taus, BI_FACTOR * value)


def record_needed_s(tau_s, alpha, fs, edf_min=EDF_MIN):
    """Shortest record (s) whose point at ``tau_s`` has EDF >= edf_min.

    Greenhall EDF (see :mod:`imulab.core.allan`) is increasing in the record
    length; found by doubling then bisection on the number of samples.
    """
    m = max(1, int(round(tau_s * fs)))

    def edf_n(n):
        if n < 2 * m + 1:
            return 0.0
        return edf_greenhall(alpha, m, n + 1)

    lo = 2 * m + 1
    hi = max(lo, 4 * m)
    while edf_n(hi) < edf_min:
        lo, hi = hi, hi * 2
    while hi - lo > max(1, hi // 1000):
        mid = (lo + hi) // 2
        if edf_n(mid) >= edf_min:
            hi = mid
        else:
            lo = mid
    return hi / fs


def _first_run(mask, start=0, min_len=1):
    """The first contiguous run of at least min_len True in mask at or after start."""
    mask = np.asarray(mask, dtype=bool)
    out = np.zeros_like(mask)
    i = start
    while i < len(mask):
        if not mask[i]:
            i += 1
            continue
        j = i
        while j < len(mask) and mask[j]:
            j += 1
        if j - i >= min_len:
            out[i:j] = True
            return out
        i = j
    return out


def _wmean(values, weights):
    w = np.asarray(weights, dtype=float)
    return float(np.sum(w * values) / np.sum(w))


def _fmt(v):
    return f"{v:.3g}"


class _Curve(NamedTuple):
    """The usable points of one axis' Allan curve: taus ``t``, deviations ``a``, EDFs ``e``."""

    sensor: str
    axis: str
    t: np.ndarray
    a: np.ndarray
    e: np.ndarray


def _parameter(curve: _Curve, kind, *, value=None, sigma_rel=None, upper=None, fit=None, flag=None, needs=None,
               detail="", tau_read=None, model=None) -> NoiseParameter:
    """One :class:`NoiseParameter` of ``curve``: a fitted line (``value``, ``fit`` its points) or a bound."""
    sensor, axis, t, a, e = curve
    si, disp, factor = _UNITS[(sensor, kind)]
    slope, tau_nominal = _SPEC[kind]
    n_pts, rms, chi2, span = 0, None, None, None
    if fit is not None and value is not None:
        sel = fit
        n_pts = int(sel.sum())
        ref = model if model is not None else _line(kind, value, t[sel])
        res = np.log(a[sel]) - np.log(ref)
        rms = float(np.sqrt(np.mean(res**2)))
        chi2 = float(np.mean(2.0 * e[sel] * res**2))
        span = (float(t[sel][0]), float(t[sel][-1]))
    sigma = value * sigma_rel if value is not None and sigma_rel is not None else None
    return NoiseParameter(
        name=_public_name(sensor, kind), sensor=sensor, axis=axis, supported=value is not None,
        value=None if value is None else float(value), sigma=None if sigma is None else float(sigma),
        upper_bound=None if upper is None else float(upper), unit=si, display_unit=disp,
        display_value=None if value is None else float(value * factor),
        display_sigma=None if sigma is None else float(sigma * factor),
        display_upper_bound=None if upper is None else float(upper * factor),
        slope=slope, tau_read_s=tau_read if tau_read is not None else tau_nominal, fit_tau_s=span,
        n_points=n_pts, residual_rms=rms, chi2_per_point=chi2, flag=flag,
        needs_record_s=None if needs is None else float(needs), detail=detail)


def _regions(s, a):
    """The points of each power-law region of a curve with local slopes ``s`` and deviations ``a``.

    In tau order: quantization is the leading run of slopes steeper than -3/4; white noise the first run of
    -1/2 slopes; the flat part the first run of |slope| <= 1/4 after the white run starts (``imin`` its minimum,
    None without one); random walk the first run of +1/2 slopes after the flat part (or after the white run).
    """
    last = len(s) - 1
    pos = np.arange(len(s))
    steep = s <= -0.75
    quant_sel = pos < (int(np.argmax(~steep)) if np.any(~steep) else len(steep))
    if quant_sel.sum() < _MIN_LINE_POINTS:
        quant_sel[:] = False
    white_sel = _first_run(np.abs(s + 0.5) <= _SLOPE_TOL, min_len=_MIN_LINE_POINTS)
    after_white = int(np.argmax(white_sel)) if white_sel.any() else 0
    flat_sel = _first_run(np.abs(s) <= 0.25, start=after_white)
    if flat_sel.any() and flat_sel[last] and flat_sel.sum() < _MIN_LINE_POINTS:
        # A flat run that only touches the end of the curve is taken as the
        # floor only if it spans three points: one or two last points are
        # often just the scatter of the few clusters there.
        flat_sel[:] = False
    if flat_sel.any():
        imin = int(np.nonzero(flat_sel)[0][np.argmin(a[flat_sel])])
        after_flat = int(np.nonzero(flat_sel)[0][-1]) + 1
    else:
        imin = None
        after_flat = (int(np.nonzero(white_sel)[0][-1]) + 1) if white_sel.any() else 0
    rw_sel = _first_run(np.abs(s - 0.5) <= _SLOPE_TOL, start=after_flat, min_len=_MIN_LINE_POINTS)
    return quant_sel, white_sel, flat_sel, rw_sel, imin


def _joint_fit(t, a, e, regions):
    """The joint fit of the power-law lines over their ``regions``: ``term(kind)`` -> (value, sigma_rel, region)
    of a fitted line (or Nones) and the fitted total variance at every tau.

    AVAR = 3 Q^2 / tau^2 + N^2 / tau + K^2 tau / 3, non-negative least squares on relative residuals
    (var_hat / var ~ chi2_edf / edf has sd sqrt(2 / edf)), so each line is read where it holds with the others
    accounted for rather than subtracted by hand.
    """
    var = a**2
    basis = {"quantization": 3.0 / t**2, "white": 1.0 / t, "random_walk": t / 3.0}
    present = [kind for kind, sel in regions.items() if sel.any()]
    coef = {}
    total = np.zeros_like(t)
    if present:
        union = np.zeros(len(t), bool)
        for kind in present:
            union |= regions[kind]
        w = np.sqrt(e[union] / 2.0)
        design = np.column_stack([basis[k][union] / var[union] * w for k in present])
        sol, _ = optimize.nnls(design, w)
        coef = {k: c for k, c in zip(present, sol) if c > 0}
        for k, c in coef.items():
            total = total + c * basis[k]

    def term(kind):
        """(value, sigma_rel, region) of a fitted line, or Nones."""
        if kind not in coef:
            return None, None, None
        sel = regions[kind]
        frac = coef[kind] * basis[kind][sel] / total[sel]
        # per point: d(value)/value = 1 / (frac sqrt(2 edf)); weights edf frac^2
        wts = e[sel] * frac**2
        return float(np.sqrt(coef[kind])), _wmean(1.0 / (frac * np.sqrt(2.0 * e[sel])), wts), sel

    return term, total


def _floor(t, a, e, imin):
    """The minimum of the flat part near point ``imin``: (deviation, the curve's model there, its window).

    A parabola in log-log over the points within ``_WINDOW_DEX`` of ``imin`` (weights sqrt(EDF)) gives the
    floor between the taus, when its vertex lies inside the window; else the lowest point.
    """
    lt = np.log10(t)
    win = np.abs(lt - lt[imin]) <= _WINDOW_DEX + 1e-12
    amin = float(a[imin])
    bottom = np.full(int(win.sum()), amin)
    if win.sum() >= 3:
        u = lt[win] - lt[imin]
        c2, c1, c0 = np.polyfit(u, np.log(a[win]), 2, w=np.sqrt(e[win]))
        if c2 > 0 and abs(-c1 / (2 * c2)) <= _WINDOW_DEX:
            amin = min(float(np.exp(c0 - c1**2 / (4 * c2))), amin)
            bottom = np.exp(np.polyval([c2, c1, c0], u))
    return amin, bottom, win


def axis_parameters(taus, adev, edf, adev_hi, *, sensor, axis, fs, duration_s, edf_min=EDF_MIN):
    """Noise terms of one axis from its Allan curve (see the module notes).

    Parameters
    ----------
    taus, adev, edf, adev_hi : (t,) arrays
        The axis' curve, its EDF and upper confidence bound.
    sensor : {"accel", "gyro"}
    axis : str
    fs : float
        Sample rate, Hz (for the record length a term needs).
    duration_s : float
        Record length, s.
    edf_min : float, optional

    Returns
    -------
    dict
        {"white": NoiseParameter, "bias_instability": ..., "random_walk": ..., "quantization": ...}
    """
    taus = np.asarray(taus, dtype=float)
    adev = np.asarray(adev, dtype=float)
    edf = np.asarray(edf, dtype=float)
    adev_hi = np.asarray(adev_hi, dtype=float)
    ok = (edf >= edf_min) & np.isfinite(adev) & (adev > 0)
    idx = np.nonzero(ok)[0]
    t, a, e, hi = taus[idx], adev[idx], edf[idx], adev_hi[idx]
    sig_pt = 1.0 / np.sqrt(2.0 * e) if len(e) else e
    out = {}

    make = functools.partial(_parameter, _Curve(sensor, axis, t, a, e))

    label = f"{sensor}.{axis}"
    if len(idx) == 0:
        need = record_needed_s(taus[0] if len(taus) else 1.0 / fs, 0, fs, edf_min)
        for kind in _SPEC:
            out[kind] = make(kind, flag="too_short", needs=need,
                             detail=f"{label}: no point of the curve has EDF >= {edf_min:g} in this "
                                    f"{_fmt(duration_s)} s record; record at least {_fmt(need)} s")
        return out

    s = np.asarray(_local_slopes(t, a, _WINDOW_DEX), dtype=float)  # local log-log slopes, one per tau
    last = len(t) - 1
    t_last = float(t[last])
    quant_sel, white_sel, flat_sel, rw_sel, imin = _regions(s, a)  # the power-law regions, in tau order
    # One joint weighted fit of the lines over their regions (each read with the others accounted for).
    regions = {"quantization": quant_sel, "white": white_sel, "random_walk": rw_sel}
    term, total = _joint_fit(t, a, e, regions)

    q_val, q_sig, q_fit = term("quantization")
    n_val, n_sig, n_fit = term("white")
    k_val, k_sig, k_fit = term("random_walk")
    fitted = np.sqrt(np.where(total > 0, total, np.nan))

    # white noise
    if n_val is not None:
        out["white"] = make("white", value=n_val, sigma_rel=n_sig, fit=n_fit, model=fitted[n_fit],
                            detail=f"{label}: -1/2 slope over tau {_fmt(t[n_fit][0])}..{_fmt(t[n_fit][-1])} s "
                                   f"({int(n_fit.sum())} points)")
    else:
        upper = float(np.min(hi * np.sqrt(t)))
        out["white"] = make("white", upper=upper, flag="not_identified",
                            detail=f"{label}: no part of the curve has the -1/2 slope of white noise "
                                   f"(quantization or drift dominate); white noise <= {_fmt(upper)}")

    # quantization
    if q_val is not None:
        out["quantization"] = make("quantization", value=q_val, sigma_rel=q_sig, fit=q_fit, model=fitted[q_fit],
                                   detail=f"{label}: -1 slope over tau {_fmt(t[q_fit][0])}..{_fmt(t[q_fit][-1])} s")
    else:
        upper = float(np.min(hi * t / np.sqrt(3.0)))
        out["quantization"] = make("quantization", upper=upper, flag="not_identified",
                                   detail=f"{label}: no -1 slope at the shortest taus; quantization is below the "
                                          f"white noise at tau = {_fmt(t[0])} s (<= {_fmt(upper)}); a higher "
                                          "sample rate would be needed to see it")

    # bias instability
    if imin is not None:
        amin, bottom, win = _floor(t, a, e, imin)
        b_val = amin / BI_FACTOR
        b_sig = _wmean(sig_pt[win], e[win])
        tau_min = float(t[imin])
        note = ("; the flat part reaches the longest usable tau, the floor may lie lower"
                if flat_sel[last] else "")
        out["bias_instability"] = make("bias_instability", value=b_val, sigma_rel=b_sig, fit=win, tau_read=tau_min,
                                       model=bottom,
                                       detail=f"{label}: minimum {_fmt(amin)} of the flat part at tau "
                                              f"{_fmt(tau_min)} s / 0.664{note}")
    elif k_val is None:  # still falling, or the last few scattered points turn up: not reached
        upper = float(np.min(hi)) / BI_FACTOR
        need = record_needed_s(3.0 * t_last, -1, fs, edf_min)
        out["bias_instability"] = make(
            "bias_instability", upper=upper, flag="too_short", needs=need,
            detail=f"{label}: the curve is still falling at tau {_fmt(t_last)} s (the longest tau with EDF >= "
                   f"{edf_min:g} in this {_fmt(duration_s)} s record), so its flat part is not reached; bias "
                   f"instability <= {_fmt(upper)}. Bracketing the minimum needs clusters to {_fmt(3 * t_last)} s: "
                   f"record at least {_fmt(need)} s")
    else:
        upper = float(np.min(hi)) / BI_FACTOR
        out["bias_instability"] = make(
            "bias_instability", upper=upper, flag="not_identified",
            detail=f"{label}: the curve turns from white noise into a random walk without a flat part; "
                   f"bias instability "
                   f"<= {_fmt(upper)}")

    # random walk
    if k_val is not None:
        out["random_walk"] = make("random_walk", value=k_val, sigma_rel=k_sig, fit=k_fit, model=fitted[k_fit],
                                  detail=f"{label}: +1/2 slope over tau {_fmt(t[k_fit][0])}..{_fmt(t[k_fit][-1])} s "
                                         f"({int(k_fit.sum())} points)")
    else:
        upper = float(np.min(hi * np.sqrt(3.0 / t)))
        need = record_needed_s(4.0 * t_last, -2, fs, edf_min)
        out["random_walk"] = make(
            "random_walk", upper=upper, flag="too_short", needs=need,
            detail=f"{label}: no +1/2 slope up to tau {_fmt(t_last)} s (the longest tau with EDF >= {edf_min:g} "
                   f"in this {_fmt(duration_s)} s record); random walk <= {_fmt(upper)}. At that level it would "
                   f"show by tau {_fmt(4 * t_last)} s: record at least {_fmt(need)} s")
    return out


def model_allan_deviation(taus, fs, *, white=0.0, bias_instability=0.0, bias_corr_s=np.inf, random_walk=0.0):
    """Exact Allan deviation of the simulator's noise model (imulab.core.sim).

    For rate samples at fs Hz made of white noise of density ``white``
    (per-sample sigma white sqrt(fs)), a first-order Gauss-Markov bias of
    stationary sigma ``bias_instability`` and correlation time ``bias_corr_s``
    (AR(1), phi = exp(-1 / (fs T))) and a random walk of density
    ``random_walk`` (per-sample step random_walk / sqrt(fs)); for m-sample
    clusters A, B: AVAR = (Var A - Cov(A, B)) / m^2, which gives

    * white: sigma^2 / m;
    * Gauss-Markov: s^2 [m + 2 (phi (m (1 - phi) - 1 + phi^m)) / (1 - phi)^2
      - phi (1 - phi^m)^2 / (1 - phi)^2] / m^2;
    * random walk: q^2 (2 m^2 + 1) / (6 m) (-> K^2 tau / 3).

    Parameters
    ----------
    taus : array_like
        Cluster times, s (rounded to whole samples).
    fs : float
    white, bias_instability, bias_corr_s, random_walk : float
        As :class:`imulab.core.sim.SensorModel`.

    Returns
    -------
    ndarray
        Allan deviation at ``taus``.
    """
    m = np.maximum(np.round(np.asarray(taus, dtype=float) * fs), 1.0)
    avar = (white**2 * fs) / m
    if bias_instability > 0 and np.isfinite(bias_corr_s):
        eps = 1.0 / (fs * bias_corr_s)
        phi = np.exp(-eps)
        one_m_phi = -np.expm1(-eps)
        one_m_phim = -np.expm1(-m * eps)
        var_a = m + 2.0 * phi * (m * one_m_phi - one_m_phim) / one_m_phi**2
        cov_ab = phi * one_m_phim**2 / one_m_phi**2
        avar = avar + bias_instability**2 * (var_a - cov_ab) / m**2
    if random_walk > 0:
        q2 = random_walk**2 / fs
        avar = avar + q2 * (2.0 * m**2 + 1.0) / (6.0 * m)
    return np.sqrt(avar)


@dataclass(frozen=True)
class NoiseAnalysis:
    """Noise analysis of a static six-axis record.

    Attributes
    ----------
    fs : float
        Sample rate, Hz.
    n_samples : int
    duration_s : float
    allan : AllanResult
        Allan deviation of the six columns (ax, ay, az, gx, gy, gz), with EDF
        and 1-sigma confidence bounds.
    parameters : tuple of NoiseParameter
        Four terms per axis, accelerometer x y z then gyro x y z.
    classification : Classification
        Grade from the worst axis (imulab.core.grades.classify).
    grade_inputs : dict
        The figures (SI) that went into the grade and the drift prediction,
        and whether each is an upper bound.
    drift_times_s : tuple
        1 s, 10 s, 60 s, 10 min, 1 h.
    predicted_drift_m : (5,) ndarray
        Free-inertial position error at drift_times_s (grades.position_error).
    flags : tuple of Check
        Terms the record cannot support (warnings naming the record length needed).
    notes : tuple of str
    """

    fs: float
    n_samples: int
    duration_s: float
    allan: AllanResult
    parameters: tuple
    classification: Classification
    grade_inputs: dict
    drift_times_s: tuple
    predicted_drift_m: np.ndarray
    flags: tuple = field(default_factory=tuple)
    notes: tuple = field(default_factory=tuple)

    @property
    def taus(self) -> np.ndarray:
        return self.allan.taus

    @property
    def accel_adev(self) -> np.ndarray:
        """(t, 3) Allan deviation of the accelerometers, m/s^2."""
        return self.allan.adev[:, :3]

    @property
    def gyro_adev(self) -> np.ndarray:
        """(t, 3) Allan deviation of the gyros, rad/s."""
        return self.allan.adev[:, 3:]

    @property
    def grade(self) -> str | None:
        return self.classification.grade

    def parameter(self, sensor, axis, name) -> NoiseParameter:
        """One term, e.g. ``parameter("gyro", "z", "arw")``."""
        for p in self.parameters:
            if p.sensor == sensor and p.axis == axis and (p.name == name or p.kind == name):
                return p
        raise KeyError((sensor, axis, name))

    def _table(self, sensor, display=False):
        names = ("arw" if sensor == "gyro" else "vrw", "bias_instability", "random_walk", "quantization")
        out = {}
        for name in names:
            vals = [self.parameter(sensor, ax, name) for ax in AXES]
            out[name] = [(p.display_value if display else p.value) for p in vals]
        return out

    @property
    def accel(self) -> dict:
        """{"vrw", "bias_instability", "random_walk", "quantization"}: per-axis SI values (None: not supported)."""
        return self._table("accel")

    @property
    def gyro(self) -> dict:
        """{"arw", "bias_instability", "random_walk", "quantization"}: per-axis SI values (None: not supported)."""
        return self._table("gyro")

    @property
    def display(self) -> dict:
        """The same tables in the units people read, with the unit names."""
        units = {s: {_public_name(s, k): _UNITS[(s, k)][1] for k in _SPEC} for s in ("accel", "gyro")}
        return {"accel": self._table("accel", True), "gyro": self._table("gyro", True), "units": units}

    def kalibr(self) -> dict:
        """Kalibr imu.yaml noise figures from the worst axis (continuous-time densities).

        ``*_noise_density`` = white noise N (units/s/sqrt(Hz) = units/sqrt(s));
        ``*_random_walk`` = K (units/s^2/sqrt(Hz)); an unsupported K is
        replaced by its upper bound, and ``notes`` says so.
        """
        res, notes = {}, []
        for sensor, key in (("accel", "accelerometer"), ("gyro", "gyroscope")):
            for kind, suffix in (("white", "noise_density"), ("random_walk", "random_walk")):
                ps = [self.parameter(sensor, ax, kind) for ax in AXES]
                vals = [p.value if p.value is not None else p.upper_bound for p in ps]
                vals = [v for v in vals if v is not None]
                res[f"{key}_{suffix}"] = float(max(vals)) if vals else None
                if any(p.value is None for p in ps):
                    notes.append(f"{key}_{suffix}: upper bound (the record does not resolve it)")
        res["update_rate"] = nominal_rate_hz(self.fs)
        res["measured_rate_hz"] = float(self.fs)
        res["notes"] = notes
        return res

    def to_dict(self) -> dict:
        return {
            "fs": float(self.fs),
            "n_samples": int(self.n_samples),
            "duration_s": float(self.duration_s),
            "taus": self.taus.tolist(),
            "accel_adev": self.accel_adev.tolist(),
            "gyro_adev": self.gyro_adev.tolist(),
            "accel_adev_lo": self.allan.adev_lo[:, :3].tolist(),
            "accel_adev_hi": self.allan.adev_hi[:, :3].tolist(),
            "gyro_adev_lo": self.allan.adev_lo[:, 3:].tolist(),
            "gyro_adev_hi": self.allan.adev_hi[:, 3:].tolist(),
            "edf": self.allan.edf.tolist(),
            "accel": self.accel,
            "gyro": self.gyro,
            "display": self.display,
            "parameters": [p.to_dict() for p in self.parameters],
            "grade": self.grade,
            "classification": self.classification.to_dict(),
            "grade_inputs": dict(self.grade_inputs),
            "drift_times_s": list(self.drift_times_s),
            "predicted_drift_m": self.predicted_drift_m.tolist(),
            "flags": [c.to_dict() for c in self.flags],
            "notes": list(self.notes),
        }


#: A measured rate within this fraction of a whole number of Hz is that nominal rate: 199.681 Hz is a
#: 200 Hz stream timed by a clock 0.16 % off, not a different configured rate.
NOMINAL_RATE_TOL = 0.005


def nominal_rate_hz(fs: float) -> float:
    """The configured sample rate behind a measured one (Hz): the nearest whole Hz when within
    :data:`NOMINAL_RATE_TOL` of it, else ``fs`` as measured.

    Examples
    --------
    >>> nominal_rate_hz(199.681), nominal_rate_hz(12.5)
    (200.0, 12.5)
    """
    whole = round(float(fs))
    return float(whole) if whole > 0 and abs(fs - whole) <= NOMINAL_RATE_TOL * whole else float(fs)


def _default_taus(n, fs, per_decade):
    m_max = (n - 1) // 2
    k = max(2, int(np.ceil(per_decade * np.log10(max(m_max, 2)))) + 1)
    ms = np.unique(np.round(np.logspace(0, np.log10(m_max), k)))
    return ms / fs


def analyze(samples, fs, *, taus=None, per_decade=10, edf_min=EDF_MIN) -> NoiseAnalysis:
    """Noise terms, grade and predicted drift of a static record.

    Parameters
    ----------
    samples : array_like, shape (n, 6)
        ``[ax, ay, az, gx, gy, gz]`` rows in m/s^2 and rad/s, unit at rest.
    fs : float
        Sample rate, Hz.
    taus : array_like, optional
        Cluster times (s); default ``per_decade`` log-spaced taus from 1/fs to
        the longest the record supports.
    per_decade : int, optional
    edf_min : float, optional
        Least EDF of a point used in a fit.

    Returns
    -------
    NoiseAnalysis

    Raises
    ------
    InputError
        ``samples`` not (n, 6), non-finite or too short; ``fs`` not positive.
    """
    try:
        arr = np.asarray(samples, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError("samples", "rows must be six numbers [ax, ay, az, gx, gy, gz]") from None
    if arr.ndim != 2 or arr.shape[1] != 6:
        raise InputError("samples", f"expected rows of six numbers [ax, ay, az, gx, gy, gz] (m/s^2, rad/s), "
                                    f"got shape {arr.shape}")
    try:
        fs = float(fs)
    except (TypeError, ValueError):
        raise InputError("rate_hz", f"sample rate must be a number of Hz, got {fs!r}") from None
    if not np.isfinite(fs) or fs <= 0:
        raise InputError("rate_hz", f"sample rate must be a positive number of Hz, got {fs}")
    n = arr.shape[0]
    min_n = 32
    if n < min_n:
        raise InputError("samples", f"{n} rows is too few for a noise analysis: at least {min_n} are needed "
                                    f"({min_n / fs:.3g} s at {fs:g} Hz), and minutes to hours for bias "
                                    "instability and random walk")
    if per_decade < 1:
        raise InputError("per_decade", "at least one tau per decade")
    try:
        r = allan_deviation(arr, fs, _default_taus(n, fs, per_decade) if taus is None else taus)
    except InputError as e:
        raise InputError("samples" if e.field == "x" else e.field, e.message) from None
    duration = n / fs
    params = []
    for j, (sensor, axis) in enumerate([("accel", a) for a in AXES] + [("gyro", a) for a in AXES]):
        terms = axis_parameters(r.taus, r.adev[:, j], r.edf[:, j], r.adev_hi[:, j], sensor=sensor, axis=axis,
                                fs=fs, duration_s=duration, edf_min=edf_min)
        params.extend(terms[k] for k in ("white", "bias_instability", "random_walk", "quantization"))
    params = tuple(params)

    flags = []
    for p in params:
        if p.flag == "too_short":
            flags.append(Check(name="record_length", passed=False, detail=p.detail,
                               subject=f"{p.sensor}.{p.axis}.{p.name}", value=duration, limit=p.needs_record_s,
                               severity="warning"))
        elif p.flag == "not_identified" and p.kind == "white":
            flags.append(Check(name="noise_term", passed=False, detail=p.detail,
                               subject=f"{p.sensor}.{p.axis}.{p.name}", severity="warning"))

    def worst(sensor, kind):
        ps = [p for p in params if p.sensor == sensor and p.kind == kind]
        vals = [(p.value, False) if p.value is not None else (p.upper_bound, True) for p in ps]
        vals = [v for v in vals if v[0] is not None]
        if not vals:
            return None, False
        v = max(vals, key=lambda z: z[0])
        return float(v[0]), any(b for _, b in vals)

    inputs = {}
    for key, sensor, kind in (("accel_bias", "accel", "bias_instability"), ("vrw", "accel", "white"),
                              ("gyro_bias", "gyro", "bias_instability"), ("arw", "gyro", "white")):
        v, bound = worst(sensor, kind)
        inputs[key] = v
        inputs[f"{key}_is_upper_bound"] = bound
    cls = classify(inputs["accel_bias"], inputs["vrw"], inputs["gyro_bias"], inputs["arw"])
    notes = list(r.notes)
    notes.append("grade and drift use the worst axis; bias = in-run bias instability B (the constant bias is "
                 "removed by calibration)")
    if any(inputs[f"{k}_is_upper_bound"] for k in ("accel_bias", "vrw", "gyro_bias", "arw")):
        notes.append("some grade inputs are upper bounds (the record does not resolve them): the grade and the "
                     "drift are pessimistic")
    drift = position_error(DRIFT_TIMES_S, **{k: (inputs[k] or 0.0) for k in ("accel_bias", "gyro_bias", "vrw", "arw")})
    return NoiseAnalysis(fs=fs, n_samples=int(n), duration_s=float(duration), allan=r, parameters=params,
                         classification=cls, grade_inputs=inputs, drift_times_s=tuple(DRIFT_TIMES_S),
                         predicted_drift_m=drift, flags=tuple(flags), notes=tuple(notes))
