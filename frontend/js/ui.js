// Small building blocks shared by the views: page heading, breadcrumbs, badges,
// error notices in plain language.

import { h } from "./dom.js";
import { ApiError, statusTitle, describeDetail } from "./api.js";
import { detailsDisclosure, fieldLabel, plainText, plainWithDetails } from "./plain.js";

/** Breadcrumb trail: [["Units", "#/units"], ["GX3-1", "#/units/GX3-1"], ["Calibration 3"]]. */
export function breadcrumbs(items) {
  return h("nav", { class: "breadcrumbs", "aria-label": "Breadcrumb" },
    h("ol", {}, items.map(([label, link], i) => h("li", {},
      link && i < items.length - 1 ? h("a", { href: link }, label) : h("span", { "aria-current": "page" }, label)))));
}

/** Page heading; the h1 takes focus after navigation (keyboard and screen-reader users land on it). */
export function pageHead({ title, badges = [], meta, actions }) {
  return h("div", { class: "page-head" },
    h("div", {},
      h("h1", { tabindex: "-1", "data-focus": "" }, h("span", {}, title), badges),
      meta ? h("div", { class: "meta" }, meta) : null),
    actions ? h("div", { class: "actions" }, actions) : null);
}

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

/**
 * An error notice. A 422 lists each field with its message; other errors show the
 * API's `detail` sentence under a plain heading. `retry` adds a "Try again" button.
 */
export function errorNotice(err, { retry, context } = {}) {
  const isApi = err instanceof ApiError;
  const title = isApi ? statusTitle(err.status) : "Something went wrong in the page";
  let body;
  // Fields in words and sentences without API jargon; the technical text behind "Details" (plain.js).
  if (isApi && err.fieldErrors.length) {
    body = h("div", {}, h("ul", {}, err.fieldErrors.map((e) => h("li", {},
      e.field ? h("span", { class: "field" }, fieldLabel(e.field)) : null, e.field ? ": " : null,
      plainText(e.msg) || "not accepted"))), detailsDisclosure(describeDetail(err.detail)));
  } else {
    const text = isApi ? describeDetail(err.detail) || err.message : (err && err.message) || String(err);
    body = h("div", {}, plainWithDetails(text));
  }
  return h("div", { class: "notice notice-error", role: "alert", "data-testid": "error" },
    h("strong", {}, context ? `${context}: ${title}` : title), body,
    retry ? h("div", { class: "form-actions" },
      h("button", { type: "button", class: "button", onClick: retry }, "Try again")) : null);
}

/** A card with a heading. */
export function card(title, children, { hint, testid, className = "" } = {}) {
  return h("section", { class: `card ${className}`.trim(), "data-testid": testid, "aria-label": title },
    h("h2", {}, h("span", {}, title), hint ? h("span", { class: "hint" }, hint) : null),
    children);
}
