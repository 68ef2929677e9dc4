// The checks of a result (calibration, replay), grouped by name with pass / warn / fail marks.

import { h } from "../dom.js";
import { humanize, num } from "../format.js";
import { plainWithDetails } from "./notice.js";
import { card } from "./page.js";

export function checkState(c) {
  if (c.passed) return "pass";
  return c.severity === "warning" ? "warn" : "fail";
}
const MARK = { pass: "\u2713", fail: "\u2717", warn: "!" };

/** "31 of 32 passed, 1 warning" / "2 of 32 failed": the same words in the summary strip and the checks card
 *  (a warning is not a failure: the result still passes). */
export function checksText(checks) {
  const failed = checks.filter((c) => checkState(c) === "fail").length;
  const warned = checks.filter((c) => checkState(c) === "warn").length;
  const warnings = warned ? `, ${warned} warning${warned === 1 ? "" : "s"}` : "";
  return failed ? `${failed} of ${checks.length} failed${warnings}` : `${checks.length - warned} of ${checks.length} passed${warnings}`;
}
const STATE_TEXT = { pass: "passed", fail: "failed", warn: "warning" };

function checkItem(c, subjectText) {
  const state = checkState(c);
  const figures = [c.value != null ? `value ${num(c.value, 4)}` : null, c.limit != null ? `limit ${num(c.limit, 4)}` : null]
    .filter(Boolean).join(", ");
  const subject = c.subject ? subjectText(c.subject) : null;
  return h("li", { class: `check ${state}`, "data-testid": "check", "data-name": c.name, "data-passed": String(!!c.passed), title: figures || undefined },
    h("span", { class: "mark", "aria-hidden": "true" }, MARK[state]),
    h("div", { class: "title" },
      h("span", { class: "sr-only" }, `${STATE_TEXT[state]}: `),
      subject ? h("span", { class: "subject" }, subject) : h("span", {}, "whole result"),
      c.severity === "warning" ? h("span", { class: "badge badge-neutral" }, "warning only") : null),
    h("div", { class: "detail" }, c.detail ? plainWithDetails(c.detail, "see the technical details") : ""));
}

/**
 * Checks grouped by name; a group opens by itself when anything in it did not pass.
 * `labels` names the groups (default: the humanized check name), `subject` turns a
 * check's subject ("cases[3]", "x") into text, `order` lists names to show first.
 */
export function checksCard(cal, { hint = "open a group for its checks", labels = {}, subject = (s) => s, order = [] } = {}) {
  const checks = cal.checks || [];
  const groups = new Map();
  for (const name of order) if (checks.some((c) => c.name === name)) groups.set(name, []);
  for (const c of checks) {
    if (!groups.has(c.name)) groups.set(c.name, []);
    groups.get(c.name).push(c);
  }
  const failed = checks.filter((c) => checkState(c) === "fail").length;
  const warned = checks.filter((c) => checkState(c) === "warn").length;
  const warnings = warned ? `, ${warned} warning${warned === 1 ? "" : "s"}` : "";
  const summary = failed
    ? h("p", { class: "checks-summary fail", "data-testid": "checks-summary" }, `\u2717 ${failed} of ${checks.length} checks failed${warnings}`)
    : h("p", { class: "checks-summary pass", "data-testid": "checks-summary" },
      `\u2713 ${checks.length - warned} of ${checks.length} checks passed${warnings}`);
  const items = [...groups].map(([name, list]) => {
    const states = list.map(checkState);
    const worst = states.includes("fail") ? "fail" : states.includes("warn") ? "warn" : "pass";
    const passedN = states.filter((s) => s === "pass").length;
    const subjects = list.length > 1 ? `${passedN}/${list.length}` : STATE_TEXT[worst];
    return h("details", { class: `check-group ${worst}`, open: worst !== "pass", "data-testid": "check-group", "data-name": name },
      h("summary", {},
        h("span", { class: "mark", "aria-hidden": "true" }, MARK[worst]),
        h("span", { class: "group-name" }, labels[name] || humanize(name)),
        h("span", { class: "group-count" }, subjects)),
      h("ul", { class: "checks" }, list.map((c) => checkItem(c, subject))));
  });
  return card("Checks", [summary, checks.length ? items : h("p", { class: "empty" }, "This result carries no checks.")],
    { hint, testid: "checks" });
}
