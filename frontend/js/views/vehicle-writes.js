// The record of a vehicle's writes on the #/vehicles page: who wrote which calibration
// when, the outcome, and "Undo" (a supervisor's): the values a write replaced written back,
// read back and verified, after a confirmation (docs/vehicles.md §3.2). Also the words for a
// write's outcome, shared with the page's "Write calibration".

import { api, hasRole, ApiError } from "../api.js";
import { h, replace, loading, table } from "../dom.js";
import { dateTime } from "../format.js";
import { KIND_LABEL } from "../widgets/badges.js";
import { errorNotice } from "../widgets/notice.js";

const KIND_WORD = { ...KIND_LABEL, thermal: "Temperature" };
const OUTCOME = {
  verified: "Written and verified",
  not_taken: "Not taken; the rest written back",
  link_lost: "Link lost during the write",
};
const FAILURE_HEADING = {
  link_lost: "The vehicle stopped answering during the write",
  changed_since: "The vehicle changed since that write: nothing was written",
};

export function fmt(v) {
  if (typeof v !== "number") return String(v);
  return Number.isInteger(v) ? String(v) : v.toPrecision(7).replace(/\.?0+$/, "");
}

export function kindWord(kind) {
  return (KIND_WORD[kind] || kind || "calibration").toLowerCase();
}

function valueRows(entries) {
  return entries.map(([n, v]) => h("tr", {}, h("td", { class: "mono" }, n), h("td", { class: "num" }, fmt(v))));
}

/** Plain words for a refused or failed write or undo (the server's `detail` object). */
export function writeFailure(err, { testid = "write-result", context = "Writing the calibration" } = {}) {
  const d = err instanceof ApiError ? err.detail : null;
  if (!d || typeof d !== "object" || Array.isArray(d) || !d.msg) return errorNotice(err, { context });
  const rows = (d.not_taken || []).map((x) => h("tr", {}, h("td", { class: "mono" }, x.name), h("td", { class: "num" }, fmt(x.wanted)),
    h("td", { class: "num" }, x.got === null || x.got === undefined ? "no answer" : fmt(x.got))));
  const changed = (d.changed || []).map((x) => h("tr", {}, h("td", { class: "mono" }, x.name),
    h("td", { class: "num" }, fmt(x.left)), h("td", { class: "num" }, fmt(x.now))));
  const before = valueRows(Object.entries(d.previous || {}));
  return h("div", { class: "notice notice-error", role: "alert", "data-testid": testid, "data-outcome": d.outcome || "refused" },
    h("strong", {}, FAILURE_HEADING[d.outcome] || "The vehicle did not take the calibration"),
    h("div", {}, d.msg),
    rows.length ? table({ head: [h("th", {}, "Parameter"), h("th", {}, "Sent"), h("th", {}, "The vehicle holds")], rows, testid: "not-taken" }) : null,
    changed.length ? table({ head: [h("th", {}, "Parameter"), h("th", {}, "Left by that write"), h("th", {}, "The vehicle holds")], rows: changed, testid: "changed" }) : null,
    before.length ? h("details", {}, h("summary", {}, "Values before the write (to restore by hand if needed)"),
      table({ head: [h("th", {}, "Parameter"), h("th", {}, "Before")], rows: before })) : null);
}

export function writeSuccess(out, { testid = "write-result", heading = "Written and verified" } = {}) {
  const rows = out.written.map((n) => h("tr", {}, h("td", { class: "mono" }, n),
    h("td", { class: "num" }, fmt(out.previous[n])), h("td", { class: "num" }, fmt(out.values[n]))));
  return h("div", { class: "notice notice-ok", role: "status", "data-testid": testid, "data-outcome": "verified" },
    h("strong", {}, `\u2713 ${heading}: ${out.written.length} parameters`),
    h("div", {}, "Every value was read back from the vehicle and matches. The values it replaced are kept in the record."),
    h("details", {}, h("summary", {}, "Parameters written"),
      table({ head: [h("th", {}, "Parameter"), h("th", {}, "Before"), h("th", {}, "Now")], rows, testid: "written" })));
}

function what(w) {
  const cal = `${kindWord(w.calibration_kind)} calibration, revision ${w.calibration_revision ?? "?"}`;
  return w.undoes ? `Undo of write ${w.undoes}: ${cal}` : cal.replace(/^./, (c) => c.toUpperCase());
}

function outcomeText(w) {
  const words = OUTCOME[w.outcome] || w.outcome;
  return w.undone_by ? `${words}; undone by write ${w.undone_by}` : words;
}

/** The confirmation, then the undo (again with force when the vehicle changed since), then its outcome. */
function askUndo(w, result, ctx, done) {
  const run = async (force) => {
    replace(result, loading("Writing the previous values back and reading them"));
    try {
      const out = await api.undoVehicleWrite(w.id, force ? { force: true } : {}, { signal: ctx.signal });
      replace(result, writeSuccess(out, { testid: "undo-result", heading: `Write ${w.id} undone and verified` }));
      done();
    } catch (err) {
      if (err && err.name === "AbortError") return;
      const changed = err instanceof ApiError && err.detail && err.detail.outcome === "changed_since";
      replace(result, writeFailure(err, { testid: "undo-result", context: "Undoing the write" }),
        changed ? h("div", { class: "form-actions" }, h("button", { type: "button", class: "button", "data-testid": "undo-force",
          onClick: () => run(true) }, "Undo anyway: put back the values from before that write")) : null);
    }
  };
  const go = h("button", { type: "button", class: "button button-primary", "data-testid": `confirm-undo-${w.id}`, onClick: () => run(false) }, "Undo the write");
  const cancel = h("button", { type: "button", class: "button", onClick: () => replace(result) }, "Cancel");
  replace(result, h("div", { class: "confirm", "data-testid": "confirm-undo" },
    h("p", {}, `Undo write ${w.id} (${what(w).toLowerCase()}, by ${w.actor})? Its ${w.written.length} parameters are set back to the `
      + "values they had before it, each read back and checked. The undo is kept in the record and can itself be undone."),
    h("div", { class: "form-actions" }, go, cancel)));
}

function writeRow(w, canUndo, result, ctx, done) {
  const undoable = canUndo && w.outcome !== "not_taken" && !w.undone_by;
  return h("tr", { "data-write": w.id },
    h("td", { class: "num" }, String(w.id)), h("td", {}, dateTime(w.at)), h("td", {}, w.actor), h("td", {}, what(w)),
    h("td", { class: "mono" }, w.imu), h("td", { "data-testid": "write-outcome" }, outcomeText(w)),
    h("td", {}, undoable ? h("button", { type: "button", class: "button", "data-testid": `undo-${w.id}`,
      onClick: () => askUndo(w, result, ctx, done) }, "Undo") : null));
}

/** The vehicle's writes, newest first; `onChanged` after an undo (the parameters changed). */
export function writesSection(vehicle, ctx, onChanged) {
  const body = h("div", {}, loading("Reading the record of writes"));
  const result = h("div", { "aria-live": "polite" });
  const canUndo = hasRole("supervisor", "admin");
  const load = async () => {
    try {
      const writes = await api.vehicleWrites(vehicle.id, { signal: ctx.signal });
      const done = () => { load(); onChanged(); };
      replace(body, writes.length ? table({
        head: ["Write", "When", "By", "What", "IMU", "Outcome", ""].map((t) => h("th", {}, t)),
        rows: writes.map((w) => writeRow(w, canUndo, result, ctx, done)), testid: "vehicle-writes",
      }) : h("p", { class: "hint" }, "Nothing has been written into this vehicle from the workbench yet."));
    } catch (err) {
      if (err && err.name !== "AbortError") replace(body, errorNotice(err, { retry: load }));
    }
  };
  load();
  return { el: h("div", {}, body, result), reload: load };
}
