// #/batches/<id>: run a batch (docs/batches.md): the step's instruction once for the whole
// fixture, one tile per slot (views/batch-tiles.js), the actions of the batch (Ready, Retake the
// failed slots, Accept, Abort) and of one slot (Retake, Drop), the summary when it is stored.
//
// The procedure is the server's state machine, as for one unit (views/procedure.js): this page
// polls it (a long poll) and sends the actions; every slot's live trace is its IMU's WebSocket.
// Keys: Enter = the primary action, Esc = Abort (asks first).

import { api } from "../api.js";
import { LIVE_WINDOW_S, POLL_MS } from "../constants.js";
import { h, loading, replace, table } from "../dom.js";
import { humanize } from "../format.js";
import { liveSocket } from "../live-socket.js";
import { every, poll, STOP } from "../poll.js";
import { createProcedurePlot } from "../plots/procedure-live.js";
import { badge } from "../widgets/badges.js";
import { errorNotice, plainWithDetails } from "../widgets/notice.js";
import { breadcrumbs, pageHead } from "../widgets/page.js";
import { captureBar, chime, confirmDialog, ALL_KIND_TEXT, loadProcedureCss, problem, soundSwitch, STATE_TEXT,
  tiltText, unlockAudio, upVector } from "../widgets/procedure-parts.js";
import { slotTile, slotVerdict } from "./batch-tiles.js";

/** Points per second of a tile's live trace (a small figure; several of them at once). */
const TILE_HZ = 10;
const FINAL = ["done", "aborted"];
const kindName = (kind) => (ALL_KIND_TEXT[kind] || { short: humanize(kind) }).short;
const active = (p) => (p.slots || []).filter((s) => s.status === "active");
const failedSlots = (p) => active(p).filter((s) => s.state === "failed");

function hintFor(p) {
  const failed = failedSlots(p).length;
  switch (p.state) {
    case "awaiting_operator": return "Put every unit in its slot, then press Ready: the fixture moves them all.";
    case "positioning": return "The capture starts by itself once every unit is in place and still.";
    case "capturing": return "Capturing every unit at once: do not touch the fixture.";
    case "reviewing": return failed
      ? `${failed} slot${failed === 1 ? "" : "s"} failed this step: retake ${p.retake_scope === "all" ? "the step (every slot)" : "the failed slots"}, or drop a unit that cannot pass.`
      : "Every unit passed this step.";
    case "awaiting_acceptance": return "Review each unit's result; drop a unit whose result you do not want stored. Nothing is stored until you accept.";
    default: return "";
  }
}

export const batchRun = {
  path: "/batches/:id",
  section: "batch",
  title: (p) => `Batch ${p.id}`,
  async render(outlet, { id }, ctx) {
    loadProcedureCss({ batch: true });
    let proc = null;
    let busy = false;
    let polledAt = 0;
    let poller = null;
    let lastError = null;
    const tiles = new Map(); // slot index -> {tile, plot, socket}
    const crumbs = h("div");
    const head = h("div");
    const notices = h("div", { "aria-live": "assertive" });
    const main = h("section", { class: "card proc-main batch-main", "aria-live": "polite", "data-testid": "procedure" });
    const grid = h("div", { class: "batch-grid", "data-testid": "slots" });
    const summary = h("div", { "data-testid": "summary-box" });
    const dialog = h("dialog", { class: "proc-dialog", "data-testid": "confirm-dialog" });
    replace(outlet, crumbs, head, notices, main, grid, summary, dialog);
    replace(main, loading(`Loading batch ${id}`));

    async function act(action, extra = {}) {
      if (busy || !proc) return;
      busy = true;
      unlockAudio();
      outlet.querySelectorAll("button[data-action]").forEach((b) => { b.disabled = true; });
      try {
        const p = await api.procedureAction(id, { action, ...extra }, { signal: ctx.signal });
        lastError = null;
        replace(notices);
        show(p);
      } catch (err) {
        if (err.name === "AbortError" || !ctx.isCurrent()) return;
        lastError = err;
        replace(notices, problem(err, extra.slot !== undefined ? `${humanize(action)} slot ${extra.slot + 1}` : humanize(action)));
        if (poller) poller.now();
      } finally {
        busy = false;
        outlet.querySelectorAll("button[data-action]").forEach((b) => { b.disabled = false; });
        if (proc) draw(true);
      }
    }
    const button = (action, text, { kind = "", testid, extra, onClick } = {}) => h("button", {
      type: "button", class: `button ${kind}`.trim(), "data-action": action, "data-testid": testid || `action-${action}`,
      disabled: busy, onClick: onClick || (() => act(action, extra)) }, text);

    const askAbort = () => confirmDialog(dialog, { title: "Abort the whole batch?",
      text: "Every unit stops and nothing is stored for any of them. To take out one unit only, drop its slot instead.",
      confirm: "Abort the batch", confirmTestid: "confirm-abort", onConfirm: () => act("abort") });
    const askDrop = (s) => confirmDialog(dialog, { title: `Drop slot ${s.index + 1} (${s.serial})?`,
      text: "This unit leaves the batch and nothing is stored for it; the other units go on. It cannot be undone: "
        + "calibrate the unit again later in a new procedure.",
      confirm: `Drop ${s.serial}`, cancel: "Keep it", confirmTestid: "confirm-drop",
      reason: "Why (kept with the record; optional)",
      onConfirm: (why) => act("drop", { slot: s.index, reason: why || (s.state === "failed" ? "failed its checks" : "dropped by the operator") }) });

    function slotButtons(s) {
      if (FINAL.includes(proc.state) || s.status !== "active") return [];
      const out = [];
      // A retake of one slot: the failed one, or one the technician saw knocked (the others keep their capture).
      if (proc.state === "reviewing" && proc.actions.includes("retake") && proc.retake_scope !== "all") {
        out.push(button("retake", "Retake this slot", { kind: s.state === "failed" ? "button-primary" : "", testid: "slot-retake",
          extra: { slot: s.index } }));
      }
      if (proc.actions.includes("drop")) {
        out.push(button("drop", "Drop\u2026", { kind: s.state === "failed" ? "button-danger" : "button-quiet", testid: "slot-drop",
          onClick: () => askDrop(s) }));
      }
      return out;
    }

    function primary() {
      if (!proc) return null;
      if (proc.state === "awaiting_operator") return "ready";
      if (proc.state === "reviewing") return failedSlots(proc).length ? "retake" : "ready";
      if (proc.state === "awaiting_acceptance") return "accept";
      return null;
    }

    function batchActions(p) {
      const a = p.actions || [];
      const out = [];
      const failed = failedSlots(p).length;
      if (p.state === "awaiting_operator") out.push(button("ready", "Ready", { kind: "button-primary button-big" }));
      if (p.state === "reviewing") {
        if (failed) out.push(button("retake", p.retake_scope === "all" ? "Retake the step" : `Retake the ${failed} failed slot${failed === 1 ? "" : "s"}`,
          { kind: "button-primary button-big" }));
        else out.push(button("ready", p.progress.steps_done + 1 >= p.progress.total ? "See the results" : "Next step",
          { kind: "button-primary button-big" }));
        if (!failed) out.push(button("retake", "Retake the step", { testid: "action-retake-all" }));
      }
      if (p.state === "awaiting_acceptance" && a.includes("accept")) {
        const n = active(p).length;
        out.push(button("accept", `Accept and store ${n} result${n === 1 ? "" : "s"}`, { kind: "button-primary button-big" }));
      }
      if (!FINAL.includes(p.state) && a.includes("abort")) out.push(button("abort", "Abort the batch", { kind: "button-quiet", onClick: askAbort }));
      return out;
    }

    let headSig = "", mainSig = "";
    function draw(force = false) {
      const p = proc;
      const final = FINAL.includes(p.state);
      const [stateText, stateKind] = STATE_TEXT[p.state] || [humanize(p.state), "neutral"];
      const hs = JSON.stringify([p.state, p.step.index, p.progress, (p.slots || []).map((s) => s.status)]);
      if (hs !== headSig || force) {
        headSig = hs;
        const n = (p.slots || []).length, left = active(p).length;
        replace(crumbs, breadcrumbs([["Batch", "#/batch"], [`Batch ${p.id}`]]));
        replace(head, pageHead({
          title: `${kindName(p.kind)} batch: ${n} unit${n === 1 ? "" : "s"}`,
          badges: [badge(stateText, stateKind === "capture" ? "warn" : stateKind, { "data-testid": "state", "data-state": p.state })],
          meta: `${left < n && !final ? `${left} of ${n} units still in the batch \u00b7 ` : ""}started by ${p.created_by}`,
          actions: h("div", { class: "proc-stepcount", "data-testid": "step-count" },
            final ? `${p.progress.steps_done} of ${p.progress.total} steps` : `Step ${p.step.index + 1} of ${p.step.total}`),
        }));
      }
      const ms = JSON.stringify([p.state, p.step.index, p.step.attempt, p.actions, failedSlots(p).length, p.message]);
      if (ms !== mainSig || force) {
        mainSig = ms;
        const step = p.step;
        replace(main,
          final || p.state === "awaiting_acceptance" ? null : h("div", { class: "proc-steptitle" }, h("span", { class: "proc-stepnum" }, `${step.index + 1}`),
            h("div", {}, h("h2", { "data-testid": "step-label" }, step.heading || step.label), step.title ? h("p", { class: "proc-subtitle" }, step.title) : null)),
          ["awaiting_operator", "positioning"].includes(p.state) ? h("p", { class: "proc-instruction", "data-testid": "instruction" }, step.instruction) : null,
          p.state === "capturing" ? captureBar(p, (performance.now() - polledAt) / 1000, { what: "the fixture" }) : null,
          hintFor(p) ? h("p", { class: "proc-hint", "data-testid": "hint" }, hintFor(p)) : null,
          p.error ? h("div", { class: "notice notice-error", role: "alert" }, plainWithDetails(p.error.message)) : null,
          h("div", { class: "proc-actions" }, batchActions(p), final ? null : soundSwitch("batch-sound")),
          h("p", { class: "proc-message muted small", "data-testid": "message" }, plainWithDetails(p.message)));
      }
      for (const s of p.slots || []) drawSlot(p, s);
      drawSummary(p);
    }

    function drawSlot(p, s) {
      let t = tiles.get(s.index);
      if (!t) {
        t = { tile: slotTile(s.index), plot: null, socket: null };
        tiles.set(s.index, t);
        grid.append(t.tile.root);
      }
      t.tile.draw(p, s, slotButtons);
      const wanted = !FINAL.includes(p.state) && s.status === "active" && p.state !== "awaiting_acceptance";
      if (wanted && !t.plot) startLive(t, s);
      if (!wanted && t.plot) stopLive(t);
      if (t.plot && t.plot.setUp) t.plot.setUp(upVector(p.step), tiltText(p.step));
    }

    async function startLive(t, s) {
      t.plot = { pending: true };
      let plot;
      try {
        plot = await createProcedurePlot(t.tile.live, { windowS: LIVE_WINDOW_S, displayHz: TILE_HZ, compact: true });
      } catch (err) {
        replace(t.tile.live, h("p", { class: "muted small" }, `The live trace could not be drawn: ${err.message}`));
        return;
      }
      if (!ctx.isCurrent() || !t.plot || !t.plot.pending) { plot.destroy(); return; }
      t.plot = plot;
      plot.setUp(upVector(proc.step), tiltText(proc.step));
      ctx.onCleanup(() => plot.destroy());
      t.socket = liveSocket(s.imu, TILE_HZ, { ctx, onMessage: (msg) => { if (msg.type === "data" && t.plot === plot) plot.push(msg); } });
    }
    function stopLive(t) {
      if (t.socket) t.socket.close();
      if (t.plot && t.plot.destroy) t.plot.destroy();
      t.socket = null;
      t.plot = null;
      replace(t.tile.live);
    }

    let summarySig = "";
    function drawSummary(p) {
      const sig = JSON.stringify([p.state, (p.slots || []).map((s) => [s.state, s.calibration_id])]);
      if (sig === summarySig) return;
      summarySig = sig;
      if (!FINAL.includes(p.state)) { replace(summary); return; }
      const slots = p.slots || [];
      const stored = slots.filter((s) => s.state === "done").length;
      replace(summary, h("section", { class: "card batch-summary", "data-testid": "summary" },
        h("h2", {}, p.state === "done" ? `Batch stored: ${stored} of ${slots.length} units calibrated` : "Batch aborted"),
        table({ head: ["Slot", "Unit", "Verdict", "Calibration"].map((t) => h("th", { scope: "col" }, t)),
          rows: slots.map((s) => {
            const [word, tone, line] = slotVerdict(s, p);
            return h("tr", { "data-serial": s.serial, "data-state": s.state },
              h("td", { class: "num" }, `${s.index + 1}`), h("th", { scope: "row", class: "mono" }, s.serial),
              h("td", {}, h("span", { class: `batch-word tone-${tone}` }, word), " ", h("span", { class: "muted small" }, line)),
              h("td", {}, s.calibration_id ? h("a", { href: `#/calibrations/${s.calibration_id}` }, `#${s.calibration_id} (draft)`) : "\u2013"));
          }) }),
        h("div", { class: "proc-actions" },
          h("a", { class: "button button-primary button-big", href: `#/batches/${p.id}/work-order`, "data-testid": "work-order-link" }, "Work order to print"),
          h("a", { class: "button", href: "#/batch" }, "Start another batch"))));
    }

    function show(p) {
      const before = proc;
      proc = p;
      polledAt = performance.now();
      if (before && before.state === "capturing" && p.state === "reviewing") chime(!failedSlots(p).length);
      draw();
    }

    async function look() {
      const live = proc && !FINAL.includes(proc.state);
      const q = live ? { known: `${proc.state}:${proc.step.index}:${proc.step.attempt}`, wait_s: 0.5 } : {};
      const p = await api.procedure(id, q, { signal: ctx.signal });
      if (!ctx.isCurrent()) return undefined;
      if (lastError && lastError.status === 0) { lastError = null; replace(notices); }
      if (!busy && (!proc || p.updated_at >= proc.updated_at)) show(p);
      return FINAL.includes(p.state) ? STOP : POLL_MS.procedure;
    }
    const readFailed = (err) => {
      if (!proc) replace(main, errorNotice(err, { retry: () => ctx.rerender(), context: `Loading batch ${id}` }));
      else replace(notices, errorNotice(err, { context: "Reading the batch (retrying)" }));
    };
    poller = poll(look, { ctx, intervalMs: POLL_MS.procedure, maxMisses: Infinity,
      retry: (err) => !!proc || err.status !== 404, onMiss: readFailed, onError: readFailed });
    every(ctx, 100, () => {
      if (!proc || proc.state !== "capturing" || busy) return;
      const box = main.querySelector("[data-testid=capture]");
      if (box) box.replaceWith(captureBar(proc, (performance.now() - polledAt) / 1000, { what: "the fixture" }));
    });

    function onKey(e) {
      if (dialog.open || !proc || e.altKey || e.ctrlKey || e.metaKey) return;
      const t = e.target;
      if (e.key === "Escape" && proc.actions.includes("abort")) { e.preventDefault(); askAbort(); return; }
      if (t && ["INPUT", "SELECT", "TEXTAREA", "A"].includes(t.tagName)) return;
      if (e.key === "Enter") {
        e.preventDefault();
        const a = primary();
        if (a && proc.actions.includes(a)) act(a);
      }
    }
    document.addEventListener("keydown", onKey);
    ctx.onCleanup(() => document.removeEventListener("keydown", onKey));
    await poller.ready;
  },
};
