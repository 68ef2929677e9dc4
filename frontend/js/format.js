// Number and date formatting shared by the views.
// A value shown with its 1-sigma uncertainty is rounded where the uncertainty's
// second significant digit falls (the usual metrology convention, GUM 7.2.6), so
// the displayed digits are exactly the ones the measurement supports.

import { h } from "./dom.js";

// Standard gravity and the axis names are defined in constants.js (re-exported here for the pages).
export { AXES, G0 } from "./constants.js";

const MAX_DECIMALS = 12;

/** Decimals that show `sigma` to two significant digits (null when sigma is unusable). */
export function decimalsFor(sigma) {
  if (!Number.isFinite(sigma) || sigma <= 0) return null;
  const e = Math.floor(Math.log10(sigma));
  return Math.min(MAX_DECIMALS, Math.max(0, 1 - e));
}

/** Decimals for `significant` significant digits of a value with no uncertainty. */
export function decimalsForValue(value, significant = 6) {
  if (!Number.isFinite(value) || value === 0) return 0;
  const e = Math.floor(Math.log10(Math.abs(value)));
  return Math.min(MAX_DECIMALS, Math.max(0, significant - 1 - e));
}

/** Fixed-point text without "-0". */
export function fixed(value, decimals) {
  if (!Number.isFinite(value)) return value === null || value === undefined ? "\u2013" : String(value);
  const s = value.toFixed(decimals);
  return /^-0(\.0*)?$/.test(s) ? s.slice(1) : s;
}

/**
 * `{value, sigma, decimals}` texts of (x - offset) * factor and |factor| * sigma.
 * Without a usable sigma the value gets `significant` significant digits.
 */
export function measurement(x, sigma, { factor = 1, offset = 0, significant = 6 } = {}) {
  const v = (x - offset) * factor;
  const s = Number.isFinite(sigma) ? Math.abs(sigma * factor) : NaN;
  let decimals = decimalsFor(s);
  if (decimals === null) {
    return { value: fixed(v, decimalsForValue(v, significant)), sigma: null, decimals: decimalsForValue(v, significant) };
  }
  return { value: fixed(v, decimals), sigma: fixed(s, decimals), decimals };
}

/**
 * A quantity element: "1.001234 ± 0.000021 unit". The full-precision numbers are
 * in the tooltip (title) for copying to a report.
 */
export function qty(x, sigma, { unit = "", factor = 1, offset = 0, className = "qty", testid, significant } = {}) {
  if (!Number.isFinite(x)) return h("span", { class: className, "data-testid": testid }, "\u2013");
  const m = measurement(x, sigma, { factor, offset, significant });
  const exact = (x - offset) * factor;
  const title = `${exact}${Number.isFinite(sigma) ? ` \u00b1 ${Math.abs(sigma * factor)}` : ""}${unit ? ` ${unit}` : ""} (1 sigma)`;
  return h("span", { class: className, "data-testid": testid, title },
    h("span", { class: "val" }, m.value),
    m.sigma !== null ? h("span", { class: "pm" }, ` \u00b1 ${m.sigma}`) : null,
    unit ? h("span", { class: "unit" }, unit) : null);
}

/** A plain number with `decimals` decimals, or up to 6 significant digits without trailing zeros. */
export function num(x, decimals) {
  if (!Number.isFinite(x)) return "\u2013";
  if (decimals !== undefined) return fixed(x, decimals);
  const s = fixed(x, decimalsForValue(x, 6));
  return s.includes(".") ? s.replace(/\.?0+$/, "") : s;
}

function pad(n) { return String(n).padStart(2, "0"); }

/** "2025-03-14 09:26" in local time, in a <time> with the ISO instant as tooltip. */
export function dateTime(iso) {
  if (!iso) return h("span", {}, "\u2013");
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return h("span", {}, String(iso));
  const text = `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())} ${pad(d.getHours())}:${pad(d.getMinutes())}`;
  return h("time", { datetime: d.toISOString(), title: `${d.toISOString()} (UTC)` }, text);
}

/** "stillness_drift" -> "Stillness drift". */
export function humanize(name) {
  const s = String(name || "").replace(/[_-]+/g, " ").trim();
  return s ? s[0].toUpperCase() + s.slice(1) : "";
}

/** First 12 hex digits of a SHA-256, full value as tooltip. */
export function shortHash(hex) {
  if (!hex) return h("span", {}, "\u2013");
  return h("code", { title: hex, class: "mono" }, String(hex).slice(0, 12));
}

/** "45 s", "6.1 min", "2.5 h". */
export function durationText(s) {
  if (!Number.isFinite(s)) return "\u2013";
  if (s < 120) return `${num(Number(s.toPrecision(3)))} s`;
  if (s < 7200) return `${num(Number((s / 60).toPrecision(3)))} min`;
  return `${num(Number((s / 3600).toPrecision(3)))} h`;
}
