// Decimation that keeps the extremes, for every figure (plots/plotly.js applies it).
//
// An hour at 200 Hz is 720,000 samples per line; Plotly's SVG lines stay
// interactive to a few thousand points. Every k-th sample would keep the shape
// of a smooth line but drop its spikes (a bump, a gap, a saturation), exactly
// what a technician looks for. So the samples are split into buckets of equal
// count and each bucket keeps its first sample and the samples holding the
// minimum and the maximum of y, and of x where x is not sorted (a north-east
// track), in their original order (the M4 / min-max scheme of Jugel et al.,
// "M4: a visualization-oriented time series data aggregation", VLDB 2014): the
// drawn line touches every extreme the full line touches, at its true x. The
// last sample is always kept. Non-finite values (gaps) are kept where they are
// the bucket's first sample, so a gap drawn as a break stays a break.

/** Points above which a line is decimated (per trace). */
export const MAX_LINE_POINTS = 4000;

function sorted(x) {
  for (let i = 1; i < x.length; i += 1) if (!(x[i] >= x[i - 1])) return false;
  return true;
}

/**
 * Indices of the samples to draw so that at most about `maxPoints` remain:
 * per bucket its first sample and the argmin / argmax of `y` (and of `x` when x
 * is given and not sorted), in increasing order, the last sample included.
 * All indices when the line is short enough.
 */
export function extremaIndices(y, maxPoints = MAX_LINE_POINTS, x = null) {
  const n = y.length;
  if (n <= maxPoints) return Array.from({ length: n }, (_, i) => i);
  const withX = !!x && x.length === n && !sorted(x);
  const perBucket = withX ? 5 : 3;
  const buckets = Math.max(1, Math.floor(maxPoints / perBucket));
  const size = n / buckets;
  const out = [];
  for (let b = 0; b < buckets; b += 1) {
    const lo = Math.floor(b * size);
    const hi = Math.min(n, Math.floor((b + 1) * size));
    if (hi <= lo) continue;
    const picks = [lo];
    const extremes = (v) => {
      let iMin = -1;
      let iMax = -1;
      for (let i = lo; i < hi; i += 1) {
        const s = v[i];
        if (!Number.isFinite(s)) continue;
        if (iMin < 0 || s < v[iMin]) iMin = i;
        if (iMax < 0 || s > v[iMax]) iMax = i;
      }
      if (iMin >= 0) picks.push(iMin, iMax);
    };
    extremes(y);
    if (withX) extremes(x);
    picks.sort((a, c) => a - c);
    for (const i of picks) if (out[out.length - 1] !== i) out.push(i);
  }
  if (out[out.length - 1] !== n - 1) out.push(n - 1);
  return out;
}

const PER_POINT = ["x", "y", "customdata", "text", "hovertext"];

/**
 * A scatter trace with its per-point arrays (x, y, customdata, text, hovertext)
 * cut to the samples of {@link extremaIndices}; other traces as they are.
 * Returns the trace itself when nothing was cut.
 */
export function decimateTrace(trace, maxPoints = MAX_LINE_POINTS) {
  const y = trace?.y;
  const lines = !trace?.mode || String(trace.mode).includes("lines");
  if (!Array.isArray(y) && !ArrayBuffer.isView(y)) return trace;
  if (!lines || y.length <= maxPoints || (trace.type && !String(trace.type).startsWith("scatter"))) return trace;
  const idx = extremaIndices(y, maxPoints, trace.x);
  const out = { ...trace };
  for (const key of PER_POINT) {
    const v = trace[key];
    if ((Array.isArray(v) || ArrayBuffer.isView(v)) && v.length === y.length) out[key] = idx.map((i) => v[i]);
  }
  return out;
}
