// Fleet figures of one unit model (GET /api/models/{model}/fleet):
//
// * spreadFigure: every parameter component across the units (one dot per unit,
//   its latest calibration on the chosen basis) beside the fleet mean +- 3 std and
//   the model's limits, in three panels: bias, scale error, misalignment.
// * controlFigure: one unit's parameter across its recalibrations as a Shewhart
//   individuals chart: centre line and center +- 3 sigma with sigma = mean moving
//   range / 1.128 (the server computes them; Montgomery, Introduction to
//   Statistical Quality Control, 6.4), points beyond them in red.

import { AXIS_COLORS } from "./plotly.js";
import { INK, MS2_TO_MG, RAD_TO_DEG_H } from "../constants.js";


/**
 * Display conversion of a parameter name ("bias.x", "scale.y", "misalignment.xz")
 * for a sensor kind: `{group, label, unit, value(v), spread(s), limit(l)}`.
 * Scale is shown as its error (scale - 1) in ppm, misalignment in mrad (a
 * small-angle share in rad x 1000), bias in mg (accel) or deg/h (gyro).
 */
export function conversion(name, kind) {
  const [group, comp] = name.split(".");
  if (group === "bias") {
    const f = kind === "gyro" ? RAD_TO_DEG_H : MS2_TO_MG;
    return { group, comp, label: `bias ${comp}`, unit: kind === "gyro" ? "deg/h" : "mg", value: (v) => v * f, spread: (s) => s * f, limit: (l) => l * f };
  }
  if (group === "scale") {
    return { group, comp, label: `scale ${comp}`, unit: "ppm", value: (v) => (v - 1) * 1e6, spread: (s) => s * 1e6, limit: (l) => l * 1e6 };
  }
  return { group, comp, label: `mis ${comp}`, unit: "mrad", value: (v) => v * 1e3, spread: (s) => s * 1e3, limit: (l) => l * 1e3 };
}

const GROUPS = [
  { key: "bias", title: "Bias", limit: "bias_max" },
  { key: "scale", title: "Scale error", limit: "scale_error_max" },
  { key: "misalignment", title: "Misalignment", limit: "misalignment_max" },
];

/** Up to 12 distinguishable unit colours (Tableau 10 + 2). */
const UNIT_COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf", "#393b79", "#637939"];

/** The spread figure: {traces, layout}. */
export function spreadFigure(stats) {
  const traces = [];
  const layout = { height: 420, showlegend: true, margin: { l: 64, r: 16, t: 56, b: 56 }, annotations: [], shapes: [] };
  const gap = 0.06;
  const width = (1 - gap * (GROUPS.length - 1)) / GROUPS.length;
  GROUPS.forEach((g, gi) => {
    const ax = gi === 0 ? "" : String(gi + 1);
    const names = stats.parameters.filter((n) => n.startsWith(`${g.key}.`));
    if (!names.length) return;
    const conv = names.map((n) => conversion(n, stats.kind));
    const labels = conv.map((c) => c.comp);
    const x0 = gi * (width + gap);
    layout[`xaxis${ax}`] = { domain: [x0, x0 + width], type: "category", title: { text: `${g.title} (${conv[0].unit})` }, anchor: `y${ax}` };
    layout[`yaxis${ax}`] = { anchor: `x${ax}`, zeroline: true };
    // Per unit: one dot per component.
    stats.latest.forEach((row, ui) => {
      traces.push({
        type: "scatter", mode: "markers", xaxis: `x${ax}`, yaxis: `y${ax}`, name: row.serial, legendgroup: row.serial,
        showlegend: gi === 0, x: labels, y: names.map((n, i) => conv[i].value(row.values[n])),
        marker: { size: 9, color: UNIT_COLORS[ui % UNIT_COLORS.length], line: { width: 1, color: "#ffffff" } },
        hovertemplate: `${row.serial} r${row.revision} (#${row.calibration_id}): %{y:.4g} ${conv[0].unit}<extra>%{x}</extra>`,
      });
    });
    // Fleet mean +- 3 std.
    const series = names.map((n) => stats.spread.find((s) => s.name === n));
    traces.push({
      type: "scatter", mode: "markers", xaxis: `x${ax}`, yaxis: `y${ax}`, name: "fleet mean \u00b1 3 std", legendgroup: "fleet",
      showlegend: gi === 0, x: labels, y: series.map((s, i) => (s && s.mean != null ? conv[i].value(s.mean) : null)),
      marker: { symbol: "line-ew-open", size: 22, color: INK, line: { width: 2 } },
      error_y: { type: "data", array: series.map((s, i) => (s && s.std != null ? 3 * conv[i].spread(s.std) : 0)), color: "#5b6673", thickness: 1.5, width: 8 },
      hovertemplate: `mean %{y:.4g} ${conv[0].unit}<extra>%{x}</extra>`,
    });
    // The model's limit, both signs.
    const lim = stats.limits && stats.limits[g.limit];
    if (lim != null) {
      const l = conv[0].limit(lim);
      for (const y of [l, -l]) {
        layout.shapes.push({ type: "line", xref: `x${ax} domain`, yref: `y${ax}`, x0: 0, x1: 1, y0: y, y1: y, line: { color: "#b42318", width: 1.5, dash: "dash" } });
      }
    }
  });
  layout.legend = { orientation: "h", x: 0, xanchor: "left", y: 1.02, yanchor: "bottom", font: { size: 12 } };
  return { traces, layout };
}

/** One unit's individuals chart for parameter `name`: {traces, layout}. */
export function controlFigure(trend, name, kind) {
  const c = conversion(name, kind);
  const pts = trend.points;
  const x = pts.map((p) => `r${p.revision} #${p.calibration_id}`);
  const y = pts.map((p) => c.value(p.values[name]));
  const chart = trend.control && trend.control[name];
  const out = new Set(chart ? chart.out_of_control : []);
  const traces = [{
    type: "scatter", mode: "lines+markers", name: `${trend.serial} ${c.label}`, x, y,
    line: { color: AXIS_COLORS[c.comp[0]] || "#1f5f99", width: 1.5 },
    marker: { size: 9, color: pts.map((p) => (out.has(p.calibration_id) ? "#b42318" : (AXIS_COLORS[c.comp[0]] || "#1f5f99"))),
      symbol: pts.map((p) => (p.status === "approved" || p.status === "superseded" ? "circle" : "circle-open")) },
    customdata: pts.map((p) => p.status),
    hovertemplate: `%{x} (%{customdata}): %{y:.4g} ${c.unit}<extra></extra>`,
  }];
  const shapes = [];
  const annotations = [];
  if (chart) {
    // center = mean, limits offset from it: convert the limits themselves (affine for scale).
    const lines = [["UCL", chart.ucl, "dash"], ["center", chart.center, "solid"], ["LCL", chart.lcl, "dash"]];
    for (const [label, v, dash] of lines) {
      const yv = c.value(v);
      shapes.push({ type: "line", xref: "x domain", yref: "y", x0: 0, x1: 1, y0: yv, y1: yv, line: { color: label === "center" ? "#5b6673" : "#b42318", width: 1.2, dash } });
      annotations.push({ xref: "x domain", yref: "y", x: 1, y: yv, xanchor: "left", text: ` ${label}`, showarrow: false, font: { size: 11, color: "#5b6673" } });
    }
  }
  return {
    traces,
    layout: {
      height: 340, showlegend: false, shapes, annotations, margin: { l: 64, r: 56, t: 24, b: 56 },
      xaxis: { type: "category", title: { text: "calibration (revision, id)" } },
      yaxis: { title: { text: `${c.label} (${c.unit})` } },
    },
  };
}
