// Guided calibration: #/calibrate (start one, or resume an unfinished one) and
// #/procedures/<id> (run it).
//
// The procedure is a state machine on the server (POST /api/units/{serial}/procedures,
// GET /api/procedures/{id}, POST /api/procedures/{id}/actions): this page only shows
// its state and sends the operator's actions, so a reload (or a restarted server)
// lands exactly where it was. The state is polled (300 ms while active); the live
// figure reads the IMU's WebSocket (/api/devices/{id}/live).
//
// Keys: Enter = the primary action (Ready / Next step / Accept), R = Retake,
// Esc = Abort (asks first). A chime when a capture ends (two rising notes: passed;
// one low note: failed), with a visual flash; the sound can be switched off.

import { api } from "../api.js";
import { liveSocket } from "../live-socket.js";
import { every, poll, STOP } from "../poll.js";
import { h, loading, replace } from "../dom.js";
import { humanize, num, qty } from "../format.js";
import { facePicture, tablePicture } from "../plots/orientation.js";
import { createProcedurePlot } from "../plots/procedure-live.js";
import { badge } from "../widgets/badges.js";
import { plainText } from "../plain.js";
import { errorNotice, plainWithDetails } from "../widgets/notice.js";
import { captureBar as captureBox, checkList, chime, confirmDialog, DEFAULT_CAPTURE, loadProcedureCss as loadCss, detectionLine as detection, duration, KIND_TEXT,
  agrees, problem, soundSwitch, STATE_TEXT, tiltText, unlockAudio, upVector } from "../widgets/procedure-parts.js";
import { breadcrumbs, pageHead } from "../widgets/page.js";

const enc = encodeURIComponent;
import { LIVE_WINDOW_S, MS2_TO_MG, POLL_MS as POLLS, PROCEDURE_DISPLAY_HZ, RAD_TO_DEG as R2D } from "../constants.js";

const POLL_MS = POLLS.procedure; // at least this long between two reads of the state
const POLL_IDLE_MS = POLLS.procedureIdle;
// Thermal runs have their own pages (views/thermal.js); listed here only among the unfinished ones.
const OTHER_KIND_TEXT = { thermal: { short: "Thermal" } };
/** The slowest of the study's standard table rates (1, 6, 12, 18 rpm; core/ratetable STANDARD_RPM). */
const SLOWEST_RPM = 1;


// ------------------------------------------------------------------ start page
async function renderStart(outlet, params, ctx) {
  loadCss();
  const body = h("div", {}, loading("Loading units and devices"));
  replace(outlet, pageHead({ title: "Calibrate a unit", meta: "Guided six-face and rate-table procedures" }), body);
  let units, devices, active;
  try {
    [units, devices, active] = await Promise.all([
      api.units({ signal: ctx.signal }),
      api.devices({ signal: ctx.signal }).catch((e) => { if (e.name === "AbortError") throw e; return { error: e }; }),
      api.activeProcedures({ signal: ctx.signal }),
    ]);
  } catch (err) {
    if (err.name === "AbortError" || !ctx.isCurrent() || err.status === 401) return;
    replace(body, errorNotice(err, { retry: () => ctx.rerender(), context: "Loading" }));
    return;
  }
  if (!ctx.isCurrent()) return;
  const devList = Array.isArray(devices) ? devices : [];
  const imus = devList.filter((d) => d.kind === "imu");
  const tables = devList.filter((d) => d.kind === "rate-table");

  const resume = active.length ? h("section", { class: "card proc-resume", "data-testid": "unfinished" },
    h("h2", {}, "Unfinished procedures"),
    h("ul", { class: "proc-resume-list" }, active.map((p) => h("li", {},
      h("a", { class: "button button-primary", href: (p.serials || []).length > 1 ? `#/batches/${p.id}` : p.kind === "thermal" ? `#/thermal/${p.id}` : `#/procedures/${p.id}`, "data-procedure": p.id },
        `Resume #${p.id}`),
      h("span", {}, h("strong", {}, `${(KIND_TEXT[p.kind] || OTHER_KIND_TEXT[p.kind] || { short: p.kind }).short}`), ` of unit ${p.unit}: step ${p.step_index + 1} of ${p.total} (${p.label}), ${humanize(p.state).toLowerCase()}`),
      h("span", { class: "muted small" }, ` \u00b7 by ${p.operator}`))))) : null;

  // The form: unit, procedure, devices, capture length. A serial typed (or
  // scanned: a barcode scanner types it and presses Enter) that is not
  // registered is never registered silently, and one that differs from the
  // serial the IMU itself reports asks before it goes on.
  const unitInput = h("input", { id: "proc-unit", list: "proc-units", autocomplete: "off", spellcheck: "false",
    placeholder: "type or scan the serial", required: true });
  const unitList = h("datalist", { id: "proc-units" }, units.map((u) => h("option", { value: u.serial }, u.model)));
  const modelInput = h("input", { id: "proc-model", value: "3DM-GX3-25", autocomplete: "off" });
  const registerBox = h("input", { id: "proc-register", type: "checkbox" });
  const modelRow = h("div", { class: "inline-field proc-new-unit", hidden: true, "data-testid": "new-unit" },
    h("p", { class: "notice notice-warn" }, "This serial is not registered yet."),
    h("label", { for: "proc-model" }, "Model of the new unit"), modelInput,
    h("label", { class: "check-label" }, registerBox, " Register this serial as a new unit"));
  const mismatchBox = h("input", { id: "proc-mismatch-ok", type: "checkbox" });
  const mismatchText = h("span", {});
  const mismatchRow = h("div", { class: "inline-field proc-mismatch", hidden: true, "data-testid": "serial-mismatch" },
    h("p", { class: "notice notice-warn" }, mismatchText),
    h("label", { class: "check-label" }, mismatchBox, " It is the right unit: go on with the serial I typed"));
  const known = () => units.some((u) => u.serial === unitInput.value.trim());
  let kind = "six-face";
  const kindButtons = Object.entries(KIND_TEXT).map(([k, t]) => h("button", {
    type: "button", class: "proc-kind", "aria-pressed": k === kind ? "true" : "false", "data-kind": k,
    onClick: () => { kind = k; syncKind(); },
  }, h("span", { class: "proc-kind-title" }, t.title), h("span", { class: "proc-kind-about" }, t.about)));
  const imuSelect = h("select", { id: "proc-imu" }, imus.map((d) => h("option", { value: d.id },
    `${d.id} \u00b7 ${d.model}${d.serial ? ` \u00b7 serial ${d.serial}` : ""}${d.simulated ? " \u00b7 simulated" : ""} \u00b7 ${d.status}`)));
  const reported = () => (imus.find((d) => d.id === imuSelect.value) || {}).serial || "";
  const mismatch = () => { const r = reported(), t = unitInput.value.trim(); return Boolean(r && t && r !== t); };
  function syncUnit() {
    const unknown = Boolean(unitInput.value.trim()) && !known();
    modelRow.hidden = !unknown;
    if (!unknown) registerBox.checked = false;
    mismatchRow.hidden = !mismatch();
    if (mismatch()) mismatchText.textContent = `The IMU you chose reports serial ${reported()}, not ${unitInput.value.trim()}. Check the label on the unit.`;
    else mismatchBox.checked = false;
  }
  unitInput.addEventListener("input", syncUnit);
  imuSelect.addEventListener("change", () => {
    // A serial the IMU reports is a better guess than the last one typed.
    if (!unitInput.dataset.typed && reported()) unitInput.value = reported();
    syncUnit();
  });
  unitInput.addEventListener("keydown", () => { unitInput.dataset.typed = "1"; });
  unitInput.value = params.serial || reported() || (units.length ? units[0].serial : "");
  if (params.serial) unitInput.dataset.typed = "1";
  const tableSelect = h("select", { id: "proc-table" },
    tables.map((d) => h("option", { value: d.id }, `${d.id} \u00b7 ${d.model}${d.simulated ? " (simulated)" : ""}`)),
    h("option", { value: "" }, "No driver: I set the table by hand"));
  const tableRow = h("div", { class: "inline-field" }, h("label", { for: "proc-table" }, "Rate table"), tableSelect);
  const capture = h("input", { id: "proc-capture", type: "number", min: 1, max: 600, step: "any", value: DEFAULT_CAPTURE[kind] });
  const settle = h("input", { id: "proc-settle", type: "number", min: 0.25, max: 10, step: "any", value: 1 });
  const latitude = h("input", { id: "proc-lat", type: "number", min: -90, max: 90, step: "any", placeholder: "optional" });
  // The latitude from a connected GPS with a valid fix (the technician may still change it).
  const gpsFix = devList.filter((d) => d.kind === "gps").map((d) => [d, d.last_fix]).find(([, f]) => f && f.valid && Number.isFinite(f.lat_deg));
  const latHint = h("p", { class: "muted small", "data-testid": "lat-from-gps", hidden: !gpsFix },
    gpsFix ? `From the GPS ${gpsFix[0].id}${gpsFix[0].simulated ? " (simulated)" : ""}.` : "");
  if (gpsFix) latitude.value = gpsFix[1].lat_deg.toFixed(6);
  latitude.addEventListener("input", () => { latHint.hidden = true; });
  const captureHint = h("p", { class: "muted small" });
  // One revolution of the slowest standard rate (1 rpm: 60 s): shorter captures leave Earth's horizontal
  // rate and the table's once-per-turn wobble in the case means. Said before the start, not at the end.
  const slowestTurnS = 60 / SLOWEST_RPM;
  const captureWarn = h("p", { class: "notice notice-warn", "data-testid": "capture-short", hidden: true });
  function syncCapture() {
    const c = Number(capture.value);
    const short = kind === "rate-table" && Number.isFinite(c) && c > 0 && c < slowestTurnS;
    captureWarn.hidden = !short;
    if (short) captureWarn.textContent = `${c} s is less than one revolution at ${SLOWEST_RPM} rpm (${slowestTurnS} s): `
      + "the slow cases will not average out Earth's rate and the table's wobble, and their checks will warn. "
      + `Capture at least ${slowestTurnS} s per case.`;
  }
  capture.addEventListener("input", syncCapture);
  function syncKind() {
    kindButtons.forEach((b) => b.setAttribute("aria-pressed", b.dataset.kind === kind ? "true" : "false"));
    tableRow.hidden = kind !== "rate-table";
    capture.value = DEFAULT_CAPTURE[kind];
    captureHint.textContent = kind === "rate-table"
      ? "Each case is rounded up to whole revolutions when it lasts at least one (60 s is whole turns at every rate)."
      : "At least 1 s; 10 s averages the noise well below the unit's bias stability.";
    syncCapture();
  }
  syncKind();
  syncUnit();

  const status = h("div", { "aria-live": "polite" });
  const submit = h("button", { type: "submit", class: "button button-primary button-big", "data-testid": "start" }, "Start");
  const form = h("form", { class: "card proc-start", novalidate: true },
    h("h2", {}, "New procedure"),
    h("div", { class: "proc-kinds", role: "group", "aria-label": "Procedure" }, kindButtons),
    h("div", { class: "proc-form-grid" },
      h("div", { class: "inline-field" }, h("label", { for: "proc-unit" }, "Unit serial"), unitInput, unitList),
      modelRow,
      h("div", { class: "inline-field" }, h("label", { for: "proc-imu" }, "IMU"), imuSelect),
      mismatchRow,
      tableRow,
      h("div", { class: "inline-field" }, h("label", { for: "proc-capture" }, "Capture per step (s)"), capture, captureHint, captureWarn),
      h("details", { class: "proc-advanced" }, h("summary", {}, "More settings"),
        h("div", { class: "proc-form-grid" },
          h("div", { class: "inline-field" }, h("label", { for: "proc-settle" }, "Still / steady for (s) before capturing"), settle),
          h("div", { class: "inline-field" }, h("label", { for: "proc-lat" }, "Latitude (deg): local gravity, Earth rate"), latitude, latHint)))),
    status,
    h("div", { class: "form-actions" }, submit));
  if (!imus.length) {
    status.append(h("div", { class: "notice notice-error", role: "alert" },
      devices && devices.error ? `The device list could not be read: ${devices.error.message}` :
        "No IMU is connected. Connect one on the Devices page, or start the workbench with simulated devices (imulab serve --simulate)."));
    submit.disabled = true;
  }

  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    replace(status);
    const serial = unitInput.value.trim();
    if (!serial) {
      status.append(h("div", { class: "notice notice-error", role: "alert" }, "Type the unit's serial number first."));
      unitInput.focus();
      return;
    }
    syncUnit();
    if (!known() && !registerBox.checked) {
      status.append(h("div", { class: "notice notice-error", role: "alert", "data-testid": "not-registered" },
        `Serial ${serial} is not registered. Correct it, or tick "Register this serial as a new unit" and press Start again.`));
      registerBox.focus();
      return;
    }
    if (mismatch() && !mismatchBox.checked) {
      status.append(h("div", { class: "notice notice-error", role: "alert", "data-testid": "mismatch-stop" },
        `The IMU reports serial ${reported()}. Make sure the unit on the fixture is ${serial}, then tick the box and press Start again.`));
      mismatchBox.focus();
      return;
    }
    const bodyJson = { kind, imu: imuSelect.value, capture_s: Number(capture.value) || DEFAULT_CAPTURE[kind],
      settle_s: Number(settle.value) || 1 };
    if (kind === "rate-table" && tableSelect.value) bodyJson.table = tableSelect.value;
    if (latitude.value !== "") bodyJson.latitude_deg = Number(latitude.value);
    submit.disabled = true;
    unlockAudio();
    try {
      if (!known()) {  // ticked above: the technician asked for it
        await api.createUnit(serial, modelInput.value.trim() || "3DM-GX3-25", { signal: ctx.signal });
      }
      const p = await api.startProcedure(serial, bodyJson, { signal: ctx.signal });
      location.hash = `#/procedures/${p.id}`;
    } catch (err) {
      if (err.name === "AbortError" || !ctx.isCurrent()) return;
      status.append(problem(err, "Starting the procedure"));
      submit.disabled = false;
    }
  });
  replace(body, resume, form);
}

// ------------------------------------------------------------------ run page
function stepPicture(step) {
  return step.face ? facePicture(step.face) : tablePicture(step.case);
}

function progressBar(p) {
  return h("ol", { class: "proc-progress", "aria-label": `Step ${p.step.index + 1} of ${p.step.total}`, "data-testid": "progress" },
    p.steps.map((s) => {
      const cls = s.index === p.step.index && !["done", "aborted"].includes(p.state) ? `current ${s.status}` : s.status;
      return h("li", { class: cls, title: `${s.index + 1}. ${s.label}: ${s.status}${s.attempts > 1 ? ` (${s.attempts} attempts)` : ""}` });
    }));
}

function resultTable(p) {
  const r = p.result;
  if (!r) return null;
  const accel = p.kind === "six-face";
  const u = r.uncertainty || {};
  const rows = ["x", "y", "z"].map((axis, i) => h("tr", {},
    h("th", { scope: "row", class: "axis" }, axis),
    h("td", { class: "num" }, accel ? qty(r.bias[i], u.bias && u.bias[i], { factor: MS2_TO_MG, unit: " mg" })
      : qty(r.bias[i], u.bias && u.bias[i], { factor: R2D, unit: " deg/s" })),
    h("td", { class: "num" }, qty(r.scale[i], u.scale && u.scale[i])),
    h("td", { class: "num" }, ["x", "y", "z"].filter((_, j) => j !== i).map((b, k) => {
      const j = ["x", "y", "z"].indexOf(b);
      return h("span", { class: "proc-mis" }, `${axis}${b} `, qty(r.misalignment[i][j] * 1000, u.misalignment && u.misalignment[i][j] * 1000), k === 0 ? "  " : "");
    }))));
  return h("div", { class: "table-wrap" }, h("table", { class: "proc-result", "data-testid": "result-table" },
    h("thead", {}, h("tr", {}, h("th", {}, "Axis"), h("th", {}, "Bias \u00b1 1\u03c3"), h("th", {}, "Scale \u00b1 1\u03c3"),
      h("th", {}, "Misalignment (mrad) \u00b1 1\u03c3"))),
    h("tbody", {}, rows)));
}

function truthNote(p) {
  const t = p.result && p.result.simulator_truth;
  if (!t) return null;
  const zb = t.bias.max_abs_z, zm = t.matrix.max_abs_z;
  const worst = Math.max(zb || 0, zm || 0);
  const ok = agrees(t, worst);
  const bound = t.bound ?? 4;
  return h("p", { class: `notice ${ok ? "notice-ok" : "notice-error"}`, "data-testid": "truth-check" },
    `Simulated unit: the result ${ok ? "agrees with" : "is off"} the simulator's true parameters `,
    `(largest |error| / \u03c3: bias ${num(zb, 2)}, matrix ${num(zm, 2)}; ${ok ? "within" : "beyond"} ${num(bound, 1)}\u03c3, `,
    `the bound for the \u03c3's degrees of freedom).`);
}

export const procedureRun = {
  path: "/procedures/:id",
  section: "calibrate",
  title: (p) => `Procedure ${p.id}`,
  async render(outlet, { id }, ctx) {
    loadCss();
    let proc = null;
    let prevState = null;
    let busy = false;
    let poller = null;
    let plot = null;
    let socket = null;
    let stepKey = null;
    let lastError = null;
    let polledAt = 0;
    let lastRoundTrip = 0;

    const crumbs = h("div");
    const head = h("div");
    const notices = h("div", { "aria-live": "assertive" });
    const main = h("section", { class: "proc-main card", "aria-live": "polite", "data-testid": "procedure" });
    const picture = h("figure", { class: "proc-picture", "data-testid": "picture" });
    const side = h("aside", { class: "proc-side" }, picture);
    const liveBox = h("div", { class: "proc-live-figure", "data-testid": "live-plot" });
    const liveNote = h("p", { class: "figure-note", "data-testid": "live-note" }, "Connecting to the live data\u2026");
    const dialog = h("dialog", { class: "proc-dialog", "data-testid": "abort-dialog" });
    const liveSection = h("section", { class: "card proc-live" },
      h("h2", {}, h("span", {}, "Live data"), soundSwitch("proc-sound")),
      liveBox, liveNote);
    replace(outlet, crumbs, head, notices,
      h("div", { class: "proc-grid" }, h("div", { class: "proc-left" }, main, liveSection), side),
      dialog);
    replace(main, loading(`Loading procedure ${id}`));

    // ------------------------------------------------------------ actions
    async function act(action, extra = {}) {
      if (busy || !proc) return;
      busy = true;
      unlockAudio();
      main.querySelectorAll("button[data-action]").forEach((b) => { b.disabled = true; });
      try {
        const p = await api.procedureAction(id, { action, ...extra }, { signal: ctx.signal });
        lastError = null;
        show(p);
      } catch (err) {
        if (err.name === "AbortError" || !ctx.isCurrent()) return;
        lastError = err;
        replace(notices, problem(err, humanize(action)));
        if (poller) poller.now();
      } finally {
        busy = false;
        main.querySelectorAll("button[data-action]").forEach((b) => { b.disabled = false; });
        if (proc) draw();
      }
    }

    function askAbort() {
      if (!proc || !proc.actions.includes("abort")) return;
      confirmDialog(dialog, { title: "Abort this procedure?",
        text: "The captures so far are kept with the procedure, but it cannot be continued. "
          + "To stop for a moment, just leave the page: the procedure waits, and you can resume it later.",
        confirm: "Abort procedure", confirmTestid: "confirm-abort", onConfirm: () => act("abort") });
    }

    function primary() {
      if (!proc) return null;
      const a = proc.actions;
      if (proc.state === "reviewing") {
        const rec = proc.steps[proc.step.index];
        return rec && rec.status === "failed" ? "retake" : "ready";
      }
      if (proc.state === "awaiting_acceptance") return proc.result ? "accept" : null;
      if (proc.state === "awaiting_operator") return "ready";
      return a.includes("ready") && proc.state !== "positioning" ? "ready" : null;
    }

    function onKey(e) {
      if (dialog.open || !proc || e.altKey || e.ctrlKey || e.metaKey) return;
      const t = e.target;
      const field = t && (t.tagName === "INPUT" || t.tagName === "SELECT" || t.tagName === "TEXTAREA" || t.isContentEditable);
      if (e.key === "Escape") { e.preventDefault(); askAbort(); return; }
      if (field) return;
      if (e.key === "Enter") {
        // Also when a button has focus: Enter always means the primary action (never "click the
        // button focused last", which could be Retake).
        if (t && t.tagName === "A") return;
        e.preventDefault();
        const a = primary();
        if (a) act(a);
        return;
      }
      if ((e.key === "r" || e.key === "R") && proc.actions.includes("retake")) {
        e.preventDefault();
        if (proc.state === "awaiting_acceptance") return; // which step: the buttons ask
        act("retake");
      }
    }
    document.addEventListener("keydown", onKey);
    ctx.onCleanup(() => document.removeEventListener("keydown", onKey));
    const unlock = () => unlockAudio();
    document.addEventListener("pointerdown", unlock, { once: true });
    ctx.onCleanup(() => document.removeEventListener("pointerdown", unlock));

    // ------------------------------------------------------------ drawing
    function button(action, text, { kind = "", key, testid } = {}) {
      return h("button", { type: "button", class: `button ${kind}`.trim(), "data-action": action,
        "data-testid": testid || `action-${action}`, disabled: busy,
        onClick: () => (action === "abort" ? askAbort() : act(action)) },
        text, key ? h("kbd", {}, key) : null);
    }

    const detectionLine = (p) => detection(p.live);
    const captureBar = (p) => captureBox(p, (performance.now() - polledAt) / 1000);

    function nextStepHint(p) {
      const nxt = p.plan.find((s) => s.index !== p.step.index && p.steps[s.index].status !== "accepted");
      // Named after the button under it ("Next step"), not the API's action name.
      if (!nxt) return h("p", { class: "muted" }, "This was the last step: \u201cSee the result\u201d shows the result.");
      const who = p.step.positioner === "operator" ? "" : ` (the ${p.step.positioner} moves it when you press \u201cNext step\u201d)`;
      return h("p", { class: `proc-next${nxt.remount ? " proc-remount" : ""}`, "data-testid": "next-step" },
        nxt.remount ? "Next: re-mount the unit, " : "Next: ",
        h("strong", {}, `${nxt.index + 1}. ${nxt.heading || nxt.label}`), nxt.title ? ` \u2013 ${nxt.title}` : "", who);
    }

    // Parts are rebuilt only when what they show changed, so a button under the pointer is
    // never swapped for a new one between press and release (the state is polled 3 times a
    // second); the detection line, the message and the countdown update in place.
    let headSig = "", mainSig = "", listSig = "";
    function draw() {
      const p = proc;
      const [stateText, stateKind] = STATE_TEXT[p.state] || [p.state, "neutral"];
      const final = p.state === "done" || p.state === "aborted";
      const hs = JSON.stringify([p.state, p.step.index, p.progress, p.operator, Math.round(p.remaining_s),
        p.steps.map((r) => r.status)]);
      if (hs !== headSig) {
        headSig = hs;
        drawHead(p, stateText, stateKind, final);
      }
      const ms = JSON.stringify([p.state, p.step.index, p.step.attempt, p.actions, p.checks,
        p.steps.map((r) => [r.status, r.attempts]), !!p.result, p.error, p.calibration_id]);
      if (ms !== mainSig) {
        mainSig = ms;
        drawMain(p, final);
      } else {
        const det = main.querySelector("[data-testid=detection]");
        if (det) det.replaceWith(detectionLine(p));
        const msg = main.querySelector("[data-testid=message]");
        if (msg && msg.textContent !== plainText(p.message)) msg.textContent = plainText(p.message);
      }
      const ls = JSON.stringify([p.step.index, p.state, p.steps.map((r) => [r.status, r.attempts])]);
      if (ls !== listSig) {
        listSig = ls;
        drawStepList(p);
      }
    }

    function drawHead(p, stateText, stateKind, final) {
      replace(crumbs, breadcrumbs([["Calibrate", "#/calibrate"], [`Unit ${p.unit}`, `#/units/${enc(p.unit)}`], [`Procedure ${p.id}`]]));
      replace(head, pageHead({
        title: [h("span", {}, `${KIND_TEXT[p.kind].short}: unit `), h("span", { class: "mono" }, p.unit)],
        badges: [badge(stateText, stateKind === "capture" ? "warn" : stateKind, { "data-testid": "state", "data-state": p.state })],
        meta: `${p.title} \u00b7 IMU ${p.imu}${p.imu_serial ? ` (serial ${p.imu_serial})` : ""}${p.simulated ? ", simulated" : ""}${p.table ? ` \u00b7 table ${p.table}` : ""} \u00b7 started by ${p.created_by}${p.operator !== p.created_by ? `, now ${p.operator}` : ""}`,
        actions: h("div", { class: "proc-progress-box" },
          h("div", { class: "proc-stepcount", "data-testid": "step-count" },
            final ? `${p.progress.steps_done} of ${p.progress.total} steps` : `Step ${p.step.index + 1} of ${p.step.total}`),
          progressBar(p),
          final || p.state === "awaiting_acceptance" ? null : h("div", { class: "muted small", "data-testid": "remaining" },
            `about ${duration(p.remaining_s + (p.progress.total - p.progress.steps_done) * (p.settle_s + 1))} left`)),
      }));
    }

    function drawMain(p, final) {
      const step = p.step;
      const kids = [];
      const big = (text) => h("p", { class: "proc-instruction", "data-testid": "instruction" }, text);
      if (p.state === "awaiting_operator" || p.state === "positioning" || p.state === "capturing" || p.state === "reviewing") {
        kids.push(h("div", { class: "proc-steptitle" },
          h("span", { class: "proc-stepnum" }, `${step.index + 1}`),
          h("div", {}, h("h2", { "data-testid": "step-label" }, step.heading || step.label), step.title ? h("p", { class: "proc-subtitle" }, step.title) : null,
            step.attempt > 1 ? h("p", { class: "muted small" }, `attempt ${step.attempt}`) : null)));
      }
      if (p.state === "awaiting_operator") {
        kids.push(big(step.instruction));
        kids.push(h("p", { class: "proc-hint" }, step.positioner === "operator"
          ? "Press Ready; the capture starts by itself as soon as the unit is in place and still."
          : p.kind === "six-face" ? `Press Ready: the ${step.positioner} turns the unit ${step.face} up.`
            : `Press Ready: the ${step.positioner} sets the tilt and the rate.`));
        kids.push(detectionLine(p));
        kids.push(h("div", { class: "proc-actions" }, button("ready", "Ready", { kind: "button-primary button-big", key: "Enter" }),
          button("abort", "Abort", { kind: "button-quiet", key: "Esc" })));
      } else if (p.state === "positioning") {
        kids.push(big(step.instruction));
        kids.push(detectionLine(p));
        kids.push(h("p", { class: "proc-hint" }, p.kind === "six-face"
          ? `The capture starts by itself once the unit rests ${step.face} up and still for ${num(p.settle_s)} s.`
          : `The capture starts by itself once the table turns at the asked rate for ${num(p.settle_s)} s.`));
        kids.push(h("div", { class: "proc-actions" },
          step.positioner !== "operator" ? button("ready", "Place again", { kind: "button" }) : null,
          button("retake", "Restart step", { key: "R" }), button("abort", "Abort", { kind: "button-quiet", key: "Esc" })));
      } else if (p.state === "capturing") {
        kids.push(captureBar(p));
        kids.push(detectionLine(p));
        kids.push(h("div", { class: "proc-actions" }, button("retake", "Restart capture", { key: "R" }),
          button("abort", "Abort", { kind: "button-quiet", key: "Esc" })));
      } else if (p.state === "reviewing") {
        const rec = p.steps[step.index];
        const failed = rec.status === "failed";
        kids.push(h("p", { class: `proc-verdict ${failed ? "bad" : "good"}`, "data-testid": "verdict" },
          failed ? "\u2717 This capture failed its checks: retake it." : "\u2713 Captured; all checks passed."));
        kids.push(checkList(p.checks));
        if (!failed) kids.push(nextStepHint(p));
        kids.push(h("div", { class: "proc-actions" },
          failed ? button("retake", "Retake", { kind: "button-primary button-big", key: "R / Enter" })
            : button("ready", p.progress.steps_done + 1 >= p.progress.total ? "See the result" : "Next step", { kind: "button-primary button-big", key: "Enter" }),
          failed ? null : button("retake", "Retake", { key: "R" }),
          button("abort", "Abort", { kind: "button-quiet", key: "Esc" })));
      } else if (p.state === "awaiting_acceptance") {
        kids.push(h("h2", { class: "proc-result-title" }, "Review the result before it is stored"));
        if (p.error) kids.push(h("div", { class: "notice notice-error", role: "alert" }, plainWithDetails(p.error.message)));
        kids.push(truthNote(p));
        kids.push(resultTable(p));
        const failedChecks = (p.checks || []).filter((c) => !c.passed);
        const errorsFailed = failedChecks.filter((c) => c.severity !== "warning");
        kids.push(checkList(failedChecks, "result-checks"));
        kids.push(h("p", {}, errorsFailed.length
          ? h("strong", { class: "proc-bad" }, `${errorsFailed.length} check${errorsFailed.length === 1 ? "" : "s"} failed (above): retake the steps they name, or store the result as failed. `)
          : failedChecks.length ? `All checks passed but ${failedChecks.length} warning${failedChecks.length === 1 ? "" : "s"} (above). `
            : `All ${p.checks.length} checks passed. `,
          h("span", { class: "muted" }, "Nothing is stored until you accept; then a supervisor approves it.")));
        kids.push(h("details", { class: "proc-allchecks" }, h("summary", {}, `All ${p.checks.length} checks`), checkList(p.checks, "all-checks")));
        const pick = h("select", { id: "retake-step", "aria-label": "Step to retake" },
          p.plan.map((s) => h("option", { value: s.index }, `${s.index + 1}. ${s.label}`)));
        kids.push(h("div", { class: "proc-actions" },
          p.result ? button("accept", "Accept and store", { kind: "button-primary button-big", key: "Enter" }) : null,
          h("span", { class: "proc-retake-pick" }, pick,
            h("button", { type: "button", class: "button", "data-action": "retake", "data-testid": "action-retake-step",
              onClick: () => act("retake", { step: Number(pick.value) }) }, "Retake this step")),
          button("abort", "Abort", { kind: "button-quiet", key: "Esc" })));
      } else if (p.state === "done") {
        kids.push(h("p", { class: "proc-verdict good", "data-testid": "verdict" }, `\u2713 Stored as calibration #${p.calibration_id} (draft).`));
        kids.push(truthNote(p));
        kids.push(resultTable(p));
        kids.push(h("div", { class: "proc-actions" },
          h("a", { class: "button button-primary button-big", href: `#/calibrations/${p.calibration_id}`, "data-testid": "open-calibration" }, "Open the calibration"),
          h("a", { class: "button", href: "#/calibrate" }, "Calibrate another unit")));
      } else if (p.state === "aborted") {
        kids.push(h("p", { class: "proc-verdict bad", "data-testid": "verdict" },
          ...plainWithDetails(p.message, "The procedure was aborted; the technical details say why.")));
        kids.push(h("div", { class: "proc-actions" }, h("a", { class: "button button-primary", href: "#/calibrate" }, "Start a new procedure")));
      }
      if (!["awaiting_operator", "aborted"].includes(p.state)) {
        kids.push(h("p", { class: "proc-message muted small", "data-testid": "message" }, plainText(p.message)));
      }
      replace(main, ...kids);

      // Picture and step list, redrawn only when the step changes.
      const key = `${p.step.index}|${final}`;
      if (final) {
        liveSection.hidden = true;
        picture.hidden = true;
        stopLive();
      }
      if (key !== stepKey && !final) {
        stepKey = key;
        replace(picture, stepPicture(step),
          h("figcaption", {}, step.face ? `${step.face} up: ${step.title}` : `${step.heading}, ${step.title}`));
        if (plot) plot.setUp(upVector(step), tiltText(step));
      }
    }

    const stepList = h("ol", { class: "proc-steps", "data-testid": "steps" });
    side.append(h("div", { class: "proc-steps-box" }, h("h3", { class: "proc-steps-title" }, "Steps"), stepList));
    function drawStepList(p) {
      replace(stepList, p.plan.map((s) => {
        const rec = p.steps[s.index];
        const cur = s.index === p.step.index && !["done", "aborted"].includes(p.state);
        const mark = { accepted: "\u2713", captured: "\u2022", failed: "\u2717", todo: "" }[rec.status];
        return h("li", { class: `${rec.status}${cur ? " current" : ""}`, "aria-current": cur ? "step" : undefined },
          h("span", { class: "proc-steps-mark", "aria-hidden": "true" }, mark),
          h("span", {}, `${s.index + 1}. ${s.label}`),
          rec.attempts > 1 ? h("span", { class: "muted small" }, ` \u00d7${rec.attempts}`) : null);
      }));
      const cur = stepList.querySelector(".current");
      if (cur && stepList.scrollHeight > stepList.clientHeight) cur.scrollIntoView({ block: "nearest" });
    }

    function cue(p) {
      const rec = p.steps[p.step.index];
      const passed = !(rec && rec.status === "failed");
      chime(passed);
      main.classList.remove("flash-good", "flash-bad");
      void main.offsetWidth; // restart the animation
      main.classList.add(passed ? "flash-good" : "flash-bad");
    }

    function show(p) {
      const was = prevState;
      proc = p;
      polledAt = performance.now();
      prevState = p.state;
      if (was === "capturing" && p.state === "reviewing") cue(p);
      if (!lastError) replace(notices);
      if (!busy) draw();
      if (!plot && !["done", "aborted"].includes(p.state)) startLive(p);
    }

    // ------------------------------------------------------------ polling
    async function look() {
      // A long poll: the server answers when the state changes (end of a capture) or after
      // half a second (fresh detection messages), whichever comes first.
      const live = proc && !["done", "aborted"].includes(proc.state);
      const q = live ? { known: `${proc.state}:${proc.step.index}:${proc.step.attempt}`, wait_s: 0.5 } : {};
      const asked = performance.now();
      const p = await api.procedure(id, q, { signal: ctx.signal });
      lastRoundTrip = performance.now() - asked;
      if (!ctx.isCurrent()) return undefined;
      if (p.batch) { location.replace(`#/batches/${p.id}`); return STOP; } // several units: views/batch.js
      if (p.kind === "thermal") { location.replace(`#/thermal/${p.id}`); return STOP; } // its own page (views/thermal.js)
      if (lastError && lastError.status === 0) { lastError = null; replace(notices); }
      // An answer older than what an action already showed is dropped.
      if (!proc || p.updated_at >= proc.updated_at || p.state === proc.state) show(p);
      const active = proc && !["done", "aborted"].includes(proc.state);
      // Right away after a long poll that waited; a short pause when the server answered at once.
      return !active ? POLL_IDLE_MS : Math.max(0, POLL_MS - lastRoundTrip);
    }
    function readFailed(err) {
      if (!proc) {
        replace(main, errorNotice(err, { retry: () => { poller.stop(); startPolling(); }, context: `Loading procedure ${id}` }));
      } else {
        lastError = err;
        replace(notices, errorNotice(err, { context: "Reading the procedure (retrying)" }));
      }
    }
    function startPolling() {
      // Looks go on through a restarting server (backing off); only a procedure that does not exist ends them.
      poller = poll(look, { ctx, intervalMs: POLL_MS, maxMisses: Infinity,
        retry: (err) => !!proc || err.status !== 404, onMiss: readFailed, onError: readFailed });
      return poller.ready;
    }
    // The countdown moves between polls.
    every(ctx, 100, () => {
      if (proc && proc.state === "capturing" && !busy) {
        const box = main.querySelector("[data-testid=capture]");
        if (box) box.replaceWith(captureBar(proc));
      }
    });

    // ------------------------------------------------------------ live data
    async function startLive(p) {
      plot = { pending: true, setUp() {}, push() {}, destroy() {} };
      try {
        plot = await createProcedurePlot(liveBox, { windowS: LIVE_WINDOW_S, displayHz: PROCEDURE_DISPLAY_HZ });
      } catch (err) {
        liveNote.textContent = `The live figure could not be drawn: ${err.message}`;
        return;
      }
      if (!ctx.isCurrent()) { plot.destroy(); return; }
      ctx.onCleanup(() => plot.destroy());
      plot.setUp(upVector(proc.step), tiltText(proc.step));
      openSocket(p.imu);
    }

    function openSocket(imu) {
      if (!ctx.isCurrent()) return;
      let n = 0;
      const onMessage = (msg) => {
        if (msg.type === "data") {
          plot.push(msg);
          n += 1;
          if (n === 1 || n % 25 === 0) liveNote.textContent = `Live from ${imu} (${num(msg.decimation)}-sample means), last 10 s. The tilt is the angle between the measured gravity and the up direction this step asks for.`;
        } else if (msg.type === "error") {
          liveNote.textContent = `Live data unavailable: ${plainText(msg.detail) || "the server refused the live stream"}`;
        } else if (msg.type === "status" && msg.status !== "streaming") {
          liveNote.textContent = `The IMU is ${msg.status}: ${plainText(msg.message)}`;
        }
      };
      // A final close (not signed in, no such device) said why in its error message.
      try {
        socket = liveSocket(imu, PROCEDURE_DISPLAY_HZ, { ctx, onMessage,
          onDrop: () => { liveNote.textContent = "The live data connection dropped; reconnecting\u2026"; } });
      } catch (err) { liveNote.textContent = `Live data unavailable: ${err.message}`; }
    }
    function stopLive() {
      if (socket) { socket.close(); socket = null; }
    }

    await startPolling();
  },
};

/** #/calibrate/<serial>: the start page with that unit filled in (from the unit page). */
export const procedureForUnit = {
  path: "/calibrate/:serial",
  section: "calibrate",
  title: (p) => `Calibrate ${p.serial}`,
  render: renderStart,
};

export default {
  path: "/calibrate",
  section: "calibrate",
  nav: { label: "Calibrate", href: "#/calibrate", order: 20 },
  title: "Calibrate",
  render: renderStart,
};

