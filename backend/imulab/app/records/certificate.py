"""The printable calibration certificate: one self-contained HTML page (inline CSS, no scripts
beyond a print button, no external resources) with a print stylesheet for A4, and its PDF
rendered by headless Chromium.

Uncertainties are printed as the standard uncertainty u (1 sigma, as stored) and the
expanded uncertainty U = k u with k = 2 (about 95 % coverage for a normal distribution;
JCGM 100:2008, "GUM", section 6).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from datetime import datetime, timezone
from pathlib import Path

import jinja2
import numpy as np

from ... import __version__
from ..config import get_settings
from ..errors import Unavailable

K_COVERAGE = 2.0
AXES = "xyz"
CHROMIUM_ENV = "IMULAB_CHROMIUM"
CHROMIUM_DEFAULT = "/usr/bin/chromium"
CHROMIUM_ARGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--no-first-run", "--disable-extensions", "--disable-sync",
                 "--no-pdf-header-footer", "--hide-scrollbars", "--mute-audio")

METHODS = {
    "closed-form": "Six-face static method (published closed form): the unit rests with each of its six faces up "
                   "(+x -x +y -y +z -z name the axis pointing up); the columns of the matrix are half the up/down "
                   "differences over local gravity, the bias the mean of the three up/down half-sums; 1-sigma "
                   "uncertainties by least squares from the residual noise.",
    "ellipsoid": "Static multi-position method: ellipsoid fit of nine or more static positions to the local gravity "
                 "magnitude; 1-sigma uncertainties from the fit.",
    "rate-table": "Rate-table method: the unit turns at known rates, clockwise and counter-clockwise, in several "
                  "mountings; per cw/ccw pair, bias = half sum and gain = half difference over the reference rate; "
                  "the full model by least squares over all cases, with 1-sigma uncertainties.",
}
GRAVITY_SOURCES = {
    "given": "value given by the operator",
    "model": "normal-gravity model from latitude and altitude",
    "standard": "standard gravity (no local value or latitude was given)",
    None: "not recorded",
}

#: The certificate's one script (no inline handler: the CSP blocks those); the HTML response allows exactly
#: this text by its hash (security.csp_allowing), and a saved copy of the file runs it as it is.
PRINT_SCRIPT = 'document.getElementById("print").addEventListener("click", () => window.print());'
#: Names of the pass/fail limits as the certificate prints them.
LIMIT_NAMES = {"bias_max": "bias", "scale_error_max": "|scale - 1|", "misalignment_max": "misalignment",
               "noise_max": "white-noise density"}
SENSORS = {"accel": "accelerometer triad", "thermal": "accelerometer and gyroscope triads against temperature"}
#: What the certificate prints of the lab (lab.service.branding; absent ones are None).
LAB = ("logo_data_uri", "lab_name", "address", "accreditation", "signatory")
#: The conditions the certificate prints (absent ones are None).
CONDITIONS = ("procedure", "rate_hz", "units", "gravity", "gravity_source", "latitude_deg", "altitude_m",
              "temperature_c", "location", "notes", "simulated")


def _fmt(x, digits=6) -> str:
    return f"{float(x):.{digits}g}"


def _text(x) -> str:
    """A value that may be missing, as text (nothing for None)."""
    return "" if x is None else str(x)


def _time(t) -> str:
    """An ISO time (datetime or string) to the second, in UTC."""
    if t is None:
        return ""
    if isinstance(t, str):
        try:
            t = datetime.fromisoformat(t)
        except ValueError:
            return t
    return t.astimezone(timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")


#: HTML-autoescaped: every value the template prints is text, so a unit's model or an operator's note can
#: never become markup (Jinja2's own escaping, the one FastAPI's templates use).
TEMPLATES = jinja2.Environment(loader=jinja2.FileSystemLoader(Path(__file__).with_name("templates")),
                               autoescape=True, undefined=jinja2.StrictUndefined, keep_trailing_newline=True)
TEMPLATES.filters.update(fmt=_fmt, utc=_time, text=_text)


def certificate_number(cal) -> str:
    return f"IMULAB-{cal.unit}-{cal.kind.upper()}-R{cal.revision}"


def _words(name) -> str:
    """A check's name as words ("face_label" -> "face label"): a certificate is read, not parsed."""
    return str(name or "").replace("_", " ")


def _subject(subject) -> str:
    """"cases[3]" -> "case 4" (counted from 1, as the procedure's steps are); other subjects as they are."""
    m = re.fullmatch(r"([A-Za-z_]+)\[(\d+)\]", str(subject or ""))
    if m:
        word = m.group(1)[:-1] if m.group(1).endswith("s") else m.group(1)
        return f"{_words(word)} {int(m.group(2)) + 1}"
    return _words(subject or "")


def _row(label: str, unit: str, values, sig, friendly=None, skip: int | None = None) -> dict:
    """One parameter's row: per axis its value and u (None for the misalignment's defined unit diagonal)."""
    cells = [None if i == skip else {"value": float(v), "u": float(s)} for i, (v, s) in enumerate(zip(values, sig))]
    return {"label": label, "unit": unit, "cells": cells, "friendly": friendly}


def _triad_rows(cal) -> list[dict]:
    """Section 5 of an accelerometer or gyroscope calibration: bias, scale, misalignment, matrix (and G)."""
    p, u = cal.parameters, cal.uncertainty or {}
    counts = cal.kind == "accel" and (cal.conditions or {}).get("units") == "counts"
    z3 = [0.0, 0.0, 0.0]
    bias = np.asarray(p["bias"], dtype=float)
    if counts:
        friendly = None
    elif cal.kind == "accel":
        friendly = "bias in mg: " + ", ".join(f"{a} {b / 9.80665e-3:+.3f} mg" for a, b in zip(AXES, bias))
    else:
        friendly = "bias in deg/h: " + ", ".join(f"{a} {np.degrees(b) * 3600:+.2f} deg/h" for a, b in zip(AXES, bias))
    bu = "counts" if counts else ("m/s^2" if cal.kind == "accel" else "rad/s")
    one = "counts per m/s^2" if counts else "1"
    scale = np.asarray(p["scale"], dtype=float)
    sf = None if counts else "scale error: " + ", ".join(f"{a} {(s - 1) * 1e6:+.0f} ppm" for a, s in zip(AXES, scale))
    rows = [_row("bias", bu, bias, u.get("bias", z3), friendly), _row("scale factor", one, scale, u.get("scale", z3), sf)]
    m = np.asarray(p["misalignment"], dtype=float)
    mu = np.asarray(u.get("misalignment", np.zeros((3, 3))), dtype=float)
    rows += [_row(f"misalignment row {AXES[i]}", "mrad", m[i] * 1e3, mu[i] * 1e3, skip=i) for i in range(3)]
    mat = np.asarray(p["matrix"], dtype=float)
    matu = np.asarray(u.get("matrix", np.zeros((3, 3))), dtype=float)
    rows += [_row(f"matrix row {AXES[i]}", one, mat[i], matu[i]) for i in range(3)]
    g = p.get("g_sensitivity")
    if g is not None:
        gu = np.asarray(u.get("g_sensitivity", np.zeros((3, 3))), dtype=float)
        rows += [_row(f"g-sensitivity row {AXES[i]}", "rad/s per m/s^2", np.asarray(g[i], dtype=float), gu[i])
                 for i in range(3)]
    return rows


def _thermal(cal) -> dict:
    """Section 5 of a thermal calibration: the bias polynomial's coefficients with their 1 sigma."""
    p, unc = cal.parameters, cal.uncertainty or {}
    order = int(p.get("order", 0))
    rows = []
    for sensor, unit in (("accel", "m/s^2"), ("gyro", "rad/s")):
        coef = (p.get(sensor) or {}).get("bias_poly") or []
        sig = (unc.get(sensor) or {}).get("bias_poly") or []
        rows += [{"sensor": sensor, "axis": a, "unit": unit, "terms": [(coef[i][k], sig[i][k]) for k in range(order + 1)]}
                 for i, a in enumerate(AXES)]
    lo, hi = p.get("range_c", [None, None])
    return {"order": order, "reference_c": p.get("reference_c"), "lo": lo, "hi": hi, "rows": rows}


def _checks(cal) -> list[dict]:
    out = []
    for c in cal.checks or []:
        state = "pass" if c.get("passed", True) else ("warning" if c.get("severity", "error") == "warning" else "FAIL")
        out.append({"name": _words(c.get("name")), "subject": _subject(c.get("subject")), "state": state,
                    "detail": c.get("detail")})
    return out


def _limits(verdict: dict | None) -> dict | None:
    lim = (verdict or {}).get("limits")
    if not lim:
        return None
    return {"model": lim.get("model"), "kind": lim.get("kind"), "updated_by": lim.get("updated_by"),
            "updated_at": lim.get("updated_at"),
            "bounds": [(name, lim[k]) for k, name in LIMIT_NAMES.items() if lim.get(k) is not None]}


def _approval(view) -> dict | None:
    appr = view.approval_public()
    if appr is None:
        return None
    who = (f"{appr['display_name']} ({appr.get('approved_by')}, {appr.get('role')})" if appr.get("display_name")
           else f"{appr.get('approved_by')} ({appr.get('role')})")
    return {**appr, "who": who, "signed_by": appr.get("display_name") or appr.get("approved_by") or ""}


def _equipment(cond: dict) -> list[str]:
    equipment = cond.get("equipment") or []
    equipment = [equipment] if isinstance(equipment, str) else list(equipment)
    for key in ("imu", "table", "fixture", "devices"):
        if cond.get(key) and not isinstance(cond.get(key), (dict, list)):
            equipment.append(f"{key}: {cond[key]}")
    return equipment


def render_html(ctx: dict) -> str:
    """The certificate of ``ctx["view"]`` (a :class:`~imulab.app.records.readmodel.CalibrationView`) from the
    template ``templates/certificate.html``; ``ctx`` as :func:`imulab.app.records.service.certificate_context`."""
    view = ctx["view"]
    cal = view.cal
    cond = cal.conditions or {}
    v = view.verdict
    verdict = v and {"passed": v.get("passed"), "basis": v.get("basis", "live"), "reasons": v.get("reasons"),
                     "warnings": v.get("warnings")}
    lab = ctx.get("lab") or {}
    return TEMPLATES.get_template("certificate.html").render(
        cal=cal, unit=view.unit, status=cal.status, number=certificate_number(ctx["cal"]),
        sensor=SENSORS.get(cal.kind, "gyroscope triad"), method=METHODS.get(cal.method, "as named"),
        cond={**{k: cond.get(k) for k in CONDITIONS}, "rate_hz": cond.get("rate_hz", 0)},
        gravity_source=GRAVITY_SOURCES.get(cond.get("gravity_source"), cond.get("gravity_source")),
        equipment=_equipment(cond), captures=view.captures, n_samples=sum(c.n_samples for c in view.captures),
        version=__version__, thermal=_thermal(cal) if cal.kind == "thermal" else None,
        rows=[] if cal.kind == "thermal" else _triad_rows(cal), axes=AXES, k=K_COVERAGE,
        g_sensitivity=cal.parameters.get("g_sensitivity") is not None, checks=_checks(cal), verdict=verdict,
        limits=_limits(v), approval=_approval(view), lab={k: lab.get(k) for k in LAB}, key_id=ctx.get("key_id"),
        issued_at=ctx["issued_at"], issued_by=ctx["issued_by"], print_script=PRINT_SCRIPT,
        simulated=bool(cond.get("simulated")))


class PdfUnavailable(Unavailable):
    """No Chromium to print the PDF (503; the message says what to install)."""


def chromium_path() -> str | None:
    p = get_settings().chromium
    if os.path.isfile(p) and os.access(p, os.X_OK):
        return p
    return shutil.which("chromium") or shutil.which("chromium-browser")


def html_to_pdf(html: str, *, timeout_s: float = 90.0) -> bytes:
    """Print ``html`` to PDF with headless Chromium (A4 from the page's @page rule)."""
    exe = chromium_path()
    if exe is None:
        raise PdfUnavailable(f"no Chromium to render the PDF (looked for {CHROMIUM_DEFAULT} and ${CHROMIUM_ENV}); "
                             "install it (make chromium) or print the HTML certificate from a browser")
    with tempfile.TemporaryDirectory(prefix="imulab-cert-") as d:
        src = Path(d) / "certificate.html"
        out = Path(d) / "certificate.pdf"
        src.write_text(html, encoding="utf-8")
        cmd = [exe, *CHROMIUM_ARGS, f"--user-data-dir={Path(d) / 'profile'}", f"--print-to-pdf={out}", src.as_uri()]
        try:
            proc = subprocess.run(cmd, capture_output=True, timeout=timeout_s, stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            raise PdfUnavailable(f"Chromium did not finish the PDF within {timeout_s:.0f} s; retry, or print the "
                                 "HTML certificate") from None
        if not out.exists() or out.stat().st_size == 0:
            tail = proc.stderr.decode("utf-8", "replace").strip().splitlines()[-3:]
            raise PdfUnavailable("Chromium produced no PDF (exit status {}): {}".format(proc.returncode, " | ".join(tail)))
        return out.read_bytes()
