// Six-face figure: each face's measured mean against what an ideal sensor and the
// fitted model predict.
//
// Why this figure and not a 3D quiver of the vectors: the errors a technician
// judges are a few per cent of g (bias tens of mg, scale and misalignment a few
// mg per g), and a 1 g arrow hides them completely. Plotting the deviation from
// the ideal reading, g u, per face and per axis makes them the whole picture:
//
// * top: bars = measured mean - ideal (whisker = 1 sigma noise of one sample),
//   diamonds = model (bias + matrix @ g u) - ideal. On the "up" axis the bar is
//   bias + (scale - 1) g, on the other two bias + misalignment * g; the diamond
//   sits on the bar when the model explains that face.
// * bottom: residual = measured - model, with whiskers of the mean's standard
//   error (std / sqrt(n / correlation time)). Residuals far outside their
//   whiskers point at a face that was placed badly, moved, or mislabelled.
//
// Units: mg for SI accelerometer data (1 mg = 9.80665e-3 m/s^2), else the
// data's own units (counts).

import { AXIS_COLORS } from "./plotly.js";

export const FACE_ORDER = ["+x", "-x", "+y", "-y", "+z", "-z"];
import { AXES, INK, MUTED } from "../constants.js";

/**
 * Plotly traces and layout for `details.faces`.
 * @param {object} faces label -> {n, mean[3], std[3], expected[3], ideal[3], ...}
 * @param {{factor:number, unit:string, correlation?:number[]}} units
 */
export function sixFaceFigure(faces, { factor, unit, correlation = [1, 1, 1] }) {
  const labels = FACE_ORDER.filter((f) => faces[f]);
  const extra = Object.keys(faces).filter((f) => !FACE_ORDER.includes(f));
  labels.push(...extra);
  const hasModel = labels.every((f) => Array.isArray(faces[f].expected));
  const traces = [];

  AXES.forEach((axis, i) => {
    const color = AXIS_COLORS[axis];
    const dev = labels.map((f) => (faces[f].mean[i] - faces[f].ideal[i]) * factor);
    const std = labels.map((f) => (faces[f].std ? faces[f].std[i] * factor : 0));
    traces.push({
      type: "bar", name: `${axis} axis`, legendgroup: axis, offsetgroup: axis,
      x: labels, y: dev, marker: { color, opacity: 0.85 },
      error_y: { type: "data", array: std, visible: true, color: "#3d4855", thickness: 1.2, width: 3 },
      customdata: std,
      hovertemplate: `face %{x} \u00b7 ${axis} accelerometer<br>measured \u2212 ideal: %{y:.3f} ${unit}`
        + `<br>noise (1\u03c3 per sample): %{customdata:.3f} ${unit}<extra></extra>`,
      xaxis: "x", yaxis: "y",
    });
  });

  if (hasModel) {
    AXES.forEach((axis, i) => {
      traces.push({
        type: "scatter", mode: "markers", name: "model: bias + matrix\u00b7g\u00b7u",
        legendgroup: "model", showlegend: i === 0, offsetgroup: axis,
        x: labels, y: labels.map((f) => (faces[f].expected[i] - faces[f].ideal[i]) * factor),
        marker: { symbol: "diamond", size: 9, color: "#ffffff", line: { color: INK, width: 1.6 } },
        hovertemplate: `face %{x} \u00b7 ${axis} accelerometer<br>model \u2212 ideal: %{y:.3f} ${unit}<extra></extra>`,
        xaxis: "x", yaxis: "y",
      });
    });
    AXES.forEach((axis, i) => {
      const color = AXIS_COLORS[axis];
      const tau = Number.isFinite(correlation[i]) && correlation[i] > 0 ? correlation[i] : 1;
      const sem = labels.map((f) => (faces[f].std ? faces[f].std[i] * factor / Math.sqrt(faces[f].n / tau) : 0));
      traces.push({
        type: "bar", name: `${axis} residual`, legendgroup: axis, showlegend: false, offsetgroup: axis,
        x: labels, y: labels.map((f) => (faces[f].mean[i] - faces[f].expected[i]) * factor),
        marker: { color, opacity: 0.85 },
        error_y: { type: "data", array: sem, visible: true, color: "#3d4855", thickness: 1.2, width: 3 },
        customdata: sem,
        hovertemplate: `face %{x} \u00b7 ${axis} accelerometer<br>measured \u2212 model: %{y:.4f} ${unit}`
          + `<br>standard error of the mean: %{customdata:.4f} ${unit}<extra></extra>`,
        xaxis: "x2", yaxis: "y2",
      });
    });
  }

  const layout = {
    barmode: "group",
    scattermode: "group",
    bargap: 0.28,
    bargroupgap: 0.08,
    height: hasModel ? 540 : 380,
    margin: { l: 72, r: 16, t: 40, b: 48 },
    xaxis: { anchor: "y", showticklabels: !hasModel, type: "category", title: hasModel ? undefined : { text: "face (axis pointing up)" } },
    yaxis: { domain: hasModel ? [0.40, 1] : [0, 1], title: { text: `measured \u2212 ideal (${unit})` }, zeroline: true },
    // The legend sits alone above the top panel (the y-axis title names it); the
    // residual panel gets a small title of its own.
    legend: { orientation: "h", x: 0, xanchor: "left", y: 1.02, yanchor: "bottom", font: { size: 12 } },
    annotations: [],
  };
  if (hasModel) {
    Object.assign(layout, {
      xaxis2: { anchor: "y2", matches: "x", type: "category", title: { text: "face (axis pointing up)" } },
      yaxis2: { domain: [0, 0.27], title: { text: `residual (${unit})` }, zeroline: true },
    });
    layout.annotations.push(subplotTitle("Residual: measured \u2212 model (whisker: standard error of the mean)", "y2 domain"));
  }
  return { traces, layout };
}

function subplotTitle(text, yref) {
  return {
    text, xref: "paper", yref, x: 0, y: 1, xanchor: "left", yanchor: "bottom", yshift: 4,
    showarrow: false, font: { size: 12, color: MUTED },
  };
}
