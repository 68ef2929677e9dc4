// Error notices in plain language (the technical detail behind a disclosure).

import { h } from "../dom.js";
import { ApiError, statusTitle, describeDetail } from "../api.js";
import { disclosure } from "./disclosure.js";

/**
 * An error notice. A 422 lists each field with its message; other errors show the
 * API's `detail` sentence under a plain heading; what was asked and answered sits in a
 * closed "Technical details" disclosure. `retry` adds a "Try again" button.
 */
export function errorNotice(err, { retry, context } = {}) {
  const isApi = err instanceof ApiError;
  const title = isApi ? statusTitle(err.status) : "Something went wrong in the page";
  let body;
  if (isApi && err.fieldErrors.length) {
    body = h("ul", {}, err.fieldErrors.map((e) => h("li", {},
      e.field ? h("span", { class: "field" }, e.field) : null, e.field ? ": " : null, e.msg)));
  } else {
    const text = isApi ? describeDetail(err.detail) || err.message : (err && err.message) || String(err);
    body = h("div", {}, text);
  }
  return h("div", { class: "notice notice-error", role: "alert", "data-testid": "error" },
    h("strong", {}, context ? `${context}: ${title}` : title), body,
    isApi && err.technical ? disclosure("Technical details", h("pre", { class: "mono small" }, err.technical),
      { testid: "error-technical" }) : null,
    retry ? h("div", { class: "form-actions" },
      h("button", { type: "button", class: "button", onClick: retry }, "Try again")) : null);
}
