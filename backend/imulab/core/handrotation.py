"""Gyroscope scale and misalignment without a rate table: known hand rotations.

The unit rests (static holds give the bias), then is turned by a known angle
about each sensor axis in turn, that axis pointing up (the Ferraris procedure,
Ferraris et al. 1995, Sensors and Materials 7(5), 311-330, as imucal records
it: sections ``x_rot y_rot z_rot``). Integrating the bias-free rate over a turn
gives one column of the matrix::

    M[:, j] = sum_k (w_k - b_j) / fs / theta_j                       (Ferraris eq. 13-15)

with ``theta_j`` the signed angle of turn j (right-handed about +j: a turn
clockwise seen from above, with +j up, is ``-angle``). Because the turn is about
the vertical, gravity stays along +j throughout, so the bias ``b_j`` taken from
the static hold with +j up carries the same g-sensitivity and removes it.
Earth rate is ignored (it moves the integral by < 1e-4 rad over a few seconds).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from . import earth
from .checks import Check
from .errors import InputError
from .ratetable import _tau_int

__all__ = ["hand_rotation", "HandRotationResult", "HandRotationUncertainty", "RotationResult"]

AXES = ("x", "y", "z")
MIN_STATIC = 50
MIN_ROTATION = 10
_D2R = math.pi / 180.0


@dataclass(frozen=True)
class RotationResult:
    """One turn: ``angle_deg`` signed (right-handed about +axis), ``integrated`` the
    bias-free integrated rate vector (rad), ``bias_used`` and where it came from."""

    axis: str
    angle_deg: float
    integrated: np.ndarray
    duration_s: float
    bias_used: np.ndarray
    bias_source: str

    def to_dict(self) -> dict:
        return {
            "axis": self.axis,
            "angle_deg": float(self.angle_deg),
            "integrated_deg": (np.asarray(self.integrated) / _D2R).tolist(),
            "integrated": np.asarray(self.integrated, dtype=float).tolist(),
            "duration_s": float(self.duration_s),
            "bias_used": np.asarray(self.bias_used, dtype=float).tolist(),
            "bias_source": self.bias_source,
        }


@dataclass(frozen=True)
class HandRotationUncertainty:
    """1-sigma uncertainties (same shapes as the estimates)."""

    bias: np.ndarray
    matrix: np.ndarray
    scale: np.ndarray
    misalignment: np.ndarray

    def to_dict(self) -> dict:
        return {k: np.asarray(getattr(self, k), dtype=float).tolist() for k in ("bias", "matrix", "scale", "misalignment")}


@dataclass(frozen=True)
class HandRotationResult:
    """Gyro calibration from hand rotations (docs/conventions.md §3 model, no g-sensitivity).

    ``bias`` (rad/s): mean of the up/down half-sums of the static holds when they
    come in opposite pairs (g-sensitivity cancels), else the mean of the holds.
    ``matrix = diag(scale) @ misalignment``.
    """

    bias: np.ndarray
    matrix: np.ndarray
    scale: np.ndarray
    misalignment: np.ndarray
    uncertainty: HandRotationUncertainty
    rotations: tuple
    checks: tuple
    fs: float

    @property
    def passed(self) -> bool:
        return all(c.passed or c.severity != "error" for c in self.checks)

    def to_dict(self) -> dict:
        return {
            "bias": self.bias.tolist(),
            "matrix": self.matrix.tolist(),
            "scale": self.scale.tolist(),
            "misalignment": self.misalignment.tolist(),
            "uncertainty": self.uncertainty.to_dict(),
            "rotations": [r.to_dict() for r in self.rotations],
            "checks": [c.to_dict() for c in self.checks],
            "rate_hz": float(self.fs),
        }


def _samples(x, fld, minimum):
    try:
        s = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise InputError(fld, "must be a list of [wx, wy, wz] rows of numbers") from None
    if s.ndim != 2 or s.shape[1] != 3:
        raise InputError(fld, f"expected rows of [wx, wy, wz] (shape (n, 3)), got shape {s.shape}")
    if s.shape[0] < minimum:
        raise InputError(fld, f"{s.shape[0]} samples are too few; need at least {minimum}")
    bad = ~np.isfinite(s)
    if bad.any():
        row = int(np.argmax(bad.any(axis=1)))
        raise InputError(fld, f"sample row {row} is not finite (NaN or infinity); drop the bad records or retake")
    return s


def _per_axis(v, axis, name):
    if isinstance(v, Mapping):
        if axis not in v:
            raise InputError(f"{name}.{axis}", f"missing; give {name} for each of x, y, z")
        return v[axis]
    return v


def _block_std(s, fs, block_s=0.25):
    """Std of ~0.25 s block means per axis: motion shows, white noise mostly averages out."""
    length = max(1, int(round(block_s * fs)))
    b = s.shape[0] // length
    if b < 4:
        length = max(1, s.shape[0] // 4)
        b = s.shape[0] // length
    return s[: b * length].reshape(b, length, 3).mean(axis=1).std(axis=0, ddof=1)


def _checked_inputs(rotations, statics, fs) -> float:
    """The sample rate, after checking the labels of the turns and the holds (InputErrors name them)."""
    fs = float(fs)
    if not math.isfinite(fs) or fs <= 0:
        raise InputError("rate_hz", f"sample rate must be positive, got {fs!r}")
    if not isinstance(rotations, Mapping):
        raise InputError("rotations", "expected the samples of a rotation about each axis x, y and z "
                                        "({'x': samples, 'y': samples, 'z': samples})")
    if not isinstance(statics, Mapping) or not statics:
        raise InputError("statics", "give at least one static hold (e.g. {'+z': samples}) for the bias")
    for k in rotations:
        if k not in AXES:
            raise InputError(f"rotations.{k}", "unknown axis; use x, y, z")
    for a in AXES:
        if a not in rotations:
            raise InputError(f"rotations.{a}", f"missing: the matrix needs a turn about each axis (no turn about {a})")
    for k in statics:
        if k not in earth.FACE_UP:
            raise InputError(f"statics.{k}", f"unknown face label; use one of {', '.join(earth.FACES)} (the axis that points up)")
    return fs


def _turn_checks(a, j, s, b_j, col) -> list:
    """Warnings of the turn about axis ``a`` (index ``j``; samples ``s``, bias ``b_j``, matrix column ``col``):
    at rest at both ends, and turned about that axis."""
    # The segment should start and end at rest, or part of the turn is cut
    # off; segments are often cut tight, so look at the outermost 3 samples.
    m = 3
    peak = float(np.abs(s[:, j] - b_j[j]).max())
    ends = float(max(np.abs((s[:m] - b_j).mean(axis=0)).max(), np.abs((s[-m:] - b_j).mean(axis=0)).max()))
    ok = ends <= 0.05 * peak
    at_rest = Check(
        "rotation_at_rest_at_ends", bool(ok),
        (f"turn about {a}: rate at the segment ends {ends / _D2R:.3g} deg/s vs peak {peak / _D2R:.3g} deg/s "
         f"({'within' if ok else 'above'} 5 %)" + ("" if ok else "; start and end the segment with the unit at rest")),
        subject=f"rotations.{a}", value=ends, limit=0.05 * peak, severity="warning")
    off = float(np.hypot(*np.delete(col, j)) / abs(col[j]))
    ok = off <= 0.05
    on_axis = Check(
        "rotation_axis", bool(ok),
        (f"turn about {a}: {off / _D2R:.2g} deg of the turn off the axis ({'<=' if ok else '>'} "
         f"{0.05 / _D2R:.2g} deg)" + ("" if ok else "; keep the unit flat against a guide while turning")),
        subject=f"rotations.{a}", value=off, limit=0.05, severity="warning")
    return [at_rest, on_axis]


def hand_rotation(rotations, statics, fs, *, angle_deg=360.0, direction="cw", angle_sigma_deg=0.0,
                  bias_instability=0.0, still_limit=0.2 * _D2R, units=None) -> HandRotationResult:
    """Gyro matrix from known rotations about each axis (Ferraris eq. 13-15).

    Parameters
    ----------
    rotations : mapping {"x", "y", "z"} -> (n, 3) array
        Gyro samples (rad/s) of the turn about each sensor axis, that axis up;
        the segment should start and end at rest.
    statics : mapping of face label ("+x" ... "-z", the axis that points up) -> (m, 3)
        Static holds (rad/s). The turn about j uses the "+j" hold as its bias when
        there is one (same attitude, so g-sensitivity and Earth rate cancel),
        else the mean of all holds.
    fs : float
        Sample rate, Hz.
    angle_deg : float or mapping per axis
        Angle turned (magnitude), 360 for a full turn.
    direction : {"cw", "ccw"} or mapping per axis
        Seen from above with the axis up; "ccw" is a positive right-handed turn
        about the axis, "cw" a negative one (imucal's convention: the axis' gyro
        reads negative).
    angle_sigma_deg : float
        1-sigma of how well the turn realises ``angle_deg`` (0: sensor noise only).
    bias_instability : float
        rad/s, 1-sigma bias wander (the flat part of the Allan curve, e.g. the
        data sheet's in-run stability), added in quadrature to the bias'
        uncertainty: the holds share one slowly wandering bias, which no
        scatter within a short session can reveal.
    still_limit : float
        Largest std of 0.25 s means during a static hold (rad/s; 0.2 deg/s).
    units : str, optional
        The caller's declared units, for the wording of a unit mismatch.

    Returns
    -------
    HandRotationResult

    Notes
    -----
    Uncertainty of column j (per element)::

        var(I_j) = n_j tau_w gamma_w / fs^2 + (n_j / fs)^2 var(b_j)
        var(M_ij) = var(I_ij) / theta_j^2 + (M_ij sigma_theta / theta_j)^2

    ``gamma_w``, ``tau_w``: per-sample variance and integrated autocorrelation
    time of the static holds (the noise during the turn is taken as the same);
    ``var(b_j)`` = within-hold variance of the mean plus ``tau_b^2``, the bias
    wander between holds (so between a hold and its turn), from the scatter of
    the up/down half-sums beyond their own noise (``var(half) = v / 4 +
    tau_b^2 / 2``; g-sensitivity cancels in a half-sum). The realised angle is
    usually the larger error of a hand turn: give ``angle_sigma_deg``.

    Bias (mean of P half-sums): ``var = max(sum v_half / P^2, s_half^2 / P) +
    bias_instability^2``, ``s_half`` the sample std of the half-sums.
    """
    fs = _checked_inputs(rotations, statics, fs)

    st = {k: _samples(v, f"statics.{k}", MIN_STATIC) for k, v in statics.items()}
    rot = {a: _samples(rotations[a], f"rotations.{a}", MIN_ROTATION) for a in AXES}

    # ---- static holds: means, noise, between-hold scatter
    labels = list(st)
    means = np.array([st[k].mean(axis=0) for k in labels])
    noise = [_tau_int(st[k].T[None]) for k in labels]  # (gamma_0, tau) per hold
    g0s = np.array([g0[0] for g0, _ in noise])
    taus = np.array([tau[0] for _, tau in noise])
    vmean = g0s * taus / np.array([st[k].shape[0] for k in labels])[:, None]
    noise_rate = (g0s * taus).mean(axis=0)  # gamma_w tau_w, per axis

    # Wander of the bias between holds (and so between a hold and its turn):
    # from the scatter of the up/down half-sums when there are pairs (the
    # g-sensitivity cancels in them: var(half) = v/4 + tau_b^2 / 2), else from
    # the scatter of the holds (g-sensitivity included: conservative).
    pairs = [(f"+{a}", f"-{a}") for a in AXES if f"+{a}" in st and f"-{a}" in st]
    vm = dict(zip(labels, vmean))
    if pairs:
        halves = np.array([(st[p].mean(axis=0) + st[m].mean(axis=0)) / 2 for p, m in pairs])
        v_half = np.array([(vm[p] + vm[m]) / 4 for p, m in pairs])
        bias = halves.mean(axis=0)
        between = 2.0 * np.maximum(0.0, halves.var(axis=0, ddof=1) - v_half.mean(axis=0)) if len(pairs) >= 2 else np.zeros(3)
        # The bias' own variance: its noise from within the holds, or the
        # scatter of the half-sums when that is larger (the wander shows there;
        # a variance on 2 degrees of freedom alone would give heavy tails).
        bias_var = v_half.sum(axis=0) / len(pairs) ** 2
        if len(pairs) >= 2:
            bias_var = np.maximum(bias_var, halves.var(axis=0, ddof=1) / len(pairs))
    else:
        bias = means.mean(axis=0)
        between = np.maximum(0.0, means.var(axis=0, ddof=1) - vmean.mean(axis=0)) if len(labels) >= 2 else np.zeros(3)
        bias_var = vmean.sum(axis=0) / len(labels) ** 2 + between / len(labels)

    checks = []
    for k in labels:
        sd = _block_std(st[k], fs)
        ok = bool(sd.max() <= still_limit)
        checks.append(Check(
            "stillness", ok,
            (f"hold {k}: 0.25 s means vary by {sd.max() / _D2R:.3g} deg/s {'<=' if ok else '>'} "
             f"{still_limit / _D2R:.3g} deg/s" + ("" if ok else "; the unit moved: hold it still and retake")),
            subject=f"statics.{k}", value=float(sd.max()), limit=float(still_limit), severity="error"))

    # ---- turns
    matrix = np.empty((3, 3))
    msig = np.empty((3, 3))
    results = []
    for j, a in enumerate(AXES):
        d = _per_axis(direction, a, "direction")
        if d not in ("cw", "ccw"):
            raise InputError(f"direction.{a}" if isinstance(direction, Mapping) else "direction",
                             f"unknown direction {d!r}; use 'cw' or 'ccw' (seen from above, the axis up)")
        ang = float(_per_axis(angle_deg, a, "angle_deg"))
        if not math.isfinite(ang) or ang <= 0:
            raise InputError(f"angle_deg.{a}" if isinstance(angle_deg, Mapping) else "angle_deg",
                             f"the angle turned must be positive (got {ang!r}); give the sense with 'direction'")
        theta = (ang if d == "ccw" else -ang) * _D2R
        if f"+{a}" in st:
            b_j, src = st[f"+{a}"].mean(axis=0), f"+{a}"
            var_b = vmean[labels.index(f"+{a}")] + between
        else:
            b_j, src = means.mean(axis=0), "mean of holds"
            var_b = vmean.sum(axis=0) / len(labels) ** 2 + between
        s = rot[a]
        n = s.shape[0]
        integ = (s - b_j).sum(axis=0) / fs
        ratio = integ[j] / theta
        _plausible(ratio, integ[j], theta, a, d, units)
        col = integ / theta
        var_i = n * noise_rate / fs**2 + (n / fs) ** 2 * var_b
        sig_t = angle_sigma_deg * _D2R
        matrix[:, j] = col
        msig[:, j] = np.sqrt(var_i / theta**2 + (col * sig_t / abs(theta)) ** 2)
        results.append(RotationResult(a, theta / _D2R, integ, n / fs, b_j, src))

        checks += _turn_checks(a, j, s, b_j, col)

    scale = np.diag(matrix).copy()
    mis = matrix / scale[:, None]
    ssig = np.diag(msig).copy()
    mis_sig = np.sqrt((msig / scale[:, None]) ** 2 + (matrix * ssig[:, None] / scale[:, None] ** 2) ** 2)
    np.fill_diagonal(mis_sig, 0.0)
    bi = np.broadcast_to(np.asarray(bias_instability, dtype=float), (3,))
    unc = HandRotationUncertainty(np.sqrt(bias_var + bi**2), msig, ssig, mis_sig)
    return HandRotationResult(bias, matrix, scale, mis, unc, tuple(results), tuple(checks), fs)


def _plausible(ratio, got, theta, a, d, units):
    k = 180.0 / math.pi
    deg = got / _D2R
    want = theta / _D2R
    if abs(ratio / k - 1) < 0.2:
        raise InputError("units", f"the turn about {a} integrates to {deg:.4g} deg, {ratio:.1f} times the {want:+.0f} deg "
                                  f"expected: the samples look like deg/s{' declared as rad/s' if units == 'rad/s' else ''}; "
                                  f"send rad/s (or declare deg/s)")
    if abs(ratio * k - 1) < 0.2:
        raise InputError("units", f"the turn about {a} integrates to {deg:.4g} deg, {ratio:.4f} times the {want:+.0f} deg "
                                  f"expected: the samples look like rad/s{' declared as deg/s' if units == 'deg/s' else ''} "
                                  f"(converted twice)")
    if ratio < -0.5:
        other = "ccw" if d == "cw" else "cw"
        raise InputError(f"rotations.{a}", f"the unit turned the other way: {deg:+.1f} deg about {a}, but a {d} turn is "
                                           f"{want:+.0f} deg (right-handed); the turn was {other}, or set direction to {other!r}")
    if not 0.8 <= ratio <= 1.25:
        raise InputError(f"rotations.{a}", f"the turn about {a} integrates to {deg:+.1f} deg, not {want:+.0f} deg; "
                                           f"check the angle turned and that the segment holds the whole turn")
