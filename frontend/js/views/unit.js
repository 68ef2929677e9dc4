// #/units/<serial>: the unit and its calibrations, newest first.

import { api } from "../api.js";
import { h, replace, table, loading } from "../dom.js";
import { dateTime } from "../format.js";
import { href } from "../router.js";
import { breadcrumbs, card, errorNotice, KIND_LABEL, pageHead, resultBadge, statusBadge } from "../ui.js";

function calibrationRows(cals) {
  return cals.map((c) => {
    const failed = (c.checks || []).filter((k) => !k.passed).length;
    return h("tr", { "data-calibration": c.id },
      h("th", { scope: "row" }, h("a", { href: href("/calibrations", String(c.id)) },
        `${KIND_LABEL[c.kind] || c.kind} calibration #${c.id}`)),
      h("td", { class: "num" }, `r${c.revision}`),
      h("td", {}, statusBadge(c.status)),
      h("td", {}, resultBadge(c.passed),
        failed ? h("span", { class: "muted small" }, ` ${failed} check${failed === 1 ? "" : "s"} not passed`) : null),
      h("td", {}, dateTime(c.created_at)),
      h("td", {}, c.created_by || "\u2013"),
      h("td", { class: "muted small" }, c.method || ""));
  });
}

export default {
  path: "/units/:serial",
  section: "units",
  title: (p) => `Unit ${p.serial}`,
  async render(outlet, { serial }, ctx) {
    const body = h("div", {}, loading(`Loading unit ${serial}`));
    replace(outlet, breadcrumbs([["Units", "#/units"], [serial]]), body);

    async function load() {
      replace(body, loading(`Loading unit ${serial}`));
      let unit, cals;
      try {
        [unit, cals] = await Promise.all([
          api.unit(serial, { signal: ctx.signal }),
          api.unitCalibrations(serial, { signal: ctx.signal }),
        ]);
      } catch (err) {
        if (err.name === "AbortError" || !ctx.isCurrent() || err.status === 401) return;
        replace(body, pageHead({ title: `Unit ${serial}` }),
          errorNotice(err, { retry: err.status === 404 ? undefined : load, context: `Loading unit ${serial}` }),
          err.status === 404 ? h("p", {}, h("a", { href: "#/units" }, "Back to the units list")) : null);
        return;
      }
      if (!ctx.isCurrent()) return;
      const latest = cals[0];
      replace(body,
        pageHead({
          title: h("span", { class: "mono", "data-testid": "unit-serial" }, unit.serial),
          meta: [`${unit.model} \u00b7 registered `, dateTime(unit.created_at)],
        }),
        h("div", { class: "summary" },
          h("div", { class: "item" }, h("span", { class: "label" }, "Model"), h("span", { class: "value" }, unit.model)),
          h("div", { class: "item" }, h("span", { class: "label" }, "Calibrations"),
            h("span", { class: "value" }, String(cals.length))),
          h("div", { class: "item" }, h("span", { class: "label" }, "Latest"),
            h("span", { class: "value" }, latest ? [resultBadge(latest.passed), " ", statusBadge(latest.status)] : "none"))),
        card("Calibrations", cals.length
          ? table({
            testid: "calibrations-table",
            head: ["Calibration", "Revision", "Status", "Result", "Date", "By", "Method"].map((t, i) =>
              h("th", { scope: "col", class: i === 1 ? "num" : undefined }, t)),
            rows: calibrationRows(cals),
          })
          : h("p", { class: "empty" }, "No calibrations yet. A fixture posts the six static captures to ",
            h("code", {}, `POST /api/units/${unit.serial}/accel-calibrations`), "."),
        { hint: "newest first" }));
    }
    await load();
  },
};
