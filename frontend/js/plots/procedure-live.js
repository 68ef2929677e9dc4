// Live figure of a guided procedure: four panels fed by the device WebSocket
// (/api/devices/{id}/live "data" messages: bucket means of accel m/s^2, gyro
// rad/s, |accel|): accel, gyro (deg/s), |accel| and the tilt from the up
// direction the step asks for (deg: the angle between the measured specific
// force, which points along sensor-frame up at rest, and that direction).
// Points are queued and drawn about 8 times a second (one Plotly.extendTraces for
// the eight traces), keeping the last `windowS` seconds. `compact` (a batch's slot
// tile) draws only the accel axes and the tilt, in a small figure.

import { AXIS_COLORS, CONFIG, loadPlotly, themed } from "./plotly.js";

import { AXES, INK, RAD_TO_DEG as R2D } from "../constants.js";

/** The series a compact figure keeps: accel x, y, z and the tilt. */
const COMPACT = [0, 1, 2, 7];

function traces(compact) {
  const out = [];
  AXES.forEach((a) => out.push({ type: "scatter", mode: "lines", name: a, legendgroup: a, x: [], y: [],
    line: { color: AXIS_COLORS[a], width: 1.5 }, xaxis: "x", yaxis: "y",
    hovertemplate: `accel ${a}: %{y:.4f} m/s\u00b2<extra></extra>` }));
  AXES.forEach((a) => out.push({ type: "scatter", mode: "lines", name: a, legendgroup: a, showlegend: false,
    x: [], y: [], line: { color: AXIS_COLORS[a], width: 1.5 }, xaxis: "x2", yaxis: "y2",
    hovertemplate: `gyro ${a}: %{y:.3f} deg/s<extra></extra>` }));
  out.push({ type: "scatter", mode: "lines", name: "|accel|", showlegend: false, x: [], y: [],
    line: { color: INK, width: 1.5 }, xaxis: "x3", yaxis: "y3",
    hovertemplate: "|accel|: %{y:.4f} m/s\u00b2<extra></extra>" });
  out.push({ type: "scatter", mode: "lines", name: "tilt", showlegend: false, x: [], y: [],
    line: { color: "#7c3aed", width: 1.8 }, xaxis: "x4", yaxis: "y4",
    hovertemplate: "tilt from up: %{y:.2f} deg<extra></extra>" });
  if (!compact) return out;
  const kept = COMPACT.map((i) => out[i]);
  kept[3] = { ...kept[3], xaxis: "x2", yaxis: "y2" };
  return kept;
}

function compactLayout(upText) {
  const title = (text) => ({ text, font: { size: 11 }, standoff: 2 });
  return themed({
    height: 180,
    margin: { l: 54, r: 6, t: 6, b: 24 },
    showlegend: false,
    xaxis: { domain: [0, 1], anchor: "y", showticklabels: false },
    yaxis: { domain: [0.55, 1], anchor: "x", title: title("m/s\u00b2"), nticks: 4 },
    xaxis2: { domain: [0, 1], anchor: "y2", title: { text: "" } },
    yaxis2: { domain: [0, 0.45], anchor: "x2", title: title(upText || "tilt (deg)"), rangemode: "tozero", nticks: 4 },
    uirevision: "procedure-live",
  });
}

function layout(upText, compact) {
  if (compact) return compactLayout(upText);
  const title = (text) => ({ text, font: { size: 12 }, standoff: 4 });
  return themed({
    height: 300,
    margin: { l: 58, r: 10, t: 26, b: 34 },
    showlegend: true,
    legend: { orientation: "h", x: 0, xanchor: "left", y: 1.08, yanchor: "bottom", font: { size: 12 } },
    xaxis: { domain: [0, 0.45], anchor: "y", showticklabels: false },
    yaxis: { domain: [0.58, 1], anchor: "x", title: title("accel (m/s\u00b2)") },
    xaxis2: { domain: [0.55, 1], anchor: "y2", showticklabels: false },
    yaxis2: { domain: [0.58, 1], anchor: "x2", title: title("gyro (deg/s)") },
    xaxis3: { domain: [0, 0.45], anchor: "y3", title: title("time (s)") },
    yaxis3: { domain: [0, 0.42], anchor: "x3", title: title("|accel| (m/s\u00b2)") },
    xaxis4: { domain: [0.55, 1], anchor: "y4", title: title("time (s)") },
    yaxis4: { domain: [0, 0.42], anchor: "x4", title: title(upText || "tilt from up (deg)"), rangemode: "tozero" },
    uirevision: "procedure-live",
  });
}

/**
 * `createProcedurePlot(el)` -> {push(msg), setUp(vector, text), points(), destroy()}.
 * `setUp([ux, uy, uz], "tilt from +x up (deg)")` sets the direction the tilt is measured from.
 */
export async function createProcedurePlot(el, { windowS = 10, displayHz = 25, compact = false } = {}) {
  const Plotly = await loadPlotly();
  const maxPoints = Math.max(10, Math.round(windowS * displayHz));
  let up = [0, 0, -1];
  let upText = "tilt from up (deg)";
  let pending = fresh();
  let frame = 0;
  let destroyed = false;
  let lastT = -Infinity;

  function fresh() { return { x: [], ys: Array.from({ length: 8 }, () => []) }; }

  const kept = compact ? COMPACT : [0, 1, 2, 3, 4, 5, 6, 7];
  const config = compact ? { ...CONFIG, responsive: true, displayModeBar: false, staticPlot: true } : { ...CONFIG, responsive: true };
  const redraw = () => Plotly.react(el, traces(compact), layout(upText, compact), config);
  await redraw();

  function draw() {
    frame = 0;
    if (destroyed || !pending.x.length) return;
    const b = pending;
    pending = fresh();
    const idx = kept.map((_, k) => k);
    Plotly.extendTraces(el, { x: kept.map(() => b.x), y: kept.map((i) => b.ys[i]) }, idx, maxPoints);
  }

  return {
    push(msg) {
      if (destroyed || !msg.t || !msg.t.length) return;
      if (msg.t[0] < lastT - 1) {
        pending = fresh();
        redraw();
      }
      lastT = msg.t[msg.t.length - 1];
      pending.x.push(...msg.t);
      for (let i = 0; i < 3; i += 1) {
        pending.ys[i].push(...msg.accel[i]);
        pending.ys[3 + i].push(...msg.gyro[i].map((w) => w * R2D));
      }
      pending.ys[6].push(...msg.norm);
      for (let k = 0; k < msg.t.length; k += 1) {
        const a = [msg.accel[0][k], msg.accel[1][k], msg.accel[2][k]];
        const n = Math.hypot(a[0], a[1], a[2]) || 1;
        const c = Math.max(-1, Math.min(1, (a[0] * up[0] + a[1] * up[1] + a[2] * up[2]) / n));
        pending.ys[7].push(Math.acos(c) * R2D);
      }
      const extra = pending.x.length - maxPoints;
      if (extra > 0) { pending.x.splice(0, extra); pending.ys.forEach((y) => y.splice(0, extra)); }
      // At most ~8 redraws a second: smooth enough to watch, and light on a tablet's CPU.
      if (!frame) frame = setTimeout(() => requestAnimationFrame(draw), 120);
    },
    setUp(vector, text) {
      if (!vector) return;
      const changed = vector.some((v, i) => Math.abs(v - up[i]) > 1e-9) || text !== upText;
      up = vector;
      upText = text || upText;
      if (changed && !destroyed) Plotly.relayout(el, { [compact ? "yaxis2.title.text" : "yaxis4.title.text"]: upText });
    },
    points() { return el.data && el.data[0] ? el.data[0].x.length : 0; },
    destroy() {
      destroyed = true;
      if (frame) clearTimeout(frame);
      Plotly.purge(el);
    },
  };
}
