// #/calibrations/<id>: one calibration. The route loads the result and hands it
// to the page of its kind: the six-face accelerometer page below (parameters with
// 1-sigma uncertainties, checks, the six-face figure, per-face table, conditions,
// captures, export), or the rate-table gyroscope page in views/gyro.js.

import { api } from "../api.js";
import { h, replace, table, loading } from "../dom.js";
import { AXES, num, qty, shortHash } from "../format.js";
import { MS2_TO_MG } from "../constants.js";
import { href } from "../router.js";
import { FACE_ORDER, sixFaceFigure } from "../plots/faces.js";
import { checksCard, checksText } from "../widgets/checks.js";
import { figure } from "../widgets/figure.js";
import { at, matrixTable } from "../widgets/matrix.js";
import { errorNotice } from "../widgets/notice.js";
import { breadcrumbs, card, pageHead } from "../widgets/page.js";
import { propsCard, summaryItem } from "../widgets/props.js";
import {
  calibrationHead, calibrationTitle, capturesCard,
} from "./calibration-parts.js";
import { renderGyro } from "./gyro.js";
import { renderThermalCalibration } from "./thermal.js";

/**
 * Units the numbers are shown in. Accelerometer results are SI (m/s^2) unless the
 * captures came in raw counts (then bias is in counts and the matrix in counts
 * per m/s^2, and the mg / ppm views do not apply).
 */
function displayUnits(cal) {
  const counts = cal.conditions?.units === "counts" || (cal.conditions?.result_units && cal.conditions.result_units !== "SI");
  if (counts) {
    return { bias: "counts", biasAlt: null, scaleAlt: false, scaleUnit: "counts per m/s\u00b2", figure: { factor: 1, unit: "counts" } };
  }
  return { bias: "m/s\u00b2", biasAlt: { unit: "mg", factor: MS2_TO_MG }, scaleAlt: true, figure: { factor: MS2_TO_MG, unit: "mg" } };
}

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
  const fig = figure(ctx, {
    id: "faces-figure", testid: "faces-figure",
    label: "Per face and axis: measured minus ideal reading with the model's prediction, and the residuals",
    filename: `${cal.unit}-${cal.kind}-r${cal.revision}-faces`,
    build: () => sixFaceFigure(faces, { ...u.figure, correlation: cal.details?.correlation_samples || undefined }),
  });
  return card("Faces: measured against the model", [fig,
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
  return propsCard("Conditions", [
    ["Sample rate", c.rate_hz != null ? `${num(c.rate_hz)} Hz` : "\u2013"],
    ["Units as sent", c.units || "\u2013"],
    ["Gravity", c.gravity != null ? [h("span", { "data-testid": "gravity" }, `${num(c.gravity, 5)} m/s\u00b2`),
      c.gravity_source ? h("span", { class: "muted" }, ` \u00b7 ${GRAVITY_SOURCE[c.gravity_source] || c.gravity_source}`) : null] : "\u2013"],
    ["Latitude", c.latitude_deg != null ? `${num(c.latitude_deg)}\u00b0` : "not given"],
    ["Altitude", c.altitude_m != null ? `${num(c.altitude_m, 1)} m` : "not given"],
    ["Results in", c.result_units || "SI"],
    ["Method", cal.method || "\u2013"],
    ["Inputs SHA-256", shortHash(cal.inputs_sha256)],
  ]);
}

// ---- page ----------------------------------------------------------------

function summaryStrip(cal, u) {
  const checks = cal.checks || [];
  const d = cal.details || {};
  const faces = d.faces || {};
  const n = Object.values(faces).map((f) => f.n);
  const item = summaryItem;
  return h("div", { class: "summary" },
    item("Checks", checksText(checks), "checks-passed"),
    Number.isFinite(d.residual_rms) ? item("Residual RMS", `${num(d.residual_rms * u.figure.factor, 3)} ${u.figure.unit}`, "residual-rms") : null,
    Number.isFinite(d.placement_deg) ? item("Placement scatter", `${num(d.placement_deg, 3)}\u00b0`) : null,
    cal.conditions?.gravity != null ? item("Gravity", `${num(cal.conditions.gravity, 5)} m/s\u00b2`) : null,
    n.length ? item("Samples per face", (Math.min(...n) === Math.max(...n) ? String(n[0]) : `${Math.min(...n)}\u2013${Math.max(...n)}`)
      + (cal.conditions?.rate_hz ? ` (${num(Math.min(...n) / cal.conditions.rate_hz, 1)} s)` : "")) : null);
}

/** The six-face accelerometer page. */
function renderAccel(body, cal, ctx) {
  const u = displayUnits(cal);
  replace(body,
    calibrationHead(cal, ctx),
    summaryStrip(cal, u),
    h("div", { class: "grid grid-main" },
      parametersCard(cal, u),
      h("div", { class: "stack" }, checksCard(cal, { hint: "open a row for each face" }), conditionsCard(cal), capturesCard(cal))),
    h("div", { class: "section" }, figureCard(cal, u, ctx)));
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
    replace(crumbs, breadcrumbs([["Units", "#/units"], [cal.unit, href("/units", cal.unit)], [calibrationTitle(cal)]]));
    if (cal.kind === "gyro") renderGyro(body, cal, ctx);
    else if (cal.kind === "thermal") renderThermalCalibration(body, cal, ctx);
    else renderAccel(body, cal, ctx);
  },
};
