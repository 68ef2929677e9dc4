// The gyroscope rate-table calibration page (kind "gyro" of #/calibrations/<id>).
//
// Parameters of the full model with 1 sigma (bias in rad/s and deg/h, scale in ppm
// from 1, misalignment in mrad, the matrix, g-sensitivity or why the cases do not
// determine it); the study's report (docs/method.md §2.2, its tables 8 and 9): gain per
// cw/ccw pair and per axis the mean of the four gains, bias per pair and their mean;
// the case table (reference, measured mean, residual, pair gain and bias); the
// gain-vs-rate and residual figures (plots/ratetable.js); checks, conditions,
// captures and export as on the accelerometer page.
//
// Every number is rounded where its 1-sigma uncertainty's second significant digit
// falls (format.js); the exact value and sigma are in the tooltip.

import { h, replace } from "../dom.js";
import { AXES, G0, fixed, measurement, num, qty, shortHash } from "../format.js";
import { checksCard, checksText } from "../widgets/checks.js";
import { figure } from "../widgets/figure.js";
import { at, matrixTable } from "../widgets/matrix.js";
import { plainWithDetails } from "../widgets/notice.js";
import { subjectText as plainSubject } from "../plain.js";
import { card } from "../widgets/page.js";
import { propsCard, summaryItem } from "../widgets/props.js";
import {
  RAD_TO_DEG_H, calibrationHead, capturesCard,
} from "./calibration-parts.js";
import { caseLabel, gainFigure, mountKey, mountLabel, pairsByAxis, residualFigure, studyScale } from "../plots/ratetable.js";

/** Earth's rotation rate (rad/s), WGS-84 (as imulab.core.earth.RATE). */
import { DEG_TO_RAD, OMEGA_IE } from "../constants.js";

const CHECK_LABELS = {
  table_steady: "Table rate steady",
  earth_rate_leak: "Earth-rate leak (whole revolutions)",
  cw_ccw_symmetry: "CW/CCW symmetry",
  scale_nonlinearity: "Scale-factor nonlinearity",
  residuals: "Case residuals",
};
const CHECK_ORDER = Object.keys(CHECK_LABELS);

// ---- small helpers ---------------------------------------------------------

/**
 * A number rounded by its 1 sigma, without the "+-" (the tooltip has both): for the
 * dense tables. Exact zeros (a reference component) show as "0".
 */
function rounded(x, sigma, { factor = 1, offset = 0, testid, className = "num mono", exact = false, decimals } = {}) {
  if (!Number.isFinite(x)) return h("td", { class: className, "data-testid": testid }, "\u2013");
  const v = (x - offset) * factor;
  let text;
  let title;
  if (exact) {
    text = v === 0 ? "0" : fixed(v, decimals ?? 8);
    title = `${v} (exact reference)`;
  } else {
    text = measurement(x, sigma, { factor, offset }).value;
    title = `${v}${Number.isFinite(sigma) ? ` \u00b1 ${Math.abs(sigma * factor)}` : ""} (1 sigma)`;
  }
  return h("td", { class: className + (exact && v === 0 ? " zero" : ""), "data-testid": testid, title }, text);
}

/** 1 sigma of a pair's bias (half-sum of two independent case means). */
function pairBiasSigma(cases, p, k) {
  const a = at(cases, p.cw, "sigma", k);
  const b = at(cases, p.ccw, "sigma", k);
  return 0.5 * Math.hypot(a, b);
}

/** Cross-axis part of a pair gain: sum_{j != k} M_kj dr_j / dr_k with dr = ref_ccw - ref_cw. */
function crossAxisTerm(cal, p, k) {
  const rc = cal.cases[p.cw].reference;
  const rp = cal.cases[p.ccw].reference;
  const dr = AXES.map((_, j) => rp[j] - rc[j]);
  return AXES.reduce((s, _, j) => (j === k ? s : s + cal.matrix[k][j] * dr[j] / dr[k]), 0);
}

const fmtVec = (v, d = 3) => `(${v.map((x) => fixed(x, d)).join(", ")})`;

function upVector(rollDeg, pitchDeg) {
  const r = rollDeg * DEG_TO_RAD;
  const p = pitchDeg * DEG_TO_RAD;
  return [Math.sin(p), -Math.sin(r) * Math.cos(p), -Math.cos(r) * Math.cos(p)];
}

function subjectText(cal) {
  return (s) => {
    const m = /^cases\[(\d+)\]$/.exec(s);
    if (m && cal.cases?.[+m[1]]) return `${plainSubject(s)} \u00b7 ${caseLabel(cal.cases[+m[1]])}`;
    if (AXES.includes(s)) return `${s} gyro`;
    return s;
  };
}

// ---- parameters ------------------------------------------------------------

function perAxisTable(cal) {
  const sig = cal.uncertainty || {};
  const head = ["Axis", "Bias (rad/s)", "Bias (deg/h)", "Scale factor", "Scale error (ppm)"].map((t, i) =>
    h("th", { scope: "col", class: i ? "num" : undefined, title: i === 4 ? "(scale - 1) x 1e6" : undefined }, t));
  const rows = AXES.map((axis, i) => h("tr", {},
    h("th", { scope: "row", class: "axis" }, axis),
    h("td", { class: "num" }, qty(cal.bias[i], at(sig.bias, i), { testid: `bias-${axis}` })),
    h("td", { class: "num" }, qty(cal.bias[i], at(sig.bias, i), { factor: RAD_TO_DEG_H, testid: `bias-alt-${axis}` })),
    h("td", { class: "num" }, qty(cal.scale[i], at(sig.scale, i), { testid: `scale-${axis}` })),
    h("td", { class: "num" }, qty(cal.scale[i], at(sig.scale, i), { offset: 1, factor: 1e6, testid: `scale-ppm-${axis}` }))));
  return h("div", { class: "table-wrap" }, h("table", { "data-testid": "per-axis" },
    h("thead", {}, h("tr", {}, head)), h("tbody", {}, rows)));
}

function gSensitivity(cal) {
  const d = cal.details || {};
  const sig = cal.uncertainty || {};
  if (Array.isArray(cal.g_sensitivity)) {
    // rad/s per m/s^2 -> (deg/h) per g.
    return [h("h3", {}, "g-sensitivity G ((deg/h) per g)"),
      h("p", { class: "muted small" }, "measured = bias + matrix \u00b7 true + G \u00b7 specific force; row = gyro, column = specific-force axis."),
      matrixTable(cal.g_sensitivity, sig.g_sensitivity, { testid: "g-sensitivity", factor: RAD_TO_DEG_H * G0 })];
  }
  return [h("h3", {}, "g-sensitivity"),
    h("div", { class: "notice notice-info small", "data-testid": "g-sensitivity-note" },
      h("strong", {}, "Not estimated. "), ...plainWithDetails(d.g_sensitivity_note, "The cases do not determine it."))];
}

function parametersCard(cal) {
  const sig = cal.uncertainty || {};
  const up = cal.details?.bias_up;
  return card("Parameters", [
    h("h3", {}, "Per axis"),
    perAxisTable(cal),
    Array.isArray(up) ? h("p", { class: "muted small", "data-testid": "bias-up" },
      `Bias with 1 g along u = ${fmtVec(up)} (sensor frame), the cases' mean up direction: `
      + "without g-sensitivity the bias is only known together with G \u00b7 g \u00b7 u.") : null,
    h("h3", {}, "Misalignment (mrad)"),
    h("p", { class: "muted small" }, "Row = gyro, column = axis: the share of axis j seen by gyro i as a small angle "
      + "(1 mrad = 0.0573\u00b0 = 1000 ppm of cross-coupling). Diagonal 1 by definition."),
    matrixTable(cal.misalignment, sig.misalignment, { testid: "misalignment", diagonalUnit: true, diagonalText: "\u2013", factor: 1000 }),
    h("h3", {}, "Matrix = diag(scale) \u00b7 misalignment"),
    matrixTable(cal.matrix, sig.matrix, { testid: "matrix" }),
    gSensitivity(cal),
  ], { hint: "full model, value \u00b1 1\u03c3", testid: "parameters" });
}

// ---- study report (tables 8 and 9) -------------------------------------------

function studyCard(cal) {
  const pairs = cal.pairs || [];
  if (!pairs.length) return null;
  const cases = cal.cases || [];
  const byAxis = pairsByAxis(pairs);
  const rpms = [...new Set(pairs.map((p) => p.rpm))].sort((a, b) => a - b);
  const study = cal.details?.study || {};
  const sigScale = cal.uncertainty?.scale || [];
  const head1 = h("tr", {},
    h("th", { scope: "col", rowspan: "2" }, "Axis"),
    h("th", { scope: "col", rowspan: "2" }, "Pairs from"),
    h("th", { scope: "colgroup", colspan: String(rpms.length), class: "group" }, "Pair gain (table 9)"),
    h("th", { scope: "colgroup", colspan: "2", class: "group" }, "Study scale"),
    h("th", { scope: "colgroup", colspan: "2", class: "group" }, "Against the full model"),
    h("th", { scope: "colgroup", colspan: "2", class: "group" }, "Mean bias (table 8)"));
  const head2 = h("tr", {},
    rpms.map((r) => h("th", { scope: "col", class: "num" }, `${num(r)} rpm`)),
    h("th", { scope: "col", class: "num", title: "mean of the pair gains" }, "Mean \u00b1 1\u03c3"),
    h("th", { scope: "col", class: "num", title: "largest minus smallest pair gain" }, "Spread (ppm)"),
    h("th", { scope: "col", class: "num", title: "study scale minus the full model's scale (Parameters)" }, "Study \u2212 model (ppm)"),
    h("th", { scope: "col", class: "num", title: "mean over the pairs of sum_{j!=k} M_kj dr_j / dr_k" }, "Cross-axis (ppm)"),
    h("th", { scope: "col", class: "num" }, "rad/s"),
    h("th", { scope: "col", class: "num" }, "deg/h"));
  const rows = AXES.map((a, k) => {
    const list = byAxis[a];
    const st = studyScale(list);
    const mounts = [...new Set(list.map((p) => mountLabel(p.roll_deg, p.pitch_deg)))].join(", ") || "\u2013";
    // The study's mean bias over all pairs, 1 sigma from the pairs' independent noise.
    const mb = at(study.mean_bias, k);
    const mbSigma = Math.sqrt(pairs.reduce((s, p) => s + pairBiasSigma(cases, p, k) ** 2, 0)) / pairs.length;
    const cross = list.length ? list.reduce((s, p) => s + crossAxisTerm(cal, p, k), 0) / list.length : NaN;
    const diffSigma = Math.hypot(st.sigma, at(sigScale, k) ?? 0);
    return h("tr", { "data-axis": a },
      h("th", { scope: "row", class: "axis" }, a),
      h("td", { class: "small" }, mounts),
      rpms.map((r) => {
        const here = list.filter((p) => p.rpm === r);
        if (!here.length) return h("td", { class: "num muted" }, "\u2013");
        if (here.length === 1) return rounded(here[0].gain, here[0].gain_sigma, { testid: `study-gain-${a}-${num(r)}` });
        // Several mountings at this rate: one line each.
        return h("td", { class: "num mono" }, here.map((p, n) => h("div", {
          "data-testid": `study-gain-${a}-${num(r)}${n ? `-${n}` : ""}`,
          title: `${mountLabel(p.roll_deg, p.pitch_deg)}: ${p.gain} \u00b1 ${p.gain_sigma} (1 sigma)`,
        }, measurement(p.gain, p.gain_sigma).value)));
      }),
      list.length ? h("td", { class: "num strong" }, qty(st.scale, st.sigma, { testid: `study-scale-${a}` })) : h("td", { class: "num" }, "\u2013"),
      // The spread is a difference of gains: whole ppm, as the nonlinearity check states it.
      list.length ? h("td", { class: "num mono", "data-testid": `study-spread-${a}`, title: `${st.spread * 1e6} ppm` }, fixed(st.spread * 1e6, 0)) : h("td", {}, "\u2013"),
      list.length ? rounded(st.scale - cal.scale[k], diffSigma, { factor: 1e6, testid: `study-diff-${a}` }) : h("td", {}, "\u2013"),
      Number.isFinite(cross) ? h("td", { class: "num mono", title: `${cross * 1e6} ppm (from the full model's matrix)` }, fixed(cross * 1e6, 0)) : h("td", {}, "\u2013"),
      rounded(mb, mbSigma, { testid: `study-bias-${a}` }),
      rounded(mb, mbSigma, { factor: RAD_TO_DEG_H, testid: `study-bias-alt-${a}` }));
  });
  return card("Study method: tables 8 and 9", [
    h("p", { class: "muted small" },
      "Per cw/ccw pair at one tilt and rate: gain = (\u03c9_ccw \u2212 \u03c9_cw)_k / (2\u03a9u_k) on the axis k with the "
      + "larger reference, bias = (\u03c9_cw + \u03c9_ccw) / 2. An axis' scale factor is the mean of its gains, as in the study. "
      + "On a tilted mounting the pair gain also holds the small rate the tilt puts on the other axis times the "
      + "misalignment (cross-axis column, cot 85\u00b0 = 0.087); the full model separates it, so \u201cstudy \u2212 model\u201d "
      + "should match the cross-axis term within the uncertainty."),
    h("div", { class: "table-wrap", tabindex: "0", role: "region", "aria-label": "Study table (scrolls sideways)" },
      h("table", { class: "study", "data-testid": "study-table" },
      h("thead", {}, head1, head2), h("tbody", {}, rows))),
  ], { hint: "cw/ccw pairs, \u00b1 1\u03c3", testid: "study" });
}

// ---- the case table -------------------------------------------------------

/** Case indices grouped by mounting (first appearance), pairs adjacent (cw then ccw), by rpm. */
function caseOrder(cal) {
  const cases = cal.cases || [];
  const pairOf = new Map();
  for (const p of cal.pairs || []) { pairOf.set(p.cw, p); pairOf.set(p.ccw, p); }
  const groups = new Map();
  cases.forEach((c, i) => {
    const key = mountKey(c);
    if (!groups.has(key)) groups.set(key, []);
    groups.get(key).push(i);
  });
  const out = [];
  for (const [key, idx] of groups) {
    const seen = new Set();
    const blocks = [];
    for (const i of idx) {
      if (seen.has(i)) continue;
      const p = pairOf.get(i);
      if (p) { blocks.push({ rpm: cases[i].rpm, first: Math.min(p.cw, p.ccw), rows: [p.cw, p.ccw], pair: p }); seen.add(p.cw); seen.add(p.ccw); }
      else { blocks.push({ rpm: cases[i].rpm, first: i, rows: [i], pair: null }); seen.add(i); }
    }
    blocks.sort((a, b) => a.rpm - b.rpm || a.first - b.first);
    out.push({ key, cases: idx, blocks });
  }
  return out;
}

function casesCard(cal) {
  const cases = cal.cases || [];
  if (!cases.length) return null;
  const d = cal.details || {};
  const study = d.study || {};
  const ncol = 3 + 3 + 3 + 3 + 5;
  const head1 = h("tr", {},
    h("th", { scope: "col", rowspan: "2", class: "case-id" }, "Case"),
    h("th", { scope: "col", rowspan: "2", class: "num" }, "rpm"),
    h("th", { scope: "col", rowspan: "2" }, "Dir"),
    h("th", { scope: "colgroup", colspan: "3", class: "group" }, "Reference (rad/s)"),
    h("th", { scope: "colgroup", colspan: "3", class: "group" }, "Measured mean (rad/s)"),
    h("th", { scope: "colgroup", colspan: "3", class: "group" }, "Residual (deg/h)"),
    h("th", { scope: "colgroup", colspan: "5", class: "group pair" }, "CW/CCW pair (study)"));
  const sub = (t, extra = "") => h("th", { scope: "col", class: `num ${extra}`.trim() }, t);
  const head2 = h("tr", {}, AXES.map((a) => sub(a)), AXES.map((a) => sub(a)), AXES.map((a) => sub(a)),
    h("th", { scope: "col", class: "pair" }, "Axis"), sub("Gain", "pair"), AXES.map((a) => sub(`Bias ${a}`, "pair")));

  const bodies = caseOrder(cal).map((grp) => {
    const c0 = cases[grp.cases[0]];
    const u = upVector(c0.roll_deg, c0.pitch_deg);
    const rows = [h("tr", { class: "group-row" }, h("th", { scope: "rowgroup", colspan: String(ncol) },
      h("span", { class: "sticky" }, mountLabel(c0.roll_deg, c0.pitch_deg),
        h("span", { class: "muted" }, ` \u00b7 roll ${num(c0.roll_deg)}\u00b0, pitch ${num(c0.pitch_deg)}\u00b0 \u00b7 up u = ${fmtVec(u)}`))))];
    for (const b of grp.blocks) {
      b.rows.forEach((i, r) => {
        const c = cases[i];
        const p = b.pair;
        const k = p ? AXES.indexOf(p.axis) : -1;
        const cells = [
          h("th", { scope: "row", class: "num case-id" }, String(i + 1)), // counted from 1, as the steps
          h("td", { class: "num" }, num(c.rpm)),
          h("td", {}, c.direction),
          AXES.map((a, j) => rounded(c.reference[j], NaN, { exact: true, testid: `case-${i}-ref-${a}`, className: `num mono${j === k ? " used" : ""}` })),
          AXES.map((a, j) => rounded(c.mean[j], at(c.sigma, j), { testid: `case-${i}-mean-${a}`, className: `num mono${j === k ? " used" : ""}` })),
          AXES.map((a, j) => rounded(c.residual[j], at(c.sigma, j), { factor: RAD_TO_DEG_H, testid: `case-${i}-res-${a}` })),
        ];
        if (p && r === 0) {
          const span = { rowspan: "2" };
          const id = `pair-${p.cw}-${p.ccw}`;
          cells.push(
            h("td", { ...span, class: "axis pair" }, p.axis),
            Object.assign(rounded(p.gain, p.gain_sigma, { testid: `${id}-gain`, className: "num mono pair strong" }), { rowSpan: 2 }),
            AXES.map((a, j) => Object.assign(rounded(p.bias[j], pairBiasSigma(cases, p, j), { testid: `${id}-bias-${a}`, className: "num mono pair" }), { rowSpan: 2 })));
        } else if (!p) {
          cells.push(h("td", { class: "pair muted", colspan: "5" }, "no cw/ccw partner"));
        }
        rows.push(h("tr", { "data-case": String(i), class: r === 0 && b.rows.length === 2 ? "pair-first" : "pair-second" }, cells));
      });
    }
    return h("tbody", {}, rows);
  });

  const rms = d.residual_rms;
  const mb = study.mean_bias;
  const foot = h("tfoot", {}, h("tr", {},
    h("th", { scope: "row", colspan: "9" }, "Residual RMS"),
    AXES.map((a, j) => h("td", { class: "num mono", title: "RMS of the case residuals", "data-testid": `residual-rms-${a}` },
      Array.isArray(rms) ? fixed(rms[j] * RAD_TO_DEG_H, 0) : "\u2013")),
    h("th", { scope: "row", colspan: "2", class: "pair" }, "Mean bias"),
    AXES.map((a, j) => {
      const s = Math.sqrt((cal.pairs || []).reduce((acc, p) => acc + pairBiasSigma(cases, p, j) ** 2, 0)) / (cal.pairs || []).length;
      return Array.isArray(mb) ? rounded(mb[j], s, { testid: `mean-bias-${a}`, className: "num mono pair strong" }) : h("td", {}, "\u2013");
    })));

  const note = h("p", { class: "muted small table-note" },
    "Reference = the true table rate in the sensor frame (exact); highlighted: the component a pair's "
    + "gain uses. Means and residuals are rounded at their 1\u03c3 noise; pair bias = half-sum of the cw and ccw means less "
    + "the half-sum of their references (table 8). Hover a number for its exact value and 1\u03c3.");
  const wrap = h("div", { class: "table-wrap", tabindex: "0", role: "region", "aria-label": "Case table (scrolls sideways)" },
    h("table", { class: "cases", "data-testid": "cases-table" },
      h("caption", { class: "sr-only" }, `The ${cases.length} rate-table cases grouped by mounting, with their cw/ccw pairs`),
      h("thead", {}, head1, head2), bodies, foot));
  return card(`Cases (${cases.length})`, [note, wrap], { hint: "last row: residual RMS and mean bias", testid: "cases" });
}

// ---- figures --------------------------------------------------------------

function gainCard(cal, ctx) {
  if (!(cal.pairs || []).length) return null;
  const fig = figure(ctx, {
    id: "gain-figure", testid: "gain-figure", className: "figure figure-gain",
    label: "Gain against table rate for each gyro axis: pair gains, per-case gains, the study's mean and the full model's scale",
    filename: `${cal.unit}-gyro-r${cal.revision}-gain`,
    build: (el) => gainFigure(cal, { narrow: el.clientWidth > 0 && el.clientWidth < 600 }),
  });
  return card("Gain against table rate", [fig,
    h("p", { class: "figure-note" },
      "Filled circles: the study's pair gain at each rate (whisker 1\u03c3); dashed: their mean, the study's scale factor; "
      + "the panel title gives their spread, max \u2212 min, which the scale-factor nonlinearity check tests. Triangles: the gain each case shows by itself under the "
      + "full model (scale + residual / reference), cw \u25bd and ccw \u25b3: a pattern between them is asymmetry or "
      + "nonlinearity. Solid line and band: the full model's scale \u00b1 1\u03c3.")], { hint: "ppm from 1", testid: "gain" });
}

function residualCard(cal, ctx, order) {
  if (!(cal.cases || []).length) return null;
  const fig = figure(ctx, {
    id: "residual-figure", testid: "residual-figure", className: "figure figure-residual",
    label: "Residual of each case and gyro axis, measured mean minus the full model, in deg/h",
    filename: `${cal.unit}-gyro-r${cal.revision}-residuals`,
    build: () => residualFigure(cal, { order }),
  });
  return card("Residuals per case", [fig,
    h("p", { class: "figure-note" },
      "Measured mean \u2212 full-model prediction for every case and axis (whisker: 1\u03c3 noise of the case mean). "
      + "A case far outside its whisker, or one mounting offset from the others, points at a wrong rpm, direction or "
      + "mounting, or a rate the model does not hold. Ticks: table rpm and direction, grouped by mounting.")], { hint: "deg/h", testid: "residuals" });
}

// ---- conditions, summary --------------------------------------------------

function conditionsCard(cal) {
  const c = cal.conditions || {};
  const d = cal.details || {};
  const lat = c.latitude_deg ?? d.latitude_deg;
  const nCases = (cal.cases || []).length;
  const between = d.between_case_sigma;
  const earth = lat != null
    ? [h("span", { "data-testid": "latitude" }, `${num(lat)}\u00b0`),
      h("span", { class: "muted" }, ` \u00b7 Earth's vertical rate ${fixed(OMEGA_IE * Math.sin(lat * DEG_TO_RAD) * RAD_TO_DEG_H, 2)} deg/h in the references`)]
    : [h("span", { "data-testid": "latitude" }, "not given"),
      h("span", { class: "muted" }, ` \u00b7 Earth's vertical rate (up to ${fixed(OMEGA_IE * RAD_TO_DEG_H, 1)} deg/h) stays in the bias`)];
  return propsCard("Conditions", [
    ["Sample rate", c.rate_hz != null ? `${num(c.rate_hz)} Hz` : "\u2013"],
    ["Units as sent", c.units || "\u2013"],
    ["Latitude", earth],
    ["Gravity", c.gravity != null ? [`${num(c.gravity, 5)} m/s\u00b2`, h("span", { class: "muted" }, " \u00b7 for the g-sensitivity term")] : "\u2013"],
    Number.isFinite(d.dof) ? ["Redundancy", `${d.dof} of ${nCases} cases beyond the ${nCases - d.dof} parameters per axis`] : null,
    Array.isArray(between) ? ["Between-case scatter", [between.map((v, j) => `${AXES[j]} ${fixed(v * RAD_TO_DEG_H, 1)}`).join(" \u00b7 ") + " deg/h",
      h("span", { class: "muted" }, " \u00b7 beyond the within-case noise, in the uncertainties")]] : null,
    ["Results in", c.result_units === "SI" || !c.result_units ? "SI (rad/s)" : c.result_units],
    ["Method", cal.method || "\u2013"],
    ["Inputs SHA-256", shortHash(cal.inputs_sha256)],
  ]);
}

function range(values, unit, digits) {
  if (!values.length) return "\u2013";
  const lo = Math.min(...values);
  const hi = Math.max(...values);
  const f = (v) => (digits === undefined ? num(v) : fixed(v, digits));
  return `${lo === hi ? f(lo) : `${f(lo)}\u2013${f(hi)}`}${unit ? ` ${unit}` : ""}`;
}

function summaryStrip(cal) {
  const checks = cal.checks || [];
  const cases = cal.cases || [];
  const d = cal.details || {};
  const rate = cal.conditions?.rate_hz;
  const rpms = [...new Set(cases.map((c) => c.rpm))].sort((a, b) => a - b);
  const n = cases.map((c) => c.n);
  const revs = cases.map((c) => c.revolutions).filter(Number.isFinite);
  const whole = revs.length && revs.every((r) => Math.abs(r - Math.round(r)) < 1e-3);
  return h("div", { class: "summary summary-gyro" },
    summaryItem("Checks", checksText(checks), "checks-passed"),
    summaryItem("Cases", `${cases.length} \u00b7 ${(cal.pairs || []).length} pairs`, "n-cases"),
    summaryItem("Table rates", `${rpms.map((r) => num(r)).join(", ")} rpm`, "rates"),
    n.length ? summaryItem("Samples per case", range(n, "") + (rate ? ` (${range(n.map((v) => v / rate), "s")})` : "")) : null,
    revs.length ? summaryItem("Revolutions", `${range(revs, "", whole ? 0 : 2)}${whole ? " (whole)" : ""}`, "revolutions",
      "turns of the table during each capture; whole turns cancel the horizontal Earth rate") : null,
    Array.isArray(d.residual_rms) ? summaryItem("Residual RMS (deg/h)", d.residual_rms.map((v) => fixed(v * RAD_TO_DEG_H, 0)).join(" / "),
      "residual-rms", "x / y / z gyro") : null);
}

// ---- page -------------------------------------------------------------------

/** Draw the gyroscope page into `body`. */
export function renderGyro(body, cal, ctx) {
  const order = caseOrder(cal).flatMap((g) => g.blocks.flatMap((b) => b.rows));
  replace(body,
    calibrationHead(cal, ctx),
    summaryStrip(cal),
    h("div", { class: "grid grid-main" },
      parametersCard(cal),
      h("div", { class: "stack" },
        checksCard(cal, { labels: CHECK_LABELS, order: CHECK_ORDER, subject: subjectText(cal) }),
        conditionsCard(cal),
        capturesCard(cal, { collapseOver: 8 }))),
    h("div", { class: "section" }, studyCard(cal)),
    h("div", { class: "section" }, gainCard(cal, ctx)),
    h("div", { class: "section" }, casesCard(cal)),
    h("div", { class: "section" }, residualCard(cal, ctx, order)));
}
