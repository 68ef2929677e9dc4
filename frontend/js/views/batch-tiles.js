// The tile of one slot of a batch (views/batch.js): serial, verdict in words and colour, the
// live trace, what the live data show, the checks of this step, the result at a glance and
// the slot's own actions. Large type: read from a step away from the fixture.

import { MS2_TO_MG, RAD_TO_DEG } from "../constants.js";
import { h, replace } from "../dom.js";
import { num } from "../format.js";
import { plainText } from "../plain.js";
import { checksText } from "../widgets/checks.js";
import { agrees, checkList, detectionLine } from "../widgets/procedure-parts.js";

/** A slot's state in words: [symbol and word, colour class, a line under it]. */
export function slotVerdict(s, p) {
  const failedChecks = (s.result && s.result.checks || []).filter((c) => !c.passed && c.severity !== "warning");
  switch (s.state) {
    case "awaiting_operator": return ["Ready to start", "wait", "waits for Ready"];
    case "positioning": return ["Placing", "busy", "waits to be in place and still"];
    case "capturing": return ["Capturing", "busy", "do not touch"];
    case "captured": return ["\u2713 Passed", "pass", `step ${p.step.index + 1} captured, all checks passed`];
    case "failed": return ["\u2717 Failed", "fail", s.error ? "no result could be computed" : `step ${p.step.index + 1}: retake or drop`];
    case "awaiting_acceptance": return failedChecks.length
      ? ["\u2717 Result fails", "fail", `${failedChecks.length} check${failedChecks.length === 1 ? "" : "s"} failed`]
      : ["\u2713 Result ready", "pass", "not stored until you accept"];
    case "done": return failedChecks.length
      ? ["\u2717 Stored, fails", "fail", `calibration #${s.calibration_id}: ${failedChecks.length} check${failedChecks.length === 1 ? "" : "s"} failed`]
      : ["\u2713 Stored", "pass", `calibration #${s.calibration_id}`];
    case "dropped": return ["Dropped", "off", s.dropped && s.dropped.reason ? `reason: ${s.dropped.reason}` : "nothing is stored for it"];
    case "aborted": return ["Aborted", "off", "nothing is stored for it"];
    default: return [s.state, "wait", ""];
  }
}

/** "Bias x 1.2, y -0.4, z 3.1 mg": the result at a glance (six-face mg, rate table deg/s). */
function glance(s, kind) {
  const r = s.result;
  if (!r || !Array.isArray(r.bias)) return null;
  const [factor, unit] = kind === "rate-table" ? [RAD_TO_DEG, "deg/s"] : [MS2_TO_MG, "mg"];
  const t = r.simulator_truth;
  const worst = t ? Math.max((t.bias && t.bias.max_abs_z) || 0, (t.matrix && t.matrix.max_abs_z) || 0) : null;
  return h("div", { class: "batch-glance", "data-testid": "slot-result" },
    h("span", {}, `Bias x ${num(r.bias[0] * factor, 2)}, y ${num(r.bias[1] * factor, 2)}, z ${num(r.bias[2] * factor, 2)} ${unit}`),
    worst === null ? null : h("span", { class: agrees(t, worst) ? "batch-note-ok" : "batch-note-bad", "data-testid": "slot-truth" },
      agrees(t, worst) ? " \u00b7 agrees with the simulated unit" : " \u00b7 off the simulated unit's true values"));
}

/**
 * A tile's parts that live as long as the page: the root (with the live figure's box, kept
 * across redraws) and `draw(p, s, buttons)` that redraws the rest when the slot changed.
 * `buttons(s)` gives the slot's action buttons.
 */
export function slotTile(index) {
  const serial = h("span", { class: "batch-tile-serial mono", "data-testid": "slot-serial" });
  const verdict = h("div", { class: "batch-tile-verdict", "data-testid": "slot-verdict" });
  const live = h("div", { class: "batch-tile-live", "data-testid": "slot-live" });
  const detect = h("div", { class: "batch-tile-detect" });
  const body = h("div", { class: "batch-tile-body" });
  const actions = h("div", { class: "batch-tile-actions" });
  const root = h("section", { class: "batch-tile", "data-testid": "slot", "data-slot": index, "aria-label": `Slot ${index + 1}` },
    h("header", { class: "batch-tile-head" }, h("span", { class: "batch-tile-n" }, `Slot ${index + 1}`), serial),
    verdict, live, detect, body, actions);
  let sig = "";
  return {
    root, live,
    draw(p, s, buttons) {
      replace(detect, ["positioning", "capturing", "awaiting_operator"].includes(s.state) ? detectionLine(s.live) : null);
      const key = JSON.stringify([s.state, s.status, s.checks, s.calibration_id, s.message, p.step.index, p.actions, !!s.result, p.state]);
      if (key === sig) return;
      sig = key;
      const [word, tone, line] = slotVerdict(s, p);
      root.dataset.state = s.state;
      root.className = `batch-tile tone-${tone}`;
      serial.textContent = s.serial;
      replace(verdict, h("strong", { "data-testid": "slot-word" }, word), h("span", {}, line));
      const checks = s.checks || [];
      const failed = checks.filter((c) => !c.passed);
      const steps = s.progress ? `${s.progress.steps_done} of ${s.progress.total} steps accepted` : "";
      replace(body,
        checks.length && !["done", "dropped", "aborted", "awaiting_acceptance"].includes(s.state)
          ? h("p", { class: `batch-tile-checks ${failed.some((c) => c.severity !== "warning") ? "fail" : "pass"}`, "data-testid": "slot-checks" },
            `Checks: ${checksText(checks)}`) : null,
        failed.length && s.state !== "dropped" ? checkList(failed, "slot-failed-checks") : null,
        glance(s, p.kind),
        s.state === "done" ? h("a", { class: "button", href: `#/calibrations/${s.calibration_id}`, "data-testid": "slot-calibration" },
          `Open calibration #${s.calibration_id}`) : null,
        s.message ? h("p", { class: "batch-tile-message muted", "data-testid": "slot-message" }, plainText(s.message)) : null,
        steps && s.status === "active" ? h("p", { class: "muted small" }, steps) : null);
      replace(actions, buttons(s));
    },
  };
}
