// #/batches/<id>/work-order: the printable work order of a batch: each unit's verdict and
// stored calibration, with a box to tick and lines to sign (print CSS: only the order prints).

import { api } from "../api.js";
import { h, loading, replace, table } from "../dom.js";
import { dateTime } from "../format.js";
import { errorNotice } from "../widgets/notice.js";
import { breadcrumbs, pageHead } from "../widgets/page.js";
import { ALL_KIND_TEXT, loadProcedureCss } from "../widgets/procedure-parts.js";
import { slotVerdict } from "./batch-tiles.js";

/** The verdict of a slot's stored calibration: its own checks decide (pass / fail), else the slot's state. */
function verdict(s, p, cal) {
  if (cal) return cal.passed ? ["\u2713 Pass", "pass"] : ["\u2717 Fail", "fail"];
  const [word, tone] = slotVerdict(s, p);
  return [s.state === "done" ? word : `${word}: not calibrated`, tone];
}

export const batchOrder = {
  path: "/batches/:id/work-order",
  section: "batch",
  title: (p) => `Work order, batch ${p.id}`,
  async render(outlet, { id }, ctx) {
    loadProcedureCss({ batch: true });
    replace(outlet, loading("Preparing the work order"));
    let p, lab, cals;
    try {
      [p, lab] = await Promise.all([api.procedure(id, {}, { signal: ctx.signal }), api.lab({ signal: ctx.signal })]);
      cals = await Promise.all((p.slots || []).map((s) => (s.calibration_id
        ? api.calibration(s.calibration_id, { signal: ctx.signal }) : null)));
    } catch (err) {
      if (err.name === "AbortError" || !ctx.isCurrent()) return;
      replace(outlet, errorNotice(err, { context: "Preparing the work order" }));
      return;
    }
    if (!ctx.isCurrent()) return;
    const slots = p.slots || [];
    const kind = (ALL_KIND_TEXT[p.kind] || { title: p.kind }).title;
    const print = h("button", { type: "button", class: "button button-primary no-print", "data-testid": "print",
      onClick: () => window.print() }, "Print");
    const tick = () => h("td", { class: "tick" }, "\u2610");
    replace(outlet,
      h("div", { class: "no-print" }, breadcrumbs([["Batch", "#/batch"], [`Batch ${p.id}`, `#/batches/${p.id}`], ["Work order"]])),
      pageHead({ title: `Work order: batch ${p.id}`, actions: print,
        meta: [lab.lab_name ? `${lab.lab_name} \u00b7 ` : "", `${kind} \u00b7 ${slots.length} units \u00b7 `,
          `started by ${p.created_by} `, dateTime(p.created_at), p.finished_at ? [", finished ", dateTime(p.finished_at)] : null] }),
      p.state !== "done" ? h("p", { class: "notice notice-warn", "data-testid": "not-finished" },
        p.state === "aborted" ? "This batch was aborted: nothing was stored for its units." : "This batch is not finished yet.") : null,
      h("div", { class: "work-order batch-order", "data-testid": "work-order" },
        table({
          head: ["Slot", "Unit", "Verdict", "Calibration", "Status", "Labelled", "Notes"].map((t) => h("th", { scope: "col" }, t)),
          rows: slots.map((s, i) => {
            const cal = cals[i];
            const [word, tone] = verdict(s, p, cal);
            return h("tr", { "data-serial": s.serial, "data-state": s.state },
              h("td", { class: "num" }, `${s.index + 1}`),
              h("th", { scope: "row", class: "mono" }, s.serial),
              h("td", { "data-testid": "order-verdict" }, h("span", { class: `batch-word tone-${tone}` }, word),
                s.dropped && s.dropped.reason ? h("span", { class: "small" }, ` (${s.dropped.reason})`) : null),
              h("td", {}, cal ? `#${cal.id}` : "\u2013"),
              h("td", {}, cal ? cal.status : "\u2013"),
              tick(), h("td", { class: "notes" }, ""));
          }),
        }),
        h("div", { class: "sign-lines" },
          h("div", {}, "Technician: name, date, signature"),
          h("div", {}, "Supervisor: name, date, signature"))));
  },
};
