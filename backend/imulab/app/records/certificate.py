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
from html import escape
from pathlib import Path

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

CSS = """
:root { --ink: #111; --muted: #555; --line: #bbb; --ok: #0a6b2d; --bad: #a4161a; --warn: #8a5a00; }
* { box-sizing: border-box; }
body { font: 10.5pt/1.35 "DejaVu Sans", "Liberation Sans", Arial, sans-serif; color: var(--ink); margin: 0;
       background: #eee; font-variant-ligatures: none; }
.page { background: #fff; max-width: 210mm; margin: 12px auto; padding: 16mm 14mm; position: relative; }
header { display: flex; justify-content: space-between; align-items: flex-start; border-bottom: 2px solid var(--ink);
         padding-bottom: 6px; margin-bottom: 10px; }
h1 { font-size: 18pt; margin: 0; letter-spacing: .02em; }
h2 { font-size: 11.5pt; margin: 14px 0 4px; border-bottom: 1px solid var(--line); padding-bottom: 2px;
     break-after: avoid; }
.certno { text-align: right; font-size: 9.5pt; }
.certno strong { font-size: 11pt; }
table { border-collapse: collapse; width: 100%; font-size: 9.5pt; break-inside: avoid; }
th, td { border: 1px solid var(--line); padding: 2px 5px; text-align: left; vertical-align: top; }
th { background: #f2f2f2; font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
dl { display: grid; grid-template-columns: 44mm 1fr; gap: 1px 8px; margin: 0; }
dt { color: var(--muted); } dd { margin: 0; }
.badge { display: inline-block; padding: 1px 8px; border-radius: 3px; font-weight: 700; color: #fff; }
.passed { background: var(--ok); } .failed { background: var(--bad); } .draft { background: var(--warn); }
.muted { color: var(--muted); } .small { font-size: 8.5pt; } .mono { font-family: "DejaVu Sans Mono", monospace;
  font-size: 8pt; word-break: break-all; }
ul { margin: 2px 0 2px 18px; padding: 0; }
.sign { display: grid; grid-template-columns: 1fr 1fr; gap: 10mm; margin-top: 10px; }
.sign div { border-top: 1px solid var(--ink); padding-top: 3px; min-height: 14mm; }
.logo { max-height: 18mm; max-width: 60mm; display: block; margin-bottom: 2mm; }
.lab { font-weight: bold; font-size: 12pt; }
.simulated { border: 3px solid #b00020; background: #fde7ea; color: #7a0015; padding: 3mm 4mm; margin: 0 0 4mm; font-size: 11pt; }
.watermark { position: absolute; top: 95mm; left: 0; right: 0; text-align: center; font-size: 54pt; font-weight: 800;
             color: rgba(164, 22, 26, .13); transform: rotate(-28deg); pointer-events: none; }
.toolbar { max-width: 210mm; margin: 12px auto 0; text-align: right; }
.toolbar button { font: inherit; padding: 4px 12px; }
footer { margin-top: 12px; border-top: 1px solid var(--line); padding-top: 4px; }
@page { size: A4; margin: 14mm 12mm 16mm;
  @bottom-left { content: "imulab calibration certificate"; font: 8pt "DejaVu Sans", Arial, sans-serif; color: #555; }
  @bottom-right { content: "page " counter(page) " of " counter(pages); font: 8pt "DejaVu Sans", Arial, sans-serif;
                  color: #555; } }
/* On a screen narrower than A4 the sheet shrinks with it; hashes and tables never push it sideways. */
@media screen and (max-width: 820px) {
  .page { margin: 0; padding: 6mm 4mm; }
  header { flex-wrap: wrap; gap: 6px; }
  table { display: block; overflow-x: auto; }
}
.mono { overflow-wrap: anywhere; }
@media print {
  body { background: #fff; }
  .page { margin: 0; padding: 0; max-width: none; }
  .no-print { display: none !important; }
  h2, table, dl, .sign { break-inside: avoid; }
  .badge { -webkit-print-color-adjust: exact; print-color-adjust: exact; }
  th { -webkit-print-color-adjust: exact; print-color-adjust: exact; }
}
"""


def _e(x) -> str:
    return escape("" if x is None else str(x))


def _fmt(x, digits=6) -> str:
    return f"{float(x):.{digits}g}"


def certificate_number(cal) -> str:
    return f"IMULAB-{cal.unit}-{cal.kind.upper()}-R{cal.revision}"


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


def _row(label: str, unit: str, values, sig, friendly=None, skip: int | None = None) -> str:
    cells = [f"<td>{_e(label)}</td><td>{_e(unit)}</td>"]
    for i, (v, s) in enumerate(zip(values, sig)):
        if i == skip:  # the unit diagonal of the misalignment: defined, not measured
            cells.append('<td class="num">1 (def.)</td><td class="num">&ndash;</td><td class="num">&ndash;</td>')
            continue
        cells.append(f'<td class="num">{_fmt(v, 7)}</td><td class="num">{_fmt(s, 2)}</td>'
                     f'<td class="num">{_fmt(K_COVERAGE * s, 2)}</td>')
    out = "<tr>" + "".join(cells) + "</tr>"
    if friendly:
        out += f'<tr class="small muted"><td colspan="2"></td><td colspan="9">{_e(friendly)}</td></tr>'
    return out


def _thermal_results(cal) -> str:
    """Bias polynomial coefficients with their 1 sigma, per sensor and axis."""
    extra = cal.model_extra or {}
    order = int(extra.get("order", 0))
    unc = cal.uncertainty or {}
    rows = []
    for sensor, unit in (("accel", "m/s^2"), ("gyro", "rad/s")):
        coef = (extra.get(sensor) or {}).get("bias_poly") or []
        sig = (unc.get(sensor) or {}).get("bias_poly") or []
        for i, a in enumerate("xyz"):
            cells = "".join(f"<td>{_fmt(coef[i][k])} &plusmn; {_fmt(sig[i][k], 2)}</td>" for k in range(order + 1))
            rows.append(f"<tr><th>{_e(sensor)} {a} ({_e(unit)}/C^k)</th>{cells}</tr>")
    head = "".join(f"<th>c{k}</th>" for k in range(order + 1))
    lo, hi = extra.get("range_c", [None, None])
    return (f"<p>bias(T) = sum c<sub>k</sub> (T - {_fmt(extra.get('reference_c'), 4)} C)<sup>k</sup>, "
            f"calibrated over {_fmt(lo, 4)} .. {_fmt(hi, 4)} C, order {order}.</p>"
            f"<table><tr><th></th>{head}</tr>{''.join(rows)}</table>")


def _results(cal) -> str:
    kind = cal.kind
    if kind == "thermal":
        return _thermal_results(cal)
    counts = kind == "accel" and cal.conditions.get("units") == "counts"
    bu = "counts" if counts else ("m/s^2" if kind == "accel" else "rad/s")
    u = cal.uncertainty or {}
    z3 = [0.0, 0.0, 0.0]
    bias = np.asarray(cal.bias, dtype=float)
    ub = u.get("bias", z3)
    if counts:
        friendly = None
    elif kind == "accel":
        friendly = "bias in mg: " + ", ".join(f"{a} {b / 9.80665e-3:+.3f} mg" for a, b in zip(AXES, bias))
    else:
        friendly = "bias in deg/h: " + ", ".join(f"{a} {np.degrees(b) * 3600:+.2f} deg/h" for a, b in zip(AXES, bias))
    head = ("<table><thead><tr><th rowspan=2>Parameter</th><th rowspan=2>Unit</th>"
            + "".join(f'<th colspan=3 style="text-align:center">{a}</th>' for a in AXES) + "</tr><tr>"
            + "<th>value</th><th>u (k=1)</th><th>U (k=2)</th>" * 3 + "</tr></thead><tbody>")
    rows = [_row("bias", bu, bias, ub, friendly)]
    scale = np.asarray(cal.scale, dtype=float)
    su = u.get("scale", z3)
    sf = None if counts else "scale error: " + ", ".join(f"{a} {(s - 1) * 1e6:+.0f} ppm" for a, s in zip(AXES, scale))
    rows.append(_row("scale factor", "counts per m/s^2" if counts else "1", scale, su, sf))
    m = np.asarray(cal.misalignment, dtype=float)
    mu = np.asarray(u.get("misalignment", np.zeros((3, 3))), dtype=float)
    for i in range(3):
        rows.append(_row(f"misalignment row {AXES[i]}", "mrad", m[i] * 1e3, mu[i] * 1e3, skip=i))
    mat = np.asarray(cal.matrix, dtype=float)
    matu = np.asarray(u.get("matrix", np.zeros((3, 3))), dtype=float)
    for i in range(3):
        rows.append(_row(f"matrix row {AXES[i]}", "counts per m/s^2" if counts else "1", mat[i], matu[i]))
    g = (cal.model_extra or {}).get("g_sensitivity")
    if g is not None:
        gu = np.asarray(u.get("g_sensitivity", np.zeros((3, 3))), dtype=float)
        for i in range(3):
            rows.append(_row(f"g-sensitivity row {AXES[i]}", "rad/s per m/s^2", np.asarray(g[i], dtype=float), gu[i]))
    eq = ("measured = bias + matrix &middot; true" + (" + G &middot; specific force" if g is not None else "")
          + ", matrix = diag(scale) &middot; misalignment; correction: true = matrix<sup>-1</sup> (measured - bias)")
    return (head + "".join(rows) + "</tbody></table>"
            f'<p class="small muted">Model: {eq}. Sensor frame x forward, y right, z down. Misalignment element '
            "(i, j) is the share of axis j seen by sensor i (its diagonal is 1 by definition). "
            f"U = {K_COVERAGE:g} u (about 95 % coverage).</p>")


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


def _checks(cal) -> str:
    if not cal.checks:
        return '<p class="muted">No automatic checks were recorded.</p>'
    rows = []
    for c in cal.checks:
        ok = c.get("passed", True)
        sev = c.get("severity", "error")
        state = "pass" if ok else ("warning" if sev == "warning" else "FAIL")
        rows.append(f"<tr><td>{_e(_words(c.get('name')))}</td><td>{_e(_subject(c.get('subject')))}</td><td>{_e(state)}</td>"
                    f"<td>{_e(c.get('detail'))}</td></tr>")
    return ("<table><thead><tr><th>Check</th><th>Subject</th><th>Result</th><th>Detail</th></tr></thead><tbody>"
            + "".join(rows) + "</tbody></table>")


def _verdict(v: dict | None) -> str:
    if not v:
        return '<p class="muted">No verdict.</p>'
    badge = '<span class="badge passed">PASSED</span>' if v.get("passed") else '<span class="badge failed">FAILED</span>'
    parts = [f"<p>{badge} <span class=\"muted small\">({_e(v.get('basis', 'live'))})</span></p>"]
    lim = v.get("limits")
    if lim:
        names = {"bias_max": "bias", "scale_error_max": "|scale - 1|", "misalignment_max": "misalignment",
                 "noise_max": "white-noise density"}
        txt = ", ".join(f"{names[k]} &le; {_fmt(lim[k], 4)}" for k in names if lim.get(k) is not None)
        parts.append(f"<p class=\"small\">Limits for model {_e(lim.get('model'))} ({_e(lim.get('kind'))}, SI units): "
                     f"{txt}; set by {_e(lim.get('updated_by'))} at {_e(_time(lim.get('updated_at')))}.</p>")
    else:
        parts.append('<p class="small muted">No pass/fail limits were set for this model: the verdict rests on the '
                     "automatic checks.</p>")
    if v.get("reasons"):
        parts.append("<p><strong>Reasons:</strong></p><ul>" + "".join(f"<li>{_e(r)}</li>" for r in v["reasons"])
                     + "</ul>")
    if v.get("warnings"):
        parts.append("<p><strong>Warnings:</strong></p><ul>" + "".join(f"<li>{_e(r)}</li>" for r in v["warnings"])
                     + "</ul>")
    return "".join(parts)


#: The certificate's one script (no inline handler: the CSP blocks those); the HTML response allows exactly
#: this text by its hash (security.csp_allowing), and a saved copy of the file runs it as it is.
PRINT_SCRIPT = 'document.getElementById("print").addEventListener("click", () => window.print());'


def _lab_header(lab: dict) -> str:
    """The lab's logo, name, address and accreditation (set by an admin; every value escaped, the logo
    only as the PNG/JPEG data URL the lab settings built from checked bytes)."""
    logo = lab.get("logo_data_uri")
    parts = [f'<img class="logo" src="{_e(logo)}" alt="">' if logo else "",
             f'<div class="lab">{_e(lab["lab_name"])}</div>' if lab.get("lab_name") else "",
             f'<div class="small">{_e(lab["address"])}</div>' if lab.get("address") else "",
             f'<div class="small">Accreditation: {_e(lab["accreditation"])}</div>' if lab.get("accreditation") else ""]
    return "".join(parts)


def _signatory(lab: dict) -> str:
    return f'<div>Authorised signatory: {_e(lab["signatory"])}</div>' if lab.get("signatory") else ""


# long: the certificate's HTML written out section by section, in the order it prints; it is one template,
# and moves into a template file when the certificates get an HTML template library (issue 12).
def render_html(ctx: dict) -> str:
    """The certificate of ``ctx["cal"]`` (a CalibrationPublic with its verdict and approval)."""
    cal = ctx["cal"]
    unit = ctx["unit"]
    extra = cal.model_extra or {}
    cond = cal.conditions or {}
    appr = extra.get("approval")
    verdict = extra.get("verdict")
    number = certificate_number(cal)
    status_badge = {"approved": '<span class="badge passed">APPROVED</span>',
                    "superseded": '<span class="badge draft">SUPERSEDED</span>'}.get(
        cal.status, '<span class="badge draft">DRAFT &mdash; NOT APPROVED</span>')
    sensor = {"accel": "accelerometer triad", "thermal": "accelerometer and gyroscope triads against temperature"}.get(
        cal.kind, "gyroscope triad")
    lat = cond.get("latitude_deg")
    alt = cond.get("altitude_m")
    temp = cond.get("temperature_c")
    grav = cond.get("gravity")
    equipment = cond.get("equipment") or []
    if isinstance(equipment, str):
        equipment = [equipment]
    for key in ("imu", "table", "fixture", "devices"):
        if cond.get(key) and not isinstance(cond.get(key), (dict, list)):
            equipment.append(f"{key}: {cond[key]}")
    caps = cal.captures or []
    n_total = sum(c.n_samples for c in caps)
    if appr:
        who = (f"{appr['display_name']} ({appr.get('approved_by')}, {appr.get('role')})" if appr.get("display_name")
               else f"{appr.get('approved_by')} ({appr.get('role')})")
        approval = (f"<dl><dt>Approved by</dt><dd>{_e(who)}"
                    f"</dd><dt>Approved at</dt><dd>{_e(_time(appr.get('approved_at')))}</dd>"
                    + (f"<dt>Comment</dt><dd>{_e(appr.get('comment'))}</dd>" if appr.get("comment") else "")
                    + (f"<dt>Approved despite a failed verdict</dt><dd>{_e(appr.get('override_reason'))}</dd>"
                       if appr.get("override_reason") else "")
                    + (f"<dt>Superseded by</dt><dd>calibration {_e(appr.get('superseded_by'))}</dd>"
                       if appr.get("superseded_by") else "")
                    + "</dl>")
    else:
        approval = ('<p><strong>Not approved.</strong> This is a draft: it must be approved by a supervisor before '
                    "the unit ships with it.</p>")
    cap_rows = "".join(f"<tr><td>{_e(c.label)}</td><td class=\"num\">{c.n_samples}</td><td class=\"num\">"
                       f"{_fmt(c.rate_hz, 6)}</td><td>{_e(c.units)}</td><td class=\"mono\">{_e(c.sha256)}</td></tr>"
                       for c in caps)
    watermark = "" if cal.status == "approved" else f'<div class="watermark">{_e(cal.status.upper())}</div>'
    # Said loudly: a certificate of simulated data must never pass for a physical unit's.
    simulated = ('<div class="simulated" role="alert"><strong>SIMULATED DATA.</strong> These captures came from a '
                 'simulated IMU, not from a physical unit: this is not a calibration of any real sensor and must '
                 'not be loaded into a vehicle.</div>') if cond.get("simulated") else ""
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
<title>Calibration certificate {_e(number)}</title>
<style>{CSS}</style></head>
<body>
<div class="toolbar no-print"><button type="button" id="print">Print</button></div>
<script>{PRINT_SCRIPT}</script>
<div class="page">
{watermark}
{simulated}
<header>
  <div>{_lab_header(ctx.get("lab") or {})}<h1>Calibration certificate</h1><div class="muted">{_e(sensor)} &middot; imulab calibration workbench</div></div>
  <div class="certno">Certificate <strong>{_e(number)}</strong><br>calibration id {cal.id}<br>{status_badge}</div>
</header>

<h2>1. Item calibrated</h2>
<dl>
  <dt>Serial number</dt><dd><strong>{_e(cal.unit)}</strong></dd>
  <dt>Model</dt><dd>{_e(unit.model)}</dd>
  <dt>Sensor</dt><dd>{_e(sensor)} ({_e(cal.kind)}), revision {cal.revision} of this unit's {_e(cal.kind)} calibrations</dd>
</dl>

<h2>2. Procedure and method</h2>
<dl>
  <dt>Method</dt><dd>{_e(cal.method)} &mdash; {_e(METHODS.get(cal.method, "as named"))}</dd>
  <dt>Procedure</dt><dd>{_e(cond.get("procedure") or "not recorded")}</dd>
  <dt>Captures</dt><dd>{len(caps)} captures, {n_total} samples in all, at {_e(_fmt(cond.get("rate_hz", 0), 6))} Hz,
      input units {_e(cond.get("units"))}</dd>
  <dt>Calibrated by</dt><dd>{_e(cal.created_by)} at {_e(_time(cal.created_at))}</dd>
</dl>

<h2>3. Equipment</h2>
<dl>
  <dt>Equipment</dt><dd>{"<ul>" + "".join(f"<li>{_e(x)}</li>" for x in equipment) + "</ul>" if equipment
                         else '<span class="muted">not recorded</span>'}</dd>
  <dt>Software</dt><dd>imulab {_e(__version__)}</dd>
</dl>

<h2>4. Environment</h2>
<dl>
  <dt>Local gravity</dt><dd>{_e(_fmt(grav, 8) + " m/s^2" if grav is not None else "not used")}
      ({_e(GRAVITY_SOURCES.get(cond.get("gravity_source"), cond.get("gravity_source")))})</dd>
  <dt>Latitude</dt><dd>{_e(f"{lat:.6f} deg" if lat is not None else "not recorded")}</dd>
  <dt>Altitude</dt><dd>{_e(f"{alt:.1f} m" if alt is not None else "not recorded")}</dd>
  <dt>Temperature</dt><dd>{_e(f"{temp:.1f} degC" if temp is not None else "not recorded")}</dd>
  <dt>Location</dt><dd>{_e(cond.get("location") or "not recorded")}</dd>
</dl>

<h2>5. Results</h2>
{_results(cal)}

<h2>6. Automatic checks</h2>
{_checks(cal)}

<h2>7. Verdict</h2>
{_verdict(verdict)}

<h2>8. Approval</h2>
{approval}
<div class="sign"><div>Calibrated by: {_e(cal.created_by)}</div><div>Approved by: {_e((appr or {}).get("display_name")
    or (appr or {}).get("approved_by") or "")}</div>{_signatory(ctx.get("lab") or {})}</div>
{f'<p class="small">Notes: {_e(cond.get("notes"))}</p>' if cond.get("notes") else ""}

<footer class="small">
<h2>Provenance</h2>
<table><thead><tr><th>Capture</th><th>Samples</th><th>Rate (Hz)</th><th>Units</th><th>SHA-256 of the raw samples</th></tr>
</thead><tbody>{cap_rows}</tbody></table>
<p>Inputs SHA-256: <span class="mono">{_e(cal.inputs_sha256)}</span><br>
The signed reference file (the JSON export of calibration {cal.id}) is the authoritative machine-readable
record; check it with <span class="mono">imulab verify FILE</span> against signing key
<span class="mono">{_e(ctx.get("key_id"))}</span>.<br>
Issued {_e(_time(ctx["issued_at"]))} by {_e(ctx["issued_by"])}.</p>
</footer>
</div>
</body></html>
"""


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
