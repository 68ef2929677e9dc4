// #/replays: the navigation replays (GET /api/replays, newest first) with their
// status and drift summary, and a form that replays a recorded drive from files
// (POST /api/replays/upload: a capture CSV as `imulab capture` writes it, an
// NMEA log of `t,sentence` lines with t the receive time on the IMU clock, the
// start position and the rest period). The list polls while a replay is queued
// or running; an upload goes to its replay page, which shows the progress.

import { api, ApiError } from "../api.js";
import { h, replace, table, loading } from "../dom.js";
import { dateTime, fixed, num } from "../format.js";
import { href } from "../router.js";
import { errorNotice } from "../widgets/notice.js";
import { card, pageHead } from "../widgets/page.js";
import { progressBar } from "../widgets/progress.js";
import { M_DECIMALS, hasTruthDrift, isPending, replayStatus, solutionLabel } from "./replay.js";
import { plainText } from "../plain.js";
import { loadPlotly } from "../plots/plotly.js";

import { CSV_HEADER, POLL_MS } from "../constants.js";
import { poll, STOP } from "../poll.js";

// ---- list ------------------------------------------------------------------

function metres(value, title) {
  if (!Number.isFinite(value)) return h("td", { class: "num muted" }, "\u2013");
  return h("td", { class: "num mono", title }, fixed(value, M_DECIMALS));
}

function replayRows(list) {
  if (!list.length) {
    return [h("tr", {}, h("td", { colspan: 8, class: "empty" },
      "No replays yet. Upload a recorded drive below (fixtures and scripts can send one too)."))];
  }
  return list.map((r) => {
    const d = r.drift || {};
    const truth = hasTruthDrift(d);
    const free = d.raw ? "raw" : "ins";
    const against = truth ? "truth" : "GPS";
    const aided = d.ins_gps || {};
    const freeD = d[free] || {};
    const pending = isPending(r);
    return h("tr", { "data-replay": String(r.id), "data-status": r.status },
      h("th", { scope: "row" }, h("a", { href: href("/replays", String(r.id)) }, r.name || `Replay ${r.id}`),
        h("span", { class: "muted small" }, ` #${r.id}`)),
      h("td", {}, replayStatus(r),
        pending ? progressBar(r.progress, { label: `Progress of replay ${r.id}`, testid: `progress-${r.id}`, indeterminate: r.status === "queued" && !r.progress }) : null,
        r.status === "failed" && r.error ? h("div", { class: "small fail-text" }, r.error.message || "") : null),
      h("td", { class: "num" }, Number.isFinite(aided.duration_s) ? `${num(aided.duration_s, 1)} s` : "\u2013"),
      metres(truth ? freeD.horizontal_final_m : freeD.vs_gps_max_m,
        `${solutionLabel(free)}: ${truth ? "horizontal error at the end, against the truth" : "largest distance to the GPS fixes"}`),
      metres(truth ? aided.horizontal_rms_m : aided.vs_gps_rms_m,
        `INS/GPS: horizontal RMS ${truth ? "against the truth" : "distance to the GPS fixes"}`),
      h("td", {}, r.drift ? h("span", { class: `badge badge-${truth ? "approved" : "neutral"}` }, against) : "\u2013"),
      h("td", { class: "nowrap" }, r.created_by || "\u2013"),
      h("td", { class: "nowrap" }, dateTime(r.created_at)));
  });
}

// ---- upload --------------------------------------------------------------

/** The API field of an error -> the form field it belongs to. */
function fieldOf(apiField) {
  const f = String(apiField || "");
  if (f === "imu" || f.startsWith("imu.") || f.startsWith("imu[")) return "imu";
  if (f === "nmea" || f.startsWith("nmea")) return "nmea";
  const bare = f.replace(/^initial\./, "");
  if (["lat_deg", "lon_deg", "alt_m", "yaw_deg", "static_s", "name", "compare"].includes(bare)) return bare;
  return null;
}

function numberField(id, label, { placeholder, value, hint, required = true } = {}) {
  const input = h("input", { id: `replay-${id}`, name: id, type: "text", inputmode: "decimal", autocomplete: "off",
    spellcheck: "false", placeholder, value, required, "aria-describedby": `replay-${id}-error${hint ? ` replay-${id}-hint` : ""}` });
  const error = h("div", { id: `replay-${id}-error`, class: "field-error", "aria-live": "polite" });
  return { input, error, el: h("div", { class: "field" }, h("label", { for: `replay-${id}` }, label), input,
    hint ? h("div", { id: `replay-${id}-hint`, class: "field-hint" }, hint) : null, error) };
}

function fileField(id, label, { accept, hint, required }) {
  const input = h("input", { id: `replay-${id}`, name: id, type: "file", accept, required,
    "aria-describedby": `replay-${id}-hint replay-${id}-error` });
  const error = h("div", { id: `replay-${id}-error`, class: "field-error", "aria-live": "polite" });
  return { input, error, el: h("div", { class: "field field-file" }, h("label", { for: `replay-${id}` }, label), input,
    h("div", { id: `replay-${id}-hint`, class: "field-hint" }, hint), error) };
}

function uploadForm(ctx) {
  const f = {
    imu: fileField("imu", "Capture CSV", { accept: ".csv,text/csv", required: true,
      hint: [`Header `, h("code", {}, CSV_HEADER), "; s, m/s\u00b2, rad/s, calibrated (as ", h("code", {}, "imulab capture"), " writes it)."] }),
    nmea: fileField("nmea", "NMEA log", { accept: ".nmea,.txt,.log,.csv,text/plain", required: false,
      hint: ["One ", h("code", {}, "t,$GPRMC,\u2026"), " line per sentence, t the receive time on the IMU clock. Optional (free INS only without it)."] }),
    lat_deg: numberField("lat_deg", "Latitude (\u00b0)", { placeholder: "e.g. 45.07", hint: "north positive" }),
    lon_deg: numberField("lon_deg", "Longitude (\u00b0)", { placeholder: "e.g. 7.69", hint: "east positive" }),
    alt_m: numberField("alt_m", "Altitude (m)", { placeholder: "0", value: "0", hint: "above the WGS-84 ellipsoid", required: false }),
    yaw_deg: numberField("yaw_deg", "Initial heading (\u00b0)", { placeholder: "from GPS course", required: false,
      hint: "optional; else from the GPS course once moving" }),
    static_s: numberField("static_s", "Rest period (s)", { placeholder: "e.g. 20", hint: "at the start, for the levelling" }),
  };
  const name = h("input", { id: "replay-name", name: "name", type: "text", autocomplete: "off", maxlength: 120, placeholder: "the CSV's file name" });
  const compare = h("input", { id: "replay-compare", name: "compare", type: "checkbox", checked: true });
  // Raw data: correct it with the unit's approved calibration (the server freezes which one into the replay).
  const unitSerial = h("input", { id: "replay-unit", name: "unit", type: "text", autocomplete: "off", spellcheck: "false", maxlength: 64, placeholder: "serial (optional)" });
  const applyCal = h("input", { id: "replay-apply-cal", name: "apply_calibration", type: "checkbox" });
  const status = h("div", { "aria-live": "polite", "data-testid": "upload-status" });
  const submit = h("button", { type: "submit", class: "button button-primary", "data-testid": "upload-submit" }, "Upload and replay");

  function setError(key, msg) {
    const field = f[key];
    if (!field) return;
    replace(field.error, msg || "");
    if (msg) field.input.setAttribute("aria-invalid", "true"); else field.input.removeAttribute("aria-invalid");
  }
  const clearErrors = () => Object.keys(f).forEach((k) => setError(k, ""));

  function readNumber(key, { min, max, positive } = {}) {
    const text = f[key].input.value.trim();
    if (!text) return { empty: true };
    const v = Number(text);
    if (!Number.isFinite(v)) { setError(key, `\u201c${text}\u201d is not a number; use a point for decimals, e.g. 45.07.`); return { bad: true }; }
    if ((min !== undefined && v < min) || (max !== undefined && v > max)) { setError(key, `Give a value from ${min} to ${max}.`); return { bad: true }; }
    if (positive && !(v > 0)) { setError(key, "Give the length of the rest period in seconds, more than 0."); return { bad: true }; }
    return { value: v };
  }

  async function onSubmit(event) {
    event.preventDefault();
    clearErrors();
    replace(status);
    let bad = false;
    const imuFile = f.imu.input.files[0];
    if (!imuFile) { setError("imu", "Choose the capture CSV of the drive."); bad = true; }
    else {
      // Check the header before sending megabytes.
      // As the server reads it (spaces around a name and case ignored); the message quotes the line as written.
      const line = (await imuFile.slice(0, 256).text()).split(/\r?\n/, 1)[0].trim();
      if (line.split(",").map((s) => s.trim().toLowerCase()).join(",") !== CSV_HEADER) {
        setError("imu", `The first line is \u201c${line.slice(0, 40)}\u201d; expected ${CSV_HEADER}. Export it with imulab capture.`);
        bad = true;
      }
    }
    const lat = readNumber("lat_deg", { min: -90, max: 90 });
    const lon = readNumber("lon_deg", { min: -180, max: 360 });
    const alt = readNumber("alt_m", { min: -1000, max: 20000 });
    const yaw = readNumber("yaw_deg", { min: -360, max: 360 });
    const rest = readNumber("static_s", { positive: true });
    if (lat.empty) { setError("lat_deg", "Give the start latitude in degrees."); bad = true; }
    if (lon.empty) { setError("lon_deg", "Give the start longitude in degrees."); bad = true; }
    if (rest.empty) { setError("static_s", "Give the rest period at the start, in seconds."); bad = true; }
    if ([lat, lon, alt, yaw, rest].some((x) => x.bad)) bad = true;
    if (bad) {
      const first = Object.values(f).find((x) => x.input.getAttribute("aria-invalid"));
      if (first) first.input.focus();
      return;
    }
    const form = new FormData();
    form.append("imu", imuFile, imuFile.name);
    const nmeaFile = f.nmea.input.files[0];
    if (nmeaFile) form.append("nmea", nmeaFile, nmeaFile.name);
    form.append("lat_deg", String(lat.value));
    form.append("lon_deg", String(lon.value));
    form.append("alt_m", String(alt.empty ? 0 : alt.value));
    if (!yaw.empty) form.append("yaw_deg", String(yaw.value));
    form.append("static_s", String(rest.value));
    form.append("compare", compare.checked ? "true" : "false");
    if (name.value.trim()) form.append("name", name.value.trim());
    if (unitSerial.value.trim()) form.append("unit", unitSerial.value.trim());
    if (applyCal.checked) {
      if (!unitSerial.value.trim()) {
        replace(status, h("p", { class: "field-error" }, "Enter the unit's serial to apply its calibration."));
        unitSerial.focus();
        return;
      }
      form.append("apply_calibration", "true");
    }

    submit.disabled = true;
    loadPlotly().catch(() => {}); // the replay's figures need it: load it while the files go up
    const sizeMb = (imuFile.size + (nmeaFile ? nmeaFile.size : 0)) / 1e6;
    const text = h("p", { class: "muted small" }, `Uploading ${num(sizeMb, 1)} MB\u2026`);
    const bar = progressBar(0, { label: "Upload progress", testid: "upload-progress" });
    replace(status, h("div", { class: "upload-progress" }, text, bar));
    try {
      const { status: code, body } = await api.uploadReplay(form, {
        signal: ctx.signal,
        onProgress: (frac) => {
          const pct = Math.round(frac * 100);
          bar.querySelector(".progress-fill").style.width = `${pct}%`;
          bar.setAttribute("aria-valuenow", String(pct));
          bar.setAttribute("aria-valuetext", `${pct} %`);
          text.textContent = frac < 1 ? `Uploading ${num(sizeMb, 1)} MB: ${pct} %` : "Uploaded; the server is reading the files and replaying\u2026";
        },
      });
      if (!ctx.isCurrent()) return;
      replace(status, h("p", { class: "notice notice-ok", role: "status" },
        code === 202 ? "Queued as " : "Replayed: ", h("a", { href: href("/replays", String(body.id)) }, body.name || `replay ${body.id}`), "."));
      location.hash = href("/replays", String(body.id));
    } catch (err) {
      if (err.name === "AbortError" || !ctx.isCurrent() || (err instanceof ApiError && err.status === 401)) return;
      const mapped = err instanceof ApiError ? err.fieldErrors.filter((e) => fieldOf(e.field)) : [];
      if (mapped.length) {
        // Under its own field: the message in words, without the API's field path (plain.js).
        mapped.forEach((e) => setError(fieldOf(e.field), plainText(e.msg) || "not accepted; check this field"));
        replace(status);
        const first = Object.values(f).find((x) => x.input.getAttribute("aria-invalid"));
        if (first) first.input.focus();
      } else {
        replace(status, errorNotice(err, { context: "Uploading the drive" }));
      }
    } finally {
      submit.disabled = false;
    }
  }

  return h("form", { class: "replay-upload", onSubmit, novalidate: true, "aria-label": "Replay a recorded drive from files" },
    h("fieldset", {}, h("legend", {}, "Files"),
      h("div", { class: "form-grid form-grid-2" }, f.imu.el, f.nmea.el)),
    h("fieldset", {}, h("legend", {}, "Start and alignment"),
      h("div", { class: "form-grid form-grid-5" }, f.lat_deg.el, f.lon_deg.el, f.alt_m.el, f.yaw_deg.el, f.static_s.el)),
    h("div", { class: "form-grid form-grid-2 form-last" },
      h("div", { class: "field" }, h("label", { for: "replay-name" }, "Name"), name,
        h("div", { class: "field-hint" }, "optional, shown in the list")),
      h("div", { class: "field check-field" },
        h("label", { class: "checkbox", for: "replay-compare" }, compare,
          h("span", {}, "Also replay the study's sequence")),
        h("div", { class: "field-hint" }, "raw INS and denoised (Butterworth order 2, 10 Hz) next to the solution: three runs instead of one"))),
    h("div", { class: "form-grid form-grid-2 form-last" },
      h("div", { class: "field" }, h("label", { for: "replay-unit" }, "Unit"), unitSerial,
        h("div", { class: "field-hint" }, "the IMU that recorded the drive")),
      h("div", { class: "field check-field" },
        h("label", { class: "checkbox", for: "replay-apply-cal" }, applyCal,
          h("span", {}, "Apply the unit's approved calibration")),
        h("div", { class: "field-hint" }, "for raw data: bias and matrix of its approved accelerometer and gyroscope calibrations"))),
    h("div", { class: "form-actions" }, submit,
      h("span", { class: "muted small" }, "Drives longer than about 8 minutes at 200 Hz replay in the background.")),
    status);
}

// ---- page -------------------------------------------------------------------

export default {
  path: "/replays",
  section: "replays",
  nav: { label: "Replays", href: "#/replays", order: 50 },
  title: () => "Replays",
  async render(outlet, params, ctx) {
    const listBox = h("div", {}, loading("Loading replays"));
    const countHint = h("span", {});
    let drawn = false;
    let poller = null;

    function draw(list) {
      countHint.textContent = `${list.length} replay${list.length === 1 ? "" : "s"}`;
      replace(listBox, table({
        testid: "replays-table",
        head: [h("th", { scope: "col" }, "Replay"), h("th", { scope: "col" }, "Status"),
          h("th", { scope: "col", class: "num" }, "Duration"),
          h("th", { scope: "col", class: "num", title: "raw INS (or the free INS): final error against the truth, else largest distance to the GPS fixes" }, "Free INS drift (m)"),
          h("th", { scope: "col", class: "num", title: "horizontal RMS against the truth, else RMS distance to the GPS fixes" }, "INS/GPS RMS (m)"),
          h("th", { scope: "col" }, "Against"), h("th", { scope: "col" }, "By"), h("th", { scope: "col" }, "Created")],
        rows: replayRows(list),
      }));
    }

    // The list, looked at again while a replay is queued or running; a busy server
    // gets more looks (once a list is shown), anything else an error notice.
    function load() {
      if (poller) poller.stop();
      poller = poll(async () => {
        const list = await api.replays({ signal: ctx.signal });
        if (!ctx.isCurrent()) return STOP;
        draw(list);
        drawn = true;
        return list.some(isPending) ? undefined : STOP;
      }, { ctx, intervalMs: POLL_MS.replays, retry: (err) => drawn && err.status !== 404 && (err.status === 0 || err.status >= 500),
        onError: (err) => replace(listBox, errorNotice(err, { retry: load, context: "Loading the replays" })) });
      return poller.ready;
    }

    replace(outlet,
      pageHead({ title: "Navigation replays",
        meta: "Recorded or simulated drives through the strapdown INS and the INS/GPS filter, newest first." }),
      card("Replays", [h("div", { class: "toolbar" }, h("span", { class: "muted small" },
        "Drift: free INS at the end of the drive and INS/GPS RMS, against the truth of a simulated drive or the GPS fixes."),
      countHint), listBox], { testid: "replays" }),
      h("div", { class: "section" },
        card("Replay a recorded drive", uploadForm(ctx),
          { hint: "files from imulab capture and the GPS log", testid: "upload" })));
    await load();
  },
};
