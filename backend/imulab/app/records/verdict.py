"""The verdict of a calibration: its checks and its model's limits (pure: no database).

``{passed, reasons, warnings, limits, basis}``: failed error checks and every
parameter outside its model's limit are reasons (with the value, the limit and
their units); a warning check, a parameter within 2 sigma of its limit, or a
limit that could not be assessed are warnings. The read model
(:mod:`.readmodel`) hands in the rows; the verdict of an approved record is the
one frozen at approval.
"""

from __future__ import annotations

import numpy as np

from ..calibrations.models import Calibration
from .schemas import KindLimits

AXES = "xyz"
#: A parameter this many sigma from its limit gets a warning (about 95 % two-sided).
GUARD_SIGMA = 2.0


def worst_axis(v) -> float | None:
    """The largest finite value of a scalar or per-axis list (None entries: axis not resolved)."""
    if v is None:
        return None
    a = np.atleast_1d(np.asarray([np.nan if x is None else x for x in np.atleast_1d(np.asarray(v, dtype=object))],
                                 dtype=float))
    a = a[np.isfinite(a)]
    return float(a.max()) if a.size else None


def wants_noise(kind: str, limits_row) -> bool:
    """Whether the verdict of a ``kind`` calibration needs the unit's latest noise analysis."""
    return limits_row is not None and ((limits_row.limits or {}).get(kind) or {}).get("noise_max") is not None


def _si_unit(kind: str) -> str:
    return "m/s^2" if kind == "accel" else "rad/s"


def _bias_friendly(kind: str, v: float) -> str:
    return f"{v / 9.80665e-3:.3g} mg" if kind == "accel" else f"{np.degrees(v) * 3600:.3g} deg/h"


def _noise_from(kind: str, cal: Calibration, noise: dict | None) -> tuple[float | None, str]:
    """The white-noise density to hold against ``noise_max``, and where it came from."""
    if noise and noise.get("result"):
        group = (noise["result"] or {}).get(kind) or {}
        v = worst_axis(group.get("vrw" if kind == "accel" else "arw"))
        if v is not None:
            return v, f"noise analysis {noise.get('id')}"
    faces = (cal.details or {}).get("faces") if kind == "accel" else None
    rate = (cal.conditions or {}).get("rate_hz")
    if faces and rate and (cal.conditions or {}).get("units") != "counts":
        stds = [np.asarray(f.get("std"), dtype=float) for f in faces.values() if f.get("std") is not None]
        if stds:
            # White noise of density N sampled at fs has per-sample sigma N sqrt(fs) (sim.py, docs/formats.md §3).
            return float(np.max(np.median(np.vstack(stds), axis=0)) / np.sqrt(rate)), \
                "the calibration's static captures (median per-face std / sqrt(rate))"
    return None, ""


def evaluate(cal: Calibration, unit_model: str, limits_row, noise: dict | None = None) -> dict:
    """The verdict of ``cal`` against the checks and its model's limits (a JSON-ready dict)."""
    reasons: list[str] = []
    warnings: list[str] = []
    for c in cal.checks or []:
        if c.get("passed", True):
            continue
        where = f" ({c['subject']})" if c.get("subject") else ""
        text = f"check {c.get('name')}{where}: {c.get('detail', 'failed')}"
        (warnings if c.get("severity") == "warning" else reasons).append(text)
    kind = cal.kind
    lim_doc = (limits_row.limits or {}).get(kind) if limits_row is not None else None
    lim = KindLimits(**lim_doc) if lim_doc else None
    unit = _si_unit(kind)
    p = cal.parameters
    u = cal.uncertainty or {}
    counts = (cal.conditions or {}).get("units") == "counts"
    if lim is not None and counts:
        warnings.append("limits not applied: this calibration maps raw counts, the limits are in SI units")
        lim = None
    if lim is not None:
        bias = np.asarray(p["bias"], dtype=float)
        sb = np.asarray(u.get("bias", np.zeros(3)), dtype=float)
        if lim.bias_max is not None:
            for i, a in enumerate(AXES):
                if abs(bias[i]) > lim.bias_max:
                    reasons.append(f"bias {a} = {bias[i]:+.4g} {unit} ({_bias_friendly(kind, bias[i])}) exceeds the "
                                   f"limit +-{lim.bias_max:.4g} {unit} ({_bias_friendly(kind, lim.bias_max)})")
                elif abs(bias[i]) + GUARD_SIGMA * sb[i] > lim.bias_max:
                    warnings.append(f"bias {a} = {bias[i]:+.4g} {unit} is within {GUARD_SIGMA:g} sigma "
                                    f"({sb[i]:.2g} {unit}) of its limit {lim.bias_max:.4g} {unit}")
        if lim.scale_error_max is not None:
            scale = np.asarray(p["scale"], dtype=float)
            ss = np.asarray(u.get("scale", np.zeros(3)), dtype=float)
            for i, a in enumerate(AXES):
                err = scale[i] - 1.0
                if abs(err) > lim.scale_error_max:
                    reasons.append(f"scale {a} = {scale[i]:.6f} ({err * 1e6:+.0f} ppm) is off by more than the limit "
                                   f"{lim.scale_error_max * 1e6:.0f} ppm")
                elif abs(err) + GUARD_SIGMA * ss[i] > lim.scale_error_max:
                    warnings.append(f"scale {a} error {err * 1e6:+.0f} ppm is within {GUARD_SIGMA:g} sigma of its "
                                    f"limit {lim.scale_error_max * 1e6:.0f} ppm")
        if lim.misalignment_max is not None:
            m = np.asarray(p["misalignment"], dtype=float)
            for i in range(3):
                for j in range(3):
                    if i != j and abs(m[i, j]) > lim.misalignment_max:
                        reasons.append(f"misalignment {AXES[i]}{AXES[j]} = {m[i, j]:+.3g} rad "
                                       f"({np.degrees(m[i, j]):+.3g} deg) exceeds the limit "
                                       f"{lim.misalignment_max:.3g} rad ({np.degrees(lim.misalignment_max):.3g} deg)")
        if lim.noise_max is not None:
            n, source = _noise_from(kind, cal, noise)
            nunit = "m/s^2/sqrt(Hz)" if kind == "accel" else "rad/s/sqrt(Hz)"
            if n is None:
                warnings.append(f"noise not assessed: no noise analysis of this unit (limit {lim.noise_max:.3g} "
                                f"{nunit}); run one to check it")
            elif n > lim.noise_max:
                reasons.append(f"white-noise density {n:.3g} {nunit} (from {source}) exceeds the limit "
                               f"{lim.noise_max:.3g} {nunit}")
    return {
        "passed": not reasons,
        "reasons": reasons,
        "warnings": warnings,
        "limits": ({"model": unit_model, "kind": kind, **lim.model_dump(),
                    "updated_at": limits_row.updated_at.isoformat(), "updated_by": limits_row.updated_by}
                   if lim is not None else None),
        "basis": "live",
    }
