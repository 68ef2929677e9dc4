// Reading a static record file in the browser (the noise and denoising pages): a
// CSV as `imulab capture` writes it (t,ax,ay,az,gx,gy,gz) or six columns ax..gz,
// its timing and rate, with messages that say what is wrong and where.

import { CHANNELS } from "./constants.js";

/** A file the page cannot read: the message says what is wrong and where. */
export class FileFormatError extends Error {
  constructor(message) { super(message); this.name = "FileFormatError"; }
}

const isNumberToken = (s) => s !== "" && Number.isFinite(Number(s));

/**
 * Parse delimited text (comma, semicolon, tab or spaces; "#" comment lines; an
 * optional header row) into columns of numbers.
 * @returns {{names: string[], columns: Float64Array[], n: number, hasHeader: boolean}}
 */
export function parseDelimited(text) {
  const lines = text.split(/\r\n|\n|\r/);
  let i = 0;
  const skip = (l) => l.trim() === "" || l.trimStart().startsWith("#");
  while (i < lines.length && skip(lines[i])) i++;
  if (i >= lines.length) throw new FileFormatError("the file holds no data rows");
  const first = lines[i];
  const delim = first.includes(",") ? "," : first.includes(";") ? ";" : first.includes("\t") ? "\t" : null;
  const split = delim ? (l) => l.split(delim).map((s) => s.trim()) : (l) => l.trim().split(/\s+/);
  const head = split(first);
  const hasHeader = !head.every(isNumberToken);
  const names = hasHeader ? head.map((s, k) => s.replace(/^"|"$/g, "") || `column ${k + 1}`) : head.map((_, k) => `column ${k + 1}`);
  const ncol = names.length;
  const cap = lines.length - i;
  const columns = names.map(() => new Float64Array(cap));
  let n = 0;
  for (let j = hasHeader ? i + 1 : i; j < lines.length; j++) {
    const line = lines[j];
    if (skip(line)) continue;
    const tok = split(line);
    if (tok.length !== ncol) {
      throw new FileFormatError(`line ${j + 1} has ${tok.length} values, the ${hasHeader ? "header" : "first row"} has ${ncol}; `
        + "every row needs the same columns");
    }
    for (let k = 0; k < ncol; k++) {
      const v = tok[k] === "" ? NaN : Number(tok[k]);
      if (!Number.isFinite(v)) {
        throw new FileFormatError(`line ${j + 1}, column ${names[k]}: \u201c${tok[k].slice(0, 20)}\u201d is not a finite number; `
          + "drop or interpolate such rows first");
      }
      columns[k][n] = v;
    }
    n++;
  }
  if (!n) throw new FileFormatError("the file has a header but no data rows");
  return { names, columns: columns.map((c) => c.subarray(0, n)), n, hasHeader };
}

/** Median of a sample of `a` (all of it up to 200 000 values). */
function median(a) {
  const step = Math.max(1, Math.floor(a.length / 200000));
  const s = [];
  for (let i = 0; i < a.length; i += step) s.push(a[i]);
  s.sort((x, y) => x - y);
  const m = s.length >> 1;
  return s.length % 2 ? s[m] : 0.5 * (s[m - 1] + s[m]);
}

/**
 * Timing of a time column: rate from the median step, gaps (a step over 1.5
 * times the median) and steps that go backwards (a timer restart).
 */
export function timing(t) {
  if (!t || t.length < 3) return null;
  const dt = new Float64Array(t.length - 1);
  for (let i = 1; i < t.length; i++) dt[i - 1] = t[i] - t[i - 1];
  const step = median(dt);
  if (!(step > 0)) return { rateHz: NaN, gaps: 0, backwards: 0, largestGapS: 0, step };
  let gaps = 0;
  let backwards = 0;
  let largest = 0;
  for (const d of dt) {
    if (d <= 0) backwards++;
    else if (d > 1.5 * step) { gaps++; largest = Math.max(largest, d); }
  }
  return { rateHz: 1 / step, gaps, backwards, largestGapS: largest, step };
}

/** A sample rate for an input field: 1 / median step, rounded to 6 significant digits. */
export function roundedRate(rateHz) {
  return Number.isFinite(rateHz) ? Number(rateHz.toPrecision(6)) : "";
}

/** The six channels (and t) of a static record table. */
export function imuRecord(tbl) {
  const lower = tbl.names.map((s) => s.trim().toLowerCase());
  let idx;
  let tIdx = -1;
  if (tbl.hasHeader && CHANNELS.every((c) => lower.includes(c))) {
    idx = CHANNELS.map((c) => lower.indexOf(c));
    tIdx = ["t", "time", "t_s", "time_s"].map((c) => lower.indexOf(c)).find((k) => k >= 0) ?? -1;
  } else if (tbl.names.length === 6) {
    idx = [0, 1, 2, 3, 4, 5];
  } else if (tbl.names.length === 7) {
    tIdx = 0;
    idx = [1, 2, 3, 4, 5, 6];
  } else {
    throw new FileFormatError(`found ${tbl.names.length} columns (${tbl.names.slice(0, 8).join(", ")}); a static record needs `
      + "ax,ay,az,gx,gy,gz, or t,ax,ay,az,gx,gy,gz as imulab capture writes it (a header row names them)");
  }
  return { t: tIdx >= 0 ? tbl.columns[tIdx] : null, channels: idx.map((k) => tbl.columns[k]), n: tbl.n,
    names: idx.map((k) => tbl.names[k]), tName: tIdx >= 0 ? tbl.names[tIdx] : null };
}

/** Mean |a| over the first 20 000 samples (guesses m/s^2 or g). */
export function meanAccelNorm(rec) {
  const m = Math.min(rec.n, 20000);
  let s = 0;
  for (let i = 0; i < m; i++) s += Math.hypot(rec.channels[0][i], rec.channels[1][i], rec.channels[2][i]);
  return s / m;
}

/** Read a File as text (a rejected promise says why). */
export function readText(file) {
  return new Promise((resolve, reject) => {
    const r = new FileReader();
    r.onload = () => resolve(String(r.result));
    r.onerror = () => reject(new FileFormatError(`the browser could not read ${file.name}`));
    r.readAsText(file);
  });
}
