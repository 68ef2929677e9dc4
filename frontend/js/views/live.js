// #/live: the instruments connected to the workbench, their status, and live data.
//
// GET /api/devices lists them (polled every 2 s for the table). The selected IMU
// streams over the WebSocket /api/devices/{id}/live (credentials: see api.js
// openLiveSocket, never in the URL): "data" messages feed the Plotly figure,
// "status" messages update its badge at once (a pulled cable shows as
// "disconnected", then "streaming" again when the server has reconnected), and
// "stats" messages the line under it. A WebSocket that drops (server restart) is
// reopened after a pause. Forms connect a port (POST /api/devices) and record the
// IMU into the database (POST /api/units/{serial}/recordings).

import { api, ApiError, saveBlob } from "../api.js";
import { liveSocket } from "../live-socket.js";
import { poll, STOP } from "../poll.js";
import { h, loading, replace, table } from "../dom.js";
import { num } from "../format.js";
import { createLivePlot } from "../plots/live.js";
import { badge } from "../widgets/badges.js";
import { errorNotice } from "../widgets/notice.js";
import { card, pageHead } from "../widgets/page.js";

import { LIVE_DISPLAY_HZ as DISPLAY_HZ, LIVE_WINDOW_S as WINDOW_S, MS2_TO_MG, POLL_MS, RAD_TO_DEG_H } from "../constants.js";

const STATUS_KIND = { streaming: "pass", ready: "pass", connecting: "warn", disconnected: "fail", error: "fail" };
const KIND_LABEL = { imu: "IMU", "rate-table": "Rate table", gps: "GPS" };

export function statusBadge(status, attrs = {}) {
  return badge(status || "unknown", STATUS_KIND[status] || "neutral", attrs);
}

function details(d) {
  if (d.kind === "imu") {
    const parts = [d.serial ? `serial ${d.serial}` : null, d.firmware ? `firmware ${d.firmware}` : null,
      Number.isFinite(d.rate_hz) ? `${num(d.rate_hz)} Hz` : null];
    return parts.filter(Boolean).join(" \u00b7 ");
  }
  if (d.kind === "rate-table" && d.state) {
    return `${num(d.state.rpm)} rpm ${d.state.direction}, roll ${num(d.state.roll_deg)}\u00b0, pitch ${num(d.state.pitch_deg)}\u00b0`;
  }
  if (d.kind === "gps") {
    const f = d.last_fix;
    return f && f.valid ? `fix ${num(f.lat_deg, 5)}, ${num(f.lon_deg, 5)} \u00b7 ${f.satellites} satellites` : "no fix yet";
  }
  return "";
}


function matrixTable(m, testid) {
  return h("table", { class: "matrix", "data-testid": testid },
    h("tbody", {}, m.map((row) => h("tr", {}, row.map((v) => h("td", { class: "num" }, num(v, 6)))))));
}

function truthCard(truth) {
  const a = truth.accel;
  const g = truth.gyro;
  const vec = (v, f, d) => v.map((x) => num(x * f, d)).join(", ");
  return card("Simulated truth", [
    h("p", { class: "muted small" }, "The simulator's error model, measured = bias + matrix \u00b7 true: what a calibration of this unit should find."),
    h("h3", {}, "Accelerometer"),
    h("p", { class: "mono small", "data-testid": "truth-accel-bias" }, `bias [${vec(a.bias, MS2_TO_MG, 3)}] mg`),
    matrixTable(a.matrix, "truth-accel-matrix"),
    h("h3", {}, "Gyroscope"),
    h("p", { class: "mono small", "data-testid": "truth-gyro-bias" }, `bias [${vec(g.bias, RAD_TO_DEG_H, 1)}] deg/h`),
    matrixTable(g.matrix, "truth-gyro-matrix"),
  ], { testid: "truth" });
}

function connectForm(onConnected) {
  const port = h("input", { id: "dev-port", type: "text", placeholder: "/dev/ttyUSB0", autocomplete: "off", spellcheck: "false", required: true });
  const kind = h("select", { id: "dev-kind" }, h("option", { value: "imu" }, "IMU (3DM-GX3-25)"), h("option", { value: "gps" }, "GPS (NMEA)"));
  const baud = h("input", { id: "dev-baud", type: "number", min: 1200, step: 1, placeholder: "115200 / 9600" });
  const rate = h("input", { id: "dev-rate", type: "number", min: 1, max: 1000, step: "any", placeholder: "200" });
  const status = h("div", { "aria-live": "polite" });
  const submit = h("button", { type: "submit", class: "button button-primary" }, "Connect");
  async function onSubmit(event) {
    event.preventDefault();
    replace(status);
    const body = { port: port.value.trim(), kind: kind.value };
    if (!body.port) { replace(status, h("p", { class: "field-error" }, "Enter the device path of the serial port.")); port.focus(); return; }
    if (baud.value) body.baud = Number(baud.value);
    if (rate.value && kind.value === "imu") body.rate_hz = Number(rate.value);
    submit.disabled = true;
    replace(status, h("p", { class: "muted small", role: "status" }, `Opening ${body.port} and identifying the unit\u2026`));
    try {
      const d = await api.connectDevice(body);
      replace(status, h("p", { class: "notice notice-ok", role: "status" }, `Connected ${d.model} as ${d.id}.`));
      onConnected(d);
    } catch (err) {
      if (err instanceof ApiError && err.status === 401) return;
      replace(status, errorNotice(err, { context: `Connecting ${body.port}` }));
    } finally {
      submit.disabled = false;
    }
  }
  return h("form", { class: "live-form", onSubmit, novalidate: true, "aria-label": "Connect a device" },
    h("div", { class: "live-form-row" },
      h("div", { class: "grow" }, h("label", { for: "dev-port" }, "Port"), port),
      h("div", {}, h("label", { for: "dev-kind" }, "Kind"), kind),
      h("div", {}, h("label", { for: "dev-baud" }, "Baud"), baud),
      h("div", {}, h("label", { for: "dev-rate" }, "Rate (Hz)"), rate),
      h("div", { class: "form-actions" }, submit)),
    status);
}

function recordForm(getDevice, ctx) {
  const serial = h("input", { id: "rec-unit", type: "text", placeholder: "unit serial", autocomplete: "off", spellcheck: "false", list: "rec-units" });
  const units = h("datalist", { id: "rec-units" });
  const seconds = h("input", { id: "rec-seconds", type: "number", min: 0.1, step: "any", value: 10 });
  const label = h("input", { id: "rec-label", type: "text", value: "static", maxlength: 64 });
  const status = h("div", { "aria-live": "polite", "data-testid": "recording" });
  const submit = h("button", { type: "submit", class: "button button-primary" }, "Record");
  let watching = null; // the poller of the recording shown, while it records
  api.units({ signal: ctx.signal }).then((list) => {
    replace(units, list.map((u) => h("option", { value: u.serial })));
  }).catch(() => {});

  // Recording -> noise analysis in one step: the server analyses the stored recording itself.
  async function analyse(rec) {
    try {
      const a = await api.startNoiseAnalysis(rec.unit || serial.value.trim(), { recording_id: rec.id });
      location.hash = `#/noise/${encodeURIComponent(a.id)}`;
    } catch (err) {
      if (err instanceof ApiError && err.status === 401) return;
      status.append(errorNotice(err, { context: "Analysing the noise" }));
    }
  }

  function show(rec) {
    const done = rec.status !== "recording";
    const kind = rec.status === "complete" ? "ok" : rec.status === "interrupted" ? "error" : "info";
    const download = async (format) => {
      try {
        const { blob, filename } = await api.recordingData(rec.id, format);
        saveBlob(blob, filename);
      } catch (err) { replace(status, errorNotice(err, { context: "Downloading" })); }
    };
    const stop = async () => {
      try { show(await api.stopRecording(rec.id)); } catch (err) { replace(status, errorNotice(err)); }
    };
    replace(status, h("div", { class: `notice notice-${kind}` },
      h("strong", {}, `Recording ${rec.id} (${rec.label}) \u2014 ${rec.status}`),
      h("div", { class: "small" }, `${rec.samples.toLocaleString()} of ${rec.target_samples.toLocaleString()} samples committed in ${rec.chunks} chunk${rec.chunks === 1 ? "" : "s"}`
        + ` \u00b7 missing ${rec.missing} \u00b7 ${num(rec.duration_s, 1)} s`),
      rec.end_reason ? h("div", { class: "small" }, rec.end_reason) : null,
      h("div", { class: "form-actions" },
        done ? null : h("button", { type: "button", class: "button", onClick: stop }, "Stop"),
        rec.samples ? h("button", { type: "button", class: "button", onClick: () => download("csv") }, "Download CSV") : null,
        done && rec.samples ? h("button", { type: "button", class: "button button-primary", "data-testid": "analyse-noise",
          onClick: () => analyse(rec) }, "Analyse noise") : null)));
    if (watching && (done || watching.id !== rec.id)) { watching.stop(); watching = null; }
    if (!done && !watching) {
      watching = poll(async () => {
        const r = await api.recording(rec.id, { signal: ctx.signal });
        show(r);
        return r.status === "recording" ? undefined : STOP;
      }, { ctx, intervalMs: POLL_MS.recording, delayMs: POLL_MS.recording, onError: () => { watching = null; } });
      watching.id = rec.id;
    }
  }

  async function onSubmit(event) {
    event.preventDefault();
    const dev = getDevice();
    if (!dev) { replace(status, h("p", { class: "field-error" }, "Select an IMU first.")); return; }
    if (!serial.value.trim()) { replace(status, h("p", { class: "field-error" }, "Enter the serial of the unit on this IMU.")); serial.focus(); return; }
    submit.disabled = true;
    try {
      show(await api.startRecording(serial.value.trim(),
        { device: dev.id, seconds: Number(seconds.value), label: label.value.trim() || "recording" }));
    } catch (err) {
      if (err instanceof ApiError && err.status === 401) return;
      replace(status, errorNotice(err, { context: "Starting the recording" }));
    } finally {
      submit.disabled = false;
    }
  }
  return h("form", { class: "live-form", onSubmit, novalidate: true, "aria-label": "Record the IMU" },
    h("div", { class: "live-form-row" },
      h("div", { class: "grow" }, h("label", { for: "rec-unit" }, "Unit"), serial, units),
      h("div", {}, h("label", { for: "rec-seconds" }, "Seconds"), seconds),
      h("div", { class: "grow" }, h("label", { for: "rec-label" }, "Label"), label),
      h("div", { class: "form-actions" }, submit)),
    status);
}

export default {
  path: "/live",
  section: "live",
  nav: { label: "Devices", href: "#/live", order: 40 },
  title: () => "Devices",
  async render(outlet, params, ctx) {
    let devices = [];
    let selected = null; // device id shown live
    let socket = null;
    let plot = null;
    const msgTimes = [];

    const listBox = h("div", {}, loading("Loading devices"));
    const liveHead = h("div", { class: "live-head" });
    const statsLine = h("p", { class: "live-stats mono small", "data-testid": "live-stats", "aria-live": "off" }, "\u2013");
    const liveNote = h("div", { "aria-live": "polite" });
    const figure = h("div", { class: "live-figure", "data-testid": "live-plot" });
    const truthBox = h("div", {});
    const liveCard = card("Live", [liveHead, liveNote, statsLine, figure], { testid: "live", hint: `last ${WINDOW_S} s, ${DISPLAY_HZ} points/s` });

    function current() { return devices.find((d) => d.id === selected) || null; }

    function drawList() {
      if (!devices.length) {
        replace(listBox, h("p", { class: "empty" }, "No devices are connected. Connect a serial port below, or start the server with ",
          h("code", {}, "imulab serve --simulate"), " for a simulated GX3-25, rate table and GPS."));
        return;
      }
      replace(listBox, table({
        testid: "devices-table",
        head: ["Device", "Kind", "Model", "Status", "Port", "Details", ""].map((t) => h("th", { scope: "col" }, t)),
        rows: devices.map((d) => h("tr", { "data-device": d.id, class: d.id === selected ? "selected" : undefined },
          h("th", { scope: "row", class: "mono" }, d.id),
          h("td", {}, KIND_LABEL[d.kind] || d.kind, d.simulated ? h("span", { class: "tag" }, "simulated") : null),
          h("td", {}, d.model),
          h("td", { title: d.message || "" }, statusBadge(d.status, { "data-testid": `status-${d.id}` })),
          h("td", { class: "mono small" }, d.port || "\u2013"),
          h("td", { class: "small" }, details(d)),
          h("td", { class: "row-actions" },
            d.kind === "imu" && d.id !== selected
              ? h("button", { type: "button", class: "button button-small", onClick: () => select(d.id) }, "Show live") : null,
            h("button", { type: "button", class: "button button-small", title: `Disconnect ${d.id}`, onClick: () => disconnect(d) }, "Disconnect")))),
      }));
    }

    function drawHead() {
      const d = current();
      if (!d) { replace(liveHead, h("p", { class: "muted" }, "No IMU selected.")); return; }
      replace(liveHead, h("div", { class: "live-title" },
        h("strong", { class: "mono" }, d.id), ` ${d.model}${d.serial ? ` \u00b7 serial ${d.serial}` : ""} `,
        statusBadge(d.status, { "data-testid": "live-status" }),
        // A lost device's message is in the notice below; a streaming one's says rate and port.
        d.message && d.status !== "disconnected" && d.status !== "error"
          ? h("span", { class: "muted small" }, ` ${d.message}`) : null));
      replace(truthBox, d.truth ? truthCard(d.truth) : null);
    }

    function updateDevice(d) {
      if (!d) return;
      const i = devices.findIndex((x) => x.id === d.id);
      if (i >= 0) devices[i] = d; else devices.push(d);
      drawList();
      if (d.id === selected) drawHead();
    }

    function onStats(m) {
      const now = performance.now();
      while (msgTimes.length && now - msgTimes[0] > 2000) msgTimes.shift();
      const s = m.stats || {};
      const perS = msgTimes.length / 2;
      statsLine.textContent = [
        `${m.measured_hz !== null && m.measured_hz !== undefined ? num(m.measured_hz, 1) : "\u2013"} Hz measured (set ${num(m.rate_hz)} Hz)`,
        `${(s.records || 0).toLocaleString()} records`,
        `gaps ${s.gaps || 0} (missing ${s.missing || 0})`,
        `discarded ${s.discarded_bytes || 0} B`,
        `reconnects ${s.reconnects || 0}`,
        `${num(perS, 0)} msg/s`,
        m.dropped ? `display skipped ${m.dropped}` : null,
      ].filter(Boolean).join(" \u00b7 ");
    }

    function closeSocket() {
      if (socket) { socket.close(); socket = null; }
    }

    function open(id) {
      closeSocket();
      socket = liveSocket(id, DISPLAY_HZ, { ctx, onMessage, onDrop, onEnd: (code) => onEnd(id, code) });
    }

    function onMessage(m) {
      if (m.type === "data") { msgTimes.push(performance.now()); if (plot) plot.push(m); }
      else if (m.type === "stats") onStats(m);
      else if (m.type === "status") {
        if (m.device) updateDevice(m.device);
        replace(liveNote, m.status === "disconnected" || m.status === "error"
          ? h("p", { class: "notice notice-error", role: "status" }, `${m.status}: ${m.message}. The server keeps retrying; data resume when the unit answers again.`)
          : null);
      } else if (m.type === "hello") {
        if (m.device) updateDevice(m.device);
        if (plot) plot.reset(m.display_hz);
      } else if (m.type === "error") {
        replace(liveNote, h("p", { class: "notice notice-error", role: "alert" }, `Live data refused: ${m.detail}`));
      }
    }

    function onDrop() {
      replace(liveNote, h("p", { class: "notice notice-error", role: "status" }, "The live connection dropped; reconnecting\u2026"));
    }

    function onEnd(id, code) {
      socket = null;
      if (code === 4410) replace(liveNote, h("p", { class: "notice notice-info" }, `${id} was disconnected from the workbench.`));
    }

    async function select(id) {
      selected = id;
      drawList();
      drawHead();
      replace(liveNote);
      statsLine.textContent = "\u2013";
      if (!plot) {
        try {
          plot = await createLivePlot(figure, { windowS: WINDOW_S, displayHz: DISPLAY_HZ });
        } catch (err) {
          replace(liveNote, errorNotice(err, { context: "Drawing the live figure" }));
          return;
        }
        if (!ctx.isCurrent()) { plot.destroy(); return; }
      } else {
        plot.reset(DISPLAY_HZ);
      }
      open(id);
    }

    async function disconnect(d) {
      if (!window.confirm(`Disconnect ${d.id} (${d.model}${d.port ? ` on ${d.port}` : ""})? Recordings from it end as interrupted.`)) return;
      try {
        await api.disconnectDevice(d.id);
        devices = devices.filter((x) => x.id !== d.id);
        if (selected === d.id) { selected = null; closeSocket(); drawHead(); }
        drawList();
      } catch (err) {
        replace(listBox, errorNotice(err, { context: `Disconnecting ${d.id}`, retry: load }));
      }
    }

    async function load() {
      try {
        devices = await api.devices({ signal: ctx.signal });
      } catch (err) {
        if (err.name === "AbortError" || !ctx.isCurrent() || err.status === 401) return;
        replace(listBox, errorNotice(err, { retry: load, context: "Loading the devices" }));
        return err;
      }
      if (!ctx.isCurrent()) return;
      drawList();
      if (selected && !current()) { selected = null; closeSocket(); }
      if (selected) drawHead();
      if (!selected) {
        const imu = devices.find((d) => d.kind === "imu");
        if (imu) await select(imu.id);
        else drawHead();
      }
    }

    ctx.onCleanup(() => {
      closeSocket();
      if (plot) plot.destroy();
    });

    replace(outlet,
      h("div", { class: "live-page" },
        pageHead({ title: "Devices", meta: "Instruments connected to this workbench, and live data of the selected IMU." }),
        card("Connected devices", listBox, { testid: "devices", hint: "status refreshes every 2 s" }),
        h("div", { class: "grid grid-main section" },
          liveCard,
          h("div", { class: "stack" }, truthBox,
            card("Record into the database", recordForm(current, ctx), { hint: "committed every second" }))),
        h("div", { class: "section" },
          card("Connect a device", connectForm((d) => { updateDevice(d); if (d.kind === "imu") select(d.id); }),
            { hint: "technician, supervisor or admin" }))));
    await load();
    // The table's status refresh: load() shows its own errors; the looks go on, backing off while they fail.
    poll(async () => { const err = await load(); if (err) throw err; }, {
      ctx, intervalMs: POLL_MS.devices, delayMs: POLL_MS.devices, skipHidden: true, retry: () => true, maxMisses: Infinity });
  },
};
