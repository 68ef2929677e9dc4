// Building blocks shared by the calibration pages (views/calibration.js for the
// six-face accelerometer result, views/gyro.js for the rate-table gyroscope one):
// page head with the export control and raw captures (matrices, checks, figures and
// the summary strip are widgets/, shared with the other pages).
// The record block under the head (verdict against the model's limits, approval
// with its Approve form, annotations of a draft, certificate) is recordBlock().

import { api, ApiError, getSession, hasRole, saveBlob } from "../api.js";
import { h, replace, table, loading } from "../dom.js";
import { dateTime, num, shortHash } from "../format.js";
import { href } from "../router.js";
import { badge, KIND_LABEL, resultBadge, statusBadge } from "../widgets/badges.js";
import { apiProblem, errorNotice } from "../widgets/notice.js";
import { card, pageHead } from "../widgets/page.js";
import { propsCard } from "../widgets/props.js";

/** rad/s -> deg/h. */
export { RAD_TO_DEG_H } from "../constants.js";

// Shared with the other pages (widgets/); re-exported for the pages that import them from here.
export { at, matrixTable } from "../widgets/matrix.js";
export { checkState, checksCard, checksText } from "../widgets/checks.js";
export { figure } from "../widgets/figure.js";
export { propsCard, summaryItem } from "../widgets/props.js";

// ---- head -----------------------------------------------------------------

export function calibrationTitle(cal) {
  return `${KIND_LABEL[cal.kind] || cal.kind} calibration #${cal.id}`;
}

/** Title with status, result and verdict badges, who/when, the export control, then the record block. */
export function calibrationHead(cal, ctx) {
  return [pageHead({
    title: calibrationTitle(cal),
    badges: [statusBadge(cal.status), resultBadge(cal.passed), cal.verdict ? verdictBadge(cal.verdict) : null],
    meta: ["Unit ", h("a", { href: href("/units", cal.unit), class: "mono" }, cal.unit),
      ` \u00b7 revision ${cal.revision} \u00b7 ${cal.method} \u00b7 by ${cal.created_by} \u00b7 `, dateTime(cal.created_at),
      cal.approved_by ? [` \u00b7 approved by ${cal.approved_by} `, dateTime(cal.approved_at)] : null],
    actions: [exportControls(cal, ctx), certificateLinks(cal, ctx)],
  }), recordBlock(cal, ctx)];
}

// ---- matrices ---------------------------------------------------------------

// ---- checks ---------------------------------------------------------------

// ---- conditions, captures -------------------------------------------------

/**
 * The raw captures stored with the result. With more than `collapseOver` of them
 * the table sits in a closed <details> under a one-line summary.
 */
export function capturesCard(cal, { collapseOver = Infinity } = {}) {
  const caps = cal.captures || [];
  if (!caps.length) {
    return card("Captures", h("p", { class: "empty" }, "No raw captures are stored with this result."), { hint: "raw data stored with the result" });
  }
  const tbl = table({
    testid: "captures-table",
    head: [h("th", { scope: "col" }, "Label"), h("th", { scope: "col", class: "num" }, "Samples"),
      h("th", { scope: "col", class: "num" }, "Duration (s)"), h("th", { scope: "col" }, "SHA-256"), h("th", { scope: "col" }, "Status")],
    rows: caps.map((c) => h("tr", {},
      h("th", { scope: "row", class: "axis" }, c.label),
      h("td", { class: "num" }, String(c.n_samples)),
      h("td", { class: "num" }, c.rate_hz ? num(c.n_samples / c.rate_hz, 2) : "\u2013"),
      h("td", {}, shortHash(c.sha256)),
      h("td", {}, c.status || ""))),
  });
  let body = tbl;
  if (caps.length > collapseOver) {
    const total = caps.reduce((n, c) => n + (c.n_samples || 0), 0);
    const states = [...new Set(caps.map((c) => c.status || "unknown"))];
    body = h("details", { class: "captures-more", "data-testid": "captures" },
      h("summary", {}, `${caps.length} captures, ${total.toLocaleString("en-US")} samples, `
        + (states.length === 1 ? `all ${states[0]}` : states.join(" / ")), h("span", { class: "muted" }, " \u00b7 show the list")),
      tbl);
  }
  return card("Captures", body, { hint: "raw data stored with the result" });
}

// ---- export --------------------------------------------------------------

export function exportControls(cal, ctx) {
  const select = h("select", { id: "export-format", "aria-label": "Export format" }, h("option", { value: "json" }, "json"));
  const button = h("button", { type: "button", class: "button button-primary", "data-testid": "export" }, "Export");
  const status = h("div", { class: "export-status small", "aria-live": "polite" });
  api.exportFormats({ signal: ctx.signal }).then((formats) => {
    if (!ctx.isCurrent() || !Array.isArray(formats) || !formats.length) return;
    replace(select, formats.map((f) => h("option", { value: f.format, title: f.description }, f.format)));
  }).catch(() => { /* keep json: it is always available */ });
  button.addEventListener("click", async () => {
    button.disabled = true;
    replace(status, "Preparing\u2026");
    try {
      const { blob, filename } = await api.exportCalibration(cal.id, select.value, { signal: ctx.signal });
      saveBlob(blob, filename);
      replace(status, `Saved ${filename}`);
    } catch (err) {
      if (err.name === "AbortError" || (err instanceof ApiError && err.status === 401)) return;
      replace(status, errorNotice(err, { context: "Export" }));
    } finally {
      button.disabled = false;
    }
  });
  return [h("div", { class: "inline-field" }, h("label", { for: "export-format" }, "Format"), select), button, status];
}

// ---- figures --------------------------------------------------------------

// ---- record: verdict, approval, annotations, certificate --------------------

/** Verdict against the model's limits: Pass / Fail, with the reason count as tooltip. */
export function verdictBadge(verdict) {
  const n = (verdict.reasons || []).length;
  const w = (verdict.warnings || []).length;
  const title = verdict.passed ? `meets the checks and limits${w ? ` (${w} warning${w === 1 ? "" : "s"})` : ""}` : `${n} reason${n === 1 ? "" : "s"} to fail`;
  return verdict.passed
    ? badge(`Verdict: pass${w ? " with warnings" : ""}`, w ? "warn" : "pass", { "data-testid": "verdict", title })
    : badge("Verdict: fail", "fail", { "data-testid": "verdict", title });
}

const BASIS_TEXT = {
  live: "against the limits in force now (a draft's verdict follows limit changes)",
  "at approval": "frozen at approval, with the limits then in force",
};

const LIMIT_TEXT = {
  bias_max: "|bias|", scale_error_max: "|scale \u2212 1|", misalignment_max: "|misalignment|", noise_max: "noise density",
};

function verdictCard(cal) {
  const v = cal.verdict;
  if (!v) return null;
  const reasons = v.reasons || [];
  const warnings = v.warnings || [];
  const lim = v.limits;
  const limitsText = lim
    ? Object.keys(LIMIT_TEXT).filter((k) => lim[k] != null).map((k) => `${LIMIT_TEXT[k]} \u2264 ${num(lim[k])}`).join(", ")
    : null;
  return card("Verdict", [
    h("p", { class: `checks-summary ${v.passed ? "pass" : "fail"}`, "data-testid": "verdict-summary" },
      v.passed ? "\u2713 Passes its checks and the model's limits" : `\u2717 Fails: ${reasons.length} reason${reasons.length === 1 ? "" : "s"}`),
    reasons.length ? h("ul", { class: "plain-list verdict-reasons", "data-testid": "verdict-reasons" },
      reasons.map((r) => h("li", { class: "fail-text" }, r))) : null,
    warnings.length ? [h("h3", {}, "Warnings"), h("ul", { class: "plain-list", "data-testid": "verdict-warnings" },
      warnings.map((r) => h("li", {}, r)))] : null,
    h("p", { class: "muted small" }, `Basis: ${BASIS_TEXT[v.basis] || v.basis}. `,
      lim ? `Limits of ${lim.model} (${lim.kind}, SI): ${limitsText || "none set"}; set by ${lim.updated_by || "\u2013"} `
        : `No pass/fail limits are set for ${cal.unit_model || "this model"}; only the checks decide. `,
      lim ? dateTime(lim.updated_at) : null),
  ], { testid: "verdict-card", hint: v.basis === "at approval" ? "frozen" : "live" });
}

function approvalDetails(cal) {
  const a = cal.approval;
  return h("dl", { class: "props", "data-testid": "approval" },
    h("dt", {}, "Approved by"), h("dd", {}, a.display_name ? `${a.display_name} (${a.approved_by})` : a.approved_by, ` \u00b7 ${a.role}`),
    h("dt", {}, "When"), h("dd", {}, dateTime(a.approved_at)),
    a.comment ? [h("dt", {}, "Comment"), h("dd", {}, a.comment)] : null,
    a.override_reason ? [h("dt", {}, "Override"), h("dd", { class: "fail-text" }, a.override_reason)] : null,
    a.supersedes ? [h("dt", {}, "Supersedes"), h("dd", {}, h("a", { href: href("/calibrations", String(a.supersedes)) }, `#${a.supersedes}`))] : null,
    a.superseded_by ? [h("dt", {}, "Superseded by"), h("dd", {}, h("a", { href: href("/calibrations", String(a.superseded_by)) }, `#${a.superseded_by}`))] : null);
}

/** The Approve form: comment, and a required override reason when the verdict failed. */
function approveForm(cal, ctx) {
  const failed = cal.verdict && !cal.verdict.passed;
  const comment = h("textarea", { id: "approve-comment", rows: "2", maxlength: "2000" });
  const reason = failed ? h("textarea", { id: "approve-override", rows: "2", maxlength: "2000", required: true, "aria-describedby": "approve-override-hint" }) : null;
  const button = h("button", { type: "submit", class: "button button-primary", "data-testid": "approve" }, failed ? "Approve despite the failed verdict" : "Approve");
  const status = h("div", { "aria-live": "polite" });
  const form = h("form", { class: "approve-form", novalidate: true, "data-testid": "approve-form" },
    h("p", { class: "muted small" }, "Approving makes this revision the one in force for the unit's ",
      `${cal.kind} calibration; it can no longer change, and an older approved revision becomes superseded.`),
    failed ? [h("label", { for: "approve-override" }, "Why it may ship anyway (required)"), reason,
      h("p", { class: "field-hint", id: "approve-override-hint" }, "At least 5 characters; printed on the certificate and kept in the audit log.")] : null,
    h("label", { for: "approve-comment" }, "Comment (optional, printed on the certificate)"), comment,
    h("div", { class: "form-actions" }, button), status);
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    const body = {};
    if (comment.value.trim()) body.comment = comment.value.trim();
    if (failed) {
      const why = reason.value.trim();
      if (why.length < 5) {
        reason.setAttribute("aria-invalid", "true");
        replace(status, h("p", { class: "field-error" }, "Say why it may ship anyway (at least 5 characters): the verdict failed."));
        reason.focus();
        return;
      }
      body.override_reason = why;
    }
    button.disabled = true;
    replace(status, loading("Approving"));
    try {
      await api.approve(cal.id, Object.keys(body).length ? body : undefined, { signal: ctx.signal });
      ctx.rerender();
    } catch (err) {
      if (err.name === "AbortError" || (err instanceof ApiError && err.status === 401)) return;
      // 403 here is the lab's four-eyes rule (the role was allowed to see the form).
      replace(status, err instanceof ApiError && err.status === 403
        ? h("div", { class: "notice notice-error", role: "alert", "data-testid": "error" },
          h("strong", {}, "Another person must approve this calibration"), h("div", {}, apiProblem(err)))
        : errorNotice(err, { context: "Approval" }));
      button.disabled = false;
    }
  });
  // Four-eyes: say so before the click when the signed-in person recorded this calibration.
  const me = getSession();
  if (me && me.name === cal.created_by) {
    api.lab({ signal: ctx.signal }).then((lab) => {
      if (!lab.four_eyes || !form.isConnected) return;
      replace(form, h("p", { class: "notice notice-info", "data-testid": "four-eyes" },
        "You recorded this calibration. This lab's four-eyes rule asks another supervisor or admin to approve it."));
    }).catch(() => { /* the form stays; the server still applies the rule */ });
  }
  return form;
}

function approvalCard(cal, ctx) {
  let body;
  if (cal.approval) body = approvalDetails(cal);
  else if (cal.status !== "draft") body = h("p", { class: "muted" }, `Status ${cal.status}; no approval record.`);
  else if (hasRole("supervisor", "admin")) body = approveForm(cal, ctx);
  else {
    const who = getSession();
    body = h("p", { class: "muted", "data-testid": "approval-pending" }, "Draft: waiting for a supervisor's approval",
      who ? ` (you are signed in as ${who.role}).` : ".");
  }
  return card("Approval", body, { testid: "approval-card", hint: cal.status });
}

const ANNOTATIONS = [
  ["temperature_c", "Temperature (\u00b0C)"], ["procedure", "Procedure"], ["location", "Location"],
  ["equipment", "Equipment"], ["notes", "Notes"],
];

function annotationsShown(c) {
  return ANNOTATIONS.filter(([k]) => c[k] != null && c[k] !== "" && !(Array.isArray(c[k]) && !c[k].length))
    .map(([k, label]) => [label, Array.isArray(c[k]) ? c[k].join("; ") : String(c[k])]);
}

/** Drafts: a form for what the capture request did not say (printed on the certificate). */
function annotateCard(cal, ctx) {
  const c = cal.conditions || {};
  if (cal.status !== "draft" || !hasRole("fixture", "technician", "supervisor", "admin")) {
    const rows = annotationsShown(c);
    return rows.length ? propsCard("Annotations", rows, { testid: "annotations", hint: "immutable" }) : null;
  }
  const field = (key, label, input) => h("div", { class: key === "notes" || key === "equipment" ? "full" : "span-2" },
    h("label", { for: `annotate-${key}` }, label), input);
  const inputs = {
    temperature_c: h("input", { id: "annotate-temperature_c", type: "number", step: "0.1", min: "-60", max: "150", value: c.temperature_c ?? "" }),
    procedure: h("input", { id: "annotate-procedure", type: "text", maxlength: "500", value: c.procedure ?? "" }),
    location: h("input", { id: "annotate-location", type: "text", maxlength: "200", value: c.location ?? "" }),
    equipment: h("input", { id: "annotate-equipment", type: "text", value: (c.equipment || []).join("; "), "aria-describedby": "annotate-equipment-hint" }),
    notes: h("textarea", { id: "annotate-notes", rows: "2", maxlength: "4000" }, c.notes ?? ""),
  };
  const button = h("button", { type: "submit", class: "button", "data-testid": "annotate-save" }, "Save annotations");
  const status = h("div", { "aria-live": "polite" });
  const form = h("form", { class: "form-grid", novalidate: true, "data-testid": "annotate-form" },
    field("temperature_c", "Temperature (\u00b0C)", inputs.temperature_c),
    field("procedure", "Procedure", inputs.procedure),
    field("location", "Location", inputs.location),
    h("div", { class: "full" }, h("label", { for: "annotate-equipment" }, "Equipment"), inputs.equipment,
      h("p", { class: "field-hint", id: "annotate-equipment-hint" }, "Separate items with semicolons: \u201caluminium cube S/N 12; rate table RT-3\u201d.")),
    field("notes", "Notes", inputs.notes),
    h("div", { class: "form-actions full" }, button), h("div", { class: "full" }, status));
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    const t = inputs.temperature_c.value.trim();
    const body = {
      temperature_c: t === "" ? null : Number(t),
      procedure: inputs.procedure.value.trim() || null,
      location: inputs.location.value.trim() || null,
      equipment: inputs.equipment.value.split(";").map((x) => x.trim()).filter(Boolean),
      notes: inputs.notes.value.trim() || null,
    };
    if (!body.equipment.length) body.equipment = null;
    if (t !== "" && !Number.isFinite(body.temperature_c)) {
      inputs.temperature_c.setAttribute("aria-invalid", "true");
      replace(status, h("p", { class: "field-error" }, "Temperature: enter a number in \u00b0C, e.g. 22.5."));
      return;
    }
    button.disabled = true;
    replace(status, loading("Saving"));
    try {
      await api.annotate(cal.id, body, { signal: ctx.signal });
      replace(status, h("p", { class: "notice notice-ok", "data-testid": "annotate-saved" }, "Saved. The certificate prints these."));
    } catch (err) {
      if (err.name === "AbortError" || (err instanceof ApiError && err.status === 401)) return;
      replace(status, errorNotice(err, { context: "Annotations" }));
    } finally {
      button.disabled = false;
    }
  });
  return card("Annotations", [h("p", { class: "muted small" }, "What the capture did not record: printed on the certificate. "
    + "Editable while the calibration is a draft."), form], { testid: "annotations", hint: "draft" });
}

/** Links to the printable certificate. A session cookie lets a plain link open it; a bearer token needs a fetch. */
export function certificateLinks(cal, ctx) {
  const url = (format) => api.certificateUrl(cal.id, format);
  const session = getSession();
  if (session && session.authenticated_by === "session") {
    return h("div", { class: "certificate-links" },
      h("a", { class: "button button-small", href: url("html"), target: "_blank", rel: "noopener", "data-testid": "certificate-html" }, "Certificate (HTML)"),
      h("a", { class: "button button-small", href: url("pdf"), target: "_blank", rel: "noopener", "data-testid": "certificate-pdf" }, "Certificate (PDF)"));
  }
  const status = h("span", { "aria-live": "polite" });
  const get = (format) => async () => {
    replace(status, " preparing\u2026");
    try {
      const { blob, filename } = await api.certificate(cal.id, format, { signal: ctx.signal });
      saveBlob(blob, filename);
      replace(status, ` saved ${filename}`);
    } catch (err) {
      if (err.name === "AbortError" || (err instanceof ApiError && err.status === 401)) return;
      replace(status, errorNotice(err, { context: "Certificate" }));
    }
  };
  return h("div", { class: "certificate-links" },
    h("button", { type: "button", class: "button button-small", "data-testid": "certificate-html", onClick: get("html") }, "Certificate (HTML)"),
    h("button", { type: "button", class: "button button-small", "data-testid": "certificate-pdf", onClick: get("pdf") }, "Certificate (PDF)"), status);
}

/** Verdict, approval and annotations, under the page head. */
export function recordBlock(cal, ctx) {
  return h("div", { class: "grid grid-record section", "data-testid": "record" },
    verdictCard(cal), approvalCard(cal, ctx), annotateCard(cal, ctx));
}
