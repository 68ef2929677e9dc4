// Figures of the denoising page (POST /api/denoise, /api/denoise/compare-wavelets).
//
// * Raw against filtered over time. Long signals are drawn through a min/max
//   envelope of about 2 x MAX_BUCKETS points per trace for the visible window,
//   recomputed when the user zooms (attachEnvelope), so a zoomed-in view shows
//   every sample and the whole record never loses a spike.
// * Power spectral density before and after (Welch, from the response's
//   noise_reduction), log-log, with the filter's cut-off and the motion
//   bandwidth the noise figures use.
// * Wavelet comparison: output SNR (with a clean reference) or the measured
//   noise reduction (without) per family, beside the study's published output
//   SNR at its 3.05 dB input (docs/method.md §1).

import { INK, MUTED } from "../constants.js";
const RAW = "#9aa4af";
const FILTERED = "#1f5f99";
const CLEAN = "#2f855a";
const STUDY = "#b9c1cb";
/** Buckets of the min/max envelope: 2 points each. */
export const MAX_BUCKETS = 2000;

/** Index of the first t[i] >= x (t ascending). */
function lowerBound(t, x) {
  let lo = 0;
  let hi = t.length;
  while (lo < hi) {
    const mid = (lo + hi) >> 1;
    if (t[mid] < x) lo = mid + 1; else hi = mid;
  }
  return lo;
}

/**
 * The points of (t, y) to draw for the window [x0, x1] (whole record when
 * omitted): every sample when there are few, else per bucket its min and max
 * in time order (an envelope that keeps every extreme).
 */
export function envelope(t, y, x0, x1, buckets = MAX_BUCKETS) {
  const n = t.length;
  let i0 = x0 === undefined ? 0 : Math.max(0, lowerBound(t, x0) - 1);
  let i1 = x1 === undefined ? n : Math.min(n, lowerBound(t, x1) + 1);
  if (i1 <= i0) { i0 = 0; i1 = n; }
  const count = i1 - i0;
  if (count <= 2 * buckets) {
    return { x: Array.from(t.subarray ? t.subarray(i0, i1) : t.slice(i0, i1)), y: Array.from(y.subarray ? y.subarray(i0, i1) : y.slice(i0, i1)), full: true };
  }
  const xs = [];
  const ys = [];
  const size = count / buckets;
  for (let b = 0; b < buckets; b++) {
    const s = i0 + Math.floor(b * size);
    const e = Math.min(i1, i0 + Math.floor((b + 1) * size));
    if (e <= s) continue;
    let imin = s;
    let imax = s;
    for (let i = s + 1; i < e; i++) {
      if (y[i] < y[imin]) imin = i;
      if (y[i] > y[imax]) imax = i;
    }
    const [a, c] = imin <= imax ? [imin, imax] : [imax, imin];
    xs.push(t[a]); ys.push(y[a]);
    if (c !== a) { xs.push(t[c]); ys.push(y[c]); }
  }
  return { x: xs, y: ys, full: false };
}

/**
 * Raw and filtered (and the clean reference, when given) against time.
 * @param {{t: Float64Array, raw: Float64Array, filtered: Float64Array, clean?: Float64Array, name: string, delayS: number}} s
 */
export function overlayFigure({ t, raw, filtered, clean, name, delayS }) {
  const series = [
    { y: raw, name: `raw ${name}`, line: { color: RAW, width: 1 } },
    { y: filtered, name: "filtered", line: { color: FILTERED, width: 1.6 } },
  ];
  if (clean) series.push({ y: clean, name: "clean reference", line: { color: CLEAN, width: 1.2, dash: "dot" } });
  const traces = series.map((s) => {
    const e = envelope(t, s.y);
    return {
      type: "scatter", mode: "lines", name: s.name, x: e.x, y: e.y, line: s.line,
      hovertemplate: `${s.name}<br>t = %{x:.4f} s<br>%{y:.6g}<extra></extra>`,
    };
  });
  const layout = {
    height: 380,
    margin: { l: 70, r: 16, t: 40, b: 48 },
    hovermode: "x",
    xaxis: { title: { text: "time (s)", standoff: 6 }, zeroline: false, showspikes: true, spikemode: "across", spikethickness: 1, spikecolor: "#b9c1cb" },
    yaxis: { title: { text: name, standoff: 4 }, zeroline: false },
    legend: { orientation: "h", x: 0, xanchor: "left", y: 1.02, yanchor: "bottom", font: { size: 12 } },
    annotations: Number.isFinite(delayS) && delayS > 0 ? [{
      text: `filtered output lags by ${(delayS * 1e3).toPrecision(3)} ms`, xref: "paper", yref: "paper", x: 1, y: 1.02,
      xanchor: "right", yanchor: "bottom", showarrow: false, font: { size: 12, color: MUTED },
    }] : [],
  };
  return { traces, layout, series };
}

/**
 * Redraw the envelope of each series for the window the user zooms to. Call
 * once the figure is drawn; returns a function that detaches the listener.
 */
export function attachEnvelope(Plotly, el, t, seriesY) {
  if (t.length <= 2 * MAX_BUCKETS) return () => {};
  const handler = (ev) => {
    if (!ev) return;
    let x0;
    let x1;
    if (ev["xaxis.range[0]"] !== undefined) { x0 = +ev["xaxis.range[0]"]; x1 = +ev["xaxis.range[1]"]; }
    else if (Array.isArray(ev["xaxis.range"])) { [x0, x1] = ev["xaxis.range"].map(Number); }
    else if (!ev["xaxis.autorange"]) return;
    const pts = seriesY.map((y) => envelope(t, y, x0, x1));
    Plotly.restyle(el, { x: pts.map((p) => p.x), y: pts.map((p) => p.y) }, seriesY.map((_, i) => i));
  };
  el.on("plotly_relayout", handler);
  return () => { if (el.removeListener) el.removeListener("plotly_relayout", handler); };
}

/**
 * Welch power spectra before and after, log-log (the 0 Hz bin left out).
 * @param {object} nr  noise_reduction of the response
 * @param {{cutoffHz?: number, name?: string, rateHz: number}} opts
 */
export function spectraFigure(nr, { cutoffHz, name = "signal", rateHz } = {}) {
  const f = nr.freq_hz || [];
  const keep = f.map((v, i) => i).filter((i) => f[i] > 0);
  const pick = (a) => keep.map((i) => a[i]);
  const traces = [
    { type: "scatter", mode: "lines", name: "before (raw)", x: pick(f), y: pick(nr.psd_raw), line: { color: RAW, width: 1.3 },
      hovertemplate: "raw \u00b7 %{x:.3g} Hz<br>%{y:.3g} per Hz<extra></extra>" },
    { type: "scatter", mode: "lines", name: "after (filtered)", x: pick(f), y: pick(nr.psd_filtered), line: { color: FILTERED, width: 1.6 },
      hovertemplate: "filtered \u00b7 %{x:.3g} Hz<br>%{y:.3g} per Hz<extra></extra>" },
  ];
  const shapes = [];
  const annotations = [];
  const vline = (x, text, dash, color) => {
    if (!(Number.isFinite(x) && x > 0)) return;
    shapes.push({ type: "line", xref: "x", yref: "paper", x0: x, x1: x, y0: 0, y1: 1, line: { color, width: 1.2, dash } });
    annotations.push({ text, xref: "x", yref: "paper", x: Math.log10(x), y: 1, xanchor: "left", yanchor: "top", xshift: 3,
      showarrow: false, font: { size: 11, color }, bgcolor: "rgba(255,255,255,0.8)" });
  };
  if (Number.isFinite(cutoffHz)) vline(cutoffHz, `cut-off ${Number(cutoffHz.toPrecision(4))} Hz`, "dash", INK);
  if (nr.band_hz && Math.abs(nr.band_hz - (cutoffHz ?? -1)) > 1e-9 && (!rateHz || nr.band_hz < rateHz / 2)) {
    vline(nr.band_hz, `motion band ${Number(nr.band_hz.toPrecision(3))} Hz`, "dot", MUTED);
  }
  // y range: the raw spectrum and what the filter leaves down to 60 dB under the raw floor (a
  // Butterworth's zero at Nyquist would otherwise stretch the axis over twenty decades).
  const pos = (a) => a.filter((v) => Number.isFinite(v) && v > 0);
  const raw = pos(traces[0].y);
  const all = pos([...traces[0].y, ...traces[1].y]);
  let yrange;
  if (raw.length && all.length) {
    const floor = Math.min(...raw) * 1e-6;
    const lo = Math.max(Math.min(...all), floor);
    const hi = Math.max(...all);
    yrange = [Math.log10(lo) - 0.2, Math.log10(hi) + 0.3];
  }
  const decades = yrange ? yrange[1] - yrange[0] : 0;
  const layout = {
    height: 360,
    margin: { l: 70, r: 16, t: 40, b: 48 },
    hovermode: "x",
    xaxis: { type: "log", title: { text: "frequency (Hz)", standoff: 6 }, exponentformat: "power", dtick: 1,
      minor: { ticks: "outside", ticklen: 3, showgrid: true, gridcolor: "#f1f3f6" } },
    yaxis: { type: "log", title: { text: `PSD (${name} units\u00b2/Hz)`, standoff: 4 }, exponentformat: "power", range: yrange,
      dtick: decades > 8 ? 2 : 1, minor: { ticks: "outside", ticklen: 3, showgrid: decades <= 8, gridcolor: "#f1f3f6" } },
    legend: { orientation: "h", x: 0, xanchor: "left", y: 1.02, yanchor: "bottom", font: { size: 12 } },
    shapes,
    annotations,
  };
  return { traces, layout };
}

/**
 * Bars per wavelet: this signal's figure (output SNR with a clean reference,
 * measured noise reduction without) and the study's published output SNR.
 */
export function waveletBars(cmp) {
  const rows = cmp.rows || [];
  const names = rows.map((r) => r.wavelet);
  const clean = cmp.reference === "clean";
  const ours = rows.map((r) => (clean ? r.snr_db : r.noise_reduction_db));
  const best = cmp.best;
  const traces = [{
    type: "bar", name: clean ? "this signal: output SNR" : "this signal: noise reduction", x: names, y: ours, offsetgroup: "ours",
    marker: { color: names.map((w) => (w === best ? "#164a78" : FILTERED)) },
    text: ours.map((v) => (Number.isFinite(v) ? v.toFixed(1) : "")), textposition: "outside", cliponaxis: false,
    textfont: { size: 11, color: INK },
    hovertemplate: `%{x}<br>${clean ? "output SNR" : "noise reduction"} %{y:.2f} dB<extra></extra>`,
  }];
  const study = rows.map((r) => (r.study_snr_db ?? null));
  if (study.some((v) => v !== null)) {
    traces.push({
      type: "bar", name: "study: output SNR (input 3.05 dB)", x: names, y: study, offsetgroup: "study",
      yaxis: clean ? "y" : "y2",
      marker: { color: STUDY, line: { color: "#8a96a3", width: 1 } },
      hovertemplate: "%{x}<br>study's output SNR %{y:.2f} dB (input 3.05 dB)<extra></extra>",
    });
  }
  const layout = {
    barmode: "group",
    bargap: 0.3,
    bargroupgap: 0.06,
    height: 340,
    margin: { l: 70, r: clean ? 16 : 70, t: 40, b: 48 },
    xaxis: { type: "category", title: { text: "wavelet", standoff: 6 } },
    yaxis: { title: { text: clean ? "output SNR (dB)" : "noise reduction (dB)", standoff: 4 }, rangemode: "tozero", zeroline: true },
    legend: { orientation: "h", x: 0, xanchor: "left", y: 1.02, yanchor: "bottom", font: { size: 12 } },
  };
  if (!clean && traces.length > 1) {
    layout.yaxis2 = { overlaying: "y", side: "right", rangemode: "tozero", showgrid: false,
      title: { text: "study output SNR (dB)", standoff: 4 } };
  }
  return { traces, layout };
}
