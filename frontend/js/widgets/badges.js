// Status chips: a coloured badge, the Pass / Fail of a result, a record's workflow status.

import { h } from "../dom.js";

export function badge(text, kind = "neutral", attrs = {}) {
  return h("span", { class: `badge badge-${kind}`, ...attrs }, text);
}

/** Overall result of a calibration: Pass / Fail. */
export function resultBadge(passed) {
  return passed
    ? badge("\u2713 Pass", "pass", { "data-testid": "result", title: "every error-level check passed" })
    : badge("\u2717 Fail", "fail", { "data-testid": "result", title: "at least one error-level check failed" });
}

/** Workflow status: draft / approved / ... */
export function statusBadge(status) {
  const kind = status === "approved" ? "approved" : "neutral";
  return badge(status || "unknown", kind, { "data-testid": "status" });
}

export const KIND_LABEL = { accel: "Accelerometer", gyro: "Gyroscope", thermal: "Thermal" };
