// What the guided-procedure pages share (views/procedure.js for one unit, views/batch*.js for
// several units on one fixture): the words of kinds and states, durations, the up direction a
// step asks for, a step's check list, the live detection line, the capture countdown, the
// end-of-capture chime, an action's problem in words and the confirmation dialog.

import { ApiError } from "../api.js";
import { RAD_TO_DEG as R2D } from "../constants.js";
import { h, replace } from "../dom.js";
import { humanize } from "../format.js";
import { plainText, subjectText } from "../plain.js";
import { apiProblem, errorNotice, plainWithDetails } from "./notice.js";

export const KIND_TEXT = {
  "six-face": { title: "Six-face (accelerometer)", short: "Six-face",
    about: "Six static positions, one per face. About 2 minutes with 10 s captures." },
  "rate-table": { title: "Rate table (gyroscope)", short: "Rate table",
    about: "The 24 cases: 1, 6, 12, 18 rpm, both senses, level / rolled 85\u00b0 / pitched 85\u00b0. About 25 minutes with 60 s captures." },
};
/** Every kind a batch may be (the single-unit Calibrate page offers the first two; thermal has its own page). */
export const ALL_KIND_TEXT = {
  ...KIND_TEXT,
  thermal: { title: "Thermal (temperature chamber)", short: "Thermal",
    about: "Bias against temperature: the chamber visits each temperature with every unit inside. Usually a night." },
};
export const DEFAULT_CAPTURE = { "six-face": 10, "rate-table": 60 };
/** A procedure's state in words and the badge colour it gets. */
export const STATE_TEXT = {
  awaiting_operator: ["Your turn", "approved"],
  positioning: ["Waiting for the unit", "warn"],
  capturing: ["Capturing", "capture"],
  reviewing: ["Review the step", "approved"],
  awaiting_acceptance: ["Review the result", "approved"],
  done: ["Stored", "pass"],
  aborted: ["Aborted", "fail"],
};
/** A page's stylesheet css/<name>.css, added once. */
export function stylesheet(name) {
  if (document.getElementById(`${name}-css`)) return;
  document.head.append(h("link", { id: `${name}-css`, rel: "stylesheet", href: `/static/css/${name}.css` }));
}
/** The guided pages' stylesheet (css/procedure.css); a batch page adds css/batch.css. */
export function loadProcedureCss({ batch = false } = {}) {
  stylesheet("procedure");
  if (batch) stylesheet("batch");
}

const FACE_UP = { "+x": [1, 0, 0], "-x": [-1, 0, 0], "+y": [0, 1, 0], "-y": [0, -1, 0], "+z": [0, 0, 1], "-z": [0, 0, -1] };

/** The sensor-frame up direction a step asks for: the face up, or the table's tilt (roll, pitch). */
export function upVector(step) {
  if (step.face) return FACE_UP[step.face];
  const c = step.case || { roll_deg: 0, pitch_deg: 0 };
  const r = c.roll_deg / R2D, p = c.pitch_deg / R2D;
  return [Math.sin(p), -Math.sin(r) * Math.cos(p), -Math.cos(r) * Math.cos(p)];
}

/** The tilt axis title of a step's live figure. */
export const tiltText = (step) => (step.face ? `tilt from ${step.face} (deg)` : "tilt (deg)");

/** "42 s", "3 min 5 s"; tenths below 10 s when asked (a countdown). */
export function duration(s, { tenths = false } = {}) {
  if (!Number.isFinite(s)) return "\u2013";
  if (tenths && s < 10) return `${Math.max(0, s).toFixed(1)} s`;
  s = Math.max(0, Math.round(s));
  if (s < 60) return `${s} s`;
  const m = Math.floor(s / 60), r = s % 60;
  return r ? `${m} min ${r} s` : `${m} min`;
}

/** A step's checks, one line each with a pass / warning / fail mark. */
export function checkList(checks, testid = "checks") {
  if (!checks || !checks.length) return null;
  return h("ul", { class: "proc-checks", "data-testid": testid }, checks.map((c) => {
    const kind = c.passed ? "pass" : (c.severity === "warning" ? "warn" : "fail");
    return h("li", { class: `proc-check ${kind}`, "data-check": c.name, "data-passed": c.passed ? "true" : "false" },
      h("span", { class: "proc-check-mark", "aria-hidden": "true" }, c.passed ? "\u2713" : (kind === "warn" ? "!" : "\u2717")),
      h("span", {}, h("strong", {}, humanize(c.name)), c.subject ? h("span", { class: "muted" }, ` ${subjectText(c.subject)}`) : null, ": ",
        ...plainWithDetails(c.detail, "see the technical details")));
  }));
}

/** What the live data show now (`live` of a procedure or of a slot): in place and still, or why not. */
export function detectionLine(live = {}) {
  live = live || {};
  if (live.device) return h("p", { class: "proc-detect proc-detect-bad", "data-testid": "detection" }, "\u26a0 ",
    ...plainWithDetails(live.device, "The IMU has a problem; the technical details say which."));
  const d = live.detection;
  if (!d) return h("p", { class: "proc-detect muted", "data-testid": "detection" }, "Waiting for the live data\u2026");
  return h("p", { class: `proc-detect ${d.ok ? "proc-detect-ok" : "proc-detect-bad"}`, "data-testid": "detection" },
    d.ok ? "\u2713 " : "\u2022 ", plainText(d.message));
}

/** The capture countdown: `p.time_left_s` as read `sinceS` seconds ago, extrapolated. */
export function captureBar(p, sinceS, { what = "the unit" } = {}) {
  const total = p.step.capture_s;
  const left = p.time_left_s ?? total;
  const extrapolated = Math.max(0, left - sinceS);
  const frac = total > 0 ? Math.min(1, Math.max(0, 1 - extrapolated / total)) : 0;
  return h("div", { class: "proc-capture", "data-testid": "capture" },
    h("div", { class: "proc-capture-bar" }, h("span", { style: `width:${(100 * frac).toFixed(1)}%` })),
    h("p", { class: "proc-countdown" }, h("strong", { "data-testid": "time-left" }, duration(extrapolated, { tenths: true })), ` left \u00b7 do not touch ${what}`));
}

// ------------------------------------------------------------------ sound
const SOUND_KEY = "imulab.procedure.sound";
let audio = null;
export function soundOn() { try { return localStorage.getItem(SOUND_KEY) !== "off"; } catch { return true; } }
export function setSound(on) { try { localStorage.setItem(SOUND_KEY, on ? "on" : "off"); } catch { /* private mode */ } }
/** Browsers let a page play sound only after a gesture: called on the first click or key. */
export function unlockAudio() {
  if (audio || !window.AudioContext) return;
  try { audio = new AudioContext(); } catch { audio = null; }
}
/** The end-of-capture cue: two rising notes (passed) or one low note (failed). */
export function chime(passed) {
  if (!soundOn() || !audio) return;
  const notes = passed ? [[880, 0], [1320, 0.16]] : [[220, 0], [196, 0.2]];
  for (const [f, at] of notes) {
    const o = audio.createOscillator(), g = audio.createGain();
    o.frequency.value = f;
    o.type = passed ? "sine" : "triangle";
    const t0 = audio.currentTime + at;
    g.gain.setValueAtTime(0.0001, t0);
    g.gain.exponentialRampToValueAtTime(0.25, t0 + 0.02);
    g.gain.exponentialRampToValueAtTime(0.0001, t0 + (passed ? 0.18 : 0.4));
    o.connect(g).connect(audio.destination);
    o.start(t0);
    o.stop(t0 + 0.45);
  }
}

/** The "sound cue" switch of a live card. */
export function soundSwitch(id) {
  return h("label", { class: "proc-sound", for: id },
    h("input", { type: "checkbox", id, checked: soundOn(), onChange: (e) => setSound(e.target.checked) }), " sound cue");
}

/** An action's error in plain language; a 409 means "not possible in this state" (the detail says why). */
export function problem(err, context) {
  if (err instanceof ApiError && err.status === 409) {
    return h("div", { class: "notice notice-error", role: "alert", "data-testid": "error" },
      h("strong", {}, `${context}: not possible now. `), apiProblem(err));
  }
  return errorNotice(err, { context });
}

/**
 * Ask before something that cannot be undone, in the page's `<dialog>`: `title`, `text`, the
 * `confirm` button's words (red) and the `cancel` button's (focused). `reason` (a label) adds a
 * line of text to say why; `onConfirm(reasonText)` runs on confirm.
 */
export function confirmDialog(dialog, { title, text, confirm, cancel = "Keep going", onConfirm, reason,
  confirmTestid = "confirm", cancelTestid = "keep-going" }) {
  const why = reason ? h("input", { id: "confirm-reason", maxlength: 200, autocomplete: "off", "data-testid": "confirm-reason" }) : null;
  replace(dialog,
    h("form", { method: "dialog" },
      h("h2", {}, title),
      h("p", {}, text),
      why ? h("div", { class: "inline-field" }, h("label", { for: "confirm-reason" }, reason), why) : null,
      h("div", { class: "form-actions" },
        h("button", { type: "button", class: "button button-danger", "data-testid": confirmTestid,
          onClick: () => { dialog.close(); onConfirm(why ? why.value.trim() : undefined); } }, confirm),
        h("button", { type: "submit", class: "button", autofocus: true, "data-testid": cancelTestid }, cancel))));
  dialog.showModal();
}

/** The server's verdict on a simulated unit's result (its bound follows the sigma's degrees of freedom). */
export function agrees(t, worst) {
  return typeof t.agrees === "boolean" ? t.agrees : worst <= (t.bound ?? 4);
}
