// Figures of a navigation replay (docs/method.md §3-§5, the study's drive).
//
// * Trajectories: north-east in metres from the start position (the replay's
//   `initial`), on the WGS-84 ellipsoid's local radii there (meridian M and
//   prime-vertical N at the start latitude; the flat-Earth error over a few km
//   is below a millimetre). The study's sequence of free-inertial solutions
//   (raw, denoised, denoised + mounting removed), the free INS with this
//   replay's own options, the INS/GPS filter, the GPS fixes that reached the
//   filter, and the truth of a simulated drive. Equal scales on both axes.
// * Attitude: roll, pitch, yaw against time, one panel each; yaw is unwrapped
//   (continuous through +-180 deg) so a full circle reads as a ramp.
// * Errors against truth (simulated drives): horizontal distance to the truth
//   interpolated at each solution time (log scale: free INS drifts to hundreds
//   of metres while the filter stays at metres) and the heading error.
// * Filter uncertainty: 1 sigma of the error state after each GPS update,
//   horizontal sqrt(sd_n^2 + sd_e^2) and vertical position, roll/pitch/heading;
//   with truth, the INS/GPS's actual errors drawn over it for a consistency view.
//
// Every trajectory comes as the API decimated it (GET ?max_points): every k-th
// sample, so the lines keep their shape at display density.

import { DEG_TO_RAD as D2R, INK, MUTED, WGS84_A, WGS84_E2 } from "../constants.js";

/**
 * Solutions in the study's order, with their colour and line. `from` says where
 * the trajectory sits in a replay result (`variants` only when compare was on).
 */
export const SOLUTIONS = [
  { key: "raw", from: "variants", label: "Raw INS", color: "#c2410c", width: 1.6 },
  { key: "denoised", from: "variants", label: "Denoised INS", color: "#b7791f", width: 1.6 },
  { key: "denoised_mounting", from: "variants", label: "Denoised + mounting", color: "#7c4dbe", width: 1.6 },
  { key: "ins", from: "solutions", label: "Free INS", color: "#0f766e", width: 1.6, dash: "dot" },
  { key: "ins_gps", from: "solutions", label: "INS/GPS", color: "#1f5f99", width: 2.6 },
];
export const TRUTH_STYLE = { label: "Truth", color: INK, width: 3.2 };
export const GPS_STYLE = { label: "GPS fixes", color: MUTED };

/** The solutions a result holds, in order: [{key, label, color, traj, ...}]. */
export function solutionsOf(result) {
  return SOLUTIONS.map((s) => ({ ...s, traj: result?.[s.from]?.[s.key] }))
    .filter((s) => s.traj && Array.isArray(s.traj.t) && s.traj.t.length);
}

/** True when the result carries the study's variants (then the "Free INS" line starts hidden). */
export function hasVariants(result) {
  return Object.keys(result?.variants || {}).length > 0;
}

/** lat/lon (deg) -> local {north, east} (m) about (lat0, lon0, alt0), WGS-84 radii at the origin. */
export function localFrame(lat0, lon0, alt0 = 0) {
  const s = Math.sin(lat0 * D2R);
  const w = Math.sqrt(1 - WGS84_E2 * s * s);
  const rn = WGS84_A / w; // prime vertical
  const rm = (WGS84_A * (1 - WGS84_E2)) / (w * w * w); // meridian
  const kn = (rm + alt0) * D2R;
  const ke = (rn + alt0) * Math.cos(lat0 * D2R) * D2R;
  return {
    north: (lat) => (lat - lat0) * kn,
    east: (lon) => (lon - lon0) * ke,
  };
}

/** The start the figures measure from: the replay's initial position, else the first solution sample. */
export function originOf(replay) {
  const init = replay?.params?.initial;
  if (init && Number.isFinite(init.lat_deg) && Number.isFinite(init.lon_deg)) {
    return { lat: init.lat_deg, lon: init.lon_deg, alt: Number.isFinite(init.alt_m) ? init.alt_m : 0 };
  }
  const t = replay?.solutions?.ins_gps || replay?.solutions?.ins;
  return { lat: t?.lat_deg?.[0] ?? 0, lon: t?.lon_deg?.[0] ?? 0, alt: t?.alt_m?.[0] ?? 0 };
}

/** Linear interpolation of (xp, fp) at xs; both x sorted ascending; NaN outside [xp0, xpN]. */
export function interp(xs, xp, fp) {
  const out = new Array(xs.length);
  let j = 0;
  for (let i = 0; i < xs.length; i += 1) {
    const x = xs[i];
    if (!(x >= xp[0] && x <= xp[xp.length - 1])) { out[i] = NaN; continue; }
    while (j < xp.length - 2 && xp[j + 1] < x) j += 1;
    const x0 = xp[j];
    const x1 = xp[j + 1] ?? x0;
    const f = x1 > x0 ? (x - x0) / (x1 - x0) : 0;
    out[i] = fp[j] + f * ((fp[j + 1] ?? fp[j]) - fp[j]);
  }
  return out;
}

/** Degrees unwrapped: steps over 180 deg between samples are taken as wraps. */
export function unwrapDeg(values) {
  const out = new Array(values.length);
  let offset = 0;
  for (let i = 0; i < values.length; i += 1) {
    if (i > 0) {
      const d = values[i] + offset - out[i - 1];
      if (d > 180) offset -= 360 * Math.round(d / 360);
      else if (d < -180) offset += 360 * Math.round(-d / 360);
    }
    out[i] = values[i] + offset;
  }
  return out;
}

/** Wrap to [-180, 180). */
export const wrapDeg = (d) => ((((d + 180) % 360) + 360) % 360) - 180;

const col = (rows, k) => rows.map((r) => (Array.isArray(r) ? r[k] : NaN));

/**
 * Errors of a trajectory against the truth at the trajectory's times:
 * {t, horizontal (m), heading (deg, solution - truth, wrapped)}.
 */
export function errorsAgainst(traj, truth, frame) {
  const t = traj.t;
  const tn = interp(t, truth.t, truth.lat_deg.map(frame.north));
  const te = interp(t, truth.t, truth.lon_deg.map(frame.east));
  const horizontal = t.map((_, i) => Math.hypot(frame.north(traj.lat_deg[i]) - tn[i], frame.east(traj.lon_deg[i]) - te[i]));
  const tyaw = interp(t, truth.t, unwrapDeg(col(truth.rph_deg, 2)));
  const heading = t.map((_, i) => wrapDeg(traj.rph_deg[i][2] - tyaw[i]));
  return { t, horizontal, heading };
}

function subplotTitle(text, yref) {
  return {
    text, xref: "paper", yref, x: 0, y: 1, xanchor: "left", yanchor: "bottom", yshift: 4,
    showarrow: false, font: { size: 12, color: MUTED },
  };
}

/**
 * Stacked panel domains, top first, with `gap` between them, below `top` (the
 * room above holds the first panel's title under the legend).
 */
function stackDomains(n, gap, top = 0.95) {
  const span = (top - gap * (n - 1)) / n;
  return Array.from({ length: n }, (_, i) => {
    const hi = top - i * (span + gap);
    return [hi - span, hi];
  });
}

// ---- trajectories ---------------------------------------------------------

/** North-east trajectories overlaid, in metres from the start. */
export function trajectoryFigure(replay, { narrow = false } = {}) {
  const o = originOf(replay);
  const frame = localFrame(o.lat, o.lon, o.alt);
  const variants = hasVariants(replay);
  const traces = [];
  const truth = replay.truth;
  if (truth && truth.t?.length) {
    traces.push({
      type: "scatter", mode: "lines", name: TRUTH_STYLE.label, legendgroup: "truth",
      x: truth.lon_deg.map(frame.east), y: truth.lat_deg.map(frame.north), customdata: truth.t,
      line: { color: "rgba(27, 36, 48, 0.22)", width: 7 },
      hovertemplate: "Truth \u00b7 t = %{customdata:.1f} s<br>E %{x:.1f} m, N %{y:.1f} m<extra></extra>",
    });
  }
  const fixes = (replay.gps || []).filter((f) => f[6] !== false);
  if (fixes.length) {
    traces.push({
      type: "scatter", mode: "markers", name: GPS_STYLE.label, legendgroup: "gps",
      x: fixes.map((f) => frame.east(f[2])), y: fixes.map((f) => frame.north(f[1])),
      customdata: fixes.map((f) => [f[0], f[4], f[5]]),
      marker: { symbol: "circle-open", size: 6, color: GPS_STYLE.color, line: { width: 1.2 } },
      hovertemplate: "GPS fix \u00b7 t = %{customdata[0]:.1f} s<br>E %{x:.1f} m, N %{y:.1f} m"
        + "<br>speed %{customdata[1]:.1f} m/s, course %{customdata[2]:.0f}\u00b0<extra></extra>",
    });
  }
  for (const s of solutionsOf(replay)) {
    traces.push({
      type: "scatter", mode: "lines", name: s.label, legendgroup: s.key, meta: s.key,
      visible: s.key === "ins" && variants ? "legendonly" : true,
      x: s.traj.lon_deg.map(frame.east), y: s.traj.lat_deg.map(frame.north), customdata: s.traj.t,
      line: { color: s.color, width: s.width, dash: s.dash },
      hovertemplate: `${s.label} \u00b7 t = %{customdata:.1f} s<br>E %{x:.1f} m, N %{y:.1f} m<extra></extra>`,
    });
  }
  const fit = referenceView(traces);
  traces.push({
    type: "scatter", mode: "markers", name: "Start", legendgroup: "start", showlegend: false,
    x: [0], y: [0], marker: { symbol: "diamond", size: 11, color: "#ffffff", line: { color: INK, width: 2 } },
    hovertemplate: `Start \u00b7 ${o.lat.toFixed(6)}\u00b0, ${o.lon.toFixed(6)}\u00b0<extra></extra>`,
  });
  const layout = {
    height: narrow ? 560 : 640,
    margin: { l: 72, r: 16, t: 40, b: 52 },
    hovermode: "closest",
    xaxis: { title: { text: "east of the start (m)" }, zeroline: false },
    yaxis: { title: { text: "north of the start (m)" }, zeroline: false, scaleanchor: "x", scaleratio: 1 },
    legend: { orientation: "h", x: 0, xanchor: "left", y: 1.01, yanchor: "bottom", font: { size: 12 } },
  };
  if (fit) {
    // Free-inertial lines that drift kilometres away would shrink the drive to a dot:
    // open on the reference path (GPS, INS/GPS, truth), one click shows everything.
    layout.xaxis.range = fit.x;
    layout.yaxis.range = fit.y;
    layout.updatemenus = [{
      type: "buttons", direction: "left", showactive: true, active: 0,
      // Above the plot beside the legend; inside its top corner when the legend wraps (narrow).
      x: narrow ? 0.995 : 1, xanchor: "right", y: narrow ? 0.995 : 1.01, yanchor: narrow ? "top" : "bottom",
      pad: { r: 0, t: 0, b: 2 },
      bgcolor: "#ffffff", bordercolor: "#b9c1cb", font: { size: 12 },
      buttons: [
        { label: "Fit the drive", method: "relayout", args: [{ "xaxis.range": fit.x, "yaxis.range": fit.y }] },
        { label: "Show all lines", method: "relayout", args: [{ "xaxis.autorange": true, "yaxis.autorange": true }] },
      ],
    }];
  }
  return { traces, layout, fitted: !!fit };
}

/** Finite min/max of the values, or null. */
function extent(values) {
  let lo = Infinity;
  let hi = -Infinity;
  for (const v of values) {
    if (Number.isFinite(v)) { if (v < lo) lo = v; if (v > hi) hi = v; }
  }
  return lo <= hi ? [lo, hi] : null;
}

/**
 * The view of the reference path (GPS fixes, INS/GPS, truth) when the visible
 * lines reach more than three times as far; null when everything fits anyway.
 */
function referenceView(traces) {
  const isRef = (t) => t.legendgroup === "gps" || t.legendgroup === "truth" || t.legendgroup === "ins_gps";
  const box = (list) => {
    const xs = list.map((t) => extent(t.x)).filter(Boolean);
    const ys = list.map((t) => extent(t.y)).filter(Boolean);
    if (!xs.length || !ys.length) return null;
    return { x: [Math.min(0, ...xs.map((e) => e[0])), Math.max(0, ...xs.map((e) => e[1]))],
      y: [Math.min(0, ...ys.map((e) => e[0])), Math.max(0, ...ys.map((e) => e[1]))] };
  };
  const ref = box(traces.filter(isRef));
  const all = box(traces.filter((t) => t.visible !== "legendonly"));
  if (!ref || !all) return null;
  const span = (b) => Math.max(b.x[1] - b.x[0], b.y[1] - b.y[0], 1);
  if (span(all) <= 3 * span(ref)) return null;
  const pad = Math.max(0.12 * span(ref), 20);
  return { x: [ref.x[0] - pad, ref.x[1] + pad], y: [ref.y[0] - pad, ref.y[1] + pad] };
}

// ---- attitude -------------------------------------------------------------

const ATT = ["roll", "pitch", "yaw"];

/** Roll, pitch, yaw against time, one panel each, shared time axis. */
export function attitudeFigure(replay) {
  const variants = hasVariants(replay);
  const doms = stackDomains(3, 0.07);
  const traces = [];
  const layout = {
    height: 720,
    margin: { l: 72, r: 16, t: 40, b: 52 },
    hovermode: "x unified",
    legend: { orientation: "h", x: 0, xanchor: "left", y: 1.01, yanchor: "bottom", font: { size: 12 } },
    annotations: [],
  };
  const sets = [];
  if (replay.truth?.t?.length) sets.push({ key: "truth", label: TRUTH_STYLE.label, traj: replay.truth, truth: true });
  sets.push(...solutionsOf(replay));
  ATT.forEach((name, k) => {
    const sfx = k === 0 ? "" : String(k + 1);
    for (const s of sets) {
      const raw = col(s.traj.rph_deg, k);
      const y = k === 2 ? unwrapDeg(raw) : raw;
      traces.push({
        type: "scatter", mode: "lines", name: s.label, legendgroup: s.key, showlegend: k === 0, meta: s.key,
        visible: s.key === "ins" && variants ? "legendonly" : true,
        x: s.traj.t, y, xaxis: `x${sfx}`, yaxis: `y${sfx}`,
        line: s.truth ? { color: "rgba(27, 36, 48, 0.25)", width: 6 } : { color: s.color, width: Math.min(s.width, 2), dash: s.dash },
        hovertemplate: `${s.label}: %{y:.2f}\u00b0<extra></extra>`,
      });
    }
    layout[`xaxis${sfx}`] = {
      anchor: `y${sfx}`, matches: k ? "x" : undefined, showticklabels: k === 2,
      title: k === 2 ? { text: "time (s)" } : undefined, zeroline: false,
    };
    layout[`yaxis${sfx}`] = { anchor: `x${sfx}`, domain: doms[k], title: { text: `${name} (\u00b0)` }, zeroline: k < 2 };
    layout.annotations.push(subplotTitle(k === 2 ? "Yaw (heading), unwrapped" : name[0].toUpperCase() + name.slice(1), `y${sfx} domain`));
  });
  return { traces, layout };
}

// ---- errors against truth ---------------------------------------------------

/** Horizontal and heading error of every solution against the truth (simulated drives). */
export function errorFigure(replay) {
  const o = originOf(replay);
  const frame = localFrame(o.lat, o.lon, o.alt);
  const variants = hasVariants(replay);
  const doms = [[0.42, 0.95], [0, 0.3]];
  const traces = [];
  let lo = Infinity;
  let hi = 0;
  for (const s of solutionsOf(replay)) {
    const e = errorsAgainst(s.traj, replay.truth, frame);
    const visible = s.key === "ins" && variants ? "legendonly" : true;
    for (const v of e.horizontal) {
      if (Number.isFinite(v) && v > 0) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
    }
    traces.push({
      type: "scatter", mode: "lines", name: s.label, legendgroup: s.key, meta: s.key, visible,
      x: e.t, y: e.horizontal.map((v) => (v > 0 ? v : null)), xaxis: "x", yaxis: "y",
      line: { color: s.color, width: Math.min(s.width, 2.2), dash: s.dash },
      hovertemplate: `${s.label}: %{y:.2f} m<extra></extra>`,
    });
    traces.push({
      type: "scatter", mode: "lines", name: s.label, legendgroup: s.key, meta: s.key, showlegend: false, visible,
      x: e.t, y: e.heading, xaxis: "x2", yaxis: "y2",
      line: { color: s.color, width: Math.min(s.width, 2), dash: s.dash },
      hovertemplate: `${s.label}: %{y:.2f}\u00b0<extra></extra>`,
    });
  }
  // Log axis from a centimetre (or the smallest error) to above the largest.
  const top = Math.log10(Math.max(hi, 1) * 1.6);
  const bottom = Math.log10(Math.max(Math.min(lo, 0.1), 0.01));
  const layout = {
    height: 560,
    margin: { l: 72, r: 16, t: 40, b: 52 },
    hovermode: "x unified",
    legend: { orientation: "h", x: 0, xanchor: "left", y: 1.01, yanchor: "bottom", font: { size: 12 } },
    xaxis: { anchor: "y", showticklabels: false, zeroline: false },
    yaxis: { domain: doms[0], type: "log", range: [bottom, top], title: { text: "horizontal error (m)" }, dtick: 1 },
    xaxis2: { anchor: "y2", matches: "x", title: { text: "time (s)" }, zeroline: false },
    yaxis2: { domain: doms[1], title: { text: "heading error (\u00b0)" }, zeroline: true },
    annotations: [
      subplotTitle("Horizontal distance to the truth (log scale)", "y domain"),
      subplotTitle("Heading: solution \u2212 truth", "y2 domain"),
    ],
  };
  return { traces, layout };
}

// ---- filter uncertainty -----------------------------------------------------

/**
 * 1 sigma of the INS/GPS filter after each GPS update: horizontal and vertical
 * position, roll, pitch, heading; with truth also the filter's actual errors.
 */
export function uncertaintyFigure(replay) {
  const u = replay.uncertainty || {};
  const names = u.state_names || [];
  const idx = (n) => names.indexOf(n);
  const sd = u.sd || [];
  const t = u.t || [];
  const iN = idx("r_n");
  const iE = idx("r_e");
  const iD = idx("r_d");
  const horiz = sd.map((r) => Math.hypot(r[iN], r[iE]));
  const vert = sd.map((r) => r[iD]);
  const rph = u.rph_sd_deg || [];
  const doms = [[0.53, 0.95], [0, 0.42]];
  const traces = [
    {
      type: "scatter", mode: "lines", name: "horizontal 1\u03c3  \u221a(\u03c3N\u00b2+\u03c3E\u00b2)", x: t, y: horiz,
      line: { color: "#1f5f99", width: 2.2, shape: "hv" }, xaxis: "x", yaxis: "y", legendgroup: "h",
      hovertemplate: "horizontal 1\u03c3: %{y:.2f} m<extra></extra>",
    },
    {
      type: "scatter", mode: "lines", name: "vertical 1\u03c3", x: t, y: vert,
      line: { color: "#2f855a", width: 1.8, shape: "hv" }, xaxis: "x", yaxis: "y", legendgroup: "v",
      hovertemplate: "vertical 1\u03c3: %{y:.2f} m<extra></extra>",
    },
    {
      type: "scatter", mode: "lines", name: "roll 1\u03c3", x: t, y: col(rph, 0),
      line: { color: "#c2410c", width: 1.5, shape: "hv" }, xaxis: "x2", yaxis: "y2", legendgroup: "r",
      hovertemplate: "roll 1\u03c3: %{y:.3f}\u00b0<extra></extra>",
    },
    {
      type: "scatter", mode: "lines", name: "pitch 1\u03c3", x: t, y: col(rph, 1),
      line: { color: "#b7791f", width: 1.5, shape: "hv" }, xaxis: "x2", yaxis: "y2", legendgroup: "p",
      hovertemplate: "pitch 1\u03c3: %{y:.3f}\u00b0<extra></extra>",
    },
    {
      type: "scatter", mode: "lines", name: "heading 1\u03c3", x: t, y: col(rph, 2),
      line: { color: "#7c4dbe", width: 2.2, shape: "hv" }, xaxis: "x2", yaxis: "y2", legendgroup: "y",
      hovertemplate: "heading 1\u03c3: %{y:.3f}\u00b0<extra></extra>",
    },
  ];
  const sol = replay.solutions?.ins_gps;
  if (replay.truth?.t?.length && sol?.t?.length) {
    const o = originOf(replay);
    const e = errorsAgainst(sol, replay.truth, localFrame(o.lat, o.lon, o.alt));
    traces.push({
      type: "scatter", mode: "lines", name: "INS/GPS error vs truth (|horizontal|, |heading|)", x: e.t, y: e.horizontal,
      line: { color: "rgba(27, 36, 48, 0.45)", width: 1 }, xaxis: "x", yaxis: "y", legendgroup: "err",
      hovertemplate: "INS/GPS horizontal error: %{y:.2f} m<extra></extra>",
    });
    traces.push({
      type: "scatter", mode: "lines", name: "INS/GPS |heading error|", showlegend: false, x: e.t, y: e.heading.map(Math.abs),
      line: { color: "rgba(27, 36, 48, 0.45)", width: 1 }, xaxis: "x2", yaxis: "y2", legendgroup: "err",
      hovertemplate: "INS/GPS |heading error|: %{y:.3f}\u00b0<extra></extra>",
    });
  }
  const layout = {
    height: 520,
    margin: { l: 72, r: 16, t: 40, b: 52 },
    hovermode: "x unified",
    legend: { orientation: "h", x: 0, xanchor: "left", y: 1.01, yanchor: "bottom", font: { size: 12 } },
    xaxis: { anchor: "y", showticklabels: false, zeroline: false },
    yaxis: { domain: doms[0], title: { text: "position (m)" }, rangemode: "tozero" },
    xaxis2: { anchor: "y2", matches: "x", title: { text: "time (s)" }, zeroline: false },
    yaxis2: { domain: doms[1], title: { text: "attitude (\u00b0)" }, rangemode: "tozero" },
    annotations: [
      subplotTitle("Position 1\u03c3 after each GPS update", "y domain"),
      subplotTitle("Attitude 1\u03c3", "y2 domain"),
    ],
  };
  return { traces, layout, n: t.length, last: { horizontal: horiz[horiz.length - 1], heading: rph.length ? rph[rph.length - 1][2] : NaN } };
}

