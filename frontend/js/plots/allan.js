// Allan deviation figure of a noise analysis (GET /api/noise-analyses/{id}).
//
// Two log-log panels, accelerometers (mg) and gyroscopes (deg/h). Per axis: the
// overlapping Allan deviation sigma(tau) with its 1-sigma confidence band
// (adev_lo .. adev_hi, from the equivalent degrees of freedom), and the noise
// terms the analysis read off the curve drawn as their lines (IEEE Std 952
// annex C, imulab.core.noise):
//
//   quantization  Q   slope -1    sqrt(3) Q / tau     read at tau = sqrt(3) s
//   white noise   N   slope -1/2  N / sqrt(tau)       read at tau = 1 s (ARW / VRW)
//   bias instab.  B   slope 0     0.664 B             the minimum of the flat part
//   random walk   K   slope +1/2  K sqrt(tau / 3)     read at tau = 3 s
//
// Each line spans the taus it was fitted over, widened by half a decade and to
// the tau where it is read (open circle). Points with fewer than 10 EDF are not
// used by any fit (shaded).

import { AXIS_COLORS } from "./plotly.js";

import { AXES, INK, MS2_TO_MG, MUTED, RAD_TO_DEG_H } from "../constants.js";
/** SI -> plotted unit: m/s^2 -> mg, rad/s -> deg/h. */
export const PANEL = {
  accel: { factor: MS2_TO_MG, unit: "mg", title: "Accelerometers", white: "VRW" },
  gyro: { factor: RAD_TO_DEG_H, unit: "deg/h", title: "Gyroscopes", white: "ARW" },
};
/** sqrt(2 ln 2 / pi): the flat floor of flicker noise in units of B (imulab.core.noise.BI_FACTOR). */
export const BI_FACTOR = Math.sqrt((2 * Math.LN2) / Math.PI);
/** Least EDF of a point used in a fit (imulab.core.noise.EDF_MIN; not in the response). */
export const EDF_MIN = 10;


/** Line style per term; `kind` as the core names it. */
export const TERMS = {
  quantization: { label: "\u22121 quantization", dash: "dot", slope: -1 },
  white: { label: "\u2212\u00bd white noise", dash: "dash", slope: -0.5 },
  bias_instability: { label: "0 bias instability", dash: "longdash", slope: 0 },
  random_walk: { label: "+\u00bd random walk", dash: "dashdot", slope: 0.5 },
};

export const kindOf = (name) => (name === "arw" || name === "vrw" ? "white" : name);

/** Allan deviation (SI) of one term alone at tau. */
export function termLine(kind, value, tau) {
  if (kind === "white") return value / Math.sqrt(tau);
  if (kind === "quantization") return (Math.sqrt(3) * value) / tau;
  if (kind === "random_walk") return value * Math.sqrt(tau / 3);
  return BI_FACTOR * value;
}

function logspace(a, b, n) {
  const la = Math.log10(a);
  const lb = Math.log10(b);
  return Array.from({ length: n }, (_, i) => 10 ** (la + ((lb - la) * i) / (n - 1)));
}

function sig(v, digits = 3) {
  return Number.isFinite(v) ? String(Number(v.toPrecision(digits))) : "\u2013";
}

function rgba(hex, alpha) {
  const n = parseInt(hex.slice(1), 16);
  return `rgba(${(n >> 16) & 255}, ${(n >> 8) & 255}, ${n & 255}, ${alpha})`;
}

function legendOnly(name, group, spec) {
  return { type: "scatter", x: [null], y: [null], name, legendgroup: group, showlegend: true, hoverinfo: "skip", ...spec };
}

/** Longest tau whose point has EDF >= EDF_MIN in any of `cols` (null: none). */
export function usableTauLimit(res, cols) {
  const taus = res.taus || [];
  let last = null;
  taus.forEach((t, i) => {
    const e = res.edf?.[i];
    if (Array.isArray(e) && cols.some((c) => e[c] >= EDF_MIN)) last = t;
  });
  return last;
}

/**
 * The figure: {traces, layout}. Trace `meta` tells the kind: "adev" (one per
 * sensor axis, 6), "band", "fit" (a fitted term's line), "read" (where a term
 * is read), "legend".
 * @param {object} res  the analysis (done)
 * @param {{narrow?: boolean}} opts  narrow: panels stacked
 */
export function allanFigure(res, { narrow = false } = {}) {
  const taus = res.taus || [];
  const params = res.parameters || [];
  const traces = [];
  const layout = {
    height: narrow ? 820 : 470,
    margin: { l: 70, r: 16, t: 70, b: 52 },
    showlegend: true,
    legend: { orientation: "h", x: 0, xanchor: "left", y: 1, yanchor: "top", yref: "container", font: { size: 12 } },
    hovermode: "closest",
    annotations: [],
    shapes: [],
  };
  const gap = narrow ? 0.13 : 0.08;
  const span = (1 - gap) / 2;
  const kindsDrawn = new Set();
  const tmin = taus[0];
  const tmax = taus[taus.length - 1];

  ["accel", "gyro"].forEach((sensor, p) => {
    const sfx = p === 0 ? "" : "2";
    const xa = `x${sfx}`;
    const ya = `y${sfx}`;
    const { factor, unit, title } = PANEL[sensor];
    const adev = res[`${sensor}_adev`] || [];
    const lo = res[`${sensor}_adev_lo`] || [];
    const hi = res[`${sensor}_adev_hi`] || [];
    const cols = AXES.map((_, k) => (sensor === "accel" ? k : 3 + k));
    let ymin = Infinity;
    let ymax = -Infinity;

    AXES.forEach((axis, k) => {
      const color = AXIS_COLORS[axis];
      const y = adev.map((row) => row[k] * factor);
      const ylo = lo.map((row) => row[k] * factor);
      const yhi = hi.map((row) => row[k] * factor);
      for (const v of [...ylo, ...yhi, ...y]) {
        if (Number.isFinite(v) && v > 0) { ymin = Math.min(ymin, v); ymax = Math.max(ymax, v); }
      }
      // The 1-sigma band as one closed polygon (upper bound out, lower bound back).
      const okIdx = taus.map((_, i) => i).filter((i) => Number.isFinite(ylo[i]) && ylo[i] > 0 && Number.isFinite(yhi[i]));
      traces.push({
        type: "scatter", mode: "lines", meta: "band", name: `${axis} 1\u03c3 band`,
        x: [...okIdx.map((i) => taus[i]), ...okIdx.slice().reverse().map((i) => taus[i])],
        y: [...okIdx.map((i) => yhi[i]), ...okIdx.slice().reverse().map((i) => ylo[i])],
        fill: "toself", fillcolor: rgba(color, 0.14), line: { width: 0 }, hoverinfo: "skip",
        legendgroup: axis, showlegend: false, xaxis: xa, yaxis: ya,
      });
      traces.push({
        type: "scatter", mode: "lines+markers", meta: "adev", name: `${axis} axis`, legendgroup: axis, showlegend: p === 0,
        x: taus, y, line: { color, width: 1.8 }, marker: { color, size: 4.5 },
        customdata: taus.map((_, i) => [ylo[i], yhi[i], res.edf?.[i]?.[cols[k]]]),
        hovertemplate: `${axis} ${sensor === "accel" ? "accelerometer" : "gyro"} \u00b7 \u03c4 = %{x:.4g} s<br>`
          + `\u03c3(\u03c4) = %{y:.4g} ${unit}<br>1\u03c3 band %{customdata[0]:.3g} \u2013 %{customdata[1]:.3g} ${unit}`
          + "<br>EDF %{customdata[2]:.3g}<extra></extra>",
        xaxis: xa, yaxis: ya,
      });

      // Fitted lines of this axis.
      for (const prm of params) {
        if (prm.sensor !== sensor || prm.axis !== axis || prm.value == null) continue;
        const kind = kindOf(prm.name);
        const style = TERMS[kind];
        if (!style) continue;
        kindsDrawn.add(kind);
        const fit = Array.isArray(prm.fit_tau_s) ? prm.fit_tau_s : [tmin, tmax];
        let a = fit[0] / 10 ** 0.5;
        let b = fit[1] * 10 ** 0.5;
        const read = prm.tau_read_s;
        if (Number.isFinite(read)) { a = Math.min(a, read); b = Math.max(b, read); }
        a = Math.max(a, tmin);
        b = Math.min(b, tmax);
        if (!(b > a)) continue;
        const xs = kind === "bias_instability" ? [a, b] : logspace(a, b, 24);
        const text = `${sensor === "accel" ? "accel" : "gyro"} ${axis} \u00b7 ${kind === "white" ? PANEL[sensor].white : style.label.slice(2)}`
          + ` = ${sig(prm.display_value)}${prm.display_sigma != null ? ` \u00b1 ${sig(prm.display_sigma, 2)}` : ""} ${prm.display_unit}`;
        traces.push({
          type: "scatter", mode: "lines", meta: "fit", name: style.label, legendgroup: kind, showlegend: false,
          x: xs, y: xs.map((t) => termLine(kind, prm.value, t) * factor),
          line: { color, width: 1.3, dash: style.dash }, opacity: 0.9,
          hovertemplate: `${text}<br>line: \u03c4 = %{x:.3g} s, %{y:.3g} ${unit}<extra></extra>`,
          xaxis: xa, yaxis: ya,
        });
        if (Number.isFinite(read) && read >= tmin && read <= tmax) {
          traces.push({
            type: "scatter", mode: "markers", meta: "read", name: `${style.label} read`, legendgroup: kind, showlegend: false,
            x: [read], y: [termLine(kind, prm.value, read) * factor],
            marker: { symbol: "circle-open", size: 10, color, line: { width: 2 } },
            hovertemplate: `${text}<br>read at \u03c4 = ${sig(read)} s<extra></extra>`,
            xaxis: xa, yaxis: ya,
          });
        }
      }
    });

    // Points no fit uses (EDF < 10): shaded.
    const limit = usableTauLimit(res, cols);
    if (limit !== null && limit < tmax) {
      layout.shapes.push({
        type: "rect", layer: "below", xref: xa, yref: `${ya} domain`, x0: limit, x1: tmax * 1.12, y0: 0, y1: 1,
        fillcolor: "#eef1f4", line: { width: 0 },
      });
      layout.annotations.push({
        text: `EDF < ${EDF_MIN}`, xref: xa, yref: `${ya} domain`, x: Math.log10(tmax), y: 0, xanchor: "right", yanchor: "bottom",
        showarrow: false, font: { size: 11, color: MUTED }, hovertext: `Beyond \u03c4 = ${sig(limit)} s fewer than ${EDF_MIN} `
          + "equivalent degrees of freedom: too few clusters for a fit (drawn, not used).",
      });
    }

    const d0 = p * (span + gap);
    const dom = narrow ? [1 - d0 - span, 1 - d0] : [d0, d0 + span];
    const yr = Number.isFinite(ymin) ? [Math.log10(ymin) - 0.18, Math.log10(ymax) + 0.18] : undefined;
    layout[`xaxis${sfx}`] = {
      type: "log", anchor: ya, range: taus.length ? [Math.log10(tmin) - 0.06, Math.log10(tmax) + 0.06] : undefined,
      title: { text: "cluster time \u03c4 (s)", standoff: 6 }, dtick: 1, minor: { ticks: "outside", ticklen: 3, showgrid: true, gridcolor: "#f1f3f6" },
      exponentformat: "power", ...(narrow ? { domain: [0, 1] } : { domain: dom }),
    };
    layout[`yaxis${sfx}`] = {
      type: "log", anchor: xa, range: yr, dtick: 1, exponentformat: "power",
      minor: { ticks: "outside", ticklen: 3, showgrid: true, gridcolor: "#f1f3f6" },
      title: { text: `Allan deviation \u03c3(\u03c4) (${unit})`, standoff: 4 },
      ...(narrow ? { domain: dom } : { domain: [0, 1] }),
    };
    layout.annotations.push({
      text: `<b>${title}</b> \u00b7 ${unit}`, xref: `${xa} domain`, yref: `${ya} domain`, x: 0, y: 1,
      xanchor: "left", yanchor: "bottom", yshift: 4, showarrow: false, font: { size: 12, color: MUTED },
    });
  });

  for (const kind of Object.keys(TERMS)) {
    if (!kindsDrawn.has(kind)) continue;
    traces.push(legendOnly(TERMS[kind].label, kind, { meta: "legend", mode: "lines", line: { color: INK, width: 1.5, dash: TERMS[kind].dash } }));
  }
  return { traces, layout };
}
