// Live IMU figure: accel (m/s^2), gyro (deg/s) and |accel| (m/s^2) over a rolling window.
//
// Data arrive as WebSocket "data" messages (bucket means, about 40 a second);
// they are queued and drawn at most once per animation frame with one
// Plotly.extendTraces call for the seven traces, keeping the last
// `windowS * displayHz` points of each. A hidden tab draws nothing and keeps
// only a window's worth of points queued. The gyro is drawn in deg/s because
// that is how a technician reads a rate (the API stays SI: rad/s).

import { AXIS_COLORS, CONFIG, loadPlotly, themed } from "./plotly.js";

import { AXES, INK, RAD_TO_DEG } from "../constants.js";

function traces() {
  const out = [];
  AXES.forEach((axis) => out.push({
    type: "scatter", mode: "lines", name: `accel ${axis}`, legendgroup: axis, x: [], y: [],
    line: { color: AXIS_COLORS[axis], width: 1.4 }, xaxis: "x", yaxis: "y",
    hovertemplate: `accel ${axis}: %{y:.4f} m/s\u00b2<extra></extra>`,
  }));
  AXES.forEach((axis) => out.push({
    type: "scatter", mode: "lines", name: `gyro ${axis}`, legendgroup: axis, showlegend: false, x: [], y: [],
    line: { color: AXIS_COLORS[axis], width: 1.4 }, xaxis: "x", yaxis: "y2",
    hovertemplate: `gyro ${axis}: %{y:.4f} deg/s<extra></extra>`,
  }));
  out.push({
    type: "scatter", mode: "lines", name: "|accel|", x: [], y: [], line: { color: INK, width: 1.4 },
    xaxis: "x", yaxis: "y3", hovertemplate: "|accel|: %{y:.5f} m/s\u00b2<extra></extra>",
  });
  return out;
}

function layout() {
  return themed({
    height: 600,
    margin: { l: 70, r: 16, t: 30, b: 44 },
    showlegend: true,
    hovermode: "x unified",
    xaxis: { title: { text: "device time (s)" }, anchor: "y3" },
    yaxis: { title: { text: "accel (m/s\u00b2)" }, domain: [0.68, 1] },
    yaxis2: { title: { text: "gyro (deg/s)" }, domain: [0.35, 0.63] },
    yaxis3: { title: { text: "|accel| (m/s\u00b2)" }, domain: [0, 0.3] },
    uirevision: "live",
  });
}

/**
 * A live figure in `el`. Returns {push(msg), reset(displayHz), points(), destroy()}.
 * `push` takes a "data" message: {t: [...], accel: [[x...], [y...], [z...]], gyro: [...], norm: [...]}.
 */
export async function createLivePlot(el, { windowS = 10, displayHz = 50 } = {}) {
  const Plotly = await loadPlotly();
  let maxPoints = Math.max(10, Math.round(windowS * displayHz));
  let pending = emptyBatch();
  let lastT = -Infinity;
  let frame = 0;
  let drawn = 0;
  let destroyed = false;

  function emptyBatch() { return { x: [], ys: Array.from({ length: 7 }, () => []) }; }

  await Plotly.react(el, traces(), layout(), { ...CONFIG, responsive: true });

  function trimPending() {
    const extra = pending.x.length - maxPoints;
    if (extra > 0) {
      pending.x.splice(0, extra);
      pending.ys.forEach((y) => y.splice(0, extra));
    }
  }

  function draw() {
    frame = 0;
    if (destroyed || !pending.x.length) return;
    const batch = pending;
    pending = emptyBatch();
    Plotly.extendTraces(el, { x: batch.ys.map(() => batch.x), y: batch.ys }, [0, 1, 2, 3, 4, 5, 6], maxPoints);
    drawn += 1;
  }

  function schedule() {
    if (!frame && !destroyed) frame = requestAnimationFrame(draw);
  }

  return {
    push(msg) {
      if (destroyed || !msg.t || !msg.t.length) return;
      if (msg.t[0] < lastT - 1) this.reset(); // a different unit (or a restarted clock): start over
      lastT = msg.t[msg.t.length - 1];
      pending.x.push(...msg.t);
      for (let i = 0; i < 3; i += 1) {
        pending.ys[i].push(...msg.accel[i]);
        pending.ys[3 + i].push(...msg.gyro[i].map((w) => w * RAD_TO_DEG));
      }
      pending.ys[6].push(...msg.norm);
      trimPending();
      schedule();
    },
    reset(newDisplayHz) {
      if (newDisplayHz) maxPoints = Math.max(10, Math.round(windowS * newDisplayHz));
      pending = emptyBatch();
      lastT = -Infinity;
      Plotly.react(el, traces(), layout(), { ...CONFIG, responsive: true });
    },
    /** Points currently in the first trace (for tests and the stats line). */
    points() { return el.data && el.data[0] ? el.data[0].x.length : 0; },
    frames() { return drawn; },
    destroy() {
      destroyed = true;
      if (frame) cancelAnimationFrame(frame);
      Plotly.purge(el);
    },
  };
}
