// Building blocks shared by the calibration pages (views/calibration.js for the
// six-face accelerometer result, views/gyro.js for the rate-table gyroscope one):
// page head with the export control, matrices with 1-sigma, grouped checks,
// conditions, raw captures, and a figure box that draws through plots/plotly.js.

import { api, ApiError, saveBlob } from "../api.js";
import { h, replace, table, loading } from "../dom.js";
import { AXES, dateTime, humanize, num, qty, shortHash } from "../format.js";
import { href } from "../router.js";
import { plot, purge } from "../plots/plotly.js";
import { card, errorNotice, KIND_LABEL, pageHead, resultBadge, statusBadge } from "../ui.js";

/** rad/s -> deg/h. */
export const RAD_TO_DEG_H = (180 / Math.PI) * 3600;

/** a[i][j]... or undefined when any level is missing. */
export const at = (a, ...idx) => idx.reduce((v, i) => (v == null ? undefined : v[i]), a);

// ---- head -----------------------------------------------------------------

export function calibrationTitle(cal) {
  return `${KIND_LABEL[cal.kind] || cal.kind} calibration #${cal.id}`;
}

/** Title with status and result badges, who/when, and the export control. */
export function calibrationHead(cal, ctx) {
  return pageHead({
    title: calibrationTitle(cal),
    badges: [statusBadge(cal.status), resultBadge(cal.passed)],
    meta: ["Unit ", h("a", { href: href("/units", cal.unit), class: "mono" }, cal.unit),
      ` \u00b7 revision ${cal.revision} \u00b7 ${cal.method} \u00b7 by ${cal.created_by} \u00b7 `, dateTime(cal.created_at),
      cal.approved_by ? [` \u00b7 approved by ${cal.approved_by} `, dateTime(cal.approved_at)] : null],
    actions: exportControls(cal, ctx),
  });
}

/** One cell of the summary strip. */
export function summaryItem(label, value, testid, title) {
  return h("div", { class: "item", title }, h("span", { class: "label" }, label),
    h("span", { class: "value", "data-testid": testid }, value));
}

// ---- matrices ---------------------------------------------------------------

/**
 * A 3x3 table of value +- sigma. `factor`/`unit` scale the main figure (e.g. 1000
 * and "mrad"); `alt` adds a second, muted line in other units; `diagonalUnit`
 * shows the unit diagonal of a misalignment matrix as "1" (or `diagonalText`).
 */
export function matrixTable(values, sigmas, { testid, diagonalUnit = false, diagonalText = "1", alt, factor = 1, unit } = {}) {
  const head = [h("th", { scope: "col" }, h("span", { class: "sr-only" }, "sensor")),
    ...AXES.map((a) => h("th", { scope: "col", class: "num" }, a))];
  const rows = AXES.map((rowAxis, i) => h("tr", {},
    h("th", { scope: "row", class: "axis" }, rowAxis),
    AXES.map((_, j) => {
      const v = at(values, i, j);
      const s = at(sigmas, i, j);
      if (diagonalUnit && i === j) {
        return h("td", { class: "num diag", title: "1 by definition (unit diagonal)", "data-testid": `${testid}-${i}-${j}` }, diagonalText);
      }
      return h("td", { class: "num" },
        qty(v, s, { testid: `${testid}-${i}-${j}`, factor, unit }),
        alt ? qty(v, s, { factor: alt.factor, unit: alt.unit, className: "qty qty-alt" }) : null);
    })));
  return table({ head, rows, className: "matrix", testid });
}

// ---- checks ---------------------------------------------------------------

export function checkState(c) {
  if (c.passed) return "pass";
  return c.severity === "warning" ? "warn" : "fail";
}
const MARK = { pass: "\u2713", fail: "\u2717", warn: "!" };
const STATE_TEXT = { pass: "passed", fail: "failed", warn: "warning" };

function checkItem(c, subjectText) {
  const state = checkState(c);
  const figures = [c.value != null ? `value ${num(c.value, 4)}` : null, c.limit != null ? `limit ${num(c.limit, 4)}` : null]
    .filter(Boolean).join(", ");
  const subject = c.subject ? subjectText(c.subject) : null;
  return h("li", { class: `check ${state}`, "data-testid": "check", "data-name": c.name, "data-passed": String(!!c.passed), title: figures || undefined },
    h("span", { class: "mark", "aria-hidden": "true" }, MARK[state]),
    h("div", { class: "title" },
      h("span", { class: "sr-only" }, `${STATE_TEXT[state]}: `),
      subject ? h("span", { class: "subject" }, subject) : h("span", {}, "whole result"),
      c.severity === "warning" ? h("span", { class: "badge badge-neutral" }, "warning only") : null),
    h("div", { class: "detail" }, c.detail || ""));
}

/**
 * Checks grouped by name; a group opens by itself when anything in it did not pass.
 * `labels` names the groups (default: the humanized check name), `subject` turns a
 * check's subject ("cases[3]", "x") into text, `order` lists names to show first.
 */
export function checksCard(cal, { hint = "open a group for its checks", labels = {}, subject = (s) => s, order = [] } = {}) {
  const checks = cal.checks || [];
  const groups = new Map();
  for (const name of order) if (checks.some((c) => c.name === name)) groups.set(name, []);
  for (const c of checks) {
    if (!groups.has(c.name)) groups.set(c.name, []);
    groups.get(c.name).push(c);
  }
  const failed = checks.filter((c) => checkState(c) === "fail").length;
  const warned = checks.filter((c) => checkState(c) === "warn").length;
  const warnings = warned ? `, ${warned} warning${warned === 1 ? "" : "s"}` : "";
  const summary = failed
    ? h("p", { class: "checks-summary fail", "data-testid": "checks-summary" }, `\u2717 ${failed} of ${checks.length} checks failed${warnings}`)
    : h("p", { class: "checks-summary pass", "data-testid": "checks-summary" },
      `\u2713 ${checks.length - warned} of ${checks.length} checks passed${warnings}`);
  const items = [...groups].map(([name, list]) => {
    const states = list.map(checkState);
    const worst = states.includes("fail") ? "fail" : states.includes("warn") ? "warn" : "pass";
    const passedN = states.filter((s) => s === "pass").length;
    const subjects = list.length > 1 ? `${passedN}/${list.length}` : STATE_TEXT[worst];
    return h("details", { class: `check-group ${worst}`, open: worst !== "pass", "data-testid": "check-group", "data-name": name },
      h("summary", {},
        h("span", { class: "mark", "aria-hidden": "true" }, MARK[worst]),
        h("span", { class: "group-name" }, labels[name] || humanize(name)),
        h("span", { class: "group-count" }, subjects)),
      h("ul", { class: "checks" }, list.map((c) => checkItem(c, subject))));
  });
  return card("Checks", [summary, checks.length ? items : h("p", { class: "empty" }, "This result carries no checks.")],
    { hint, testid: "checks" });
}

// ---- conditions, captures -------------------------------------------------

/** A definition-list card: rows = [[label, value], ...] (null rows are skipped). */
export function propsCard(title, rows, { testid = "conditions", hint } = {}) {
  return card(title, h("dl", { class: "props", "data-testid": testid },
    rows.filter(Boolean).map(([label, value]) => [h("dt", {}, label), h("dd", {}, value)])), { hint });
}

/**
 * The raw captures stored with the result. With more than `collapseOver` of them
 * the table sits in a closed <details> under a one-line summary.
 */
export function capturesCard(cal, { collapseOver = Infinity } = {}) {
  const caps = cal.captures || [];
  if (!caps.length) {
    return card("Captures", h("p", { class: "empty" }, "No raw captures are stored with this result."), { hint: "raw data stored with the result" });
  }
  const tbl = table({
    testid: "captures-table",
    head: [h("th", { scope: "col" }, "Label"), h("th", { scope: "col", class: "num" }, "Samples"),
      h("th", { scope: "col", class: "num" }, "Duration (s)"), h("th", { scope: "col" }, "SHA-256"), h("th", { scope: "col" }, "Status")],
    rows: caps.map((c) => h("tr", {},
      h("th", { scope: "row", class: "axis" }, c.label),
      h("td", { class: "num" }, String(c.n_samples)),
      h("td", { class: "num" }, c.rate_hz ? num(c.n_samples / c.rate_hz, 2) : "\u2013"),
      h("td", {}, shortHash(c.sha256)),
      h("td", {}, c.status || ""))),
  });
  let body = tbl;
  if (caps.length > collapseOver) {
    const total = caps.reduce((n, c) => n + (c.n_samples || 0), 0);
    const states = [...new Set(caps.map((c) => c.status || "unknown"))];
    body = h("details", { class: "captures-more", "data-testid": "captures" },
      h("summary", {}, `${caps.length} captures, ${total.toLocaleString("en-US")} samples, `
        + (states.length === 1 ? `all ${states[0]}` : states.join(" / ")), h("span", { class: "muted" }, " \u00b7 show the list")),
      tbl);
  }
  return card("Captures", body, { hint: "raw data stored with the result" });
}

// ---- export --------------------------------------------------------------

export function exportControls(cal, ctx) {
  const select = h("select", { id: "export-format", "aria-label": "Export format" }, h("option", { value: "json" }, "json"));
  const button = h("button", { type: "button", class: "button button-primary", "data-testid": "export" }, "Export");
  const status = h("div", { class: "export-status small", "aria-live": "polite" });
  api.exportFormats({ signal: ctx.signal }).then((formats) => {
    if (!ctx.isCurrent() || !Array.isArray(formats) || !formats.length) return;
    replace(select, formats.map((f) => h("option", { value: f.format, title: f.description }, f.format)));
  }).catch(() => { /* keep json: it is always available */ });
  button.addEventListener("click", async () => {
    button.disabled = true;
    replace(status, "Preparing\u2026");
    try {
      const { blob, filename } = await api.exportCalibration(cal.id, select.value, { signal: ctx.signal });
      saveBlob(blob, filename);
      replace(status, `Saved ${filename}`);
    } catch (err) {
      if (err.name === "AbortError" || (err instanceof ApiError && err.status === 401)) return;
      replace(status, errorNotice(err, { context: "Export" }));
    } finally {
      button.disabled = false;
    }
  });
  return [h("div", { class: "inline-field" }, h("label", { for: "export-format" }, "Format"), select), button, status];
}

// ---- figures --------------------------------------------------------------

/**
 * A figure element drawn by Plotly once the bundle is loaded, with a "Drawing"
 * placeholder that turns into an error notice if it fails. Returns [status, el].
 * `build(el)` gives {traces, layout}; it runs once the element is in the page, so
 * it may read the element's width.
 */
export function figure(ctx, { id, testid, label, build, filename, className = "figure" }) {
  const el = h("div", { class: className, id, "data-testid": testid, role: "img", "aria-label": label });
  const status = h("div", {}, loading("Drawing the figure"));
  ctx.onCleanup(() => purge(el));
  // After the caller has put the element in the page (build may read its width).
  Promise.resolve().then(() => {
    if (!ctx.isCurrent()) return;
    let fig;
    try {
      fig = build(el);
    } catch (err) {
      console.error(err);
      replace(status, errorNotice(err, { context: "The figure" }));
      return;
    }
    plot(el, fig.traces, fig.layout, { toImageButtonOptions: { format: "png", scale: 2, filename } })
      .then(() => status.remove())
      .catch((err) => { if (ctx.isCurrent()) replace(status, errorNotice(err, { context: "The figure" })); });
  });
  return [status, el];
}
