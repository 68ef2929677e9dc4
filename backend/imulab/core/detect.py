"""Is the unit where a procedure step wants it, and still (or turning as asked)? And the checks of one capture.

Pure numpy on windows of live samples (accel m/s^2, gyro rad/s, both (n, 3)),
so the rules can be tested without devices. Two uses:

* :func:`status` on the last ``settle_s`` of live data while positioning: the
  capture starts only when it says ``ok``; its ``message`` tells the operator
  what is wrong (wrong face, leaning, moving, table too slow or reversed);
* :func:`step_checks` on a finished capture: the same rules plus drift,
  steadiness and sample continuity, as :class:`~imulab.core.checks.Check` dicts
  shown for review (a failed error-level check asks for a retake).

Limits (:class:`Limits`) and why
--------------------------------
face_tilt_deg = 15
    The face is the axis with the largest |mean| and its sign
    (:func:`imulab.core.calibration.identify_face`, before calibration, so the
    accelerometer bias is still in it). A GX3-25's bias (the simulator draws
    30 mg sigma per axis) tilts the apparent vector by up to ~7 deg at 3 sigma
    on two axes; neighbouring faces are 90 deg apart, so 15 deg tells "on this
    face" from "leaning on an edge" with margin either side.
accel_std = 0.05 m/s^2, drift = 0.02 m/s^2 (5 standard errors at least)
    The six-face solver's own stillness limits
    (:class:`imulab.core.calibration.StillnessLimits`), so a capture that
    passes here passes there.
gyro_std = 1 deg/s
    A still GX3-25 at 200 Hz shows 0.25 deg/s per sample (0.03 deg/s/sqrt(Hz)
    through the onboard 15-sample window; measured on the simulator); hand
    tremor (8-12 Hz) shows several deg/s. 1 deg/s is 4x the sensor and below
    a hand.
rate: |mean - s Omega u| <= 0.03 Omega + 1.5 deg/s
    (u the mounting's up vector, s = +1 ccw / -1 cw, docs/conventions.md §5). The
    allowance covers a scale error of 3 % (a GX3-25's is within 0.3 %) and a
    bias of 1.5 deg/s (the simulator's is 0.2 deg/s sigma; 7 sigma). The
    nearest wrong settings are far outside: reversed is 2 Omega away, the next
    standard rate 5 rpm = 30 deg/s, the wrong mounting about 1.4 Omega.
table_tilt_deg = 15
    Angle between the measured specific force and g u (the mounting); the
    standard mountings are 85 deg apart. Same bias argument as face_tilt_deg.
steady_rel = 0.01
    The rate solver's steadiness limit (1 % of Omega, low-frequency wobble of
    the mean rate), plus 5 standard errors of the block means.
max_missing = 1 %
    Records lost on the line (a gap in the device timer). A few are harmless
    for a mean; more mean a bad cable.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from . import earth, ratetable
from .calibration import StillnessLimits, identify_face
from .checks import Check

D2R = math.pi / 180.0
_STILL = StillnessLimits()


@dataclass(frozen=True)
class Limits:
    face_tilt_deg: float = 15.0
    accel_std: float = _STILL.noise_std
    gyro_std: float = 1.0 * D2R
    drift: float = _STILL.drift
    drift_sigmas: float = _STILL.drift_sigmas
    rate_rel: float = 0.03
    rate_abs: float = 1.5 * D2R
    table_tilt_deg: float = 15.0
    steady_rel: float = 0.01
    max_missing_frac: float = 0.01


LIMITS = Limits()


@dataclass(frozen=True)
class Status:
    """``ok``: in place (and still / at rate); ``message``: plain language; ``values``: what was measured."""

    ok: bool
    message: str
    values: dict

    def to_dict(self) -> dict:
        return {"ok": bool(self.ok), "message": self.message, **self.values}


def _deg(x):
    return float(x) / D2R


def attitude_deg(f) -> tuple[float, float]:
    """Roll and pitch (deg) of a unit at rest from its mean specific force, docs/method.md §4.1 [28], [29]."""
    fx, fy, fz = (float(v) for v in f)
    pitch = math.atan2(fx, math.hypot(fy, fz))
    roll = math.atan2(-fy, -fz)
    return _deg(roll), _deg(pitch)


def _angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    c = float(np.dot(a, b) / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-300))
    s = float(np.linalg.norm(np.cross(a, b)) / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-300))
    return _deg(math.atan2(s, c))


def _basic(accel, gyro) -> dict:
    am, gm = accel.mean(axis=0), gyro.mean(axis=0)
    roll, pitch = attitude_deg(am)
    return {"n": int(accel.shape[0]), "accel_mean": am.tolist(), "accel_std": accel.std(axis=0, ddof=1).tolist(),
            "gyro_mean": gm.tolist(), "gyro_std": gyro.std(axis=0, ddof=1).tolist(),
            "accel_norm": float(np.linalg.norm(am)), "roll_deg": roll, "pitch_deg": pitch}


def _face_values(accel, gyro) -> dict:
    v = _basic(accel, gyro)
    label, tilt = identify_face(np.asarray(v["accel_mean"]))
    v.update(face=label, tilt_deg=tilt)
    return v


def _rate_values(accel, gyro, case) -> dict:
    v = _basic(accel, gyro)
    up = earth.up_vector(case["roll_deg"], case["pitch_deg"])
    ref = ratetable.reference_rate(case["roll_deg"], case["pitch_deg"], case["rpm"], case["direction"])
    gm = np.asarray(v["gyro_mean"])
    along = float(gm @ up)  # + = counter-clockwise seen from above
    v.update(reference=ref.tolist(), rate_along_up=along, rpm=abs(along) * 60.0 / (2 * math.pi),
             direction="ccw" if along >= 0 else "cw", rate_error=float(np.linalg.norm(gm - ref)),
             mount_error_deg=_angle_deg(v["accel_mean"], up))
    return v


@dataclass(frozen=True)
class Wording:
    """The operator's words in the messages: what a face, a mounting and a direction are called.

    The app passes its procedure plans' texts (``imulab.app.procedures.detect``); without them the
    messages use the labels (``+x``, ``roll 85 deg, pitch 0 deg``, ``ccw``).
    """

    #: ``"+x"`` -> a short name of the face ("on its back").
    faces: Mapping[str, str] = field(default_factory=dict)
    #: ``(roll_deg, pitch_deg)`` -> the mounting's name ("level").
    mounts: Mapping[tuple[float, float], str] = field(default_factory=dict)
    #: ``"ccw"`` / ``"cw"`` -> how to say it ("counter-clockwise").
    directions: Mapping[str, str] = field(default_factory=dict)

    def face(self, face: str) -> str:
        return self.faces.get(face, f"{face} up")

    def mount(self, roll_deg: float, pitch_deg: float) -> str:
        return self.mounts.get((float(roll_deg), float(pitch_deg)), f"roll {roll_deg:g} deg, pitch {pitch_deg:g} deg")

    def direction(self, direction: str) -> str:
        return self.directions.get(direction, direction)


PLAIN = Wording()


def status(kind: str, step: dict, accel, gyro, limits: Limits = LIMITS, *, wording: Wording = PLAIN) -> Status:
    """Is the unit in place for ``step`` (and still / at the table rate) over this window?"""
    accel, gyro = np.asarray(accel, float), np.asarray(gyro, float)
    if accel.shape[0] < 3:
        return Status(False, "Waiting for data from the IMU.", {"n": int(accel.shape[0])})
    if kind == "six-face":
        return _face_status(step["face"], accel, gyro, limits, wording)
    return _table_status(step["case"], accel, gyro, limits, wording)


def _moving(v, limits, gyro_ok=True) -> str | None:
    sa, sg = max(v["accel_std"]), max(v["gyro_std"])
    if sa > limits.accel_std or (gyro_ok and sg > limits.gyro_std):
        return (f"The unit is moving (accel std {sa:.3f} m/s^2, limit {limits.accel_std:g}; gyro std "
                f"{_deg(sg):.2f} deg/s, limit {_deg(limits.gyro_std):g}). Hold it still.")
    return None


def _face_status(face, accel, gyro, limits, wording: Wording) -> Status:
    v = _face_values(accel, gyro)
    moving = _moving(v, limits)
    if v["face"] != face:
        return Status(False, f"The data show {v['face']} up ({wording.face(v['face'])}); this step needs {face} up "
                             f"({wording.face(face)}).", v)
    if v["tilt_deg"] > limits.face_tilt_deg:
        return Status(False, f"{face} is up but the unit leans {v['tilt_deg']:.0f} deg (limit "
                             f"{limits.face_tilt_deg:g} deg). Rest it squarely on the face.", v)
    if moving:
        return Status(False, moving, v)
    return Status(True, f"{face} up ({v['tilt_deg']:.1f} deg from the axis) and still.", v)


def _table_status(case, accel, gyro, limits, wording: Wording) -> Status:
    v = _rate_values(accel, gyro, case)
    mount = wording.mount(case["roll_deg"], case["pitch_deg"])
    omega = ratetable.table_rate(case["rpm"])
    if v["mount_error_deg"] > limits.table_tilt_deg:
        return Status(False, f"The unit is not mounted {mount}: the accelerometers show roll {v['roll_deg']:.0f} deg, "
                             f"pitch {v['pitch_deg']:.0f} deg ({v['mount_error_deg']:.0f} deg from the mounting). "
                             "Check the mounting.", v)
    if max(v["accel_std"]) > 4 * limits.accel_std:
        return Status(False, f"The unit shakes on the table (accel std {max(v['accel_std']):.3f} m/s^2). "
                             "Check that it is clamped.", v)
    if v["rate_error"] > limits.rate_rel * omega + limits.rate_abs:
        want = f"{case['rpm']:g} rpm {wording.direction(case['direction'])}"
        if v["rpm"] < 0.2:
            msg = f"The table is not turning. Set it to {want} (seen from above)."
        elif v["direction"] != case["direction"] and v["rpm"] > 0.2:
            msg = (f"The table turns {wording.direction(v['direction'])} at {v['rpm']:.1f} rpm; this case needs "
                   f"{want}. Reverse the table.")
        else:
            msg = (f"The table turns at {v['rpm']:.2f} rpm {wording.direction(v['direction'])}; this case needs "
                   f"{want}. Set the rate (or wait for it to settle).")
        return Status(False, msg, v)
    return Status(True, f"Mounted {mount}, turning {v['rpm']:.2f} rpm {wording.direction(v['direction'])}.", v)


# ---------------------------------------------------------------- checks of a capture
def _tau(x, max_lag=20) -> np.ndarray:
    """Integrated autocorrelation time per column (1 + 2 sum of the first lags, floored at 1)."""
    x = x - x.mean(axis=0)
    var = (x * x).mean(axis=0)
    out = np.ones(x.shape[1])
    lags = min(max_lag, x.shape[0] // 4)
    for i in range(x.shape[1]):
        if var[i] <= 0:
            continue
        rho = [float((x[:-k, i] * x[k:, i]).mean() / var[i]) for k in range(1, lags + 1)]
        out[i] = max(1.0, 1.0 + 2.0 * sum(rho))
    return out


def step_checks(kind: str, step: dict, accel, gyro, *, missing: int = 0, expected: int | None = None,
                limits: Limits = LIMITS, wording: Wording = PLAIN) -> tuple[list[dict], dict]:
    """Checks (``Check.to_dict()``) and a summary of one finished capture."""
    accel, gyro = np.asarray(accel, float), np.asarray(gyro, float)
    n = accel.shape[0]
    subject = step["label"]
    checks: list[Check] = []
    st = status(kind, step, accel, gyro, limits, wording=wording)
    v = st.values
    if kind == "six-face":
        face = step["face"]
        checks.append(Check("face", v["face"] == face and v["tilt_deg"] <= limits.face_tilt_deg,
                            f"the data show {v['face']} up, {v['tilt_deg']:.1f} deg from the axis (needs {face}, "
                            f"within {limits.face_tilt_deg:g} deg)", subject=subject, value=v["tilt_deg"],
                            limit=limits.face_tilt_deg))
        sa, sg = max(v["accel_std"]), max(v["gyro_std"])
        checks.append(Check("stillness", sa <= limits.accel_std and sg <= limits.gyro_std,
                            f"largest std: accel {sa:.4f} m/s^2 (limit {limits.accel_std:g}), gyro "
                            f"{_deg(sg):.3f} deg/s (limit {_deg(limits.gyro_std):g})", subject=subject,
                            value=sa, limit=limits.accel_std))
        third = max(n // 3, 1)
        drift = accel[-third:].mean(axis=0) - accel[:third].mean(axis=0)
        # Noise of a third's mean from the thirds themselves (each de-meaned; the median of the
        # three), so a jump inside one third cannot loosen the limit it is held to.
        parts = [accel[k * third:(k + 1) * third] for k in range(3)] if n >= 9 else [accel]
        var_tau = np.median([p.var(axis=0, ddof=1) * _tau(p) for p in parts], axis=0)
        se = np.sqrt(2.0 * var_tau / third)
        lim = np.maximum(limits.drift, limits.drift_sigmas * se)
        j = int(np.argmax(np.abs(drift) / lim))
        checks.append(Check("drift", bool(abs(drift[j]) <= lim[j]),
                            f"accel mean moved {abs(drift[j]):.4f} m/s^2 on {'xyz'[j]} from the first to the last "
                            f"third (limit {lim[j]:.4f})" + ("" if abs(drift[j]) <= lim[j] else
                                                            "; the unit moved or settled: hold it still and retake"),
                            subject=subject, value=float(abs(drift[j])), limit=float(lim[j])))
    else:
        case = step["case"]
        omega = ratetable.table_rate(case["rpm"])
        allow = limits.rate_rel * omega + limits.rate_abs

        checks.append(Check("mounting", v["mount_error_deg"] <= limits.table_tilt_deg,
                            f"measured roll {v['roll_deg']:.1f} deg, pitch {v['pitch_deg']:.1f} deg: "
                            f"{v['mount_error_deg']:.1f} deg from the mounting (limit {limits.table_tilt_deg:g})",
                            subject=subject, value=v["mount_error_deg"], limit=limits.table_tilt_deg))
        checks.append(Check("rate", v["direction"] == case["direction"] and v["rate_error"] <= allow,
                            f"measured {v['rpm']:.3f} rpm {wording.direction(v['direction'])} (asked {case['rpm']:g} "
                            f"rpm {wording.direction(case['direction'])}); |mean - reference| "
                            f"{_deg(v['rate_error']):.3f} deg/s (limit {_deg(allow):.3f})",
                            subject=subject, value=_deg(v["rate_error"]), limit=_deg(allow)))
        up = earth.up_vector(case["roll_deg"], case["pitch_deg"])
        along = gyro @ up
        nb = int(min(10, max(4, n // 50)))
        blocks = np.array([b.mean() for b in np.array_split(along, nb)])
        wobble = float(blocks.std(ddof=1)) if nb > 1 else 0.0
        se = float(along.std(ddof=1) * math.sqrt(_tau(along[:, None])[0] / max(n // nb, 1)))
        lim = limits.steady_rel * omega + 5.0 * se
        checks.append(Check("steady", wobble <= lim,
                            f"the table rate varied by {_deg(wobble):.3f} deg/s between {nb} parts of the capture "
                            f"(limit {_deg(lim):.3f}: 1 % of the rate + noise)" + (
                                "" if wobble <= lim else "; wait for the table to settle and retake"),
                            subject=subject, value=_deg(wobble), limit=_deg(lim)))
    if expected:
        frac = missing / max(expected, 1)
        checks.append(Check("continuity", frac <= limits.max_missing_frac,
                            f"{missing} of {expected} records lost on the line ({100 * frac:.2f} %, limit "
                            f"{100 * limits.max_missing_frac:g} %)" + ("" if frac <= limits.max_missing_frac else
                                                                       "; check the cable and retake"),
                            subject=subject, value=frac, limit=limits.max_missing_frac))
    summary = {k: v[k] for k in v if k not in ("n",)}
    summary["n"] = n
    summary["missing"] = int(missing)
    return [c.to_dict() for c in checks], summary


def passed(checks: list[dict]) -> bool:
    return all(c["passed"] or c.get("severity") == "warning" for c in checks)
