// Thermal calibration in a temperature chamber: #/thermal (start a run, or resume one)
// and #/thermal/<id> (follow it: live temperatures, progress and estimated end,
// bias against temperature per axis with the fitted curve, the verdict).
//
// The run is a state machine on the server that goes on by itself (a night in the
// chamber); this page only shows it and sends Start / Abort. It polls the run
// every second while it is active, so a reload or a restarted server lands where
// the run is. Self-contained: its own figures and words; requests through api.js.

import { api, ApiError } from "../api.js";
import { AXES, MS2_TO_MG, POLL_MS, RAD_TO_DEG } from "../constants.js";
import { h, loading, replace } from "../dom.js";
import { plainText } from "../plain.js";
import { plot, purge, AXIS_COLORS } from "../plots/plotly.js";
import { poll, STOP } from "../poll.js";
import { badge } from "../widgets/badges.js";
import { apiProblem, errorNotice } from "../widgets/notice.js";
import { breadcrumbs, pageHead } from "../widgets/page.js";
import { calibrationHead, capturesCard, checksCard, propsCard } from "./calibration-parts.js";

const enc = encodeURIComponent;
const STATE_TEXT = {
  awaiting_operator: ["Ready to start", "approved"],
  positioning: ["Running", "warn"],
  capturing: ["Capturing", "warn"],
  reviewing: ["Running", "warn"],
  awaiting_acceptance: ["Needs attention", "fail"],
  done: ["Finished", "pass"],
  aborted: ["Aborted", "fail"],
};
const STAGE_TEXT = {
  ramping: "The chamber is moving to the next temperature",
  soaking: "The unit is soaking: waiting for its temperature to settle",
  settling: "Waiting for the unit to rest still",
  capturing: "Capturing: keep the chamber closed",
  waiting: "Waiting",
};
const CHECK_TEXT = {
  range: "Temperature range covered",
  stillness: "Unit at rest",
  gravity: "Gravity reading plausible",
  temperature_rate: "Temperature steady enough",
  residuals: "Points lie on the curve",
  hysteresis: "Warming and cooling agree",
  order: "Shape of the curve",
  setpoints: "Every temperature captured",
};
// The words a technician reads for the fields a start form can get wrong.
const FIELD_TEXT = {
  setpoints_c: "Temperatures", chamber: "Chamber", imu: "IMU", capture_s: "Capture at each temperature",
  ramp_c_min: "Ramp rate", mode: "Plan", faces: "Resting face", table: "Rate table", end_c: "Temperature at the end",
};

function loadCss() {
  if (document.getElementById("thermal-css")) return;
  document.head.append(h("link", { id: "thermal-css", rel: "stylesheet", href: "/static/css/thermal.css" }));
}

function duration(s) {
  if (!Number.isFinite(s)) return "\u2013";
  s = Math.max(0, Math.round(s));
  if (s < 60) return `${s} s`;
  const hrs = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60);
  return hrs ? `${hrs} h ${m} min` : `${m} min`;
}

function clock(iso) {
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return "\u2013";
  const sameDay = d.toDateString() === new Date().toDateString();
  const t = d.toLocaleTimeString([], { hour: "2-digit", minute: "2-digit" });
  return sameDay ? t : `${d.toLocaleDateString([], { weekday: "short" })} ${t}`;
}

const deg = (v) => (v === null || v === undefined || !Number.isFinite(v) ? "\u2013" : `${v.toFixed(1)} \u00b0C`);

/** A problem in the technician's words: field names become labels, the server's sentence stays. */
function problem(err, context) {
  if (err instanceof ApiError && err.fieldErrors && err.fieldErrors.length) {
    return h("div", { class: "notice notice-error", role: "alert", "data-testid": "error" },
      h("strong", {}, `${context}: please check`),
      h("ul", {}, err.fieldErrors.map((e) => {
        const key = (e.field || "").replace(/\[\d+\]$/, "");
        return h("li", {}, h("strong", {}, FIELD_TEXT[key] || "Setting"), ": ", plainText(e.msg) || "not accepted");
      })));
  }
  if (err instanceof ApiError && err.status === 409) {
    return h("div", { class: "notice notice-error", role: "alert", "data-testid": "error" },
      h("strong", {}, `${context}: not possible now. `), apiProblem(err));
  }
  return errorNotice(err, { context });
}

// ------------------------------------------------------------------ start page
async function renderStart(outlet, params, ctx) {
  loadCss();
  const body = h("div", {}, loading("Loading units and devices"));
  replace(outlet, pageHead({ title: "Thermal calibration", meta: "Bias against temperature, in a temperature chamber" }), body);
  let units, devices, active;
  try {
    [units, devices, active] = await Promise.all([
      api.units({ signal: ctx.signal }),
      api.devices({ signal: ctx.signal }),
      api.activeProcedures({ signal: ctx.signal }),
    ]);
  } catch (err) {
    if (err.name === "AbortError" || !ctx.isCurrent() || err.status === 401) return;
    replace(body, errorNotice(err, { retry: () => ctx.rerender(), context: "Loading" }));
    return;
  }
  if (!ctx.isCurrent()) return;
  const imus = devices.filter((d) => d.kind === "imu");
  const chambers = devices.filter((d) => d.kind === "chamber");
  const runs = active.filter((p) => p.kind === "thermal");
  const resume = runs.length ? h("section", { class: "card", "data-testid": "unfinished" },
    h("h2", {}, "Runs in progress"),
    h("ul", { class: "th-list" }, runs.map((p) => h("li", {},
      h("a", { class: "button button-primary", href: `#/thermal/${p.id}` }, `Open run #${p.id}`),
      ` unit ${p.unit}: step ${p.step_index + 1} of ${p.total} (${p.label})`)))) : null;

  const unitInput = h("input", { id: "th-unit", list: "th-units", autocomplete: "off", spellcheck: "false", required: true,
    value: params.serial || (units.length ? units[0].serial : "") });
  const unitList = h("datalist", { id: "th-units" }, units.map((u) => h("option", { value: u.serial }, u.model)));
  const imuSelect = h("select", { id: "th-imu" }, imus.map((d) => h("option", { value: d.id },
    `${d.model}${d.serial ? `, serial ${d.serial}` : ""}${d.simulated ? " (simulated)" : ""}`)));
  const chamberSelect = h("select", { id: "th-chamber" }, chambers.map((d) => h("option", { value: d.id },
    `${d.model}${d.simulated ? " (simulated)" : ""}`)));
  const setpoints = h("input", { id: "th-setpoints", value: "-10, 5, 20, 35, 50", autocomplete: "off", inputmode: "decimal" });
  const capture = h("input", { id: "th-capture", type: "number", min: 1, max: 600, step: "any", value: 300 });
  const ramp = h("input", { id: "th-ramp", type: "number", min: 0.1, max: 20, step: "any", value: 1 });
  const mode = h("select", { id: "th-mode" },
    h("option", { value: "setpoints" }, "Hold each temperature, then capture (most accurate)"),
    h("option", { value: "ramp" }, "Capture along a slow continuous ramp (every 5 \u00b0C)"));
  const status = h("div", { "aria-live": "polite" });
  const submit = h("button", { type: "submit", class: "button button-primary", "data-testid": "start" }, "Create the run");
  const form = h("form", { class: "card th-start", novalidate: true },
    h("h2", {}, "New run"),
    h("p", { class: "muted" }, "The chamber visits each temperature, waits until the unit has soaked, and records it at rest. ",
      "A run usually takes a night; you can close this page, the run goes on and the result waits here in the morning."),
    h("div", { class: "th-form" },
      h("label", { for: "th-unit" }, "Unit serial"), h("div", {}, unitInput, unitList),
      h("label", { for: "th-imu" }, "IMU"), imuSelect,
      h("label", { for: "th-chamber" }, "Chamber"), chamberSelect,
      h("label", { for: "th-setpoints" }, "Temperatures (\u00b0C, in order)"), setpoints,
      h("label", { for: "th-mode" }, "Plan"), mode,
      h("label", { for: "th-capture" }, "Capture at each temperature (s)"), capture,
      h("label", { for: "th-ramp" }, "Ramp rate (\u00b0C per minute)"), ramp),
    status, h("div", { class: "form-actions" }, submit));
  if (!imus.length || !chambers.length) {
    status.append(h("div", { class: "notice notice-error", role: "alert" },
      !imus.length ? "No IMU is connected. Connect one on the Devices page first."
        : "No temperature chamber is connected. Connect one on the Devices page first."));
    submit.disabled = true;
  }
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    replace(status);
    const serial = unitInput.value.trim();
    const temps = setpoints.value.split(/[,;\s]+/).filter(Boolean).map(Number);
    if (!serial) { status.append(h("div", { class: "notice notice-error", role: "alert" }, "Type the unit's serial number first.")); return; }
    if (temps.length < 2 || temps.some((t) => !Number.isFinite(t))) {
      status.append(h("div", { class: "notice notice-error", role: "alert" },
        "Give at least two temperatures as numbers separated by commas, e.g. -10, 5, 20, 35, 50."));
      setpoints.focus();
      return;
    }
    submit.disabled = true;
    try {
      const p = await api.startProcedure(serial, {
        kind: "thermal", imu: imuSelect.value, chamber: chamberSelect.value, setpoints_c: temps, mode: mode.value,
        capture_s: Number(capture.value), ramp_c_min: Number(ramp.value) }, { signal: ctx.signal });
      location.hash = `#/thermal/${p.id}`;
    } catch (err) {
      if (err.name === "AbortError" || !ctx.isCurrent()) return;
      replace(status, err instanceof ApiError && err.status === 404
        ? h("div", { class: "notice notice-error", role: "alert" }, `Serial ${serial} is not registered. Register it on the Units page first.`)
        : problem(err, "Creating the run"));
    } finally {
      submit.disabled = false;
    }
  });
  replace(body, resume, form);
}

// ------------------------------------------------------------------ figures
function temperatureFigure(el, trace) {
  const t = (trace.t || []).map((s) => new Date(s * 1000));
  return plot(el, [
    { x: t, y: trace.setpoint_c, name: "Chamber setpoint", mode: "lines", line: { dash: "dash", color: "#8a96a3", shape: "hv" } },
    { x: t, y: trace.air_c, name: "Chamber air", mode: "lines", line: { color: "#c2410c" } },
    { x: t, y: trace.imu_c, name: "Unit temperature", mode: "lines", line: { color: "#1f5f99", width: 3 } },
  ], { height: 300, xaxis: { title: { text: "time" } }, yaxis: { title: { text: "\u00b0C" } } });
}

/** Bias against temperature per axis: captured points, and the fitted curve with its 1-sigma band. */
function biasFigure(el, sensor, points, result) {
  const off = sensor === "accel" ? 0 : 3;
  const scale = sensor === "accel" ? MS2_TO_MG : RAD_TO_DEG; // mg, deg/s
  const traces = [];
  AXES.forEach((ax, i) => {
    const color = AXIS_COLORS[ax];
    traces.push({ x: points.map((p) => p.temperature_c), y: points.map((p) => p.bias[off + i] * scale),
      name: `${ax} measured`, mode: "markers", marker: { color, size: 9 }, legendgroup: ax });
    if (result && result.curve) {
      const c = result.curve;
      const y = c.bias.map((b) => b[off + i] * scale);
      const s = c.sigma.map((b) => b[off + i] * scale);
      traces.push({ x: c.temperature_c.concat([...c.temperature_c].reverse()),
        y: y.map((v, k) => v + s[k]).concat(y.map((v, k) => v - s[k]).reverse()), fill: "toself", mode: "lines",
        line: { width: 0 }, fillcolor: `${color}33`, hoverinfo: "skip", showlegend: false, legendgroup: ax });
      traces.push({ x: c.temperature_c, y, name: `${ax} fitted curve`, mode: "lines", line: { color }, legendgroup: ax });
    }
  });
  return plot(el, traces, { height: 320, xaxis: { title: { text: "unit temperature, \u00b0C" } },
    yaxis: { title: { text: sensor === "accel" ? "accelerometer bias, mg" : "gyro bias, \u00b0/s" } } });
}

// ------------------------------------------------------------------ a stored thermal calibration
/** The page of a thermal calibration (kind "thermal" of #/calibrations/<id>): curves, coefficients, checks. */
export function renderThermalCalibration(body, cal, ctx) {
  const d = cal.details || {};
  const blocks = d.blocks || { temperature_c: [], bias: [] };
  const points = blocks.temperature_c.map((t, k) => ({ temperature_c: t, bias: blocks.bias[k] }));
  const fit = { curve: d.curve };
  const accelBox = h("div", { class: "th-figure", "data-testid": "accel-plot" });
  const gyroBox = h("div", { class: "th-figure", "data-testid": "gyro-plot" });
  ctx.onCleanup(() => { purge(accelBox); purge(gyroBox); });
  const poly = (sensor, scale, unit) => h("div", { class: "table-wrap" }, h("table", { "data-testid": `${sensor}-poly` },
    h("thead", {}, h("tr", {}, h("th", {}, "axis"), (cal[sensor].bias_poly[0] || []).map((_, k) => h("th", {}, k ? `per \u00b0C${k > 1 ? `^${k}` : ""}` : "at the reference")))),
    h("tbody", {}, AXES.map((ax, i) => h("tr", {}, h("td", {}, ax),
      cal[sensor].bias_poly[i].map((c) => h("td", { class: "num" }, `${(c * scale).toPrecision(4)} ${unit}`)))))));
  const cond = cal.conditions || {};
  replace(body,
    calibrationHead(cal, ctx),
    h("div", { class: "th-grid section" },
      h("section", { class: "card" }, h("h2", {}, "Accelerometer bias against temperature"), accelBox),
      h("section", { class: "card" }, h("h2", {}, "Gyro bias against temperature"), gyroBox)),
    h("div", { class: "grid grid-main section" },
      h("section", { class: "card", "data-testid": "parameters" },
        h("h2", {}, `Curves of order ${cal.order} about ${Number(cal.reference_c).toFixed(1)} \u00b0C`),
        h("p", { class: "muted small" }, `Calibrated from ${cal.range_c[0].toFixed(1)} to ${cal.range_c[1].toFixed(1)} \u00b0C; outside that range the firmware holds the end value.`),
        h("h3", {}, "Accelerometer (mg)"), poly("accel", MS2_TO_MG, "mg"),
        h("h3", {}, "Gyro (\u00b0/s)"), poly("gyro", RAD_TO_DEG, "\u00b0/s")),
      h("div", { class: "stack" },
        checksCard(cal, { labels: CHECK_TEXT }),
        propsCard("Conditions", [
          cond.procedure ? ["Procedure", cond.procedure] : null,
          cond.setpoints_c ? ["Temperatures", `${cond.setpoints_c.join(", ")} \u00b0C`] : null,
          cond.faces ? ["Resting faces", [...new Set(cond.faces)].join(", ")] : null,
          cond.rate_hz ? ["Sample rate", `${cond.rate_hz} Hz`] : null,
          ...(cond.equipment || []).map((e) => ["Equipment", e]),
        ]),
        capturesCard(cal, { collapseOver: 8 }))));
  biasFigure(accelBox, "accel", points, fit);
  biasFigure(gyroBox, "gyro", points, fit);
}

// ------------------------------------------------------------------ run page
export const thermalRun = {
  path: "/thermal/:id",
  section: "thermal",
  title: (p) => `Thermal run ${p.id}`,
  async render(outlet, { id }, ctx) {
    loadCss();
    let proc = null;
    let busy = false;
    let lastTrace = "";
    let lastPoints = "";
    const crumbs = h("div"), head = h("div"), notices = h("div", { "aria-live": "assertive" });
    const status = h("section", { class: "card th-status", "aria-live": "polite", "data-testid": "thermal-status" });
    const tempBox = h("div", { class: "th-figure", "data-testid": "temperature-plot" });
    const accelBox = h("div", { class: "th-figure", "data-testid": "accel-plot" });
    const gyroBox = h("div", { class: "th-figure", "data-testid": "gyro-plot" });
    const verdict = h("section", { class: "card th-verdict", hidden: true, "data-testid": "verdict" });
    const steps = h("section", { class: "card th-steps" });
    const dialog = h("dialog", { class: "th-dialog", "data-testid": "abort-dialog" });
    replace(outlet, crumbs, head, notices, status, verdict,
      h("section", { class: "card" }, h("h2", {}, "Temperatures"), tempBox,
        h("p", { class: "figure-note" }, "Dashed: where the chamber is told to go. Thick blue: the unit's own temperature, which lags the air.")),
      h("div", { class: "th-grid" },
        h("section", { class: "card" }, h("h2", {}, "Accelerometer bias against temperature"), accelBox),
        h("section", { class: "card" }, h("h2", {}, "Gyro bias against temperature"), gyroBox)),
      steps, dialog);
    replace(status, loading(`Loading run ${id}`));
    ctx.onCleanup(() => { [tempBox, accelBox, gyroBox].forEach(purge); });

    async function act(action) {
      if (busy) return;
      busy = true;
      try {
        show(await api.procedureAction(id, { action }, { signal: ctx.signal }));
        replace(notices);
      } catch (err) {
        if (err.name === "AbortError" || !ctx.isCurrent()) return;
        replace(notices, problem(err, action === "abort" ? "Abort" : "Start"));
      } finally {
        busy = false;
      }
    }

    function askAbort() {
      replace(dialog, h("form", { method: "dialog" },
        h("h2", {}, "Abort this run?"),
        h("p", {}, "The chamber goes back to room temperature. The temperatures captured so far are kept, but the run cannot be continued."),
        h("div", { class: "form-actions" },
          h("button", { type: "button", class: "button button-danger", "data-testid": "confirm-abort",
            onClick: () => { dialog.close(); act("abort"); } }, "Abort the run"),
          h("button", { type: "submit", class: "button", autofocus: true }, "Keep going"))));
      dialog.showModal();
    }

    function drawStatus(p) {
      const th = p.thermal || {};
      const live = p.live || {};
      const [label, kind] = STATE_TEXT[p.state] || [p.state, "neutral"];
      replace(head, pageHead({ title: `Thermal calibration of unit ${p.unit}`,
        badges: [badge(label, kind, { "data-testid": "state", "data-state": p.state })],
        meta: `Run #${p.id} \u00b7 started by ${p.created_by}${p.simulated ? " \u00b7 simulated chamber and unit" : ""}` }));
      const done = p.steps.filter((s) => s.status === "accepted").length;
      const running = ["positioning", "capturing", "reviewing"].includes(p.state);
      const stage = running ? (STAGE_TEXT[th.stage] || "Running") : null;
      const chamber = live.chamber || {};
      const soak = live.soak || {};
      const rows = [
        ["Now", stage || label],
        ["Temperature", running || p.state === "awaiting_operator"
          ? h("span", {}, h("span", { "data-testid": "imu-temp" }, `unit ${deg(live.imu_c)}`),
            ` \u00b7 chamber air ${deg(chamber.air_c)} \u00b7 setpoint ${deg(chamber.setpoint_c)}`) : "\u2013"],
        ["Progress", h("span", { "data-testid": "step-count" }, `${done} of ${p.step.total} temperatures captured`)],
      ];
      if (running && soak.rate_c_min !== null && soak.rate_c_min !== undefined && th.stage === "soaking") {
        rows.push(["Soak", `the unit's temperature changes ${Math.abs(soak.rate_c_min).toFixed(3)} \u00b0C/min (steady below ${soak.limit_c_min} \u00b0C/min)`]);
      }
      if (th.eta_s !== null && th.eta_s !== undefined && p.state !== "done") {
        rows.push(["Estimated end", h("span", { "data-testid": "eta" }, `${clock(th.estimated_end)} (in ${duration(th.eta_s)})`)]);
      }
      if (p.finished_at) rows.push(["Finished", clock(p.finished_at)]);
      const fill = h("div", { class: "progress-fill" });
      fill.style.width = `${(100 * done) / p.step.total}%`;
      const progress = h("div", { class: "progress", role: "progressbar", "aria-valuemin": 0, "aria-valuemax": p.step.total,
        "aria-valuenow": done, "aria-label": "temperatures captured" }, fill);
      const buttons = [];
      if (p.actions.includes("ready") && p.state === "awaiting_operator") {
        buttons.push(h("button", { type: "button", class: "button button-primary", "data-testid": "begin", onClick: () => act("ready") }, "Start the run"));
      }
      if (p.actions.includes("abort")) {
        buttons.push(h("button", { type: "button", class: "button button-danger", "data-testid": "abort", onClick: askAbort }, "Abort"));
      }
      replace(status,
        h("p", { class: "th-message", "data-testid": "message" }, p.message),
        h("dl", { class: "th-facts" }, rows.map(([k, v]) => [h("dt", {}, k), h("dd", {}, v)])),
        progress,
        live.device ? h("p", { class: "notice notice-warn", "data-testid": "device-problem" }, live.device) : null,
        buttons.length ? h("div", { class: "form-actions" }, buttons) : null);
    }

    function drawVerdict(p) {
      const r = p.result;
      if (!(p.state === "done" && r)) { verdict.hidden = true; return; }
      verdict.hidden = false;
      const failed = r.checks.filter((c) => !c.passed && c.severity !== "warning");
      const warned = r.checks.filter((c) => !c.passed && c.severity === "warning");
      const ok = !failed.length;
      const words = ok ? (warned.length ? `Passed, with ${warned.length} warning${warned.length > 1 ? "s" : ""}` : "Passed")
        : `Failed: ${failed.length} check${failed.length > 1 ? "s" : ""} did not pass`;
      replace(verdict,
        h("h2", {}, "Result"),
        h("p", { class: `checks-summary ${ok ? "pass" : "fail"}`, "data-testid": "verdict-text" }, words),
        h("p", {}, `The bias follows a curve of order ${r.order} over ${r.range_c[0].toFixed(1)} to ${r.range_c[1].toFixed(1)} \u00b0C. `,
          p.calibration_id ? h("a", { href: `#/calibrations/${p.calibration_id}`, "data-testid": "calibration-link" },
            `Open the stored calibration (#${p.calibration_id})`) : null,
          " \u2013 a supervisor approves it there; PX4 and ArduPilot files are exported from it."),
        h("ul", { class: "checks" }, r.checks.map((c) => h("li", { class: `check ${c.passed ? "pass" : c.severity === "warning" ? "warn" : "fail"}` },
          h("span", { class: "mark", "aria-hidden": "true" }, c.passed ? "\u2713" : c.severity === "warning" ? "!" : "\u2717"),
          h("span", { class: "title" }, CHECK_TEXT[c.name] || c.name),
          // the measured figures behind a disclosure, open for a check that did not pass
          h("details", { class: "detail", open: !c.passed }, h("summary", {}, "figures"), c.detail)))));
    }

    function drawSteps(p) {
      const byIndex = Object.fromEntries((p.thermal.points || []).map((pt) => [pt.step, pt]));
      const word = { accepted: "captured", failed: "failed", captured: "captured", todo: "to do" };
      replace(steps, h("h2", {}, "Temperatures of the run"),
        h("div", { class: "table-wrap" }, h("table", { "data-testid": "steps" },
          h("thead", {}, h("tr", {}, h("th", {}, "#"), h("th", {}, "Temperature"), h("th", {}, "Status"), h("th", {}, "Unit measured"))),
          h("tbody", {}, p.steps.map((s) => {
            const now = s.index === p.step.index && ["positioning", "capturing"].includes(p.state);
            const pt = byIndex[s.index];
            return h("tr", { class: now ? "th-now" : "" },
              h("td", {}, String(s.index + 1)), h("td", {}, s.label),
              h("td", {}, now ? (p.state === "capturing" ? "capturing now" : "in progress") : word[s.status] || s.status,
                s.attempts > 1 ? ` (${s.attempts} attempts)` : ""),
              h("td", {}, pt ? deg(pt.temperature_c) : "\u2013"));
          })))));
    }

    function show(p) {
      proc = p;
      replace(crumbs, breadcrumbs([["Thermal", "#/thermal"], [`Unit ${p.unit}`, `#/units/${enc(p.unit)}`], [`Run #${p.id}`]]));
      drawStatus(p);
      drawVerdict(p);
      drawSteps(p);
      const trace = (p.live && p.live.trace) || null;
      const key = trace ? `${trace.t.length}:${trace.t[trace.t.length - 1]}` : "";
      if (trace && key !== lastTrace) { lastTrace = key; temperatureFigure(tempBox, trace); }
      const points = (p.thermal && p.thermal.points) || [];
      const pkey = `${points.length}:${p.result ? "r" : ""}`;
      if (pkey !== lastPoints) {
        lastPoints = pkey;
        biasFigure(accelBox, "accel", points, p.result);
        biasFigure(gyroBox, "gyro", points, p.result);
      }
    }

    // One look at the run (poll.js): every POLL_MS.thermal while it runs, rarely once it ended;
    // a server that does not answer is looked at again with the shared backoff.
    async function look() {
      const p = await api.procedure(id, {}, { signal: ctx.signal });
      if (!ctx.isCurrent()) return STOP;
      if (p.kind !== "thermal") { location.hash = `#/procedures/${p.id}`; return STOP; }
      show(p);
      replace(notices);
      const active = !proc || !["done", "aborted"].includes(proc.state);
      return active ? POLL_MS.thermal : POLL_MS.thermalIdle;
    }
    function readFailed(err) {
      replace(notices, err.status === 404 ? h("div", { class: "notice notice-error", role: "alert" }, `There is no run #${id}.`)
        : errorNotice(err, { context: "Reading the run" }));
    }
    await poll(look, { ctx, intervalMs: POLL_MS.thermal, maxMisses: Infinity, retry: (err) => err.status !== 404,
      onMiss: readFailed, onError: readFailed }).ready;
  },
};

export default {
  path: "/thermal",
  section: "thermal",
  nav: { label: "Thermal", href: "#/thermal", order: 21 },
  title: "Thermal calibration",
  render: renderStart,
};
