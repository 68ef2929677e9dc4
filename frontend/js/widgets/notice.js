// Error notices in a technician's words, the technical text behind ONE closed
// "Technical details" disclosure. The owner of that disclosure: every page that shows
// an API answer's words (errorNotice, apiProblem) or a stored message that may hold
// jargon (plainWithDetails) goes through here. The words come from plain.js.

import { h } from "../dom.js";
import { ApiError, statusTitle, plainDetail } from "../api.js";
import { fieldLabel, plainText } from "../plain.js";
import { disclosure } from "./disclosure.js";

/** The closed "Technical details" disclosure: what was asked and answered, for a supervisor or a bug report. */
export function technicalDetails(technical) {
  const text = typeof technical === "string" ? technical : JSON.stringify(technical, null, 1);
  return disclosure("Technical details", h("pre", { class: "mono small" }, text),
    { className: "disclosure tech-details", testid: "error-technical" });
}

/** `text` in words, plus the disclosure when words had to be dropped. `fallback` if none are left. */
export function plainWithDetails(text, fallback = "The workbench refused this; the technical details say why.") {
  const plain = plainText(text);
  const full = String(text || "");
  const out = [h("span", {}, plain || fallback)];
  if (plain !== full.replace(/\s+/g, " ").trim()) out.push(technicalDetails(full));
  return out;
}

/** An ApiError's detail in words plus its technical disclosure (a page's own heading goes before it). */
export function apiProblem(err, fallback = "The workbench refused this; the technical details say why.") {
  if (!(err instanceof ApiError)) return plainWithDetails((err && err.message) || String(err), fallback);
  return [h("span", {}, plainDetail(err.detail) || fallback), err.technical ? technicalDetails(err.technical) : null];
}

/**
 * An error notice. A 422 lists each field in words with its message; other errors show the
 * API's `detail` in words under a plain heading; what was asked and answered sits in a
 * closed "Technical details" disclosure. `retry` adds a "Try again" button.
 */
export function errorNotice(err, { retry, context } = {}) {
  const isApi = err instanceof ApiError;
  const title = isApi ? statusTitle(err.status) : "Something went wrong in the page";
  let body;
  if (isApi && err.fieldErrors.length) {
    body = h("ul", {}, err.fieldErrors.map((e) => h("li", {},
      e.field ? h("span", { class: "field" }, fieldLabel(e.field)) : null, e.field ? ": " : null,
      plainText(e.msg) || "not accepted")));
  } else if (isApi) {
    const words = plainDetail(err.detail) || (err.detail ? "" : err.message);
    body = h("div", {}, words || "The workbench refused this; the technical details say why.");
  } else {
    body = h("div", {}, plainWithDetails((err && err.message) || String(err)));
  }
  return h("div", { class: "notice notice-error", role: "alert", "data-testid": "error" },
    h("strong", {}, context ? `${context}: ${title}` : title), body,
    isApi && err.technical ? technicalDetails(err.technical) : null,
    retry ? h("div", { class: "form-actions" },
      h("button", { type: "button", class: "button", onClick: retry }, "Try again")) : null);
}
