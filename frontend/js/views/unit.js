// #/units/<serial>: the unit and its calibrations, newest first; its revision
// history per kind (draft, approved, superseded; the one in force), and the audit
// trail of everything done to it.

import { api, hasRole } from "../api.js";
import { h, replace, table, loading } from "../dom.js";
import { dateTime, humanize, shortHash } from "../format.js";
import { href } from "../router.js";
import { KIND_LABEL, resultBadge, statusBadge } from "../widgets/badges.js";
import { checkState } from "../widgets/checks.js";
import { errorNotice } from "../widgets/notice.js";
import { breadcrumbs, card, pageHead } from "../widgets/page.js";

function calibrationRows(cals) {
  return cals.map((c) => {
    // The same words as the calibration page: failed checks and warnings apart.
    const states = (c.checks || []).map(checkState);
    const failed = states.filter((x) => x === "fail").length, warned = states.filter((x) => x === "warn").length;
    const note = [failed ? `${failed} check${failed === 1 ? "" : "s"} failed` : null,
      warned ? `${warned} warning${warned === 1 ? "" : "s"}` : null].filter(Boolean).join(", ");
    return h("tr", { "data-calibration": c.id },
      h("th", { scope: "row" }, h("a", { href: href("/calibrations", String(c.id)) },
        `${KIND_LABEL[c.kind] || c.kind} calibration #${c.id}`)),
      h("td", { class: "num" }, `r${c.revision}`),
      h("td", {}, statusBadge(c.status)),
      h("td", {}, resultBadge(c.passed),
        note ? h("span", { class: "muted small", "data-testid": "checks-note" }, ` ${note}`) : null),
      h("td", {}, dateTime(c.created_at)),
      h("td", {}, c.created_by || "\u2013"),
      h("td", { class: "muted small" }, c.method || ""));
  });
}

function historyCard(hist) {
  const kinds = Object.entries(hist.kinds || {}).filter(([, k]) => k.revisions.length);
  if (!kinds.length) return null;
  return card("History", kinds.map(([kind, k]) => [
    h("h3", {}, `${KIND_LABEL[kind] || kind}`, h("span", { class: "muted small" },
      k.current ? ` · in force: #${k.current}` : " · none approved yet")),
    table({
      testid: `history-${kind}`,
      head: ["Revision", "Calibration", "Status", "Result", "Recorded", "Approved", "Inputs"].map((t) => h("th", { scope: "col" }, t)),
      rows: k.revisions.map((r) => h("tr", { "data-calibration": r.id, class: r.id === k.current ? "current" : undefined },
        h("td", {}, `r${r.revision}`, r.id === k.current ? h("span", { class: "badge badge-approved" }, "in force") : null),
        h("th", { scope: "row" }, h("a", { href: href("/calibrations", String(r.id)) }, `#${r.id}`)),
        h("td", {}, statusBadge(r.status), r.superseded_by ? h("span", { class: "muted small" }, ` by #${r.superseded_by}`) : null),
        h("td", {}, resultBadge(r.passed)),
        h("td", {}, dateTime(r.created_at), h("span", { class: "muted small" }, ` ${r.created_by}`)),
        h("td", {}, r.approved_at ? [dateTime(r.approved_at), h("span", { class: "muted small" }, ` ${r.approved_by}`)] : "\u2013"),
        h("td", {}, shortHash(r.inputs_sha256)))),
    })]), { hint: "oldest first, per kind", testid: "history" });
}

function auditCard(events) {
  return card("Audit trail", events.length
    ? h("details", { class: "captures-more", "data-testid": "audit", open: events.length <= 8 },
      h("summary", {}, `${events.length} entr${events.length === 1 ? "y" : "ies"}`, h("span", { class: "muted" }, " \u00b7 who did what, when")),
      table({
        testid: "audit-table",
        head: ["When", "Who", "Action", "What", "Inputs"].map((t) => h("th", { scope: "col" }, t)),
        rows: events.map((e) => h("tr", { "data-action": e.action },
          h("td", {}, dateTime(e.at)),
          h("td", {}, e.actor, h("span", { class: "muted small" }, ` ${e.role || ""}${e.token_id ? ` \u00b7 token ${e.token_id}` : ""}`)),
          h("td", {}, humanize(e.action.replace(/\./g, " "))),
          h("td", {}, e.entity === "calibration" ? h("a", { href: href("/calibrations", String(e.entity_id)) }, `calibration #${e.entity_id}`)
            : `${e.entity} ${e.entity_id}`),
          h("td", {}, e.inputs_sha256 ? shortHash(e.inputs_sha256) : "\u2013"))),
      }))
    : h("p", { class: "empty" }, "No audit entries for this unit."), { hint: "newest first, append-only", testid: "audit-card" });
}

export default {
  path: "/units/:serial",
  section: "units",
  title: (p) => `Unit ${p.serial}`,
  async render(outlet, { serial }, ctx) {
    const body = h("div", {}, loading(`Loading unit ${serial}`));
    replace(outlet, breadcrumbs([["Units", "#/units"], [serial]]), body);

    async function load() {
      replace(body, loading(`Loading unit ${serial}`));
      let unit, cals;
      try {
        [unit, cals] = await Promise.all([
          api.unit(serial, { signal: ctx.signal }),
          api.unitCalibrations(serial, { signal: ctx.signal }),
        ]);
      } catch (err) {
        if (err.name === "AbortError" || !ctx.isCurrent() || err.status === 401) return;
        replace(body, pageHead({ title: `Unit ${serial}` }),
          errorNotice(err, { retry: err.status === 404 ? undefined : load, context: `Loading unit ${serial}` }),
          err.status === 404 ? h("p", {}, h("a", { href: "#/units" }, "Back to the units list")) : null);
        return;
      }
      if (!ctx.isCurrent()) return;
      const latest = cals[0];
      // History and audit are extras: the page stands without them.
      const [hist, events] = await Promise.all([
        api.unitHistory(serial, { signal: ctx.signal }).catch((err) => err),
        // The audit trail is for supervisors and admins (others would get a refusal).
        hasRole("supervisor", "admin") ? api.audit({ unit: serial, limit: 200 }, { signal: ctx.signal }).catch((err) => err) : null,
      ]);
      if (!ctx.isCurrent()) return;
      replace(body,
        pageHead({
          title: h("span", { class: "mono", "data-testid": "unit-serial" }, unit.serial),
          meta: [`${unit.model} \u00b7 registered `, dateTime(unit.created_at)],
          actions: hasRole("technician", "supervisor", "admin")
            ? h("a", { class: "button button-primary", href: href("/calibrate", unit.serial), "data-testid": "calibrate-unit" },
              "Calibrate this unit")
            : null,
        }),
        h("div", { class: "summary" },
          h("div", { class: "item" }, h("span", { class: "label" }, "Model"), h("span", { class: "value" }, unit.model)),
          h("div", { class: "item" }, h("span", { class: "label" }, "Calibrations"),
            h("span", { class: "value" }, String(cals.length))),
          h("div", { class: "item" }, h("span", { class: "label" }, "Latest"),
            h("span", { class: "value" }, latest ? [resultBadge(latest.passed), " ", statusBadge(latest.status)] : "none"))),
        card("Calibrations", cals.length
          ? table({
            testid: "calibrations-table",
            head: ["Calibration", "Revision", "Status", "Result", "Date", "By", "Method"].map((t, i) =>
              h("th", { scope: "col", class: i === 1 ? "num" : undefined }, t)),
            rows: calibrationRows(cals),
          })
          : h("p", { class: "empty" }, "No calibrations yet. Start one with \u201cCalibrate this unit\u201d, or let a test fixture send its captures."),
        { hint: "newest first" }),
        h("div", { class: "section" }, hist instanceof Error ? errorNotice(hist, { context: "History" }) : historyCard(hist)),
        events === null ? null
          : h("div", { class: "section" }, events instanceof Error ? errorNotice(events, { context: "Audit trail" }) : auditCard(events)));
    }
    await load();
  },
};
