// Recalibration due dates: the Units page's "Due for recalibration" card (overdue first), and a
// printable work order for a batch of units (#/work-order/<serial,serial,...>): what to calibrate,
// with boxes to tick and lines to sign.

import { api, ApiError } from "../api.js";
import { h, replace, table, loading } from "../dom.js";
import { dateTime } from "../format.js";
import { href } from "../router.js";
import { badge } from "../widgets/badges.js";
import { errorNotice } from "../widgets/notice.js";
import { card, pageHead } from "../widgets/page.js";

const LOOK_AHEAD_DAYS = 30;
const KIND_WORDS = { accel: "accelerometer", gyro: "gyroscope", thermal: "thermal" };
const STATE = {
  overdue: ["Overdue", "fail"], due: ["Due soon", "warn"], never: ["Never approved", "neutral"], ok: ["In date", "pass"],
};

function when(u) {
  if (u.state === "never") return "no approved calibration yet";
  const d = u.days_left;
  const date = new Date(u.due_at).toLocaleDateString();
  if (d < 0) return `${date} (${-d} day${d === -1 ? "" : "s"} ago)`;
  return `${date} (in ${d} day${d === 1 ? "" : "s"})`;
}

function kinds(u) {
  return u.calibrations.map((c) => KIND_WORDS[c.kind] || c.kind).join(", ") || "\u2013";
}

export function dueCard(ctx) {
  const body = h("div", {}, loading("Looking for units due for recalibration"));
  api.recalibrationDue(LOOK_AHEAD_DAYS, { signal: ctx.signal }).then((rows) => {
    if (!ctx.isCurrent()) return;
    if (!rows.length) {
      replace(body, h("p", { class: "empty", "data-testid": "due-empty" }, `No unit is overdue or due in the next ${LOOK_AHEAD_DAYS} days.`));
      return;
    }
    const order = h("a", { class: "button", href: href("/work-order", rows.map((u) => u.serial).join(",")),
      "data-testid": "work-order-link" }, `Work order for these ${rows.length} unit${rows.length === 1 ? "" : "s"}`);
    replace(body, table({
      testid: "due-table",
      head: ["Unit", "Model", "State", "Due", "Calibrated"].map((t) => h("th", { scope: "col" }, t)),
      rows: rows.map((u) => h("tr", { "data-serial": u.serial, "data-state": u.state },
        h("th", { scope: "row" }, h("a", { href: href("/units", u.serial), class: "mono" }, u.serial)),
        h("td", {}, u.model),
        h("td", {}, badge(...STATE[u.state])),
        h("td", {}, when(u)),
        h("td", {}, kinds(u)))),
    }), h("div", { class: "form-actions" }, order));
  }).catch((err) => {
    if (err.name === "AbortError" || !ctx.isCurrent() || (err instanceof ApiError && err.status === 401)) return;
    replace(body, errorNotice(err, { context: "Loading the due dates" }));
  });
  return card("Due for recalibration", body, { testid: "due", hint: `overdue, never approved, or due within ${LOOK_AHEAD_DAYS} days` });
}

export const workOrder = {
  path: "/work-order/:serials",
  section: "units",
  title: () => "Work order",
  async render(outlet, params, ctx) {
    const serials = params.serials.split(",").filter(Boolean);
    replace(outlet, loading("Preparing the work order"));
    let rows, lab;
    try {
      [rows, lab] = await Promise.all([api.recalibrationDue(undefined, { signal: ctx.signal }), api.lab({ signal: ctx.signal })]);
    } catch (err) {
      if (err.name === "AbortError" || !ctx.isCurrent()) return;
      replace(outlet, errorNotice(err, { context: "Preparing the work order" }));
      return;
    }
    if (!ctx.isCurrent()) return;
    const bySerial = new Map(rows.map((u) => [u.serial, u]));
    const units = serials.map((s) => bySerial.get(s)).filter(Boolean);
    const missing = serials.filter((s) => !bySerial.has(s));
    const tick = () => h("td", { class: "tick" }, "\u2610");
    const print = h("button", { type: "button", class: "button button-primary no-print", onClick: () => window.print() }, "Print");
    replace(outlet,
      pageHead({ title: "Work order", meta: [lab.lab_name ? `${lab.lab_name} \u00b7 ` : "", `${units.length} unit${units.length === 1 ? "" : "s"}, prepared ${dateTime(new Date().toISOString())}`], actions: print }),
      missing.length ? h("p", { class: "notice notice-error", role: "alert" }, `Not registered: ${missing.join(", ")}.`) : null,
      h("div", { class: "work-order", "data-testid": "work-order" },
        table({
          head: ["#", "Unit", "Model", "Due", "Six-face (accelerometer)", "Rate table (gyroscope)", "Approved", "Notes"]
            .map((t) => h("th", { scope: "col" }, t)),
          rows: units.map((u, i) => h("tr", { "data-serial": u.serial },
            h("td", { class: "num" }, String(i + 1)),
            h("th", { scope: "row", class: "mono" }, u.serial),
            h("td", {}, u.model),
            h("td", {}, `${STATE[u.state][0]}: ${when(u)}`),
            tick(), tick(), tick(), h("td", { class: "notes" }, ""))),
        }),
        h("div", { class: "sign-lines" },
          h("div", {}, "Technician: name, date, signature"),
          h("div", {}, "Supervisor: name, date, signature"))));
  },
};
