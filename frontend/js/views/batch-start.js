// #/batch: start a batch (several units on one fixture, rate table or chamber: docs/batches.md).
//
// One row per slot: the IMU that reads the unit and the unit's serial. A barcode scanner types
// the serial and presses Enter: the cursor then goes to the next slot's serial, and after the
// last one to Start, so a fixture is scanned label after label without touching the mouse. A
// serial that is not registered is never registered silently; the same serial or the same IMU
// in two slots is said before anything is sent.

import { api, ApiError } from "../api.js";
import { h, loading, replace } from "../dom.js";
import { plainText } from "../plain.js";
import { errorNotice } from "../widgets/notice.js";
import { pageHead } from "../widgets/page.js";
import { ALL_KIND_TEXT, DEFAULT_CAPTURE, loadProcedureCss, problem, unlockAudio } from "../widgets/procedure-parts.js";

const CAPTURE = { ...DEFAULT_CAPTURE, thermal: 300 };
const MAX_SLOTS = 32;
const isImu = (d) => d.kind === "imu";

/** The request's field errors in words, slot by slot ("Slot 2, serial number: ..."); else the usual notice. */
function startProblem(err, rows) {
  if (!(err instanceof ApiError) || !err.fieldErrors.length) return problem(err, "Starting the batch");
  return h("div", { class: "notice notice-error", role: "alert", "data-testid": "error" },
    h("strong", {}, "Starting the batch: please check"),
    h("ul", {}, err.fieldErrors.map((e) => {
      const m = /^slots\.(\d+)\.(serial|imu)$/.exec(e.field || "");
      if (m && rows[Number(m[1])]) rows[Number(m[1])][m[2] === "imu" ? "imu" : "serial"].setAttribute("aria-invalid", "true");
      const what = m ? `Slot ${Number(m[1]) + 1}, ${m[2] === "imu" ? "IMU" : "serial number"}` : "Setting";
      return h("li", {}, h("strong", {}, what), ": ", plainText(e.msg) || "not accepted");
    })));
}

async function renderBatchStart(outlet, params, ctx) {
  loadProcedureCss({ batch: true });
  const body = h("div", {}, loading("Loading units and devices"));
  replace(outlet, pageHead({ title: "Calibrate a batch", meta: "Several units on one fixture, table or chamber: one procedure, one result per unit" }), body);
  let units, devices, running;
  try {
    [units, devices, running] = await Promise.all([api.units({ signal: ctx.signal }), api.devices({ signal: ctx.signal }),
      api.activeProcedures({ signal: ctx.signal })]);
  } catch (err) {
    if (err.name === "AbortError" || !ctx.isCurrent() || err.status === 401) return;
    replace(body, errorNotice(err, { retry: () => ctx.rerender(), context: "Loading" }));
    return;
  }
  if (!ctx.isCurrent()) return;
  const imus = devices.filter(isImu);
  const tables = devices.filter((d) => d.kind === "rate-table");
  const chambers = devices.filter((d) => d.kind === "chamber");
  const known = (serial) => units.some((u) => u.serial === serial);
  const batches = running.filter((p) => (p.serials || []).length > 1);
  const resume = batches.length ? h("section", { class: "card proc-resume", "data-testid": "unfinished" },
    h("h2", {}, "Batches in progress"),
    h("ul", { class: "proc-resume-list" }, batches.map((p) => h("li", {},
      h("a", { class: "button button-primary", href: `#/batches/${p.id}`, "data-procedure": p.id }, `Resume batch #${p.id}`),
      h("span", {}, h("strong", {}, `${(ALL_KIND_TEXT[p.kind] || { short: p.kind }).short} of ${p.serials.length} units`),
        ` (${p.serials.join(", ")}): step ${p.step_index + 1} of ${p.total}`),
      h("span", { class: "muted small" }, ` \u00b7 by ${p.operator}`))))) : null;

  let kind = "six-face";
  const kindButtons = Object.entries(ALL_KIND_TEXT).map(([k, t]) => h("button", {
    type: "button", class: "proc-kind", "aria-pressed": String(k === kind), "data-kind": k,
    onClick: () => { kind = k; syncKind(); },
  }, h("span", { class: "proc-kind-title" }, t.title), h("span", { class: "proc-kind-about" }, t.about)));

  // ---- the slots
  const rows = [];
  const slotBody = h("tbody", {});
  const imuLabel = (d) => `${d.id} \u00b7 ${d.model}${d.serial ? ` \u00b7 reports serial ${d.serial}` : ""}${d.simulated ? " \u00b7 simulated" : ""}`;
  function addRow(imuId = "") {
    const n = rows.length;
    const imu = h("select", { id: `slot-imu-${n}`, "aria-label": `Slot ${n + 1}: IMU` },
      imus.map((d) => h("option", { value: d.id, selected: d.id === imuId }, imuLabel(d))));
    const serial = h("input", { id: `slot-serial-${n}`, class: "batch-serial", list: "batch-units", autocomplete: "off",
      spellcheck: "false", placeholder: "scan the label", "aria-label": `Slot ${n + 1}: unit serial` });
    const note = h("div", { class: "batch-slot-note", "data-testid": `slot-note-${n}` });
    const remove = h("button", { type: "button", class: "button button-quiet", "data-testid": `slot-remove-${n}`,
      "aria-label": `Remove slot ${n + 1}`, onClick: () => removeRow(row) }, "Remove");
    const tr = h("tr", { "data-slot": n }, h("th", { scope: "row", class: "batch-slot-n" }, `${n + 1}`),
      h("td", {}, imu), h("td", {}, serial, note), h("td", {}, remove));
    const row = { tr, imu, serial, note };
    serial.addEventListener("input", () => { serial.removeAttribute("aria-invalid"); syncSlots(); });
    imu.addEventListener("change", () => { imu.removeAttribute("aria-invalid"); syncSlots(); });
    // The scanner's Enter: on to the next slot's serial (or to Start), never a half-filled submit.
    serial.addEventListener("keydown", (e) => {
      if (e.key !== "Enter") return;
      e.preventDefault();
      const i = rows.indexOf(row);
      const next = rows.slice(i + 1).find((r) => !r.serial.value.trim()) || rows[i + 1];
      (next ? next.serial : submit).focus();
    });
    rows.push(row);
    slotBody.append(tr);
    return row;
  }
  function removeRow(row) {
    if (rows.length <= 1) return;
    rows.splice(rows.indexOf(row), 1);
    row.tr.remove();
    rows.forEach((r, i) => {
      r.tr.dataset.slot = String(i);
      r.tr.querySelector(".batch-slot-n").textContent = `${i + 1}`;
      r.imu.setAttribute("aria-label", `Slot ${i + 1}: IMU`);
      r.serial.setAttribute("aria-label", `Slot ${i + 1}: unit serial`);
    });
    syncSlots();
  }
  // One slot per stand-alone IMU (a flight controller's IMUs are offered in every slot's list, not as slots).
  const standalone = imus.filter((d) => !d.vehicle);
  (standalone.length ? standalone : imus.slice(0, 1)).forEach((d) => addRow(d.id));
  if (!rows.length) addRow();

  const modelInput = h("input", { id: "batch-model", value: "3DM-GX3-25", autocomplete: "off" });
  const registerBox = h("input", { id: "batch-register", type: "checkbox" });
  const newUnits = h("div", { class: "inline-field proc-new-unit", hidden: true, "data-testid": "new-units" },
    h("p", { class: "notice notice-warn", "data-testid": "new-units-text" }),
    h("label", { for: "batch-model" }, "Model of the new units"), modelInput,
    h("label", { class: "check-label" }, registerBox, " Register these serials as new units"));

  /** Per slot: not registered, the same serial or IMU as another slot, another serial than the IMU reports. */
  function slotProblems() {
    return rows.map((r, i) => {
      const s = r.serial.value.trim();
      const dupSerial = s ? rows.findIndex((o, j) => j !== i && o.serial.value.trim() === s) : -1;
      const dupImu = rows.findIndex((o, j) => j !== i && o.imu.value === r.imu.value);
      const reported = (imus.find((d) => d.id === r.imu.value) || {}).serial || "";
      return { serial: s, empty: !s, unknown: Boolean(s) && !known(s), dupSerial, dupImu,
        mismatch: Boolean(s && reported && reported !== s) ? reported : "" };
    });
  }
  function syncSlots() {
    const probs = slotProblems();
    probs.forEach((p, i) => {
      const words = [];
      if (p.dupSerial >= 0) words.push(["bad", `The same serial as slot ${p.dupSerial + 1}.`]);
      if (p.dupImu >= 0) words.push(["bad", `The same IMU as slot ${p.dupImu + 1}.`]);
      if (p.unknown) words.push(["warn", "Not registered yet."]);
      if (p.mismatch) words.push(["warn", `This IMU reports serial ${p.mismatch}: check the label.`]);
      replace(rows[i].note, words.map(([k, t]) => h("span", { class: `batch-note-${k}` }, t)));
    });
    const unknown = probs.filter((p) => p.unknown).map((p) => p.serial);
    newUnits.hidden = !unknown.length;
    if (unknown.length) newUnits.querySelector("[data-testid=new-units-text]").textContent =
      `Not registered yet: ${unknown.join(", ")}.`;
    else registerBox.checked = false;
    addButton.disabled = rows.length >= MAX_SLOTS;
    return probs;
  }

  const unitList = h("datalist", { id: "batch-units" }, units.map((u) => h("option", { value: u.serial }, u.model)));
  const addButton = h("button", { type: "button", class: "button", "data-testid": "slot-add",
    onClick: () => {
      const free = imus.find((d) => !rows.some((r) => r.imu.value === d.id)) || imus[0] || {};
      const r = addRow(free.id);
      syncSlots();
      r.serial.focus();
    } }, "Add a slot");
  // The serials the IMUs report (a unit whose firmware knows its serial): no label to scan.
  const reportedButton = h("button", { type: "button", class: "button", "data-testid": "use-reported",
    onClick: () => {
      rows.forEach((r) => { const d = imus.find((x) => x.id === r.imu.value); if (d && d.serial && !r.serial.value.trim()) r.serial.value = d.serial; });
      syncSlots();
    } }, "Fill in the serials the IMUs report");

  // ---- the shared devices and the capture
  const select = (id, list, none) => h("select", { id }, list.map((d) => h("option", { value: d.id },
    `${d.id} \u00b7 ${d.model}${d.simulated ? " (simulated)" : ""}`)), none ? h("option", { value: "" }, none) : null);
  const tableSelect = select("batch-table", tables, "No driver: I set the table by hand");
  const chamberSelect = select("batch-chamber", chambers);
  const tableRow = h("div", { class: "inline-field" }, h("label", { for: "batch-table" }, "Rate table"), tableSelect);
  const setpoints = h("input", { id: "batch-setpoints", value: "-10, 5, 20, 35, 50", autocomplete: "off", inputmode: "decimal" });
  const chamberRows = [h("div", { class: "inline-field" }, h("label", { for: "batch-chamber" }, "Chamber"), chamberSelect),
    h("div", { class: "inline-field" }, h("label", { for: "batch-setpoints" }, "Temperatures (\u00b0C, in order)"), setpoints)];
  const capture = h("input", { id: "batch-capture", type: "number", min: 1, max: 600, step: "any" });
  const settle = h("input", { id: "batch-settle", type: "number", min: 0.25, max: 10, step: "any", value: 1 });
  function syncKind() {
    kindButtons.forEach((b) => b.setAttribute("aria-pressed", String(b.dataset.kind === kind)));
    tableRow.hidden = kind !== "rate-table";
    chamberRows.forEach((r) => { r.hidden = kind !== "thermal"; });
    capture.value = CAPTURE[kind];
  }

  const status = h("div", { "aria-live": "polite" });
  const submit = h("button", { type: "submit", class: "button button-primary button-big", "data-testid": "start" }, "Start the batch");
  const form = h("form", { class: "card proc-start", novalidate: true },
    h("h2", {}, "New batch"),
    h("div", { class: "proc-kinds batch-kinds", role: "group", "aria-label": "Procedure" }, kindButtons),
    h("div", { class: "table-wrap" }, h("table", { class: "batch-slots", "data-testid": "slots" },
      h("thead", {}, h("tr", {}, ["Slot", "IMU", "Unit serial", ""].map((t) => h("th", { scope: "col" }, t)))), slotBody)),
    unitList,
    h("div", { class: "form-actions batch-slot-actions" }, addButton, reportedButton,
      h("span", { class: "muted small" }, "Scan each unit's label; Enter goes on to the next slot.")),
    newUnits,
    h("div", { class: "proc-form-grid" }, tableRow, chamberRows,
      h("div", { class: "inline-field" }, h("label", { for: "batch-capture" }, "Capture per step (s)"), capture),
      h("div", { class: "inline-field" }, h("label", { for: "batch-settle" }, "Still / steady for (s) before capturing"), settle)),
    status,
    h("div", { class: "form-actions" }, submit));
  syncKind();
  syncSlots();
  if (!imus.length) {
    status.append(h("div", { class: "notice notice-error", role: "alert" },
      "No IMU is connected. Connect the units on the Devices page, or start the workbench with simulated units (imulab serve --simulate --imus 4)."));
    submit.disabled = true;
  }

  function refuse(text, focus, testid = "slot-problem") {
    replace(status, h("div", { class: "notice notice-error", role: "alert", "data-testid": testid }, text));
    if (focus) { focus.setAttribute("aria-invalid", "true"); focus.focus(); }
  }
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    replace(status);
    const probs = syncSlots();
    const empty = probs.findIndex((p) => p.empty);
    if (empty >= 0) { refuse(`Slot ${empty + 1} has no serial: scan its label, or remove the slot.`, rows[empty].serial); return; }
    const dup = probs.findIndex((p) => p.dupSerial >= 0);
    if (dup >= 0) { refuse(`Slots ${dup + 1} and ${probs[dup].dupSerial + 1} have the same serial. Scan each unit's own label.`, rows[dup].serial); return; }
    const dupImu = probs.findIndex((p) => p.dupImu >= 0);
    if (dupImu >= 0) { refuse(`Slots ${dupImu + 1} and ${probs[dupImu].dupImu + 1} use the same IMU. Each unit needs its own.`, rows[dupImu].imu); return; }
    const unknown = probs.filter((p) => p.unknown).map((p) => p.serial);
    if (unknown.length && !registerBox.checked) {
      refuse(`Not registered: ${unknown.join(", ")}. Correct the serials, or tick "Register these serials as new units" and press Start again.`,
        null, "not-registered");
      registerBox.focus();
      return;
    }
    const bodyJson = { kind, slots: rows.map((r) => ({ serial: r.serial.value.trim(), imu: r.imu.value })),
      capture_s: Number(capture.value) || CAPTURE[kind], settle_s: Number(settle.value) || 1 };
    if (kind === "rate-table" && tableSelect.value) bodyJson.table = tableSelect.value;
    if (kind === "thermal") {
      bodyJson.chamber = chamberSelect.value;
      bodyJson.setpoints_c = setpoints.value.split(/[,;\s]+/).filter(Boolean).map(Number);
    }
    submit.disabled = true;
    unlockAudio();
    try {
      for (const serial of unknown) { // ticked above: the technician asked for it
        await api.createUnit(serial, modelInput.value.trim() || "3DM-GX3-25", { signal: ctx.signal });
        units.push({ serial });
      }
      const p = await api.startBatch(bodyJson, { signal: ctx.signal });
      location.hash = p.kind === "thermal" && !p.batch ? `#/thermal/${p.id}` : `#/batches/${p.id}`;
    } catch (err) {
      if (err.name === "AbortError" || !ctx.isCurrent()) return;
      replace(status, startProblem(err, rows));
      submit.disabled = false;
    }
  });
  replace(body, resume, form);
  if (rows[0]) rows[0].serial.focus();
}

export default {
  path: "/batch",
  section: "batch",
  nav: { label: "Batch", href: "#/batch", order: 21 },
  title: "Calibrate a batch",
  render: renderBatchStart,
};
