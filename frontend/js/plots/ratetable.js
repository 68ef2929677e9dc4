// Rate-table figures of a gyroscope calibration (docs/method.md §2.2, docs/conventions.md §5).
//
// * Gain vs rate, one panel per sensor axis. Filled circles: the study's pair
//   gain (w_ccw - w_cw)_k / (2 Omega u_k) at each table rate, whisker its 1 sigma;
//   their mean (dashed) is the study's scale factor, and max - min is the
//   nonlinearity spread the scale_nonlinearity check tests. Open triangles: the
//   gain each case shows by itself, cw (down) and ccw (up), from the full model:
//   scale_k + residual_k / reference_k (the model's bias, cross-axis and
//   g-terms removed), so a cw/ccw asymmetry or a rate-dependent gain shows as a
//   pattern around the full model's scale (solid line, band = its 1 sigma).
//   On a tilted mounting the pair gain also holds the cross-axis term
//   sum_j!=k M_kj dr_j / dr_k (cot 85 deg = 0.087 times the misalignment), which
//   the full model separates: that is why the dashed and solid lines can differ.
// * Residuals per case: measured mean - model for each case and axis, in deg/h,
//   whisker = the case mean's 1-sigma noise (within-case).
//
// Gains are drawn in ppm from 1, (gain - 1) x 1e6.

import { AXIS_COLORS } from "./plotly.js";

import { AXES, INK, MUTED, RAD_TO_DEG_H } from "../constants.js";
const PPM = 1e6;

function g(x) { return Number.isFinite(x) ? String(Number(x.toPrecision(6))) : "\u2013"; }

/** "Level", "Rolled 85°", "Pitched 85°", "Roll 30°, pitch 10°". */
export function mountLabel(roll, pitch) {
  if (roll === 0 && pitch === 0) return "Level";
  if (pitch === 0) return `Rolled ${g(roll)}\u00b0`;
  if (roll === 0) return `Pitched ${g(pitch)}\u00b0`;
  return `Roll ${g(roll)}\u00b0, pitch ${g(pitch)}\u00b0`;
}

export const mountKey = (c) => `${c.roll_deg}|${c.pitch_deg}`;

/** "Level, 6 rpm ccw". */
export function caseLabel(c) {
  return `${mountLabel(c.roll_deg, c.pitch_deg)}, ${g(c.rpm)} rpm ${c.direction}`;
}

/**
 * Gain case `c` shows on axis k under the full model: scale_k + residual_k / reference_k,
 * with its 1 sigma sigma_k / |reference_k| (within-case noise).
 */
export function caseGain(cal, c, k) {
  const r = c.reference[k];
  return { gain: cal.scale[k] + c.residual[k] / r, sigma: (c.sigma?.[k] ?? NaN) / Math.abs(r) };
}

/** Pairs grouped by axis: {x: [...], y: [...], z: [...]}, each sorted by rpm. */
export function pairsByAxis(pairs) {
  const out = { x: [], y: [], z: [] };
  for (const p of pairs || []) if (out[p.axis]) out[p.axis].push(p);
  for (const a of AXES) out[a].sort((p, q) => p.rpm - q.rpm);
  return out;
}

/** Mean of the pair gains per axis (the study's scale) and its 1 sigma from the gains' sigmas. */
export function studyScale(list) {
  if (!list.length) return { scale: NaN, sigma: NaN, spread: NaN };
  const gains = list.map((p) => p.gain);
  const mean = gains.reduce((s, v) => s + v, 0) / gains.length;
  // Independent cases: var(mean) = sum(sigma_i^2) / n^2.
  const sigma = Math.sqrt(list.reduce((s, p) => s + p.gain_sigma ** 2, 0)) / list.length;
  return { scale: mean, sigma, spread: Math.max(...gains) - Math.min(...gains) };
}

function legendOnly(name, group, spec) {
  // A neutral legend entry for traces drawn in every panel in that panel's colour;
  // clicking it toggles the whole group.
  return { type: "scatter", x: [null], y: [null], name, legendgroup: group, showlegend: true, hoverinfo: "skip", ...spec };
}

/**
 * Gain vs rate per axis.
 * @param {object} cal  the calibration (scale, uncertainty, cases, pairs, checks)
 * @param {{narrow?: boolean}} opts  narrow: panels stacked instead of side by side
 */
export function gainFigure(cal, { narrow = false } = {}) {
  const cases = cal.cases || [];
  const byAxis = pairsByAxis(cal.pairs);
  const axes = AXES.filter((a) => byAxis[a].length);
  const nonlin = Object.fromEntries((cal.checks || []).filter((c) => c.name === "scale_nonlinearity").map((c) => [c.subject, c]));
  const sigScale = cal.uncertainty?.scale || [];
  const rpms = (cal.pairs || []).map((p) => p.rpm);
  const lo = Math.min(0, ...rpms);
  const hi = Math.max(...rpms);
  const pad = 0.06 * (hi - lo || 1);
  const xr = [lo - pad, hi + pad];
  const off = 0.032 * (xr[1] - xr[0]); // cw left, pair centre, ccw right
  const traces = [
    legendOnly("pair gain \u00b1 1\u03c3", "pair", { mode: "markers", marker: { symbol: "circle", size: 8, color: INK } }),
    legendOnly("cw case", "cw", { mode: "markers", marker: { symbol: "triangle-down-open", size: 8, color: INK, line: { width: 1.5 } } }),
    legendOnly("ccw case", "ccw", { mode: "markers", marker: { symbol: "triangle-up-open", size: 8, color: INK, line: { width: 1.5 } } }),
    legendOnly("study scale (mean)", "study", { mode: "lines", line: { color: INK, dash: "dash", width: 1.5 } }),
    legendOnly("full model \u00b1 1\u03c3", "model", { mode: "lines", line: { color: INK, width: 1.5 }, fill: "none" }),
  ];
  const layout = {
    height: narrow ? 300 * axes.length + 60 : 380,
    margin: { l: 64, r: 16, t: 64, b: 48 },
    showlegend: true,
    legend: { orientation: "h", x: 0, xanchor: "left", y: 1, yanchor: "top", yref: "container", font: { size: 12 } },
    annotations: [],
    hovermode: "closest",
  };
  const gap = narrow ? 0.12 : 0.07;
  const n = axes.length || 1;
  const span = (1 - gap * (n - 1)) / n;

  axes.forEach((a, idx) => {
    const k = AXES.indexOf(a);
    const sfx = idx === 0 ? "" : String(idx + 1);
    const xa = `x${sfx}`;
    const ya = `y${sfx}`;
    const color = AXIS_COLORS[a];
    const list = byAxis[a];
    const st = studyScale(list);
    const ppm = (v) => (v - 1) * PPM;
    const hoverPair = list.map((p) => `${mountLabel(p.roll_deg, p.pitch_deg)}, ${g(p.rpm)} rpm (cases ${p.cw + 1} and ${p.ccw + 1})`);

    // Full model: scale +- 1 sigma band and line.
    const s = cal.scale[k];
    const ss = Number.isFinite(sigScale[k]) ? sigScale[k] : 0;
    traces.push({
      type: "scatter", mode: "lines", x: [xr[0], xr[1], xr[1], xr[0]], y: [ppm(s + ss), ppm(s + ss), ppm(s - ss), ppm(s - ss)],
      fill: "toself", fillcolor: "rgba(27, 36, 48, 0.08)", line: { width: 0 }, hoverinfo: "skip",
      legendgroup: "model", showlegend: false, xaxis: xa, yaxis: ya,
    });
    traces.push({
      type: "scatter", mode: "lines", x: xr, y: [ppm(s), ppm(s)], line: { color: INK, width: 1.5 },
      name: "full model scale", legendgroup: "model", showlegend: false, xaxis: xa, yaxis: ya,
      hovertemplate: `${a} gyro \u00b7 full model scale ${s.toFixed(6)} \u00b1 ${ss.toPrecision(2)}<br>${ppm(s).toFixed(0)} ppm<extra></extra>`,
    });
    // Study: mean of the pair gains.
    traces.push({
      type: "scatter", mode: "lines", x: xr, y: [ppm(st.scale), ppm(st.scale)], line: { color, width: 1.5, dash: "dash" },
      name: "study scale", legendgroup: "study", showlegend: false, xaxis: xa, yaxis: ya,
      hovertemplate: `${a} gyro \u00b7 mean of the ${list.length} pair gains ${st.scale.toFixed(6)}<br>${ppm(st.scale).toFixed(0)} ppm<extra></extra>`,
    });
    // Per case, from the full model.
    for (const dir of ["cw", "ccw"]) {
      const pts = list.map((p) => {
        const c = cases[p[dir]];
        return c ? { p, c, ...caseGain(cal, c, k) } : null;
      }).filter(Boolean);
      traces.push({
        type: "scatter", mode: "markers", name: `${dir} case`, legendgroup: dir, showlegend: false,
        x: pts.map((q) => q.p.rpm + (dir === "cw" ? -off : off)), y: pts.map((q) => ppm(q.gain)),
        error_y: { type: "data", array: pts.map((q) => q.sigma * PPM), visible: true, color, thickness: 1, width: 2 },
        marker: { symbol: dir === "cw" ? "triangle-down-open" : "triangle-up-open", size: 8, color, line: { width: 1.5 } },
        customdata: pts.map((q) => [q.c.index + 1, caseLabel(q.c), q.gain, q.sigma * PPM]),
        hovertemplate: `${a} gyro \u00b7 case %{customdata[0]}: %{customdata[1]}<br>gain %{customdata[2]:.6f} `
          + `(%{y:.0f} \u00b1 %{customdata[3]:.0f} ppm)<br>= full-model scale + residual / reference<extra></extra>`,
        xaxis: xa, yaxis: ya,
      });
    }
    // Study: the pair gains.
    traces.push({
      type: "scatter", mode: "markers", name: "pair gain", legendgroup: "pair", showlegend: false,
      x: list.map((p) => p.rpm), y: list.map((p) => ppm(p.gain)),
      error_y: { type: "data", array: list.map((p) => p.gain_sigma * PPM), visible: true, color: INK, thickness: 1.2, width: 3 },
      marker: { symbol: "circle", size: 8, color, line: { color: "#ffffff", width: 1 } },
      customdata: list.map((p, i) => [hoverPair[i], p.gain, p.gain_sigma * PPM]),
      hovertemplate: `${a} gyro \u00b7 %{customdata[0]}<br>pair gain %{customdata[1]:.6f} (%{y:.0f} \u00b1 %{customdata[2]:.0f} ppm)<extra></extra>`,
      xaxis: xa, yaxis: ya,
    });

    const d0 = idx * (span + gap);
    const dom = narrow ? [1 - d0 - span, 1 - d0] : [d0, d0 + span];
    layout[`xaxis${sfx}`] = {
      anchor: ya, range: xr, tickvals: [...new Set(list.map((p) => p.rpm))], zeroline: false,
      title: { text: "table rate (rpm)", standoff: 6 }, ...(narrow ? { domain: [0, 1] } : { domain: dom }),
    };
    layout[`yaxis${sfx}`] = {
      anchor: xa, zeroline: false, ...(narrow ? { domain: dom } : { domain: [0, 1] }),
      title: idx === 0 || narrow ? { text: "gain \u2212 1 (ppm)", standoff: 4 } : undefined,
    };
    const chk = nonlin[a];
    layout.annotations.push({
      text: `<b>${a} gyro</b> \u00b7 spread ${(st.spread * PPM).toFixed(0)} ppm`,
      hovertext: chk ? chk.detail : undefined,
      xref: `${xa} domain`, yref: `${ya} domain`, x: 0, y: 1, xanchor: "left", yanchor: "bottom", yshift: 4,
      showarrow: false, font: { size: 12, color: chk && !chk.passed ? "#b42318" : MUTED },
    });
  });
  return { traces, layout, axes };
}

/**
 * Residuals per case and axis (deg/h), grouped by mounting on a two-level axis.
 * Cases are drawn in the order of `order` (case indices), default as given.
 */
export function residualFigure(cal, { order } = {}) {
  const cases = cal.cases || [];
  const idx = order || cases.map((_, i) => i);
  const list = idx.map((i) => cases[i]);
  const x = [list.map((c) => mountLabel(c.roll_deg, c.pitch_deg)), list.map((c) => `${g(c.rpm)}<br>${c.direction}`)];
  const traces = AXES.map((a, k) => ({
    type: "bar", name: `${a} gyro`, offsetgroup: a, x,
    y: list.map((c) => c.residual[k] * RAD_TO_DEG_H),
    marker: { color: AXIS_COLORS[a], opacity: 0.85 },
    error_y: { type: "data", array: list.map((c) => (c.sigma?.[k] ?? 0) * RAD_TO_DEG_H), visible: true, color: "#3d4855", thickness: 1.1, width: 2 },
    customdata: list.map((c) => [c.index + 1, caseLabel(c), (c.sigma?.[k] ?? NaN) * RAD_TO_DEG_H, c.residual[k]]),
    hovertemplate: `case %{customdata[0]}: %{customdata[1]} \u00b7 ${a} gyro<br>measured \u2212 model: %{y:.1f} deg/h `
      + `(%{customdata[3]:.3e} rad/s)<br>1\u03c3 noise of the mean: %{customdata[2]:.1f} deg/h<extra></extra>`,
  }));
  const layout = {
    barmode: "group",
    bargap: 0.25,
    bargroupgap: 0.05,
    height: 360,
    margin: { l: 64, r: 16, t: 40, b: 72 },
    xaxis: { type: "multicategory", tickfont: { size: 11 }, tickangle: 0, showgrid: false, showdividers: true, dividercolor: "#b9c1cb" },
    yaxis: { title: { text: "measured \u2212 model (deg/h)" }, zeroline: true },
    legend: { orientation: "h", x: 0, xanchor: "left", y: 1.02, yanchor: "bottom", font: { size: 12 } },
  };
  return { traces, layout };
}
