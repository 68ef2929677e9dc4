// Noise analyses (issue 5): #/noise runs one on a static record file, #/noise/<id>
// shows it.
//
// The form reads a CSV as `imulab capture` writes it (t,ax,ay,az,gx,gy,gz) or
// six columns ax..gz, in the browser, and posts the samples to
// POST /api/units/{serial}/noise-analyses. A short record comes back analysed
// (201); a long one is queued (202) and the page shows the job's progress,
// polling GET /api/noise-analyses/{id} every 0.5 s, until it is done.
//
// The analysis page: the Allan deviation of the six sensors with the fitted
// noise lines and confidence bands (plots/allan.js), the noise terms in the
// units people read (deg/sqrt(h), deg/h, m/s/sqrt(h), mg) with their 1 sigma or,
// where the record is too short, the record length the term needs; the grade
// criterion by criterion, the predicted free-inertial drift beside the study's
// published table, and the Kalibr imu.yaml export.

import { api, ApiError, saveBlob } from "../api.js";
import { h, replace, table, loading } from "../dom.js";
import { AXES, dateTime, decimalsForValue, durationText, fixed, humanize, num, qty } from "../format.js";
import { href } from "../router.js";
import { allanFigure, PANEL } from "../plots/allan.js";
import { badge } from "../widgets/badges.js";
import { figure } from "../widgets/figure.js";
import { errorNotice, plainWithDetails } from "../widgets/notice.js";
import { breadcrumbs, card, pageHead } from "../widgets/page.js";
import { propsCard, summaryItem } from "../widgets/props.js";
import { fieldLabel } from "../plain.js";

import { POLL_MS } from "../constants.js";
import { poll, STOP } from "../poll.js";
import { FileFormatError, imuRecord, meanAccelNorm, parseDelimited, readText, roundedRate, timing } from "../record-file.js";

// Once defined here; re-exported for the pages that still import them from this module.
export { FileFormatError, parseDelimited, readText, roundedRate, timing };
export { durationText };

/** Results the form already holds (the POST's answer), handed to the analysis page so it need not ask again. */
const handoff = new Map();

// ---- small formatting -------------------------------------------------------


/** "364 s (6.1 min)": a record length as seconds and in readable units. */
function recordLength(s) {
  const whole = `${Math.ceil(s).toLocaleString("en-US")} s`;
  return s < 120 ? whole : `${whole} (${durationText(s)})`;
}

/** A distance in readable units, 3 significant digits: 2.36 mm, 91.4 cm, 143 m, 24,600 km. */
export function distanceText(m) {
  if (!Number.isFinite(m)) return "\u2013";
  const p = (v) => Number(v.toPrecision(3)).toLocaleString("en-US", { maximumFractionDigits: 6 });
  const a = Math.abs(m);
  if (a < 0.01) return `${p(m * 1000)} mm`;
  if (a < 1) return `${p(m * 100)} cm`;
  if (a < 1000) return `${p(m)} m`;
  return `${p(m / 1000)} km`;
}

/** "deg/sqrt(h)" -> "deg/\u221ah". */
export function unitText(u) {
  return String(u || "").replace(/sqrt\(([^)]+)\)/g, "\u221a$1").replace(/\^2/g, "\u00b2");
}

/** A short number, `digits` significant digits without trailing zeros (taus, bounds). */
function short(v, digits = 3) {
  return Number.isFinite(v) ? num(Number(v.toPrecision(digits))) : "\u2013";
}

/** `digits` significant digits, trailing zeros kept (1.80, 0.0470, 28.3, 1100): a measured value. */
function sig(v, digits = 3) {
  if (!Number.isFinite(v)) return "\u2013";
  const r = Number(v.toPrecision(digits));
  return fixed(r, decimalsForValue(r, digits));
}

function gradeBadge(grade, attrs = {}) {
  if (!grade) return badge("not graded", "neutral", { "data-testid": "grade", ...attrs });
  const below = grade.startsWith("below");
  return badge(`${humanize(grade)}${below ? "" : " grade"}`, below ? "fail" : "approved", { "data-testid": "grade", ...attrs });
}

// ---- the form (#/noise) --------------------------------------------------------

function runForm(ctx) {
  const unitSelect = h("select", { id: "noise-unit", name: "unit", required: true, "aria-describedby": "noise-unit-error" },
    h("option", { value: "" }, "Loading units\u2026"));
  const unitError = h("div", { id: "noise-unit-error", class: "field-error", "aria-live": "polite" });
  const file = h("input", { id: "noise-file", name: "file", type: "file", accept: ".csv,.txt,.tsv,text/csv,text/plain",
    "aria-describedby": "noise-file-info" });
  const fileInfo = h("div", { id: "noise-file-info", class: "nz-file-info", "aria-live": "polite", "data-testid": "file-info" },
    h("span", { class: "muted small" }, "CSV with a header t,ax,ay,az,gx,gy,gz (as ", h("code", {}, "imulab capture"),
      " writes it) or six columns ax..gz. The unit must stay still for the whole record."));
  const rate = h("input", { id: "noise-rate", name: "rate_hz", type: "number", min: "0", step: "any", required: true,
    inputmode: "decimal", placeholder: "Hz", "aria-describedby": "noise-rate-error" });
  const rateError = h("div", { id: "noise-rate-error", class: "field-error", "aria-live": "polite" });
  const accelUnits = h("select", { id: "noise-accel-units", name: "accel_units" },
    h("option", { value: "m/s^2" }, "m/s\u00b2"), h("option", { value: "g" }, "g"));
  const gyroUnits = h("select", { id: "noise-gyro-units", name: "gyro_units" },
    h("option", { value: "rad/s" }, "rad/s"), h("option", { value: "deg/s" }, "deg/s"));
  const perDecade = h("input", { id: "noise-per-decade", name: "per_decade", type: "number", min: "3", max: "50", step: "1", value: "10" });
  const submit = h("button", { type: "submit", class: "button button-primary", "data-testid": "run-analysis", disabled: true }, "Run analysis");
  const status = h("div", { "aria-live": "polite", "data-testid": "run-status" });

  let record = null;

  api.units({ signal: ctx.signal }).then((units) => {
    if (!ctx.isCurrent()) return;
    if (!units.length) {
      replace(unitSelect, h("option", { value: "" }, "No units registered"));
      replace(unitError, "Register the unit first on the ", h("a", { href: "#/units" }, "Units"), " page.");
      return;
    }
    replace(unitSelect, h("option", { value: "" }, "Choose a unit\u2026"),
      units.map((u) => h("option", { value: u.serial }, `${u.serial} \u00b7 ${u.model}`)));
    if (units.length === 1) unitSelect.value = units[0].serial;
    update();
  }).catch((err) => {
    if (err.name === "AbortError" || !ctx.isCurrent() || err.status === 401) return;
    replace(unitError, errorNotice(err, { context: "Loading the units" }));
  });

  function update() {
    submit.disabled = !(record && unitSelect.value);
  }

  async function onFile() {
    record = null;
    update();
    replace(status);
    const f = file.files && file.files[0];
    if (!f) return;
    replace(fileInfo, loading(`Reading ${f.name}`));
    let rec;
    let tm;
    try {
      rec = imuRecord(parseDelimited(await readText(f)));
      tm = timing(rec.t);
    } catch (err) {
      if (!ctx.isCurrent()) return;
      replace(fileInfo, h("div", { class: "notice notice-error", role: "alert", "data-testid": "file-error" },
        h("strong", {}, `${f.name} could not be used`), h("div", {}, err.message)));
      return;
    }
    if (!ctx.isCurrent()) return;
    record = rec;
    const warnings = [];
    if (tm && Number.isFinite(tm.rateHz)) {
      rate.value = String(roundedRate(tm.rateHz));
      if (tm.gaps) warnings.push(`${tm.gaps} gap${tm.gaps === 1 ? "" : "s"} in ${rec.tName} (largest ${short(tm.largestGapS)} s): `
        + "the analysis assumes evenly spaced samples; retake the record if the gaps are long");
      if (tm.backwards) warnings.push(`${rec.tName} goes backwards ${tm.backwards} time${tm.backwards === 1 ? "" : "s"} (a timer restart?)`);
    }
    const norm = meanAccelNorm(rec);
    // At rest |a| is gravity: about 9.8 in m/s^2, about 1 in g.
    if (norm > 0.5 && norm < 1.5) accelUnits.value = "g";
    else if (norm > 5 && norm < 15) accelUnits.value = "m/s^2";
    else warnings.push(`mean |a| is ${sig(norm)}, neither about 9.81 (m/s\u00b2) nor 1 (g): check the columns and units, and that the unit was at rest`);
    const fs = Number(rate.value);
    const dur = fs > 0 ? rec.n / fs : NaN;
    replace(fileInfo,
      h("div", { class: "nz-file-summary" },
        h("strong", {}, f.name), " \u00b7 ", `${rec.n.toLocaleString("en-US")} samples`,
        Number.isFinite(dur) ? ` \u00b7 ${durationText(dur)} at ${num(fs)} Hz` : "",
        h("div", { class: "muted small" }, `Columns ${[rec.tName, ...rec.names].filter(Boolean).join(", ")}`,
          tm ? ` \u00b7 rate from the ${rec.tName} column` : " \u00b7 no time column: enter the sample rate",
          ` \u00b7 mean |a| = ${sig(norm, 4)} (${accelUnits.value === "g" ? "g" : "m/s\u00b2"} chosen)`)),
      warnings.map((w) => h("div", { class: "notice notice-warn small" }, w)));
    update();
  }

  async function onSubmit(event) {
    event.preventDefault();
    replace(rateError); replace(unitError); replace(status);
    const serial = unitSelect.value;
    const fs = Number(rate.value);
    if (!serial) { replace(unitError, "Choose the unit the record comes from."); unitSelect.focus(); return; }
    if (!record) { replace(status, h("p", { class: "field-error" }, "Choose a record file first.")); file.focus(); return; }
    if (!(fs > 0)) { replace(rateError, "Enter the sample rate in Hz (e.g. 100)."); rate.setAttribute("aria-invalid", "true"); rate.focus(); return; }
    rate.removeAttribute("aria-invalid");
    const samples = new Array(record.n);
    const ch = record.channels;
    for (let i = 0; i < record.n; i++) samples[i] = [ch[0][i], ch[1][i], ch[2][i], ch[3][i], ch[4][i], ch[5][i]];
    const body = { rate_hz: fs, accel_units: accelUnits.value, gyro_units: gyroUnits.value, samples,
      per_decade: Math.round(Number(perDecade.value) || 10) };
    submit.disabled = true;
    replace(status, h("p", { class: "loading", role: "status" }, `Sending ${record.n.toLocaleString("en-US")} samples\u2026`));
    try {
      const res = await api.startNoiseAnalysis(serial, body, { signal: ctx.signal });
      handoff.set(String(res.id), res);
      location.hash = href("/noise", String(res.id));
    } catch (err) {
      if (err.name === "AbortError" || !ctx.isCurrent() || (err instanceof ApiError && err.status === 401)) return;
      const fieldBox = { rate_hz: rateError, accel_units: status, gyro_units: status };
      const fields = err instanceof ApiError ? err.fieldErrors : [];
      if (fields.length === 1 && fieldBox[fields[0].field] === rateError) replace(rateError, fields[0].msg);
      else replace(status, errorNotice(err, { context: "Running the analysis" }));
      update();
    }
  }

  file.addEventListener("change", onFile);
  unitSelect.addEventListener("change", update);
  rate.addEventListener("input", () => rate.removeAttribute("aria-invalid"));

  return h("form", { class: "noise-form", novalidate: true, onSubmit, "aria-label": "Run a noise analysis" },
    h("div", { class: "nz-grid" },
      h("div", { class: "span-2" }, h("label", { for: "noise-unit" }, "Unit"), unitSelect, unitError),
      h("div", { class: "full" }, h("label", { for: "noise-file" }, "Static record (CSV)"), file, fileInfo),
      h("div", {}, h("label", { for: "noise-rate" }, "Sample rate (Hz)"), rate, rateError),
      h("div", {}, h("label", { for: "noise-accel-units" }, "Accelerometer units"), accelUnits),
      h("div", {}, h("label", { for: "noise-gyro-units" }, "Gyro units"), gyroUnits),
      h("div", {}, h("label", { for: "noise-per-decade", title: "Cluster times per decade of the Allan deviation" }, "Taus per decade"), perDecade),
      h("div", { class: "full form-actions end" }, submit)),
    status);
}

function openForm() {
  const input = h("input", { id: "noise-open-id", type: "number", min: "1", step: "1", inputmode: "numeric", placeholder: "e.g. 12" });
  return h("form", { class: "nz-inline-form", "aria-label": "Open a noise analysis",
    onSubmit: (e) => { e.preventDefault(); const v = input.value.trim(); if (/^\d+$/.test(v)) location.hash = href("/noise", v); else input.focus(); } },
    h("div", {}, h("label", { for: "noise-open-id" }, "Analysis number"), input),
    h("button", { type: "submit", class: "button" }, "Open"));
}

/** A unit's past analyses, newest first: type (or scan) the serial. */
function pastAnalyses(ctx) {
  const input = h("input", { id: "noise-past-serial", autocomplete: "off", spellcheck: "false", placeholder: "unit serial" });
  const out = h("div", { "aria-live": "polite", "data-testid": "past-analyses" });
  async function show(e) {
    e.preventDefault();
    const serial = input.value.trim();
    if (!serial) { input.focus(); return; }
    replace(out, loading(`Loading the analyses of ${serial}`));
    let rows;
    try {
      rows = await api.noiseAnalyses(serial, { signal: ctx.signal });
    } catch (err) {
      if (err.name === "AbortError" || !ctx.isCurrent() || (err instanceof ApiError && err.status === 401)) return;
      replace(out, err instanceof ApiError && err.status === 404
        ? h("p", { class: "field-error" }, `No unit ${serial} is registered.`)
        : errorNotice(err, { context: "Loading the analyses" }));
      return;
    }
    if (!ctx.isCurrent()) return;
    replace(out, rows.length
      ? table({
        testid: "past-analyses-table",
        head: ["Analysis", "Record", "Grade", "Status", "Date"].map((t) => h("th", { scope: "col" }, t)),
        rows: rows.map((r) => h("tr", { "data-analysis": r.id },
          h("th", { scope: "row" }, h("a", { href: href("/noise", String(r.id)) }, `#${r.id}`)),
          h("td", {}, `${recordLength(r.duration_s)} at ${num(r.rate_hz)} Hz`),
          h("td", {}, r.grade ? gradeBadge(r.grade) : "\u2013"),
          h("td", {}, humanize(r.status)),
          h("td", {}, dateTime(r.created_at)))),
      })
      : h("p", { class: "empty" }, `No noise analyses of ${serial} yet.`));
  }
  return h("div", {},
    h("form", { class: "nz-inline-form", "aria-label": "A unit's noise analyses", onSubmit: show },
      h("div", {}, h("label", { for: "noise-past-serial" }, "Unit serial"), input),
      h("button", { type: "submit", class: "button" }, "Show")),
    out);
}

const noiseForm = {
  path: "/noise",
  section: "noise",
  nav: { label: "Noise", href: "#/noise", order: 30 },
  title: () => "Noise analysis",
  async render(outlet, params, ctx) {
    replace(outlet,
      pageHead({ title: "Noise analysis", meta: "Allan deviation, noise terms, grade and predicted drift of a static record." }),
      h("div", { class: "grid grid-main" },
        card("Run an analysis", runForm(ctx), { testid: "run" }),
        h("div", { class: "stack" },
          card("Taking the record", h("ul", { class: "nz-list small" },
            h("li", {}, "Unit at rest on a stable, vibration-free surface, temperature settled; nothing else may move it."),
            h("li", {}, "White noise (ARW, VRW) shows within minutes; bias instability and random walk need tens of minutes "
              + "to hours. For each term the analysis says how long a record it needs."),
            h("li", {}, "Long records run as a background job on the server with a progress bar; the result stays at its own address."),
            h("li", {}, "The file is read in this browser and its samples are sent as they are; the server stores them with the result.")),
            { testid: "help" }),
          card("Past analyses", [pastAnalyses(ctx), openForm()], { testid: "past" }))));
  },
};

// ---- the analysis (#/noise/<id>) ----------------------------------------------

function jobBox(res) {
  const pct = Math.round((res.progress || 0) * 100);
  const bar = h("div", { class: "nz-progress-bar" });
  bar.style.width = `${Math.max(pct, res.status === "running" ? 3 : 0)}%`;
  const state = res.status === "queued" ? "Queued: waiting for the background worker" : `Running: ${pct} %`;
  const dur = res.rate_hz ? res.n_samples / res.rate_hz : NaN;
  return h("div", { class: `nz-job nz-job-${res.status}`, "data-testid": "job-progress", "data-status": res.status },
    h("div", { class: "nz-job-head" },
      h("strong", {}, `Analysing ${Number(res.n_samples || 0).toLocaleString("en-US")} samples`,
        Number.isFinite(dur) ? ` (${durationText(dur)} at ${num(res.rate_hz)} Hz)` : ""),
      h("span", { class: "nz-job-state" }, state)),
    h("div", { class: "nz-progress", role: "progressbar", "aria-valuemin": "0", "aria-valuemax": "100", "aria-valuenow": String(pct),
      "aria-label": "Noise analysis progress" }, bar),
    h("p", { class: "muted small" }, "The job runs on the server; this page checks every 0.5 s. You may leave and come back to this address."));
}

function kalibrButton(res, ctx) {
  const button = h("button", { type: "button", class: "button button-primary", "data-testid": "export-kalibr",
    title: "Continuous-time noise densities of the worst axis, as Kalibr's imu.yaml expects" }, "Export the noise file for Kalibr");
  const status = h("div", { class: "export-status small", "aria-live": "polite" });
  button.addEventListener("click", async () => {
    button.disabled = true;
    replace(status, "Preparing\u2026");
    try {
      const { blob, filename: name } = await api.noiseExport(res.id, "kalibr", `${res.unit}-imu.yaml`, { signal: ctx.signal });
      saveBlob(blob, name);
      replace(status, `Saved ${name}`);
    } catch (err) {
      if (err.name === "AbortError" || (err instanceof ApiError && err.status === 401)) return;
      replace(status, errorNotice(err, { context: "Export" }));
    } finally {
      button.disabled = false;
    }
  });
  return [button, status];
}

const TERM_ROWS = {
  gyro: [
    ["arw", "Angle random walk (ARW)", "N", "\u2212\u00bd", "\u03c4 = 1 s"],
    ["bias_instability", "Bias instability", "B", "0", "minimum / 0.664"],
    ["random_walk", "Rate random walk", "K", "+\u00bd", "\u03c4 = 3 s"],
    ["quantization", "Quantization", "Q", "\u22121", "\u03c4 = \u221a3 s"],
  ],
  accel: [
    ["vrw", "Velocity random walk (VRW)", "N", "\u2212\u00bd", "\u03c4 = 1 s"],
    ["bias_instability", "Bias instability", "B", "0", "minimum / 0.664"],
    ["random_walk", "Acceleration random walk", "K", "+\u00bd", "\u03c4 = 3 s"],
    ["quantization", "Quantization", "Q", "\u22121", "\u03c4 = \u221a3 s"],
  ],
};
const SENSOR_LABEL = { gyro: "Gyroscopes", accel: "Accelerometers" };

function paramCell(p, testid) {
  if (!p) return h("td", { class: "num muted" }, "\u2013");
  if (p.supported && p.display_value != null) {
    const fit = Array.isArray(p.fit_tau_s) ? `\u03c4 ${short(p.fit_tau_s[0], 2)}\u2013${short(p.fit_tau_s[1], 2)} s` : null;
    return h("td", { class: "num param", title: p.detail },
      qty(p.display_value, p.display_sigma, { testid }),
      h("span", { class: "fit-quality" }, [fit, p.n_points ? `${p.n_points} pts` : null,
        Number.isFinite(p.chi2_per_point) ? `\u03c7\u00b2/pt ${fixed(p.chi2_per_point, p.chi2_per_point < 10 ? 2 : 0)}` : null]
        .filter(Boolean).join(" \u00b7 ")));
  }
  const bound = p.display_upper_bound != null ? `\u2264 ${short(p.display_upper_bound, 2)}` : null;
  if (p.flag === "too_short") {
    return h("td", { class: "num param unresolved", title: p.detail, "data-testid": testid, "data-flag": p.flag },
      h("span", { class: "unresolved-label" }, "not resolved"),
      h("span", { class: "needs" }, p.needs_record_s != null ? `needs ${recordLength(p.needs_record_s)} of record` : "record too short"),
      bound ? h("span", { class: "fit-quality" }, bound) : null);
  }
  return h("td", { class: "num param not-identified", title: p.detail, "data-testid": testid, "data-flag": p.flag || "" },
    h("span", { class: "unresolved-label" }, p.flag === "not_identified" ? "not identified" : "\u2013"),
    bound ? h("span", { class: "fit-quality" }, bound) : null);
}

function parametersCard(res) {
  const params = res.parameters || [];
  const find = (sensor, axis, name) => params.find((p) => p.sensor === sensor && p.axis === axis && p.name === name);
  const bodies = ["gyro", "accel"].map((sensor) => h("tbody", {},
    h("tr", { class: "group-row" }, h("th", { scope: "rowgroup", colspan: "6" }, SENSOR_LABEL[sensor])),
    TERM_ROWS[sensor].map(([name, label, sym, slope, read]) => {
      const unit = find(sensor, "x", name)?.display_unit || res.display?.units?.[sensor]?.[name] || "";
      return h("tr", { "data-term": `${sensor}-${name}` },
        h("th", { scope: "row" }, label, " ", h("span", { class: "sym" }, sym),
          h("div", { class: "muted small" }, `slope ${slope} \u00b7 read at ${read}`)),
        h("td", { class: "unit-cell" }, unitText(unit)),
        AXES.map((a) => paramCell(find(sensor, a, name), `param-${sensor}-${name}-${a}`)));
    })));
  return card("Noise terms", [
    h("div", { class: "table-wrap" }, h("table", { class: "noise-params", "data-testid": "parameters-table" },
      h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "Term"), h("th", { scope: "col" }, "Unit"),
        AXES.map((a) => h("th", { scope: "col", class: "num" }, `${a} axis`)))),
      bodies)),
    h("p", { class: "figure-note" },
      "Value \u00b1 1\u03c3 (an upper bound on the statistical error: overlapping clusters share data). Under each value: the taus "
      + "the line was fitted over, the points used and \u03c7\u00b2 per point (about 1 when the line fits within the points' noise). "
      + "\u201cNot resolved\u201d: the record is too short to show the term; the bound says it is at most that, and the length "
      + "is the record that would resolve it. Hover a cell for the analysis' own account."),
  ], { hint: "worst axis feeds the grade", testid: "parameters" });
}

const CRITERION_LABEL = {
  accel_bias: "Accel bias instability",
  vrw: "Velocity random walk",
  gyro_bias: "Gyro bias instability",
  arw: "Angle random walk",
};
const GRADE_ORDER = ["navigation", "tactical", "industrial", "commercial"];

function gradeCard(res) {
  const cls = res.classification || {};
  const inputs = res.grade_inputs || {};
  const limiting = new Set(cls.limiting || []);
  const rows = (cls.criteria || []).map((c) => {
    const bound = inputs[`${c.criterion}_is_upper_bound`];
    const met = c.grade;
    const k = GRADE_ORDER.indexOf(met);
    // The next better grade and its limit (none above navigation; "below commercial" aims at commercial).
    const next = met && !GRADE_ORDER.includes(met) ? "commercial" : k > 0 ? GRADE_ORDER[k - 1] : null;
    const limit = (g) => (c.limits_display?.[g] != null ? `\u2264 ${c.limits_display[g]}` : "\u2013");
    const all = GRADE_ORDER.map((g) => `${g} \u2264 ${c.limits_display?.[g]}`).join(", ");
    return h("tr", { "data-criterion": c.criterion, class: limiting.has(c.criterion) ? "limiting" : undefined, title: `${c.detail}\nlimits (${unitText(c.unit)}): ${all}` },
      h("th", { scope: "row" }, CRITERION_LABEL[c.criterion] || humanize(c.criterion),
        limiting.has(c.criterion) ? h("span", { class: "badge badge-warn limiting-badge", title: "this criterion sets the unit's grade" }, "sets grade") : null),
      h("td", { class: "num", "data-testid": `criterion-${c.criterion}` },
        c.value_display == null ? h("span", { class: "muted" }, "not measured")
          : [h("span", { class: "mono" }, `${bound ? "\u2264 " : ""}${sig(c.value_display)}`), h("span", { class: "unit" }, unitText(c.unit))]),
      h("td", {}, met ? h("span", { class: `grade-chip grade-${met.replace(/\s+/g, "-")}` }, humanize(met)) : h("span", { class: "muted" }, "\u2013")),
      h("td", { class: "num limit met" }, met && GRADE_ORDER.includes(met) ? limit(met) : "\u2013"),
      h("td", { class: "num limit" }, next ? [h("span", { class: "next-grade" }, humanize(next)), " ", limit(next)] : h("span", { class: "muted" }, "best grade")));
  });
  const anyBound = ["accel_bias", "vrw", "gyro_bias", "arw"].some((k) => inputs[`${k}_is_upper_bound`]);
  return card("Grade", [
    h("div", { class: "grade-head" }, gradeBadge(res.grade, { class: "badge badge-approved grade-big" }),
      limiting.size ? h("span", { class: "muted" }, `set by ${[...limiting].map((k) => (CRITERION_LABEL[k] || k).toLowerCase()).join(" and ")}`) : null),
    h("div", { class: "table-wrap" }, h("table", { class: "noise-grades", "data-testid": "grade-table" },
      h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "Criterion (worst axis)"), h("th", { scope: "col", class: "num" }, "This unit"),
        h("th", { scope: "col" }, "Meets"), h("th", { scope: "col", class: "num" }, "Its limit"), h("th", { scope: "col", class: "num" }, "Next grade needs"))),
      h("tbody", {}, rows))),
    h("p", { class: "figure-note" },
      "Each criterion gets the best of the study's four grades whose limit it meets (hover a row for all four "
      + "limits); the unit's grade is the worst of them. Bias = in-run bias instability B (calibration removes the constant bias).",
      anyBound ? " \u201c\u2264\u201d: the record does not resolve that figure and its upper bound was used, so the grade is pessimistic." : ""),
  ], { hint: "worst axis per criterion", testid: "grade-card" });
}

// The study's free-inertial table, as published (docs/method.md §2; imulab.core.grades.PUBLISHED_POSITION_ERROR_M).
const PUBLISHED_DRIFT = {
  navigation: ["<1 mm", "1 mm", "50 cm", "100 m", "10 km"],
  tactical: ["1 mm", "8 cm", "5 m", "2 km", "400 km"],
  industrial: ["6 mm", "70 cm", "40 m", "20 km", "3,900 km"],
  commercial: ["6 cm", "6.5 m", "400 m", "200 km", "39,000 km"],
};
const TIME_LABEL = { 1: "1 s", 10: "10 s", 60: "60 s", 600: "10 min", 3600: "1 h" };

function driftCard(res) {
  const times = res.drift_times_s || [];
  const drift = res.predicted_drift_m || [];
  const published = times.length === 5 && times.every((t, i) => t === [1, 10, 60, 600, 3600][i]);
  const grade = res.grade;
  // Laid out as the study's table: one row per grade, one column per time.
  const rows = [h("tr", { class: "own" },
    h("th", { scope: "row" }, "This unit"),
    times.map((t, i) => h("td", { class: "num strong", "data-testid": `drift-${t}`, title: `${drift[i]} m` }, distanceText(drift[i]))))];
  if (published) {
    rows.push(h("tr", { class: "group-row" }, h("th", { scope: "rowgroup", colspan: String(times.length + 1) }, "The study's table, as published")));
    for (const g of GRADE_ORDER) {
      rows.push(h("tr", { class: g === grade ? "own-grade" : "study" },
        h("th", { scope: "row", title: g === grade ? "this unit's grade" : undefined }, humanize(g)),
        PUBLISHED_DRIFT[g].map((v) => h("td", { class: "num" }, v))));
    }
  }
  return card("Predicted drift", [
    h("div", { class: "table-wrap" }, h("table", { class: "noise-drift", "data-testid": "drift-table" },
      h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "After"), times.map((t) => h("th", { scope: "col", class: "num" }, TIME_LABEL[t] || durationText(t))))),
      h("tbody", {}, rows))),
    h("p", { class: "figure-note" },
      "Free-inertial horizontal position error without any aiding, from the worst axis' bias instability and white noise "
      + "(bias terms worst case, noise terms 1\u03c3, added: the reading the study's table follows). Highlighted: the study's "
      + "row for this unit's grade. The study's navigation row is not consistent with the others."),
  ], { hint: "free inertial, no aiding", testid: "drift" });
}

function flagsCard(res) {
  const flags = res.flags || [];
  const notes = res.notes || [];
  return card("Record length and notes", [
    flags.length
      ? h("details", { class: "flags", "data-testid": "flags" },
        h("summary", {}, h("span", { class: "badge badge-warn" }, `${flags.length}`),
          ` term${flags.length === 1 ? "" : "s"} the record does not resolve`, h("span", { class: "muted" }, " \u00b7 show")),
        h("ul", { class: "flag-list" }, flags.map((f) => h("li", {}, h("code", {}, humanize(f.subject || f.name)), " ", f.detail))))
      : h("p", { class: "notice notice-ok small" }, "The record resolves every term the analysis looks for."),
    notes.length ? h("ul", { class: "nz-list small" }, notes.map((n) => h("li", {}, n))) : null,
  ], { testid: "notes" });
}

function recordCard(res) {
  const taus = res.taus || [];
  return propsCard("Record", [
    ["Unit", h("a", { href: href("/units", res.unit), class: "mono" }, res.unit)],
    ["Samples", Number(res.n_samples).toLocaleString("en-US")],
    ["Sample rate", `${num(res.rate_hz)} Hz`],
    ["Duration", `${durationText(res.duration_s ?? res.n_samples / res.rate_hz)}`],
    taus.length ? ["Cluster times", `${taus.length} from ${short(taus[0])} s to ${short(taus[taus.length - 1])} s`] : null,
    ["Stored capture", res.capture_id != null ? `#${res.capture_id}` : "\u2013"],
    ["Analysed by", res.created_by || "\u2013"],
    ["Finished", dateTime(res.finished_at)],
  ], { testid: "record" });
}

function worstParam(res, sensor, name) {
  const c = (res.classification?.criteria || []).find((k) => k.criterion === name);
  if (!c || c.value_display == null) return "\u2013";
  const bound = res.grade_inputs?.[`${name}_is_upper_bound`];
  return `${bound ? "\u2264 " : ""}${sig(c.value_display)} ${unitText(c.unit)}`;
}

function summaryStrip(res) {
  const drift = res.predicted_drift_m || [];
  const i60 = (res.drift_times_s || []).indexOf(60);
  return h("div", { class: "summary" },
    summaryItem("Grade", res.grade ? humanize(res.grade) : "not graded", "summary-grade"),
    summaryItem("ARW (worst)", worstParam(res, "gyro", "arw"), "summary-arw"),
    summaryItem("Gyro bias instab.", worstParam(res, "gyro", "gyro_bias"), "summary-gyro-bias"),
    summaryItem("VRW (worst)", worstParam(res, "accel", "vrw"), "summary-vrw"),
    summaryItem("Accel bias instab.", worstParam(res, "accel", "accel_bias"), "summary-accel-bias"),
    summaryItem("Record", durationText(res.duration_s ?? res.n_samples / res.rate_hz), "summary-record"),
    i60 >= 0 ? summaryItem("Drift after 60 s", distanceText(drift[i60]), "summary-drift") : null);
}

function allanCard(res, ctx) {
  const fig = figure(ctx, {
    id: "allan-figure", testid: "allan-figure", className: "figure figure-allan",
    label: "Allan deviation of the three accelerometers and three gyros against cluster time, with the fitted noise lines",
    filename: `${res.unit}-noise-${res.id}-allan`,
    build: (el) => allanFigure(res, { narrow: el.clientWidth > 0 && el.clientWidth < 760 }),
  });
  return card("Allan deviation", [fig,
    h("p", { class: "figure-note" },
      `Overlapping Allan deviation per axis (accelerometers in ${PANEL.accel.unit}, gyros in ${PANEL.gyro.unit}); the shaded `
      + "band is its 1\u03c3 confidence interval from the equivalent degrees of freedom. Broken lines: the noise terms the "
      + "analysis fitted, with their slopes (\u22121 quantization, \u2212\u00bd white noise, 0 bias instability, +\u00bd random "
      + "walk); an open circle marks where each is read. Click a legend entry to hide it; drag to zoom.")],
  { hint: "log-log, 1\u03c3 band", testid: "allan" });
}

function renderResult(body, res, ctx) {
  const dur = res.duration_s ?? res.n_samples / res.rate_hz;
  replace(body,
    pageHead({
      title: `Noise analysis #${res.id}`,
      badges: [gradeBadge(res.grade)],
      meta: ["Unit ", h("a", { href: href("/units", res.unit), class: "mono" }, res.unit),
        ` \u00b7 ${Number(res.n_samples).toLocaleString("en-US")} samples at ${num(res.rate_hz)} Hz (${durationText(dur)}) \u00b7 by ${res.created_by} \u00b7 `,
        dateTime(res.created_at)],
      actions: kalibrButton(res, ctx),
    }),
    summaryStrip(res),
    allanCard(res, ctx),
    h("div", { class: "section" }, parametersCard(res)),
    h("div", { class: "grid grid-2 grid-wide section" }, gradeCard(res), driftCard(res)),
    h("div", { class: "grid grid-2 grid-wide section" }, flagsCard(res), recordCard(res)));
}

function renderFailed(body, res) {
  const e = res.error || {};
  replace(body,
    pageHead({ title: `Noise analysis #${res.id}`, badges: [badge("failed", "fail", { "data-testid": "job-status" })],
      meta: ["Unit ", h("a", { href: href("/units", res.unit), class: "mono" }, res.unit)] }),
    h("div", { class: "notice notice-error", role: "alert", "data-testid": "error" },
      h("strong", {}, "The analysis failed"),
      h("div", {}, e.field ? [h("span", { class: "field" }, fieldLabel(e.field)), ": "] : null,
        e.message ? plainWithDetails(e.message) : "no reason was recorded"),
      h("div", { class: "form-actions" }, h("a", { class: "button", href: "#/noise" }, "Run another analysis"))));
}

const noiseAnalysis = {
  path: "/noise/:id",
  section: "noise",
  title: (p) => `Noise analysis ${p.id}`,
  async render(outlet, { id }, ctx) {
    const crumbs = h("div", {}, breadcrumbs([["Noise", "#/noise"], [`Analysis ${id}`]]));
    const body = h("div", {}, loading(`Loading noise analysis ${id}`));
    replace(outlet, crumbs, body);
    const show = (res) => {
      replace(crumbs, breadcrumbs([["Units", "#/units"], [res.unit, href("/units", res.unit)], [`Noise analysis #${res.id}`]]));
      if (res.status === "done") { renderResult(body, res, ctx); return true; }
      if (res.status === "failed") { renderFailed(body, res); return true; }
      // queued / running: the progress box, updated in place.
      const existing = body.querySelector('[data-testid="job-progress"]');
      const box = jobBox(res);
      if (existing) existing.replaceWith(box);
      else {
        replace(body,
          pageHead({ title: `Noise analysis #${res.id}`, badges: [badge(res.status, "neutral", { "data-testid": "job-status" })],
            meta: ["Unit ", h("a", { href: href("/units", res.unit), class: "mono" }, res.unit), " \u00b7 started by ", res.created_by, " \u00b7 ", dateTime(res.created_at)] }),
          card("Background job", box, { testid: "job" }));
      }
      const st = body.querySelector('[data-testid="job-status"]');
      if (st) st.textContent = res.status;
      return false;
    };

    const look = async () => {
      const res = await api.noiseAnalysis(id, { signal: ctx.signal });
      if (!ctx.isCurrent()) return STOP;
      return show(res) ? STOP : undefined;
    };
    const options = {
      ctx, intervalMs: POLL_MS.noise,
      // A dropped look while the job's progress is shown: try again, a little later each time.
      retry: (err) => err.status !== 404 && !!body.querySelector('[data-testid="job-progress"]'),
      onError: (err) => replace(body, pageHead({ title: `Noise analysis #${id}` }),
        errorNotice(err, { retry: err.status === 404 ? undefined : ctx.rerender, context: `Loading noise analysis ${id}` }),
        err.status === 404 ? h("p", {}, h("a", { href: "#/noise" }, "Run a noise analysis")) : null),
    };

    const given = handoff.get(String(id));
    handoff.delete(String(id));
    if (given) {
      if (!show(given)) poll(look, { ...options, delayMs: POLL_MS.noise });
      return;
    }
    await poll(look, options).ready;
  },
};

export { noiseForm as default, noiseAnalysis };
