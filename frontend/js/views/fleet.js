// #/fleet and #/fleet/<model>: a unit model across its units. The spread of each
// parameter over the fleet (latest approved calibration per unit, or the latest of
// any status), a table of the same numbers, and one unit's drift across its
// recalibrations as an individuals control chart (plots/fleet.js).

import { api, ApiError } from "../api.js";
import { h, replace, table, loading } from "../dom.js";
import { num } from "../format.js";
import { href } from "../router.js";
import { conversion, controlFigure, spreadFigure } from "../plots/fleet.js";
import { KIND_LABEL } from "../widgets/badges.js";
import { figure } from "../widgets/figure.js";
import { errorNotice } from "../widgets/notice.js";
import { breadcrumbs, card, pageHead } from "../widgets/page.js";

/** A two- or three-way switch (radio semantics) that calls onPick(value). */
function segmented(label, options, value, onPick, testid) {
  return h("div", { class: "segmented", role: "radiogroup", "aria-label": label, "data-testid": testid },
    options.map(([v, text]) => h("button", {
      type: "button", class: "seg", role: "radio", "aria-checked": String(v === value), "data-value": v,
      onClick: () => { if (v !== value) onPick(v); },
    }, text)));
}

function spreadTable(stats) {
  return table({
    testid: "fleet-table",
    caption: "Per parameter over the units shown: mean, standard deviation, range.",
    head: ["Parameter", "Units", "Mean", "Std", "Min", "Max"].map((t, i) => h("th", { scope: "col", class: i ? "num" : undefined }, t)),
    rows: stats.spread.map((s) => {
      const c = conversion(s.name, stats.kind);
      const v = (x) => (x == null ? "\u2013" : num(c.value(x), 4));
      return h("tr", { "data-parameter": s.name },
        h("th", { scope: "row" }, `${c.label} (${c.unit})`),
        h("td", { class: "num" }, String(s.n)),
        h("td", { class: "num mono" }, v(s.mean)),
        h("td", { class: "num mono" }, s.std == null ? "\u2013" : num(c.spread(s.std), 4)),
        h("td", { class: "num mono" }, v(s.min)),
        h("td", { class: "num mono" }, v(s.max)));
    }),
  });
}

function controlCard(stats, ctx) {
  const trends = stats.trends.filter((t) => t.points.length);
  if (!trends.length) return card("Drift across recalibrations", h("p", { class: "empty" }, "No unit has a calibration on this basis yet."));
  // Start on the unit with the most recalibrations.
  let unit = trends.reduce((a, b) => (b.points.length > a.points.length ? b : a)).serial;
  let param = stats.parameters[0];
  const unitSelect = h("select", { id: "control-unit" }, trends.map((t) =>
    h("option", { value: t.serial, selected: t.serial === unit }, `${t.serial} (${t.points.length} calibration${t.points.length === 1 ? "" : "s"})`)));
  const paramSelect = h("select", { id: "control-param" }, stats.parameters.map((p) => {
    const c = conversion(p, stats.kind);
    return h("option", { value: p }, `${c.label} (${c.unit})`);
  }));
  const holder = h("div", {});
  const note = h("p", { class: "figure-note", "data-testid": "control-note" });
  function draw() {
    const trend = trends.find((t) => t.serial === unit);
    const chart = trend.control && trend.control[param];
    replace(holder, figure(ctx, {
      id: "control-figure", testid: "control-chart",
      label: `Individuals control chart of ${param} for unit ${unit}`,
      filename: `${stats.model}-${unit}-${param}-control`,
      build: () => controlFigure(trend, param, stats.kind),
    }));
    const c = conversion(param, stats.kind);
    replace(note, chart
      ? [`Centre ${num(c.value(chart.center), 4)} ${c.unit}, limits ${num(c.value(chart.lcl), 4)} \u2026 ${num(c.value(chart.ucl), 4)} ${c.unit} `
        + `(\u00b13\u03c3, \u03c3 = mean moving range / 1.128 = ${num(c.spread(chart.sigma), 3)} ${c.unit}). `,
      chart.out_of_control.length ? h("strong", { class: "fail-text" }, `Out of control: ${chart.out_of_control.map((i) => `#${i}`).join(", ")}.`)
        : "Every point is inside the limits.", " Open circles are drafts."]
      : `Limits need at least 3 calibrations of the unit on this basis (it has ${trend.points.length}); the points are shown alone.`);
  }
  unitSelect.addEventListener("change", () => { unit = unitSelect.value; draw(); });
  paramSelect.addEventListener("change", () => { param = paramSelect.value; draw(); });
  draw();
  return card("Drift across recalibrations", [
    h("div", { class: "toolbar" },
      h("div", { class: "inline-field" }, h("label", { for: "control-unit" }, "Unit"), unitSelect),
      h("div", { class: "inline-field" }, h("label", { for: "control-param" }, "Parameter"), paramSelect)),
    holder, note], { hint: "individuals chart", testid: "control" });
}

async function renderModel(outlet, model, ctx, state) {
  const body = h("div", {}, loading(`Loading the fleet of ${model}`));
  let models = [];
  replace(outlet, breadcrumbs([["Fleet", "#/fleet"], [model]]), body);
  let stats;
  try {
    [models, stats] = await Promise.all([
      api.models({ signal: ctx.signal }),
      api.fleet(model, state.kind, state.basis, { signal: ctx.signal }),
    ]);
  } catch (err) {
    if (err.name === "AbortError" || !ctx.isCurrent() || (err instanceof ApiError && err.status === 401)) return;
    replace(body, pageHead({ title: `Fleet: ${model}` }), errorNotice(err, { retry: ctx.rerender, context: `Loading ${model}` }));
    return;
  }
  if (!ctx.isCurrent()) return;
  const modelSelect = h("select", { id: "fleet-model", "aria-label": "Model" },
    models.map((m) => h("option", { value: m.model, selected: m.model === model }, `${m.model} (${m.units} unit${m.units === 1 ? "" : "s"})`)));
  modelSelect.addEventListener("change", () => { location.hash = href("/fleet", modelSelect.value); });
  const redraw = (patch) => { Object.assign(state, patch); renderModel(outlet, model, ctx, state); };
  const controls = h("div", { class: "toolbar" },
    h("div", { class: "inline-field" }, h("label", { for: "fleet-model" }, "Model"), modelSelect),
    segmented("Sensor", [["accel", KIND_LABEL.accel], ["gyro", KIND_LABEL.gyro]], state.kind, (kind) => redraw({ kind }), "fleet-kind"),
    segmented("Basis", [["approved", "Approved"], ["latest", "Latest of any status"]], state.basis, (basis) => redraw({ basis }), "fleet-basis"));
  const n = stats.latest.length;
  const empty = !n;
  replace(body,
    pageHead({
      title: `Fleet: ${model}`,
      meta: `${KIND_LABEL[stats.kind]} \u00b7 ${n} unit${n === 1 ? "" : "s"} shown \u00b7 basis: ${stats.basis === "approved" ? "latest approved calibration" : "latest calibration of any status"}`,
    }),
    controls,
    empty
      ? h("p", { class: "notice notice-info", "data-testid": "fleet-empty" }, stats.basis === "approved"
        ? "No unit of this model has an approved calibration of this kind yet. Switch the basis to \u201cLatest of any status\u201d to see drafts."
        : "No unit of this model has a calibration of this kind yet.")
      : card("Spread across the fleet", [
        figure(ctx, {
          id: "spread-figure", testid: "spread-figure", label: `Spread of the ${stats.kind} parameters across ${n} units of ${model}`,
          filename: `${model}-${stats.kind}-spread`, build: () => spreadFigure(stats),
        }),
        h("p", { class: "figure-note" }, "One dot per unit (its latest calibration on this basis); black bar and whiskers: fleet mean \u00b1 3 std; "
          + "red dashes: the model's limits. Scale is shown as its error in ppm, misalignment in mrad."),
        spreadTable(stats)], { testid: "spread", hint: stats.basis }),
    empty ? null : h("div", { class: "section" }, controlCard(stats, ctx)));
}

export const fleetModel = {
  path: "/fleet/:model",
  section: "fleet",
  title: (p) => `Fleet ${p.model}`,
  render(outlet, { model }, ctx) {
    return renderModel(outlet, model, ctx, { kind: "accel", basis: "approved" });
  },
};

export default {
  path: "/fleet",
  section: "fleet",
  nav: { label: "Fleet", href: "#/fleet", order: 60 },
  title: "Fleet",
  async render(outlet, _params, ctx) {
    const body = h("div", {}, loading("Loading the models"));
    replace(outlet, pageHead({ title: "Fleet", meta: "Parameters of every unit of a model, and their drift" }), body);
    let models;
    try {
      models = await api.models({ signal: ctx.signal });
    } catch (err) {
      if (err.name === "AbortError" || !ctx.isCurrent() || (err instanceof ApiError && err.status === 401)) return;
      replace(body, errorNotice(err, { retry: ctx.rerender, context: "Loading the models" }));
      return;
    }
    if (!ctx.isCurrent()) return;
    replace(body, models.length
      ? card("Models", table({
        testid: "models-table",
        head: ["Model", "Units", "Calibrations", "Limits"].map((t, i) => h("th", { scope: "col", class: i === 1 || i === 2 ? "num" : undefined }, t)),
        rows: models.map((m) => h("tr", {},
          h("th", { scope: "row" }, h("a", { href: href("/fleet", m.model) }, m.model)),
          h("td", { class: "num" }, String(m.units)),
          h("td", { class: "num" }, String(m.calibrations)),
          h("td", {}, m.limits && (m.limits.accel || m.limits.gyro) ? "set" : h("span", { class: "muted" }, "none")))),
      }))
      : h("p", { class: "empty" }, "No units are registered yet."));
  },
};
