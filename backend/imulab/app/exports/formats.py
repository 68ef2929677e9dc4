r"""Export formats: the signed reference JSON and the files vehicles and tools consume.

Every exporter writes one calibration (one ``kind``: ``accel`` or ``gyro``) and
says in the file what its format cannot carry. The model is docs/conventions.md §3's::

    measured = bias + matrix @ true [+ g_sensitivity @ specific_force]   (matrix = diag(scale) @ misalignment)
    true     = inv(matrix) @ (measured - bias [- g_sensitivity @ specific_force])

Consumers' conventions (docs/formats.md §2):

* PX4 (``CAL_ACC0_*``, ``CAL_GYRO0_*``): corrected = (raw - OFF) * SCALE per
  axis, so OFF = bias and SCALE = 1 / scale; the off-diagonal terms are dropped.
  Gyro: offsets only.
* ArduPilot (``INS_ACCOFFS_*``, ``INS_ACCSCAL_*``, ``INS_GYROFFS_*``): the same
  convention (subtract the offset, then multiply by the scale).
* imucal (Ferraris): corrected accel = R_a^-1 K_a^-1 (raw - b_a), gyro =
  R_g^-1 K_g^-1 (raw - K_ga @ accel - b_g); K = diag, R has unit rows, so
  K R = matrix exactly.
* MicroStrain 3DM-GX3-25: 0xC9 (accel bias, g) or 0xCA (gyro bias, rad/s),
  then 0xD0 to store; the unit subtracts the bias from its output.
* VectorNav VN-100: register 25 (accel) / 84 (gyro) ``out = C (meas - B)``,
  so C = inv(matrix), B = bias: the full model except g-sensitivity.
* Kalibr ``imu.yaml``: continuous-time noise densities and random walks (from
  the unit's latest noise analysis); no calibration parameters.

The JSON is the reference: it carries the whole model, its correction, the
1-sigma uncertainties, the units and conventions, the checks and verdict, and
the provenance (input hashes), signed with Ed25519 (:mod:`.signing`).

Free text (the unit's serial and model, names of people and tokens, notes,
reasons) reaches a file only through the escaping rule of that file's format,
one ``escape_<format>`` next to each writer (docs/contract.md §2.1: no export gains a
line, a parameter or a symbol from free text):

* px4, ardupilot, kalibr, vectornav: text sits in comment lines only, as one
  line of printable ASCII (:func:`imulab.app.text.escape_line`: Python's ``unicode_escape``;
  ``\\`` for a backslash, ``\n``, ``\t``, ``\xNN``, ``\uNNNN`` for the rest), so
  no consumer can split it (CR, LF, NEL, U+2028 ...) or choke on it (NUL).
* c: comments as above, with no ``*/``, ``/*`` or ``??`` left (:func:`escape_c_comment`);
  string literals as UTF-8 bytes with octal escapes (:func:`escape_c_string`).
* json, imucal: the JSON encoder (:func:`_json_bytes`); yaml: PyYAML's safe emitter, checked to load
  back to the same document (:func:`_yaml_bytes`).
* microstrain: binary commands, no text at all.

A calibration of a new ``kind`` plugs in with :func:`writer`.
"""

from __future__ import annotations

import json
import re
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime

import numpy as np
import yaml

from ... import __version__
from ...core.errors import InputError
from ...core.noise import nominal_rate_hz
from ..records.verdict import worst_axis
from ..signing import service as signing
from ..text import escape_line

SCHEMA_VERSION = 1
SCHEMA_ID = "imulab-calibration/1"
#: The GX3-25's own g (its protocol scales accelerations by this value).
GX3_G = 9.80665

CONVENTIONS = {
    "sensor_frame": "right-handed, x forward, y right, z down (3DM-GX3-25 case markings)",
    "navigation_frame": "local NED",
    "specific_force": "accelerometers measure specific force: at rest the axis that points up reads +g; "
                      "level and at rest a unit with z down reads (0, 0, -g)",
    "model": "measured = bias + matrix @ true; matrix = diag(scale) @ misalignment (unit diagonal); "
             "misalignment[i][j] is the share of axis j seen by sensor i",
    "gyro_g_sensitivity": "gyroscopes may add g_sensitivity @ specific_force (rad/s per m/s^2) to measured",
    "correction": "true = correction_matrix @ (measured - bias [- g_sensitivity @ specific_force]); "
                  "correction_matrix = inv(matrix)",
    "matrices": "row-major: matrix[i][j] is row i (sensor axis i), column j (true axis j)",
    "uncertainty": "1 sigma (coverage factor k = 1), same units as the parameter",
}


@dataclass(frozen=True)
class ExportRecord:
    """Everything an exporter may write about one calibration (SI, plain values)."""

    id: int
    unit: str
    unit_model: str | None
    kind: str
    revision: int
    status: str
    method: str
    bias: list
    matrix: list
    scale: list
    misalignment: list
    uncertainty: dict
    conditions: dict
    checks: list
    created_by: str
    created_at: datetime
    inputs_sha256: str
    captures: list = field(default_factory=list)
    g_sensitivity: list | None = None
    verdict: dict | None = None
    approval: dict | None = None
    noise: dict | None = None  # the unit's latest noise analysis (for Kalibr)
    exported_at: datetime | None = None
    exported_by: str | None = None
    thermal: dict | None = None  # kind "thermal": reference_c, range_c, order, accel, gyro (exports/thermal.py)

    @property
    def in_counts(self) -> bool:
        return self.kind == "accel" and self.conditions.get("units") == "counts"

    @property
    def quantity(self) -> str:
        return "acceleration" if self.kind == "accel" else "angular rate"

    @property
    def si_unit(self) -> str:
        return "m/s^2" if self.kind == "accel" else "rad/s"

    @property
    def bias_unit(self) -> str:
        return "counts" if self.in_counts else self.si_unit

    def correction_matrix(self) -> np.ndarray:
        return np.linalg.inv(np.asarray(self.matrix, dtype=float))

    def onboard_bias(self) -> np.ndarray:
        """A bias the device already subtracted during the capture (SI), else zeros."""
        ob = self.conditions.get("onboard_bias")
        if isinstance(ob, dict):
            ob = ob.get(self.kind)
        return np.asarray(ob, dtype=float).reshape(3) if ob is not None else np.zeros(3)

    def label(self) -> str:
        return f"unit {self.unit}{f' ({self.unit_model})' if self.unit_model else ''}, {self.kind} calibration " \
               f"id {self.id} revision {self.revision}, method {self.method}"

    def status_line(self) -> str:
        if self.status == "approved" and self.approval:
            return f"status approved by {self.approval.get('approved_by')} at {self.approval.get('approved_at')}"
        if self.status == "draft":
            return "status DRAFT: not approved; do not ship to a vehicle until a supervisor approves it"
        return f"status {self.status}: a newer approved revision exists; prefer it"


def _safe_stem(rec: ExportRecord) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", f"{rec.unit}-{rec.kind}-r{rec.revision}")


def _f32(x: float) -> str:
    """Enough digits for a float32 parameter to round-trip (9 significant)."""
    return f"{float(x):.9g}"


def _offdiag_text(rec: ExportRecord) -> str:
    m = np.asarray(rec.misalignment, dtype=float)
    off = m - np.diag(np.diag(m))
    worst = float(np.max(np.abs(off)))
    norm = float(np.linalg.norm(off, 2))
    at = f"{norm * 9.80665:.3g} m/s^2 at 1 g" if rec.kind == "accel" else f"{norm * 100:.3g} % of the rate"
    return (f"the off-diagonal misalignment terms (largest |misalignment[i][j]| = {worst:.3g}, "
            f"{np.degrees(worst):.3g} deg; worst-case error {at})")


def _header_lines(rec: ExportRecord, what: str) -> list[str]:
    lines = [
        f"imulab {__version__} calibration export for {what}",
        rec.label(),
        rec.status_line(),
        f"inputs sha256 {rec.inputs_sha256}",
    ]
    if rec.verdict is not None:
        v = rec.verdict
        lines.append("verdict PASSED" if v.get("passed") else "verdict FAILED: " + "; ".join(v.get("reasons", [])))
    if rec.exported_at:
        lines.append(f"exported {rec.exported_at.isoformat()} by {rec.exported_by}")
    return lines


def _need_si(rec: ExportRecord, fmt: str):
    if rec.in_counts:
        raise InputError("format", f"format {fmt!r} needs a calibration in SI units, but calibration {rec.id} maps "
                                   "raw counts; recalibrate with units m/s^2 or g, or use json, c or imucal")


# --------------------------------------------------------------------------- registry
#: (format, kind) -> writer of that kind of calibration in that format (see :func:`writer`).
WRITERS: dict[tuple[str, str], Callable[[ExportRecord], bytes]] = {}
#: kind -> its reference document (json and yaml write it; see :func:`document`).
DOCUMENTS: dict[str, Callable[[ExportRecord], dict]] = {}


def writer(fmt: str, *kinds: str):
    """Register the decorated function as the writer of ``kinds`` of calibration in format ``fmt``.

    A new kind (e.g. thermal) plugs in with ``@writer("px4", "thermal")`` on a
    function of an :class:`ExportRecord` that returns the file's bytes; its
    free text must go through that format's ``escape_<format>``.
    """
    def register(fn):
        for k in kinds:
            WRITERS[(fmt, k)] = fn
        return fn
    return register


def document(*kinds: str):
    """Register the decorated function as the reference document (json, yaml) of ``kinds`` of calibration."""
    def register(fn):
        for k in kinds:
            DOCUMENTS[k] = fn
        return fn
    return register


# --------------------------------------------------------------------------- json / yaml
@document("accel", "gyro")
def reference_document(rec: ExportRecord) -> dict:
    """The reference document (unsigned): model, correction, uncertainty, conventions, provenance."""
    model = {"bias": rec.bias, "matrix": rec.matrix, "scale": rec.scale, "misalignment": rec.misalignment,
             "correction_matrix": rec.correction_matrix().tolist()}
    units = {"bias": rec.bias_unit, "matrix": "counts per m/s^2" if rec.in_counts else "1 (dimensionless)",
             "scale": "counts per m/s^2" if rec.in_counts else "1 (dimensionless)",
             "misalignment": "1 (dimensionless share; small angles in rad)",
             "correction_matrix": "m/s^2 per count" if rec.in_counts else "1 (dimensionless)",
             "true": rec.si_unit, "measured": rec.bias_unit}
    if rec.g_sensitivity is not None:
        model["g_sensitivity"] = rec.g_sensitivity
        units["g_sensitivity"] = "rad/s per m/s^2"
    equation = "measured = bias + matrix @ true" + (" + g_sensitivity @ specific_force" if rec.g_sensitivity else "")
    correction = ("true = correction_matrix @ (measured - bias"
                  + (" - g_sensitivity @ specific_force)" if rec.g_sensitivity else ")"))
    return {
        "format": "imulab-calibration",
        "schema": SCHEMA_ID,
        "schema_version": SCHEMA_VERSION,
        "unit": {"serial": rec.unit, "model": rec.unit_model},
        "kind": rec.kind,
        "quantity": rec.quantity,
        "id": rec.id,
        "revision": rec.revision,
        "status": rec.status,
        "method": rec.method,
        "model": {**model, "equation": equation, "correction": correction},
        "uncertainty": {**rec.uncertainty, "coverage": "1 sigma (k = 1)"},
        "units": units,
        "conventions": CONVENTIONS,
        "conditions": rec.conditions,
        "checks": rec.checks,
        "verdict": rec.verdict,
        "approval": rec.approval,
        "provenance": {
            "software": f"imulab {__version__}",
            "created_by": rec.created_by,
            "created_at": rec.created_at.isoformat(),
            "approved_by": (rec.approval or {}).get("approved_by"),
            "approved_at": (rec.approval or {}).get("approved_at"),
            "inputs_sha256": rec.inputs_sha256,
            "inputs_digest": "SHA-256 over, for each capture in order, 'label|units|rate_hz|' then its samples as "
                             "little-endian float64 (raw, as received)",
            "captures": [{"label": c["label"], "n_samples": c["n_samples"], "n_channels": c.get("n_channels"),
                          "rate_hz": c.get("rate_hz"), "units": c.get("units"), "sha256": c["sha256"]}
                         for c in rec.captures],
            "exported_at": rec.exported_at.isoformat() if rec.exported_at else None,
            "exported_by": rec.exported_by,
        },
    }


def _json_bytes(doc: dict) -> bytes:
    """The json rule: the standard encoder escapes every string (``"``, ``\\`` and U+0000..U+001F, RFC 8259
    section 7); other characters stay as UTF-8, where they cannot end a string or a line."""
    return (json.dumps(doc, indent=2, ensure_ascii=False, allow_nan=False) + "\n").encode("utf-8")


_YAML_HEAD = "# imulab calibration (reference document in YAML; the signature covers the parsed document, " \
             "RFC 8785 canonical JSON)\n"


def _yaml_bytes(doc: dict) -> bytes:
    """The yaml rule: PyYAML's safe emitter quotes and escapes every string that needs it, and the result
    must load back (``yaml.safe_load``) to ``doc`` itself.

    Text stays readable (UTF-8) unless that check fails: PyYAML 6 writes U+0085 (NEL) raw inside a quoted
    scalar, which its own reader then folds into a space; such a document is written with every non-ASCII
    character escaped (``allow_unicode=False``), which round-trips.
    """
    for allow_unicode in (True, False):
        text = yaml.safe_dump(doc, sort_keys=False, allow_unicode=allow_unicode, default_flow_style=None, width=120)
        if yaml.safe_load(text) == doc:
            return (_YAML_HEAD + text).encode("utf-8")
    raise InputError("format", "this calibration's text cannot be written as YAML that reads back the same; "
                               "use format json")  # pragma: no cover - not reached by any unicode text we know


# --------------------------------------------------------------------------- PX4
PX4_REAL32 = 9  # MAV_PARAM_TYPE_REAL32


def escape_px4(text) -> str:
    """Free text in a QGroundControl .params file: one ``#`` comment line of printable ASCII (:func:`escape_line`).

    QGroundControl reads the file line by line and takes every line that does not start with ``#`` as
    ``vehicle<TAB>component<TAB>NAME<TAB>value<TAB>type``; escaped text can never start such a line.
    """
    return escape_line(text)


def _comments(escape: Callable[[str], str], leader: str, texts) -> list[str]:
    """Comment lines of a line-oriented format, every text through that format's escaping rule."""
    return [f"{leader} {escape(t)}".rstrip() for t in texts]


@writer("px4", "accel", "gyro")
def render_px4(rec: ExportRecord) -> bytes:
    _need_si(rec, "px4")
    bias = np.asarray(rec.bias, dtype=float)
    scale = np.asarray(rec.scale, dtype=float)
    notes = _header_lines(rec, "PX4 (QGroundControl .params)")
    params: list[tuple[str, float]] = []
    if rec.kind == "accel":
        px4_scale = 1.0 / scale
        if np.any(px4_scale < 0.1) or np.any(px4_scale > 3.0):
            raise InputError("format", f"PX4 accepts CAL_ACC0_*SCALE in 0.1..3.0; this calibration needs "
                                       f"{', '.join(f'{s:.4g}' for s in px4_scale)}; check the units of the capture")
        notes += ["PX4 applies corrected = (raw - CAL_ACC0_xOFF) * CAL_ACC0_xSCALE per axis:",
                  "  xOFF = imulab bias (m/s^2), xSCALE = 1 / imulab scale.",
                  f"NOT CARRIED: {_offdiag_text(rec)}; PX4 keeps only the diagonal."]
        params += [(f"CAL_ACC0_{a}OFF", b) for a, b in zip("XYZ", bias)]
        params += [(f"CAL_ACC0_{a}SCALE", s) for a, s in zip("XYZ", px4_scale)]
        notes.append("CAL_ACC0_ID is not set: PX4 uses a calibration only for the sensor whose device id matches; "
                     "load this file on the vehicle that carries this unit, or set CAL_ACC0_ID to its id.")
    else:
        notes += ["PX4 applies corrected = raw - CAL_GYRO0_xOFF per axis: xOFF = imulab bias (rad/s).",
                  f"NOT CARRIED: the gyro scale factors (scale = {', '.join(f'{s:.6g}' for s in scale)}; "
                  "PX4 has no gyro scale) and " + _offdiag_text(rec)
                  + (" and the g-sensitivity" if rec.g_sensitivity else "") + ".",
                  "CAL_GYRO0_ID is not set: load on the vehicle that carries this unit, or set it to its id."]
        params += [(f"CAL_GYRO0_{a}OFF", b) for a, b in zip("XYZ", bias)]
    lines = _comments(escape_px4, "#", [*notes, ""])
    lines.append("# Vehicle-Id\tComponent-Id\tName\tValue\tType")  # QGroundControl's own column header
    lines += [f"1\t1\t{name}\t{_f32(v)}\t{PX4_REAL32}" for name, v in params]
    return ("\n".join(lines) + "\n").encode()


# --------------------------------------------------------------------------- ArduPilot
def escape_ardupilot(text) -> str:
    """Free text in an ArduPilot .param file: one ``#`` comment line of printable ASCII (:func:`escape_line`).

    ArduPilot (AP_Param defaults files, MAVProxy, Mission Planner) reads ``NAME,value`` (or space/tab
    separated) lines and skips lines starting with ``#``; escaped text can never start a parameter line.
    """
    return escape_line(text)


@writer("ardupilot", "accel", "gyro")
def render_ardupilot(rec: ExportRecord) -> bytes:
    _need_si(rec, "ardupilot")
    bias = np.asarray(rec.bias, dtype=float)
    scale = np.asarray(rec.scale, dtype=float)
    notes = _header_lines(rec, "ArduPilot (.param)")
    params: list[tuple[str, float]] = []
    if rec.kind == "accel":
        ap_scale = 1.0 / scale
        if np.any(np.abs(bias) > 3.5):
            raise InputError("format", f"ArduPilot accepts INS_ACCOFFS_* within +-3.5 m/s^2; this calibration has "
                                       f"{', '.join(f'{b:.4g}' for b in bias)} m/s^2")
        if np.any(ap_scale < 0.8) or np.any(ap_scale > 1.2):
            raise InputError("format", f"ArduPilot accepts INS_ACCSCAL_* in 0.8..1.2; this calibration needs "
                                       f"{', '.join(f'{s:.4g}' for s in ap_scale)}")
        notes += ["ArduPilot subtracts INS_ACCOFFS_x, then multiplies by INS_ACCSCAL_x (per axis):",
                  "  INS_ACCOFFS = imulab bias (m/s^2), INS_ACCSCAL = 1 / imulab scale (first IMU; rename to "
                  "INS_ACC2OFFS_/INS_ACC2SCAL_ for the second).",
                  f"NOT CARRIED: {_offdiag_text(rec)}; these parameters are per axis only."]
        params += [(f"INS_ACCOFFS_{a}", b) for a, b in zip("XYZ", bias)]
        params += [(f"INS_ACCSCAL_{a}", s) for a, s in zip("XYZ", ap_scale)]
    else:
        notes += ["ArduPilot subtracts INS_GYROFFS_x (rad/s) per axis (first IMU; INS_GYR2OFFS_ for the second).",
                  "WARNING: with INS_GYRO_CAL = 1 (the default) ArduPilot measures the gyro offsets again at every "
                  "boot and overwrites these; set INS_GYRO_CAL = 0 to keep them (the offsets then no longer follow "
                  "temperature or ageing: keep this calibration current).",
                  f"NOT CARRIED: the gyro scale factors (scale = {', '.join(f'{s:.6g}' for s in scale)}), "
                  + _offdiag_text(rec) + (" and the g-sensitivity" if rec.g_sensitivity else "") + "."]
        params += [(f"INS_GYROFFS_{a}", b) for a, b in zip("XYZ", bias)]
    t_cal = (rec.conditions or {}).get("temperature_c")
    if t_cal is not None:  # ArduPilot's own calibration saves it: its temperature correction is 0 there
        params.append((f"INS_{'ACC' if rec.kind == 'accel' else 'GYR'}1_CALTEMP", float(t_cal)))
        notes.append(f"INS_{'ACC' if rec.kind == 'accel' else 'GYR'}1_CALTEMP = the die temperature of the captures "
                     f"({float(t_cal):.2f} C): a temperature calibration (INS_TCAL1_*) refers its terms to it.")
    lines = _comments(escape_ardupilot, "#", notes)
    lines += [f"{name},{_f32(v)}" for name, v in params]
    return ("\n".join(lines) + "\n").encode()


# --------------------------------------------------------------------------- Kalibr
def _noise_value(noise: dict, group: str, keys: tuple[str, ...]):
    g = (noise or {}).get(group) or {}
    for k in keys:
        v = worst_axis(g.get(k))
        if v is not None:
            return v, 1
    return None, 0


def escape_kalibr(text) -> str:
    """Free text in a Kalibr imu.yaml: one ``#`` comment line of printable ASCII (:func:`escape_line`).

    YAML ends a comment at any line break (LF, CR, and for PyYAML also NEL, U+2028, U+2029) and refuses
    non-printable characters anywhere in the stream; escaped text has neither.
    """
    return escape_line(text)


@writer("kalibr", "accel", "gyro")
def render_kalibr(rec: ExportRecord) -> bytes:
    noise = rec.noise
    if not noise or not noise.get("result"):
        raise InputError("format", f"format 'kalibr' needs a finished noise analysis of unit {rec.unit} "
                                   f"(Kalibr's imu.yaml holds noise densities and random walks, which a calibration "
                                   f"does not measure); analyse a static record of the unit first (POST "
                                   f"/api/units/{rec.unit}/noise-analyses). Any static record "
                                   "gives the file; an hour or more resolves the random walks, a shorter one gives "
                                   "upper bounds, and the file says so")
    res = noise["result"]
    fields = {
        "accelerometer_noise_density": _noise_value(res, "accel", ("vrw", "white", "noise_density")),
        "accelerometer_random_walk": _noise_value(res, "accel", ("random_walk",)),
        "gyroscope_noise_density": _noise_value(res, "gyro", ("arw", "white", "noise_density")),
        "gyroscope_random_walk": _noise_value(res, "gyro", ("random_walk",)),
    }
    notes = []
    k = res.get("kalibr")
    if isinstance(k, dict):  # the noise analysis's own Kalibr reading (upper bounds where unresolved)
        for name in fields:
            if k.get(name) is not None:
                fields[name] = (float(k[name]), 1)
        notes = [str(n) for n in k.get("notes", [])]
    missing = [k for k, (v, _) in fields.items() if v is None]
    if missing:
        raise InputError("format", f"noise analysis {noise.get('id')} of unit {rec.unit} gives no "
                                   f"{', '.join(missing)} (the Allan curve did not reach that slope); record a longer "
                                   "static capture and analyse it again")
    measured = noise.get("rate_hz") or rec.conditions.get("rate_hz")
    rate = nominal_rate_hz(float(measured))  # Kalibr wants the configured rate, not the clock's error
    units = {"accelerometer_noise_density": "m/s^2/sqrt(Hz)  (= VRW in m/s/sqrt(s))",
             "accelerometer_random_walk": "m/s^3/sqrt(Hz)  (= accel bias random walk in m/s^2/sqrt(s))",
             "gyroscope_noise_density": "rad/s/sqrt(Hz)  (= ARW in rad/sqrt(s))",
             "gyroscope_random_walk": "rad/s^2/sqrt(Hz)  (= gyro bias random walk in rad/s/sqrt(s))"}
    texts = _header_lines(rec, "Kalibr (imu.yaml)")
    texts += [f"noise from noise analysis {noise.get('id')} ({noise.get('created_at')}); the largest of the three "
              "axes where the analysis gives one per axis.",
              "These are CONTINUOUS-TIME densities, not per-sample sigmas: at update_rate f the discrete white-noise",
              "sigma is density * sqrt(f) (= density / sqrt(dt)) and the discrete bias random-walk step is",
              "random_walk / sqrt(f) (= random_walk * sqrt(dt)). Kalibr users often inflate these (x2..x10) to cover",
              "unmodelled effects; that choice is yours, not the workbench's.",
              "NOT CARRIED: the calibration parameters themselves (Kalibr's imu.yaml has no fields for them).",
              "Set rostopic to your IMU topic."]
    if rate != float(measured):
        texts.append(f"update_rate: the nominal rate; the record measured {float(measured):.6g} Hz.")
    texts += [f"note: {n}" for n in notes]
    lines = _comments(escape_kalibr, "#", texts)
    lines.append("rostopic: /imu0")
    lines.append(f"update_rate: {float(rate):.6g}  # Hz")
    for k, (v, _) in fields.items():
        lines.append(f"{k}: {v:.6e}  # {units[k]}")
    return ("\n".join(lines) + "\n").encode()


# --------------------------------------------------------------------------- C header
def _c_num(x: float) -> str:
    r = repr(float(x))
    return r if ("." in r or "e" in r or "inf" in r or "nan" in r) else r + ".0"


def _c_vec(v) -> str:
    return "{" + ", ".join(_c_num(x) for x in v) + "}"


def _c_mat(m) -> str:
    return "{" + ", ".join(_c_vec(r) for r in m) + "}"


def escape_c_comment(text) -> str:
    r"""Free text inside a C block comment, on one line: :func:`escape_line`, then ``\x2f`` for every ``/``
    next to a ``*`` and ``\x3f`` for every ``?`` before a ``?``.

    So the text can neither end the comment (``*/``), open a nested one (``/*``, an error under
    ``-Wall -Werror``), nor form a trigraph (``??/`` is a line splice under ``-std=c99``); it is ASCII, so
    no bidirectional control (``-Wbidi-chars``) survives either.
    """
    t = re.sub(r"(?<=\*)/|/(?=\*)", r"\\x2f", escape_line(text))
    return re.sub(r"\?(?=\?)", r"\\x3f", t)


def escape_c_string(text) -> str:
    r"""Free text as the contents of a C string literal.

    Printable ASCII other than ``\``, ``"`` and ``?`` stays; every other byte of the UTF-8 form becomes a
    three-digit octal escape (``\ooo`` ends after three digits, where ``\x`` would swallow the hex digits
    that follow; ``\077`` for ``?`` keeps trigraphs out). The literal's value is the UTF-8 bytes of the text.
    """
    return "".join(chr(b) if 0x20 <= b < 0x7F and b not in b'\\"?' else f"\\{b:03o}"
                   for b in str(text).encode("utf-8", "surrogatepass"))


@writer("c", "accel", "gyro")
def render_c(rec: ExportRecord) -> bytes:
    k = rec.kind
    guard = "IMULAB_" + re.sub(r"[^A-Za-z0-9]", "_", f"{rec.unit}_{k}_R{rec.revision}").upper() + "_H"
    corr = rec.correction_matrix()
    g = rec.g_sensitivity
    head = "\n".join(f" * {escape_c_comment(t)}".rstrip() for t in _header_lines(rec, "C99"))
    lines = [f"/*\n{head}\n *",
             f" * Model:      measured = bias + matrix * true{' + g_sensitivity * specific_force' if g else ''}",
             f" * Correction: true = correction * (measured - bias{' - g_sensitivity * specific_force' if g else ''})",
             f" *             with correction = inv(matrix), row-major [row][column].",
             f" * Units: measured and bias in {rec.bias_unit}, true in {rec.si_unit}"
             + (", specific force in m/s^2, g_sensitivity in rad/s per m/s^2" if g else "") + ".",
             " * Frame: x forward, y right, z down (sensor frame). Carries the full model.",
             " */",
             f"#ifndef {guard}", f"#define {guard}", "",
             f'#define IMULAB_{k.upper()}_SERIAL "{escape_c_string(rec.unit)}"',
             f"#define IMULAB_{k.upper()}_CALIBRATION_ID {int(rec.id)}",
             f"#define IMULAB_{k.upper()}_REVISION {int(rec.revision)}",
             f'#define IMULAB_{k.upper()}_INPUTS_SHA256 "{rec.inputs_sha256}"', "",
             f"struct imulab_{k}_calibration {{",
             "    double bias[3];",
             "    double correction[3][3];",
             "    double matrix[3][3];",
             *(["    double g_sensitivity[3][3];"] if g else []),
             "};", "",
             f"static const struct imulab_{k}_calibration imulab_{k} = {{",
             f"    {_c_vec(rec.bias)},",
             f"    {_c_mat(corr)},",
             f"    {_c_mat(rec.matrix)}" + ("," if g else ""),
             *([f"    {_c_mat(g)}"] if g else []),
             "};", ""]
    if g:
        lines += [f"/* true rate from a measured rate and the specific force (m/s^2) the unit experienced */",
                  f"static inline void imulab_{k}_correct(const double measured[3], const double specific_force[3], "
                  "double out[3])",
                  "{",
                  "    double d[3];",
                  "    int i, j;",
                  "    for (i = 0; i < 3; ++i) {",
                  f"        d[i] = measured[i] - imulab_{k}.bias[i];",
                  f"        for (j = 0; j < 3; ++j) d[i] -= imulab_{k}.g_sensitivity[i][j] * specific_force[j];",
                  "    }"]
    else:
        lines += [f"/* true {rec.quantity} ({rec.si_unit}) from a measured sample ({rec.bias_unit}) */",
                  f"static inline void imulab_{k}_correct(const double measured[3], double out[3])",
                  "{",
                  "    double d[3];",
                  "    int i, j;",
                  f"    for (i = 0; i < 3; ++i) d[i] = measured[i] - imulab_{k}.bias[i];"]
    lines += ["    for (i = 0; i < 3; ++i) {",
              "        out[i] = 0.0;",
              f"        for (j = 0; j < 3; ++j) out[i] += imulab_{k}.correction[i][j] * d[j];",
              "    }",
              "}", "",
              f"#endif /* {guard} */"]
    return ("\n".join(lines) + "\n").encode()


# --------------------------------------------------------------------------- MicroStrain
def microstrain_commands(rec: ExportRecord) -> list[bytes]:
    """The command packets, in order: write the bias, then store it (with their confirm bytes)."""
    _need_si(rec, "microstrain")
    bias = rec.onboard_bias() + np.asarray(rec.bias, dtype=float)
    if rec.kind == "accel":
        write = struct.pack(">BBB3f", 0xC9, 0xB7, 0x44, *(bias / GX3_G))
        store = struct.pack(">BBBH", 0xD0, 0xC1, 0x29, 1)
    else:
        write = struct.pack(">BBB3f", 0xCA, 0x12, 0xA5, *bias)
        store = struct.pack(">BBBH", 0xD0, 0xC1, 0x29, 2)
    return [write, store]


@writer("microstrain", "accel", "gyro")
def render_microstrain(rec: ExportRecord) -> bytes:
    """The command bytes; binary, so no free text can reach them (the rule for this format is: none)."""
    return b"".join(microstrain_commands(rec))


#: Command byte -> (length, confirm bytes, what) of the commands a microstrain export holds.
MICROSTRAIN_COMMANDS = {0xC9: (15, (0xB7, 0x44), "write accel bias (g)"),
                        0xCA: (15, (0x12, 0xA5), "write gyro bias (rad/s)"),
                        0xD0: (5, (0xC1, 0x29), "store bias (1 accel, 2 gyro)")}


@dataclass(frozen=True)
class MicrostrainCommand:
    """One command of a microstrain export, checked and decoded."""

    code: int
    packet: bytes
    what: str
    values: tuple  # 3 floats (bias) or (quantity,)


def parse_microstrain(data: bytes) -> list[MicrostrainCommand]:
    """Split a microstrain export into its command packets (each checked: known command, length, confirm bytes).

    A driver sends them in order and waits for each reply (echo byte
    ``packet[0]``): ``for c in parse_microstrain(data): driver._transact(c.packet, c.code, c.what)``.
    """
    out, i = [], 0
    while i < len(data):
        code = data[i]
        if code not in MICROSTRAIN_COMMANDS:
            raise ValueError(f"byte {i}: 0x{code:02X} is not a bias command (expected 0xC9, 0xCA or 0xD0)")
        n, confirm, what = MICROSTRAIN_COMMANDS[code]
        pkt = bytes(data[i:i + n])
        if len(pkt) != n:
            raise ValueError(f"byte {i}: command 0x{code:02X} needs {n} bytes, the file has {len(pkt)} left")
        if tuple(pkt[1:3]) != confirm:
            raise ValueError(f"byte {i}: command 0x{code:02X} has confirm bytes {pkt[1]:02X} {pkt[2]:02X}, "
                             f"expected {confirm[0]:02X} {confirm[1]:02X}")
        values = struct.unpack(">3f", pkt[3:]) if n == 15 else struct.unpack(">H", pkt[3:])
        out.append(MicrostrainCommand(code, pkt, what, values))
        i += n
    return out


# --------------------------------------------------------------------------- imucal
def _ferraris_split(matrix) -> tuple[np.ndarray, np.ndarray]:
    """K (diagonal) and R (unit-norm rows) with K @ R = matrix (Ferraris' convention)."""
    m = np.asarray(matrix, dtype=float)
    norms = np.linalg.norm(m, axis=1)
    return np.diag(norms), m / norms[:, None]


@writer("imucal", "accel", "gyro")
def render_imucal(rec: ExportRecord) -> bytes:
    """imucal's JSON; its free text (``comment``) goes through the JSON encoder with every non-ASCII
    character escaped (the json rule, ASCII-only)."""
    eye, zero = np.eye(3), np.zeros(3)
    acc_unit = "counts" if rec.in_counts else "m/s^2"
    if rec.kind == "accel":
        K_a, R_a = _ferraris_split(rec.matrix)
        b_a = np.asarray(rec.bias, dtype=float)
        K_g, R_g, K_ga, b_g = eye, eye, np.zeros((3, 3)), zero
        other = "gyroscope terms are identity (this file carries the accelerometer calibration only)"
    else:
        K_g, R_g = _ferraris_split(rec.matrix)
        b_g = np.asarray(rec.bias, dtype=float)
        K_ga = np.asarray(rec.g_sensitivity, dtype=float) if rec.g_sensitivity is not None else np.zeros((3, 3))
        K_a, R_a, b_a = eye, eye, zero
        other = "accelerometer terms are identity (this file carries the gyroscope calibration only)"
    comment = (f"imulab {__version__}: {rec.label()}; {rec.status_line()}; inputs sha256 {rec.inputs_sha256}; "
               f"{other}; K = diag(row norms of matrix), R = matrix rows normalised, so R^-1 K^-1 = inv(matrix) "
               "exactly. Signature: none (imucal's loader rejects extra keys); see the signed JSON export.")
    doc = {"acc_unit": "m/s^2", "gyr_unit": "rad/s", "from_acc_unit": acc_unit, "from_gyr_unit": "rad/s",
           "comment": comment,
           "K_a": K_a.tolist(), "R_a": R_a.tolist(), "b_a": b_a.tolist(),
           "K_g": K_g.tolist(), "R_g": R_g.tolist(), "K_ga": K_ga.tolist(), "b_g": b_g.tolist(),
           "cal_type": "Ferraris", "_format_version": "2.0.0"}
    return (json.dumps(doc, indent=4) + "\n").encode()


# --------------------------------------------------------------------------- VectorNav
def vn_checksum(body: str) -> str:
    """8-bit XOR of the characters between '$' and '*' (VectorNav ASCII protocol)."""
    c = 0
    for ch in body.encode("ascii"):
        c ^= ch
    return f"{c:02X}"


def _vn(body: str) -> str:
    return f"${body}*{vn_checksum(body)}"


def escape_vectornav(text) -> str:
    """Free text in a VectorNav command file: one ``#`` comment line of printable ASCII (:func:`escape_line`);
    only the ``$VN...*XX`` lines go to the sensor, and escaped text can never start one."""
    return escape_line(text)


@writer("vectornav", "accel", "gyro")
def render_vectornav(rec: ExportRecord) -> bytes:
    _need_si(rec, "vectornav")
    reg = 25 if rec.kind == "accel" else 84
    c = rec.correction_matrix()
    b = np.asarray(rec.bias, dtype=float)
    values = [*c.reshape(-1), *b]
    texts = _header_lines(rec, f"VectorNav VN-100 (register {reg}, "
                               f"{'accelerometer' if reg == 25 else 'gyro'} compensation)")
    texts += [f"The VN-100 applies out = C (meas - B): C = inv(imulab matrix) (row-major C00..C22), "
              f"B = imulab bias ({rec.si_unit}).",
              "Send each $VN line over the serial port (the unit echoes it); $VNWNV stores the settings.",
              "The captures must have been taken with this register at identity (C = I, B = 0).",
              "NOT CARRIED: " + ("the g-sensitivity (no register for it)." if rec.g_sensitivity else "nothing "
                                 "(the register holds the full model).")]
    lines = _comments(escape_vectornav, "#", texts)
    lines.append(_vn(f"VNWRG,{reg}," + ",".join(f"{v:.9g}" for v in values)))
    lines.append(_vn("VNWNV"))
    return ("\n".join(lines) + "\n").encode()


# --------------------------------------------------------------------------- registry
@dataclass(frozen=True)
class Format:
    name: str
    media_type: str
    extension: str
    signature: str  # "document", "text" or "none"
    comment: str  # comment leader for a text signature line
    description: str


FORMATS: dict[str, Format] = {f.name: f for f in (
    Format("json", "application/json", "json", "document", "",
           "imulab reference JSON: model, correction, 1-sigma uncertainty, units and conventions, checks, verdict, "
           "provenance and input hashes; signed (Ed25519 over RFC 8785 canonical JSON)"),
    Format("yaml", "application/yaml", "yaml", "document", "",
           "the reference document in YAML, with the same signature"),
    Format("px4", "text/plain", "params", "text", "#",
           "PX4 parameters as a QGroundControl .params file (CAL_ACC0_xOFF = bias, xSCALE = 1/scale; gyro offsets "
           "only); drops the off-diagonal terms; signature in a comment line"),
    Format("ardupilot", "text/plain", "param", "text", "#",
           "ArduPilot .param (INS_ACCOFFS = bias, INS_ACCSCAL = 1/scale; INS_GYROFFS); drops the off-diagonal terms; "
           "signature in a comment line"),
    Format("kalibr", "application/yaml", "yaml", "text", "#",
           "Kalibr imu.yaml: noise densities and random walks from the unit's latest noise analysis (continuous-time "
           "units spelled out); signature in a comment line"),
    Format("c", "text/x-c", "h", "text", "//",
           "C99 header: bias, correction matrix (and g-sensitivity) and an inline correction function; signature in "
           "a comment line"),
    Format("microstrain", "application/octet-stream", "bin", "none", "",
           "3DM-GX3-25 command bytes: 0xC9 accel bias in g (or 0xCA gyro bias in rad/s) then 0xD0 store, with their "
           "confirm bytes; the unit subtracts the bias itself; carries the bias only; assumes no bias was written "
           "to the unit during the capture unless conditions.onboard_bias says so; unsigned (binary)"),
    Format("imucal", "application/json", "json", "none", "",
           "imucal (Ferraris) calibration JSON, format 2.0.0: K_a, R_a, b_a, K_g, R_g, K_ga, b_g; the other sensor's "
           "terms are identity; unsigned (imucal rejects extra keys)"),
    Format("vectornav", "text/plain", "txt", "text", "#",
           "VectorNav VN-100 register writes ($VNWRG,25 accel / 84 gyro compensation, C = inv(matrix), B = bias) "
           "and $VNWNV; signature in a comment line"),
)}



def kinds_of(fmt: Format) -> list[str]:
    """The kinds of calibration a format can carry (those with a registered writer)."""
    table = DOCUMENTS if fmt.signature == "document" else {k: w for (f, k), w in WRITERS.items() if f == fmt.name}
    return sorted(table)


def describe() -> list[dict]:
    return [{"format": f.name, "description": f.description, "media_type": f.media_type, "extension": f.extension,
             "signed": f.signature != "none", "kinds": kinds_of(f)} for f in FORMATS.values()]


def get_format(fmt: str) -> Format:
    if fmt not in FORMATS:
        raise InputError("format", f"unknown export format {fmt!r}; use one of {', '.join(FORMATS)} "
                                   "(GET /api/export-formats describes them)")
    return FORMATS[fmt]


def filename(rec: ExportRecord, fmt: Format) -> str:
    if fmt.name == "kalibr":
        return f"{_safe_stem(rec)}-imu.yaml"
    if fmt.name in ("imucal", "yaml", "vectornav", "px4", "ardupilot"):
        return f"{_safe_stem(rec)}-{fmt.name}.{fmt.extension}"
    return f"{_safe_stem(rec)}.{fmt.extension}"


def render_record(fmt_name: str, rec: ExportRecord, signer=None) -> tuple[bytes, str, str]:
    """(content, media type, file name) of ``rec`` in ``fmt_name``, signed when ``signer`` is given."""
    fmt = get_format(fmt_name)
    kinds = kinds_of(fmt)
    if rec.kind not in kinds:
        others = [f.name for f in FORMATS.values() if rec.kind in kinds_of(f)]
        raise InputError("format", f"format {fmt.name!r} cannot carry a {rec.kind} calibration (it carries "
                                   f"{', '.join(kinds) or 'none'}); use one of {', '.join(others)}")
    if fmt.signature == "document":
        doc = DOCUMENTS[rec.kind](rec)
        if signer is not None:
            doc = signing.sign_document(doc, signer)
        body = _json_bytes(doc) if fmt.name == "json" else _yaml_bytes(doc)
    else:
        body = WRITERS[(fmt.name, rec.kind)](rec)
        if fmt.signature == "text" and signer is not None:
            body = signing.sign_text(body, signer, fmt.comment)
    return body, fmt.media_type, filename(rec, fmt)
