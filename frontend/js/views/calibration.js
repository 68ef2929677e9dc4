// #/calibrations/<id>: one calibration: parameters with 1-sigma uncertainties,
// checks, the six-face figure, per-face table, conditions, captures, export.

import { api, ApiError, saveBlob } from "../api.js";
import { h, replace, table, loading } from "../dom.js";
import { AXES, G0, dateTime, humanize, num, qty, shortHash } from "../format.js";
import { href } from "../router.js";
import { plot, purge } from "../plots/plotly.js";
import { FACE_ORDER, sixFaceFigure } from "../plots/faces.js";
import { breadcrumbs, card, errorNotice, KIND_LABEL, pageHead, resultBadge, statusBadge } from "../ui.js";

const RAD_TO_DEG_H = (180 / Math.PI) * 3600;

/**
 * Units the numbers are shown in. Accelerometer results are SI (m/s^2) unless the
 * captures came in raw counts (then bias is in counts and the matrix in counts
 * per m/s^2, and the mg / ppm views do not apply). Gyroscope results are rad/s.
 */
function displayUnits(cal) {
  const counts = cal.conditions?.units === "counts" || (cal.conditions?.result_units && cal.conditions.result_units !== "SI");
  if (cal.kind === "gyro") {
    return { bias: "rad/s", biasAlt: { unit: "deg/h", factor: RAD_TO_DEG_H }, scaleAlt: true, figure: { factor: 1, unit: "rad/s" } };
  }
  if (counts) {
    return { bias: "counts", biasAlt: null, scaleAlt: false, scaleUnit: "counts per m/s\u00b2", figure: { factor: 1, unit: "counts" } };
  }
  return { bias: "m/s\u00b2", biasAlt: { unit: "mg", factor: 1000 / G0 }, scaleAlt: true, figure: { factor: 1000 / G0, unit: "mg" } };
}

const at = (a, ...idx) => idx.reduce((v, i) => (v == null ? undefined : v[i]), a);

// ---- parameters ----------------------------------------------------------

function perAxisTable(cal, u) {
  const sig = cal.uncertainty || {};
  const head = [h("th", { scope: "col" }, "Axis"), h("th", { scope: "col", class: "num" }, `Bias (${u.bias})`)];
  if (u.biasAlt) head.push(h("th", { scope: "col", class: "num" }, `Bias (${u.biasAlt.unit})`));
  head.push(h("th", { scope: "col", class: "num" }, u.scaleUnit ? `Scale (${u.scaleUnit})` : "Scale factor"));
  if (u.scaleAlt) head.push(h("th", { scope: "col", class: "num", title: "(scale - 1) x 1e6" }, "Scale error (ppm)"));
  const rows = AXES.map((axis, i) => {
    const cells = [h("th", { scope: "row", class: "axis" }, axis),
      h("td", { class: "num" }, qty(cal.bias[i], at(sig.bias, i), { testid: `bias-${axis}` }))];
    if (u.biasAlt) {
      cells.push(h("td", { class: "num" }, qty(cal.bias[i], at(sig.bias, i), { factor: u.biasAlt.factor, testid: `bias-alt-${axis}` })));
    }
    cells.push(h("td", { class: "num" }, qty(cal.scale[i], at(sig.scale, i), { testid: `scale-${axis}` })));
    if (u.scaleAlt) {
      cells.push(h("td", { class: "num" }, qty(cal.scale[i], at(sig.scale, i), { offset: 1, factor: 1e6, testid: `scale-ppm-${axis}` })));
    }
    return h("tr", {}, cells);
  });
  return table({ head, rows, testid: "per-axis" });
}

function matrixTable(values, sigmas, { testid, diagonalUnit = false, alt }) {
  const head = [h("th", { scope: "col" }, h("span", { class: "sr-only" }, "sensor")),
    ...AXES.map((a) => h("th", { scope: "col", class: "num" }, a))];
  const rows = AXES.map((rowAxis, i) => h("tr", {},
    h("th", { scope: "row", class: "axis" }, rowAxis),
    AXES.map((_, j) => {
      const v = at(values, i, j);
      const s = at(sigmas, i, j);
      if (diagonalUnit && i === j) {
        return h("td", { class: "num diag", title: "1 by definition (unit diagonal)", "data-testid": `${testid}-${i}-${j}` }, "1");
      }
      return h("td", { class: "num" },
        qty(v, s, { testid: `${testid}-${i}-${j}` }),
        alt ? qty(v, s, { factor: alt.factor, unit: alt.unit, className: "qty qty-alt" }) : null);
    })));
  return table({ head, rows, className: "matrix", testid });
}

function parametersCard(cal, u) {
  const sig = cal.uncertainty || {};
  return card("Parameters", [
    h("h3", {}, "Per axis"),
    perAxisTable(cal, u),
    h("h3", {}, "Misalignment"),
    h("p", { class: "muted small" }, "Row = sensor, column = axis: the share of axis j seen by sensor i, "
      + "also as a small angle in mrad (1 mrad = 0.0573\u00b0). Diagonal 1 by definition."),
    // Off-diagonal (i, j) = share of axis j in sensor i = sin(angle) ~ angle in rad for these small angles.
    matrixTable(cal.misalignment, sig.misalignment, { testid: "misalignment", diagonalUnit: true, alt: { factor: 1000, unit: "mrad" } }),
    h("h3", {}, "Matrix = diag(scale) \u00b7 misalignment"),
    matrixTable(cal.matrix, sig.matrix, { testid: "matrix" }),
    cal.g_sensitivity ? [h("h3", {}, "g-sensitivity (rad/s per m/s\u00b2)"), matrixTable(cal.g_sensitivity, sig.g_sensitivity, { testid: "g-sensitivity" })] : null,
  ], { hint: "value \u00b1 1\u03c3", testid: "parameters" });
}

// ---- checks --------------------------------------------------------------

function checkState(c) {
  if (c.passed) return "pass";
  return c.severity === "warning" ? "warn" : "fail";
}
const MARK = { pass: "\u2713", fail: "\u2717", warn: "!" };
const STATE_TEXT = { pass: "passed", fail: "failed", warn: "warning" };

function checkItem(c) {
  const state = checkState(c);
  const figures = [c.value != null ? `value ${num(c.value, 4)}` : null, c.limit != null ? `limit ${num(c.limit, 4)}` : null]
    .filter(Boolean).join(", ");
  return h("li", { class: `check ${state}`, "data-testid": "check", "data-name": c.name, "data-passed": String(!!c.passed), title: figures || undefined },
    h("span", { class: "mark", "aria-hidden": "true" }, MARK[state]),
    h("div", { class: "title" },
      h("span", { class: "sr-only" }, `${STATE_TEXT[state]}: `),
      c.subject ? h("span", { class: "subject" }, c.subject) : h("span", {}, "whole result"),
      c.severity === "warning" ? h("span", { class: "badge badge-neutral" }, "warning only") : null),
    h("div", { class: "detail" }, c.detail || ""));
}

/** Checks grouped by name; a group opens by itself when anything in it did not pass. */
function checksCard(cal) {
  const checks = cal.checks || [];
  const groups = new Map();
  for (const c of checks) {
    if (!groups.has(c.name)) groups.set(c.name, []);
    groups.get(c.name).push(c);
  }
  const failed = checks.filter((c) => checkState(c) === "fail").length;
  const warned = checks.filter((c) => checkState(c) === "warn").length;
  const warnings = warned ? `, ${warned} warning${warned === 1 ? "" : "s"}` : "";
  const summary = failed
    ? h("p", { class: "checks-summary fail", "data-testid": "checks-summary" }, `\u2717 ${failed} of ${checks.length} checks failed${warnings}`)
    : h("p", { class: "checks-summary pass", "data-testid": "checks-summary" },
      `\u2713 ${checks.length - warned} of ${checks.length} checks passed${warnings}`);
  const items = [...groups].map(([name, list]) => {
    const states = list.map(checkState);
    const worst = states.includes("fail") ? "fail" : states.includes("warn") ? "warn" : "pass";
    const passedN = states.filter((s) => s === "pass").length;
    const subjects = list.length > 1 ? `${passedN}/${list.length}` : STATE_TEXT[worst];
    return h("details", { class: `check-group ${worst}`, open: worst !== "pass", "data-testid": "check-group", "data-name": name },
      h("summary", {},
        h("span", { class: "mark", "aria-hidden": "true" }, MARK[worst]),
        h("span", { class: "group-name" }, humanize(name)),
        h("span", { class: "group-count" }, subjects)),
      h("ul", { class: "checks" }, list.map(checkItem)));
  });
  return card("Checks", [summary, checks.length ? items : h("p", { class: "empty" }, "This result carries no checks.")],
    { hint: "open a row for each face", testid: "checks" });
}

// ---- faces ---------------------------------------------------------------

function facesTable(cal, u) {
  const faces = cal.details?.faces || {};
  const labels = [...FACE_ORDER.filter((f) => faces[f]), ...Object.keys(faces).filter((f) => !FACE_ORDER.includes(f))];
  const f = u.figure;
  const rows = labels.map((label) => {
    const face = faces[label];
    const ok = !face.identified || face.identified === label;
    const resid = face.expected ? Math.hypot(...AXES.map((_, i) => face.mean[i] - face.expected[i])) * f.factor : NaN;
    return h("tr", { "data-face": label },
      h("th", { scope: "row", class: "axis" }, label),
      h("td", {}, ok ? h("span", { class: "badge badge-pass" }, `\u2713 ${face.identified || label}`)
        : h("span", { class: "badge badge-fail", title: "the data show a different axis up than the label" }, `\u2717 looks like ${face.identified}`)),
      h("td", { class: "num" }, Number.isFinite(face.tilt_deg) ? num(face.tilt_deg, 2) : "\u2013"),
      AXES.map((_, i) => h("td", { class: "num mono" }, num(face.mean[i], 5))),
      h("td", { class: "num mono" }, face.std ? num(Math.max(...face.std) * f.factor, 3) : "\u2013"),
      h("td", { class: "num mono" }, Number.isFinite(resid) ? num(resid, 4) : "\u2013"));
  });
  const dataUnit = u.bias;
  return table({
    testid: "faces-table",
    caption: `Per face: means in ${dataUnit}; noise (largest per-axis standard deviation) and |residual| in ${f.unit}.`,
    head: [h("th", { scope: "col" }, "Face"), h("th", { scope: "col" }, "Identified"),
      h("th", { scope: "col", class: "num", title: "angle between the mean vector and the labelled axis" }, "Tilt (\u00b0)"),
      ...AXES.map((a) => h("th", { scope: "col", class: "num" }, `Mean ${a}`)),
      h("th", { scope: "col", class: "num", title: "largest per-axis standard deviation of the samples" }, "Noise"),
      h("th", { scope: "col", class: "num", title: "|measured mean - model prediction|" }, "|Residual|")],
    rows,
  });
}

function figureCard(cal, u, ctx) {
  const faces = cal.details?.faces;
  if (!faces || !Object.keys(faces).length) return null;
  const el = h("div", { class: "figure", id: "faces-figure", "data-testid": "faces-figure", role: "img",
    "aria-label": "Per face and axis: measured minus ideal reading with the model's prediction, and the residuals" });
  const status = h("div", {}, loading("Drawing the figure"));
  const { traces, layout } = sixFaceFigure(faces, { ...u.figure, correlation: cal.details?.correlation_samples || undefined });
  ctx.onCleanup(() => purge(el));
  plot(el, traces, layout, { toImageButtonOptions: { format: "png", scale: 2, filename: `${cal.unit}-${cal.kind}-r${cal.revision}-faces` } })
    .then(() => status.remove())
    .catch((err) => { if (ctx.isCurrent()) replace(status, errorNotice(err, { context: "The figure" })); });
  return card("Faces: measured against the model", [status, el,
    h("p", { class: "figure-note" },
      "Bars: measured mean minus the ideal reading g\u00b7u (whisker: 1\u03c3 noise of one sample). "
      + "Diamonds: what the fitted model predicts. A diamond on its bar and a residual inside its whisker "
      + "mean the model explains that face."),
    facesTable(cal, u)], { testid: "faces" });
}

// ---- conditions, captures -------------------------------------------------

const GRAVITY_SOURCE = {
  given: "given with the request",
  model: "local model from latitude and altitude",
  standard: "standard gravity (no latitude given)",
};

function conditionsCard(cal) {
  const c = cal.conditions || {};
  const row = (label, value) => [h("dt", {}, label), h("dd", {}, value)];
  return card("Conditions", h("dl", { class: "props", "data-testid": "conditions" },
    row("Sample rate", c.rate_hz != null ? `${num(c.rate_hz)} Hz` : "\u2013"),
    row("Units as sent", c.units || "\u2013"),
    row("Gravity", c.gravity != null ? [h("span", { "data-testid": "gravity" }, `${num(c.gravity, 5)} m/s\u00b2`),
      c.gravity_source ? h("span", { class: "muted" }, ` \u00b7 ${GRAVITY_SOURCE[c.gravity_source] || c.gravity_source}`) : null] : "\u2013"),
    row("Latitude", c.latitude_deg != null ? `${num(c.latitude_deg)}\u00b0` : "not given"),
    row("Altitude", c.altitude_m != null ? `${num(c.altitude_m, 1)} m` : "not given"),
    row("Results in", c.result_units || "SI"),
    row("Method", cal.method || "\u2013"),
    row("Inputs SHA-256", shortHash(cal.inputs_sha256))));
}

function capturesCard(cal) {
  const caps = cal.captures || [];
  return card("Captures", caps.length ? table({
    testid: "captures-table",
    head: [h("th", { scope: "col" }, "Label"), h("th", { scope: "col", class: "num" }, "Samples"),
      h("th", { scope: "col", class: "num" }, "Duration (s)"), h("th", { scope: "col" }, "SHA-256"), h("th", { scope: "col" }, "Status")],
    rows: caps.map((c) => h("tr", {},
      h("th", { scope: "row", class: "axis" }, c.label),
      h("td", { class: "num" }, String(c.n_samples)),
      h("td", { class: "num" }, c.rate_hz ? num(c.n_samples / c.rate_hz, 2) : "\u2013"),
      h("td", {}, shortHash(c.sha256)),
      h("td", {}, c.status || ""))),
  }) : h("p", { class: "empty" }, "No raw captures are stored with this result."), { hint: "raw data stored with the result" });
}

// ---- export --------------------------------------------------------------

function exportControls(cal, ctx) {
  const select = h("select", { id: "export-format", "aria-label": "Export format" }, h("option", { value: "json" }, "json"));
  const button = h("button", { type: "button", class: "button button-primary", "data-testid": "export" }, "Export");
  const status = h("div", { class: "export-status small", "aria-live": "polite" });
  api.exportFormats({ signal: ctx.signal }).then((formats) => {
    if (!ctx.isCurrent() || !Array.isArray(formats) || !formats.length) return;
    replace(select, formats.map((f) => h("option", { value: f.format, title: f.description }, f.format)));
  }).catch(() => { /* keep json: it is always available */ });
  button.addEventListener("click", async () => {
    button.disabled = true;
    replace(status, "Preparing\u2026");
    try {
      const { blob, filename } = await api.exportCalibration(cal.id, select.value, { signal: ctx.signal });
      saveBlob(blob, filename);
      replace(status, `Saved ${filename}`);
    } catch (err) {
      if (err.name === "AbortError" || (err instanceof ApiError && err.status === 401)) return;
      replace(status, errorNotice(err, { context: "Export" }));
    } finally {
      button.disabled = false;
    }
  });
  return [h("div", { class: "inline-field" }, h("label", { for: "export-format" }, "Format"), select), button, status];
}

// ---- page ----------------------------------------------------------------

function summaryStrip(cal, u) {
  const checks = cal.checks || [];
  const passed = checks.filter((c) => c.passed).length;
  const d = cal.details || {};
  const faces = d.faces || {};
  const n = Object.values(faces).map((f) => f.n);
  const item = (label, value, testid) => h("div", { class: "item" }, h("span", { class: "label" }, label),
    h("span", { class: "value", "data-testid": testid }, value));
  return h("div", { class: "summary" },
    item("Checks passed", `${passed} of ${checks.length}`, "checks-passed"),
    Number.isFinite(d.residual_rms) ? item("Residual RMS", `${num(d.residual_rms * u.figure.factor, 3)} ${u.figure.unit}`, "residual-rms") : null,
    Number.isFinite(d.placement_deg) ? item("Placement scatter", `${num(d.placement_deg, 3)}\u00b0`) : null,
    cal.conditions?.gravity != null ? item("Gravity", `${num(cal.conditions.gravity, 5)} m/s\u00b2`) : null,
    n.length ? item("Samples per face", (Math.min(...n) === Math.max(...n) ? String(n[0]) : `${Math.min(...n)}\u2013${Math.max(...n)}`)
      + (cal.conditions?.rate_hz ? ` (${num(Math.min(...n) / cal.conditions.rate_hz, 1)} s)` : "")) : null);
}

export default {
  path: "/calibrations/:id",
  section: "units",
  title: (p) => `Calibration ${p.id}`,
  async render(outlet, { id }, ctx) {
    const crumbs = h("div", {}, breadcrumbs([["Units", "#/units"], [`Calibration ${id}`]]));
    const body = h("div", {}, loading(`Loading calibration ${id}`));
    replace(outlet, crumbs, body);

    let cal;
    try {
      cal = await api.calibration(id, { signal: ctx.signal });
    } catch (err) {
      if (err.name === "AbortError" || !ctx.isCurrent() || err.status === 401) return;
      replace(body, pageHead({ title: `Calibration ${id}` }),
        errorNotice(err, { retry: err.status === 404 ? undefined : ctx.rerender, context: `Loading calibration ${id}` }));
      return;
    }
    if (!ctx.isCurrent()) return;
    const u = displayUnits(cal);
    replace(crumbs, breadcrumbs([["Units", "#/units"], [cal.unit, href("/units", cal.unit)],
      [`${KIND_LABEL[cal.kind] || cal.kind} calibration #${cal.id}`]]));
    replace(body,
      pageHead({
        title: `${KIND_LABEL[cal.kind] || cal.kind} calibration #${cal.id}`,
        badges: [statusBadge(cal.status), resultBadge(cal.passed)],
        meta: ["Unit ", h("a", { href: href("/units", cal.unit), class: "mono" }, cal.unit),
          ` \u00b7 revision ${cal.revision} \u00b7 ${cal.method} \u00b7 by ${cal.created_by} \u00b7 `, dateTime(cal.created_at),
          cal.approved_by ? [` \u00b7 approved by ${cal.approved_by} `, dateTime(cal.approved_at)] : null],
        actions: exportControls(cal, ctx),
      }),
      summaryStrip(cal, u),
      h("div", { class: "grid grid-main" },
        parametersCard(cal, u),
        h("div", { class: "stack" }, checksCard(cal), conditionsCard(cal), capturesCard(cal))),
      h("div", { class: "section" }, figureCard(cal, u, ctx)));
  },
};
