// #/replays/<id>: one navigation replay (docs/method.md §3-§5).
//
// The study's figures as interactive plots (plots/nav.js): north-east
// trajectories overlaid (raw INS, denoised, denoised + mounting removed, the
// free INS with this replay's options, INS/GPS, the GPS fixes, the truth of a
// simulated drive), errors against the truth, attitude against time, and the
// filter's 1-sigma uncertainty; the drift table (per solution: horizontal RMS,
// final and largest error against the truth, heading RMS, distance to the GPS
// fixes); the alignment (levelling eq. 28-29, heading), the mounting estimate
// (eq. 23-25), the checks and the NMEA lines that never reached the filter.
//
// A queued or running replay shows a progress bar and is long-polled until done
// (GET ?wait_s: the answer comes when the job ends, or after a second for the progress).
// Trajectories are fetched decimated (?max_points=MAX_POINTS, every k-th
// sample), which keeps the lines' shape; the drift table is the server's, from
// every stored sample.

import { api } from "../api.js";
import { h, replace, table, loading } from "../dom.js";
import { AXES, dateTime, fixed, humanize, num, qty } from "../format.js";
import { badge } from "../widgets/badges.js";
import { checksCard } from "../widgets/checks.js";
import { figure } from "../widgets/figure.js";
import { errorNotice, plainWithDetails } from "../widgets/notice.js";
import { breadcrumbs, card, pageHead } from "../widgets/page.js";
import { progressBar } from "../widgets/progress.js";
import { propsCard, summaryItem } from "../widgets/props.js";
import { fieldLabel } from "../plain.js";
import { loadPlotly } from "../plots/plotly.js";
import {
  SOLUTIONS, attitudeFigure, errorFigure, hasVariants, trajectoryFigure, uncertaintyFigure,
} from "../plots/nav.js";

/** Points per line asked of the API for display (GET ?max_points). */
export const MAX_POINTS = 4000;
/** Longest wait of one look at a pending replay (GET ?wait_s: answered at once when the job ends). */
const WAIT_S = 1;
import { POLL_MS, RAD_TO_DEG_H } from "../constants.js";
import { poll, STOP, transient } from "../poll.js";
/** The study's filter, what the server uses for the "denoised" variants unless the replay asked for another. */
const STUDY_FILTER = { method: "butterworth", order: 2, cutoff_hz: 10, zero_phase: false };

const HEADING_FROM = { given: "Given (initial yaw)", gps_course: "GPS course", magnetometer: "Magnetometer", gyrocompass: "Gyrocompassing (eq. 30)", auto: "Auto" };

export const isPending = (r) => r && (r.status === "queued" || r.status === "running");

// ---- shared with the list (views/replays.js) ----------------------------------

export { progressBar } from "../widgets/progress.js";

/** Status badge: done / failed / running n % / queued. */
export function replayStatus(r, attrs = {}) {
  const pct = Math.round((r.progress || 0) * 100);
  const a = { "data-testid": "replay-status", "data-status": r.status, ...attrs };
  if (r.status === "done") return badge("\u2713 Done", "pass", a);
  if (r.status === "failed") return badge("\u2717 Failed", "fail", a);
  if (r.status === "running") return badge(`Running \u00b7 ${pct} %`, "approved", a);
  return badge("Queued", "neutral", a);
}

/** Label of a solution key ("raw" -> "Raw INS"). */
export function solutionLabel(key) {
  return (SOLUTIONS.find((s) => s.key === key) || {}).label || humanize(key);
}

/** Whether the drift figures were measured against a truth (simulated drive). */
export function hasTruthDrift(drift) {
  return Object.values(drift || {}).some((d) => Number.isFinite(d?.horizontal_rms_m));
}

/** Metres as the tables show them (centimetres). */
export const M_DECIMALS = 2;
/** Degrees as the tables show them. */
export const DEG_DECIMALS = 3;

/** A table cell of a drift figure with the exact value as tooltip. */
export function driftCell(value, decimals, unit, { testid, className = "num mono" } = {}) {
  if (!Number.isFinite(value)) return h("td", { class: `${className} muted`, "data-testid": testid }, "\u2013");
  return h("td", { class: className, "data-testid": testid, title: `${value} ${unit}` }, fixed(value, decimals));
}

// ---- processing descriptions -------------------------------------------------

/** Which stored calibrations corrected the raw samples (frozen into the replay at its upload), or none. */
function calibrationText(c) {
  const used = [["accel", "accelerometer"], ["gyro", "gyroscope"]].filter(([k]) => c && c[k])
    .map(([k, name]) => `${name} #${c[k].id} (revision ${c[k].revision})`);
  return used.length ? `applied: ${used.join(", ")}` : "none: the samples as recorded";
}

function denoiseText(spec) {
  if (!spec) return "no filter";
  const method = spec.method || "butterworth";
  const parts = [`${humanize(method)}${spec.order != null ? ` order ${spec.order}` : ""}`];
  if (spec.cutoff_hz != null) parts.push(`${num(spec.cutoff_hz)} Hz`);
  if (spec.zero_phase) parts.push("zero-phase");
  return parts.join(", ");
}

function processing(key, r) {
  const p = r.params || {};
  const lever = Array.isArray(p.lever_arm) ? ` \u00b7 lever arm (${p.lever_arm.map((v) => num(v, 2)).join(", ")}) m` : "";
  const study = denoiseText(p.denoise || STUDY_FILTER);
  const own = `${denoiseText(p.denoise)}${p.mounting ? " \u00b7 mounting removed" : ""}`;
  switch (key) {
    case "raw": return `no filter, mounting kept${lever}`;
    case "denoised": return `${study}${lever}`;
    case "denoised_mounting": return `${study} \u00b7 mounting removed${lever}`;
    case "ins": return `${own}${lever}`;
    case "ins_gps": return `${own}${lever} \u00b7 RMC${(r.gps || []).some((f) => f[3] != null) ? " + GGA" : ""} aiding`;
    default: return "";
  }
}

// ---- cards -----------------------------------------------------------------

function driftCard(r) {
  const drift = r.drift || {};
  const truth = hasTruthDrift(drift);
  const keys = SOLUTIONS.map((s) => s.key).filter((k) => drift[k]);
  const th = (text, attrs = {}) => h("th", { scope: "col", ...attrs }, text);
  const head1 = h("tr", {},
    th("Solution", { rowspan: "2" }), th("Processing", { rowspan: "2" }),
    truth ? th("Against the truth", { scope: "colgroup", colspan: "4", class: "group" }) : null,
    th("Against the GPS fixes", { scope: "colgroup", colspan: "2", class: "group" }));
  const head2 = h("tr", {},
    truth ? [
      th("Horizontal RMS (m)", { class: "num" }), th("Final (m)", { class: "num", title: "horizontal error at the last sample" }),
      th("Max (m)", { class: "num" }), th("Heading RMS (\u00b0)", { class: "num" })] : null,
    th("RMS (m)", { class: "num", title: "horizontal distance to each fix, at its receive time" }), th("Max (m)", { class: "num" }));
  const rows = keys.map((k) => {
    const d = drift[k];
    const s = SOLUTIONS.find((x) => x.key === k);
    const id = (f) => `drift-${k}-${f}`;
    return h("tr", { "data-solution": k, class: k === "ins_gps" ? "aided" : undefined },
      h("th", { scope: "row" }, h("span", { class: "swatch", "aria-hidden": "true", dataset: { color: s.color } }),
        solutionLabel(k)),
      h("td", { class: "small muted" }, processing(k, r)),
      truth ? [
        driftCell(d.horizontal_rms_m, M_DECIMALS, "m", { testid: id("horizontal_rms_m") }),
        driftCell(d.horizontal_final_m, M_DECIMALS, "m", { testid: id("horizontal_final_m") }),
        driftCell(d.horizontal_max_m, M_DECIMALS, "m", { testid: id("horizontal_max_m") }),
        driftCell(d.heading_rms_deg, DEG_DECIMALS, "deg", { testid: id("heading_rms_deg") })] : null,
      driftCell(d.vs_gps_rms_m, M_DECIMALS, "m", { testid: id("vs_gps_rms_m") }),
      driftCell(d.vs_gps_max_m, M_DECIMALS, "m", { testid: id("vs_gps_max_m") }));
  });
  const tbl = h("div", { class: "table-wrap", tabindex: "0", role: "region", "aria-label": "Drift table (scrolls sideways)" },
    h("table", { class: "drift", "data-testid": "drift-table" },
      h("caption", { class: "sr-only" }, "Horizontal and heading error of each solution"),
      h("thead", {}, head1, head2), h("tbody", {}, rows)));
  // The colour swatches match the figures' lines.
  for (const el of tbl.querySelectorAll(".swatch")) el.style.background = el.dataset.color;
  const dur = Object.values(drift)[0]?.duration_s;
  const note = h("p", { class: "muted small table-note" },
    truth
      ? "Errors against the simulated truth, interpolated at each stored solution sample; heading RMS wraps at \u00b1180\u00b0. "
      : "No truth with this replay (a recorded drive): the errors are distances to the GPS fixes, which hold the receiver's own noise (metres). ",
    Number.isFinite(dur) ? `Over ${num(dur, 1)} s. ` : "",
    "Hover a number for its exact value.");
  return card("Drift table", [note, tbl], { hint: truth ? "simulated drive: truth known" : "recorded drive", testid: "drift" });
}

function fmtAngle(x, sigma) {
  return qty(x, sigma, { unit: "\u00b0", significant: 4 });
}

function alignmentCard(r) {
  const a = r.alignment || {};
  const lev = a.levelling || {};
  const hd = a.heading || {};
  const m = r.mounting;
  const gb = Array.isArray(a.gyro_bias) ? a.gyro_bias : null;
  return propsCard("Alignment and installation", [
    ["Roll (eq. 29)", h("span", { "data-testid": "align-roll" }, fmtAngle(a.roll_deg, lev.roll_sd_deg))],
    ["Pitch (eq. 28)", h("span", { "data-testid": "align-pitch" }, fmtAngle(a.pitch_deg, lev.pitch_sd_deg))],
    ["Heading", [h("span", { "data-testid": "align-yaw" }, fmtAngle(a.yaw_deg, hd.sd_deg)),
      h("span", { class: "muted" }, ` \u00b7 ${HEADING_FROM[hd.method] || humanize(hd.method || "unknown")}`
        + (Number.isFinite(hd.t) ? ` at t = ${num(hd.t, 1)} s` : ""))]],
    Number.isFinite(lev.gravity_measured) ? ["|f| at rest", `${num(lev.gravity_measured, 4)} m/s\u00b2`] : null,
    gb ? ["Gyro bias at rest", h("span", { class: "mono small" },
      `${gb.map((v, i) => `${AXES[i]} ${fixed(v * RAD_TO_DEG_H, 1)}`).join("  ")} deg/h`)] : null,
    ["Mounting (eq. 23\u201325)", m
      ? h("div", { "data-testid": "mounting", class: "mounting" },
        h("div", {}, h("span", { class: "axis-label" }, "roll"), fmtAngle(m.roll_deg, m.roll_sd_deg)),
        h("div", {}, h("span", { class: "axis-label" }, "pitch"), fmtAngle(m.pitch_deg, m.pitch_sd_deg)),
        h("div", {}, h("span", { class: "axis-label" }, "yaw"), fmtAngle(m.yaw_deg, m.yaw_sd_deg)),
        Number.isFinite(m.n_static) ? h("div", { class: "muted small" },
          `roll, pitch from ${m.n_static} samples at rest; yaw from ${m.n_run ?? 0} of the straight run`) : null)
      : h("span", { class: "muted", "data-testid": "mounting" }, "not estimated (the replay gave no mounting option)")],
  ], { testid: "alignment", hint: "value \u00b1 1\u03c3" });
}

function inputsCard(r) {
  const p = r.params || {};
  const init = p.initial || {};
  const mount = p.mounting;
  let mountText = "not removed";
  if (mount && (mount.run_start_s != null || mount.run_end_s != null)) mountText = `estimated: level rest, straight run ${num(mount.run_start_s)}\u2013${num(mount.run_end_s)} s`;
  else if (mount) mountText = `given: roll ${num(mount.roll_deg ?? 0)}\u00b0, pitch ${num(mount.pitch_deg ?? 0)}\u00b0, yaw ${num(mount.yaw_deg ?? 0)}\u00b0`;
  const rejected = r.nmea_rejected || [];
  const body = [
    propsCard("Inputs", [
      ["Start", `${num(init.lat_deg, 6)}\u00b0, ${num(init.lon_deg, 6)}\u00b0, ${num(init.alt_m ?? 0, 1)} m`
        + (init.yaw_deg != null ? ` \u00b7 yaw ${num(init.yaw_deg)}\u00b0` : "")],
      ["Rest period", p.static_s != null ? `${num(p.static_s)} s at the start` : "\u2013"],
      ["IMU rate", p.rate_hz ? `${num(p.rate_hz)} Hz` : "\u2013"],
      ["Heading from", HEADING_FROM[p.heading || "auto"] || humanize(p.heading)],
      ["Denoising", denoiseText(p.denoise)],
      ["Mounting", mountText],
      ["Lever arm", Array.isArray(p.lever_arm) ? `(${p.lever_arm.map((v) => num(v, 3)).join(", ")}) m` : "none"],
      ["Study sequence", p.compare ? "raw / denoised / denoised + mounting replayed" : "not asked (compare off)"],
      ["Calibration", calibrationText(p.calibration)],
      ["GPS", `${(r.gps || []).length} fixes reached the filter \u00b7 ${rejected.length} NMEA line${rejected.length === 1 ? "" : "s"} rejected`],
    ], { testid: "inputs" }),
  ];
  if (rejected.length) {
    const tbl = table({
      testid: "nmea-rejected",
      head: [h("th", { scope: "col", class: "num" }, "Line"), h("th", { scope: "col", class: "num" }, "t (s)"), h("th", { scope: "col" }, "Why")],
      rows: rejected.map((x) => h("tr", {}, h("td", { class: "num" }, String(x.index ?? "")),
        h("td", { class: "num" }, Number.isFinite(x.t) ? fixed(x.t, 2) : "\u2013"), h("td", {}, x.reason || ""))),
    });
    body.push(card(`NMEA lines rejected (${rejected.length})`, rejected.length > 6
      ? h("details", { class: "captures-more" }, h("summary", {}, "Show the lines (bad checksum, status V, cut line...)"), tbl)
      : tbl, { hint: "never reached the filter" }));
  }
  return body;
}

// ---- figures ---------------------------------------------------------------

function decimationNote(r) {
  const sol = r.solutions?.ins_gps || r.solutions?.ins;
  const n = sol?.t?.length || 0;
  const rate = r.params?.rate_hz;
  const most = MAX_POINTS.toLocaleString("en-US");
  if (!rate || n < 2) return `Each line is drawn from at most ${most} points.`;
  const stride = Math.max(1, Math.round((sol.t[1] - sol.t[0]) * rate));
  if (stride <= 1) return `Every one of the ${n.toLocaleString("en-US")} IMU samples is drawn.`;
  return `Decimated for display: ${n.toLocaleString("en-US")} points per line, one every ${stride} IMU samples `
    + `(${num(rate / stride, 3)} Hz; at most ${most} per line), which keeps the shape of a drive; `
    + "the drift table uses every stored sample.";
}

function trajectoryCard(r, ctx) {
  const fig = figure(ctx, {
    id: "trajectory-figure", testid: "trajectory-figure", className: "figure figure-traj",
    label: "North-east trajectories in metres from the start: the study's free-inertial solutions, INS/GPS, GPS fixes and truth",
    filename: `replay-${r.id}-trajectory`,
    build: (el) => {
      const fig = trajectoryFigure(r, { narrow: el.clientWidth > 0 && el.clientWidth < 960 });
      if (fig.fitted) {
        fitNote.textContent = "The view opens on the drive; the free-inertial lines drift out of it "
          + "(\u201cShow all lines\u201d fits them too). ";
      }
      return fig;
    },
  });
  const fitNote = h("span", { "data-testid": "fit-note" });
  const variants = hasVariants(r);
  return card("Trajectories, north-east", [fig,
    h("p", { class: "figure-note" },
      "Metres from the start position, equal scales. ",
      variants ? "The study's sequence: raw INS, denoised, then with the mounting misalignment removed; "
        + "\u201cFree INS\u201d (this replay's own options) starts hidden, click its legend entry to show it. " : "",
      "Open circles: GPS fixes that reached the filter. ", r.truth ? "Grey band: the simulated truth. " : "",
      fitNote, "Drag to zoom, double-click to go back. ", h("span", { "data-testid": "decimation" }, decimationNote(r)))],
  { hint: "drag to zoom", testid: "trajectory" });
}

function errorCard(r, ctx) {
  if (!r.truth?.t?.length) {
    return card("Errors against the truth", h("p", { class: "empty", "data-testid": "no-truth" },
      "This replay carries no truth (a recorded drive), so there is no error against it: the drift table gives the "
      + "distance of each solution to the GPS fixes instead."), { testid: "errors" });
  }
  const fig = figure(ctx, {
    id: "error-figure", testid: "error-figure", className: "figure figure-errors",
    label: "Horizontal and heading error of each solution against the simulated truth, against time",
    filename: `replay-${r.id}-errors`,
    build: () => errorFigure(r),
  });
  return card("Errors against the truth", [fig, h("p", { class: "figure-note" },
    "Horizontal distance to the truth at each solution time (log scale, so the filter's metres and the free INS's "
    + "drift read on one axis) and the heading error, solution \u2212 truth.")], { hint: "simulated drive", testid: "errors" });
}

function attitudeCard(r, ctx) {
  const fig = figure(ctx, {
    id: "attitude-figure", testid: "attitude-figure", className: "figure figure-attitude",
    label: "Roll, pitch and yaw of each solution against time",
    filename: `replay-${r.id}-attitude`,
    build: () => attitudeFigure(r),
  });
  return card("Attitude", [fig, h("p", { class: "figure-note" },
    "Roll, pitch and yaw (heading) of each solution; yaw is unwrapped so a full circle reads as a ramp. "
    + "Hover for the values of every line at one time; click a legend entry to hide or show a solution.")],
  { hint: "degrees", testid: "attitude" });
}

function uncertaintyCard(r, ctx) {
  const n = r.uncertainty?.t?.length || 0;
  const fixes = (r.gps || []).length; // what the note counts: fixes, not covariance samples
  if (!n || !fixes) {
    return card("Filter uncertainty", h("p", { class: "empty" }, "The filter had no GPS update, so it reports no covariance."), { testid: "uncertainty" });
  }
  const fig = figure(ctx, {
    id: "uncertainty-figure", testid: "uncertainty-figure", className: "figure figure-uncertainty",
    label: "The INS/GPS filter's 1-sigma position and attitude uncertainty after each GPS update",
    filename: `replay-${r.id}-uncertainty`,
    build: () => uncertaintyFigure(r),
  });
  return card("Filter uncertainty (1\u03c3)", [fig, h("p", { class: "figure-note" },
    `The error-state filter's standard deviations, updated with ${fixes} GPS fix${fixes === 1 ? "" : "es"}. `,
    r.truth ? "Thin grey: the INS/GPS's actual error against the truth, which should mostly stay within about twice the 1\u03c3 line." : "")],
  { hint: "from the covariance", testid: "uncertainty" });
}

// ---- summary, head ------------------------------------------------------------

function summaryStrip(r) {
  const d = r.drift || {};
  const aided = d.ins_gps || {};
  const truth = hasTruthDrift(d);
  const checks = r.checks || [];
  const failed = checks.filter((c) => !c.passed && c.severity !== "warning").length;
  const warned = checks.filter((c) => !c.passed && c.severity === "warning").length;
  const checkText = (failed ? `${failed} of ${checks.length} failed` : `${checks.length - warned} of ${checks.length} passed`)
    + (warned ? ` \u00b7 ${warned} warning${warned === 1 ? "" : "s"}` : "");
  const free = d.raw || d.ins || {};
  const freeKey = d.raw ? "raw" : "ins";
  const rate = r.params?.rate_hz;
  const dur = aided.duration_s;
  return h("div", { class: "summary summary-replay" },
    summaryItem("Duration", Number.isFinite(dur) ? `${num(dur, 1)} s` : "\u2013", "duration"),
    summaryItem("IMU rate", rate ? `${num(rate)} Hz` : "\u2013", "imu"),
    summaryItem("GPS fixes used", `${(r.gps || []).length}${(r.nmea_rejected || []).length ? ` \u00b7 ${r.nmea_rejected.length} rejected` : ""}`, "gps-fixes"),
    summaryItem("Heading from", HEADING_FROM[r.alignment?.heading?.method] || humanize(r.alignment?.heading?.method || "\u2013"), "heading-method"),
    summaryItem(truth ? "INS/GPS horizontal RMS" : "INS/GPS vs GPS RMS",
      `${fixed(truth ? aided.horizontal_rms_m : aided.vs_gps_rms_m, M_DECIMALS)} m`, "aided-rms"),
    summaryItem(truth ? `${solutionLabel(freeKey)} final error` : `${solutionLabel(freeKey)} max vs GPS`,
      `${fixed(truth ? free.horizontal_final_m : free.vs_gps_max_m, M_DECIMALS)} m`, "free-final"),
    summaryItem("Checks", checkText, "checks-count", "warnings flag data to look at; they do not stop the replay"));
}

function head(r) {
  return pageHead({
    title: h("span", { "data-testid": "replay-name" }, r.name || `Replay ${r.id}`),
    badges: [replayStatus(r), r.truth || hasTruthDrift(r.drift) ? badge("simulated \u00b7 truth known", "neutral") : null],
    meta: [`Replay #${r.id} \u00b7 by ${r.created_by || "\u2013"} \u00b7 `, dateTime(r.created_at),
      r.finished_at && r.status === "done" ? [" \u00b7 finished ", dateTime(r.finished_at)] : null],
  });
}

const CHECK_LABELS = {
  imu_gaps: "IMU sample gaps",
  nmea_lines: "NMEA lines",
  gravity_magnitude: "Gravity magnitude at rest",
  stillness_accel: "At rest: accelerometers",
  stillness_gyro: "At rest: gyroscopes",
  straight_run: "Straight run (mounting yaw)",
  gps_gating: "GPS innovation gating",
};

function drawDone(body, r, ctx) {
  const [inputs, ...nmea] = inputsCard(r);
  replace(body,
    head(r),
    summaryStrip(r),
    trajectoryCard(r, ctx),
    h("div", { class: "section" }, driftCard(r)),
    h("div", { class: "grid grid-2 section" },
      h("div", { class: "stack" }, alignmentCard(r), inputs),
      h("div", { class: "stack" },
        checksCard({ checks: r.checks || [] }, { labels: CHECK_LABELS, order: Object.keys(CHECK_LABELS), hint: "open a group for the details" }),
        nmea)),
    h("div", { class: "section" }, errorCard(r, ctx)),
    h("div", { class: "section" }, attitudeCard(r, ctx)),
    h("div", { class: "section" }, uncertaintyCard(r, ctx)));
}

function drawPending(body, r) {
  // The plotting library (~5 MB of script) loads while the job runs, not after it.
  loadPlotly().catch(() => {}); // a failure shows on the figures themselves
  const queued = r.status === "queued";
  const pct = Math.round((r.progress || 0) * 100);
  replace(body,
    head(r),
    card(queued ? "Waiting for a worker" : "Replaying", [
      h("p", { class: "muted", "aria-live": "polite", "data-testid": "progress-text" },
        queued ? "The replay is queued; it starts when a background worker is free."
          : `Alignment, free INS, the INS/GPS filter${r.params?.compare ? " and the study's sequence" : ""}: ${pct} % done.`),
      progressBar(r.progress || 0, { indeterminate: queued && !r.progress }),
      h("p", { class: "muted small", "data-testid": "poll-note" }, "This page updates by itself; you may leave it and come back."),
    ], { testid: "pending" }));
}

function drawFailed(body, r) {
  const e = r.error || {};
  replace(body,
    head(r),
    h("div", { class: "notice notice-error", role: "alert", "data-testid": "error" },
      h("strong", {}, "The replay failed"),
      h("div", {}, e.field ? [h("span", { class: "field" }, fieldLabel(e.field)), ": "] : null,
        e.message ? plainWithDetails(e.message) : "no reason was recorded"),
      h("div", { class: "small" }, "Fix the input and upload it again from the ", h("a", { href: "#/replays" }, "replays list"), ".")));
}

export default {
  path: "/replays/:id",
  section: "replays",
  title: (p) => `Replay ${p.id}`,
  async render(outlet, { id }, ctx) {
    const crumbs = h("div", {}, breadcrumbs([["Replays", "#/replays"], [`Replay ${id}`]]));
    const body = h("div", {}, loading(`Loading replay ${id}`));
    replace(outlet, crumbs, body);
    let drawnPending = false;

    async function look() {
      // Once it is known to be pending, each look is a long poll: the server answers as soon as the job
      // ends (or after WAIT_S, for the progress), so the figures come within a tenth of a second of it.
      const wait = drawnPending ? WAIT_S : undefined;
      const r = await api.replay(id, { max_points: MAX_POINTS, wait_s: wait }, { signal: ctx.signal });
      if (!ctx.isCurrent()) return STOP;
      replace(crumbs, breadcrumbs([["Replays", "#/replays"], [r.name || `Replay ${r.id}`]]));
      if (isPending(r)) {
        drawPending(body, r);
        drawnPending = true;
        return 0; // the next look is a long poll: at once
      }
      if (r.status === "failed") {
        drawFailed(body, r);
      } else {
        drawDone(body, r, ctx);
        if (drawnPending) body.querySelector("h1")?.focus({ preventScroll: true });
      }
      return STOP;
    }
    // While waiting for a job, a busy or restarting server is no reason to give up:
    // say so and look again, a little later each time.
    function onMiss(err, wait) {
      const note = body.querySelector('[data-testid="poll-note"]');
      if (note) note.textContent = `The server did not answer the last look (${err.message}); trying again in ${Math.round(wait / 1000)} s.`;
    }
    function onError(err) {
      replace(body, pageHead({ title: `Replay ${id}` }),
        errorNotice(err, { retry: err.status === 404 ? undefined : load, context: `Loading replay ${id}` }),
        err.status === 404 ? h("p", {}, h("a", { href: "#/replays" }, "Back to the replays")) : null);
    }
    function load() {
      return poll(look, { ctx, intervalMs: POLL_MS.replay, retry: (err) => drawnPending && transient(err), onMiss, onError }).ready;
    }
    await load();
  },
};

