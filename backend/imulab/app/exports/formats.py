"""Export formats. ``json`` is the reference format; the others follow (issue 8)."""

from __future__ import annotations

import json

import numpy as np

from ... import __version__

SCHEMA_VERSION = 1

CONVENTIONS = {
    "sensor_frame": "right-handed, x forward, y right, z down (3DM-GX3-25 case markings)",
    "specific_force": "at rest the axis that points up reads +g",
    "model": "measured = bias + matrix @ true; matrix = diag(scale) @ misalignment (unit diagonal)",
    "correction": "true = correction_matrix @ (measured - bias); correction_matrix = inv(matrix)",
}


def _json(cal) -> tuple[bytes, str, str]:
    m = np.asarray(cal.matrix)
    bias_units = ("counts" if cal.conditions.get("units") == "counts" else "m/s^2") if cal.kind == "accel" else "rad/s"
    doc = {
        "format": "imulab-calibration",
        "schema_version": SCHEMA_VERSION,
        "unit": {"serial": cal.unit},
        "kind": cal.kind,
        "id": cal.id,
        "revision": cal.revision,
        "status": cal.status,
        "method": cal.method,
        "model": {
            "bias": cal.bias,
            "matrix": cal.matrix,
            "scale": cal.scale,
            "misalignment": cal.misalignment,
            "correction_matrix": np.linalg.inv(m).tolist(),
        },
        "uncertainty": cal.uncertainty,
        "units": {"bias": bias_units, "matrix": "counts per m/s^2" if bias_units == "counts" else "1"},
        "conventions": CONVENTIONS,
        "conditions": cal.conditions,
        "checks": cal.checks,
        "provenance": {
            "software": f"imulab {__version__}",
            "created_by": cal.created_by,
            "created_at": cal.created_at.isoformat(),
            "approved_by": cal.approved_by,
            "inputs_sha256": cal.inputs_sha256,
            "captures": [{"label": c.label, "n_samples": c.n_samples, "sha256": c.sha256} for c in cal.captures],
        },
    }
    if getattr(cal, "g_sensitivity", None) is not None:
        doc["model"]["g_sensitivity"] = cal.g_sensitivity
    body = json.dumps(doc, indent=2).encode()
    return body, "application/json", f"{cal.unit}-{cal.kind}-r{cal.revision}.json"


FORMATS = {
    "json": (_json, "imulab reference JSON: model, correction, uncertainty, conventions, provenance"),
}


def describe() -> list[dict]:
    return [{"format": k, "description": d} for k, (_, d) in FORMATS.items()]


def render(fmt: str, cal):
    if fmt not in FORMATS:
        from ...core.errors import InputError

        raise InputError("format", f"unknown export format {fmt!r}; use one of {', '.join(FORMATS)}")
    return FORMATS[fmt][0](cal)
