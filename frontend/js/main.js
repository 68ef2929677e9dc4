// The workbench shell: sign-in, navigation, and the page views.
//
// Each page is one module in views/ (path, title, render; `nav` for a menu
// entry). A new page (gyro rate table, noise / Allan, live devices, replays,
// guided procedures) is one more module and one more line in VIEWS.

import { api, ApiError, UNAUTHORIZED, clearToken, getToken, setToken, getSession, setSession, hasRole, mayHaveSession } from "./api.js";
import { mountSignIn, sessionText } from "./views/login.js";
import admin from "./views/admin.js";
import fleet, { fleetModel } from "./views/fleet.js";
import verify from "./views/verify.js";
import { h, replace } from "./dom.js";
import * as router from "./router.js";
import units from "./views/units.js";
import unit from "./views/unit.js";
import calibration from "./views/calibration.js";
import notFound from "./views/notfound.js";
import noise, { noiseAnalysis } from "./views/noise.js";
import denoise from "./views/denoise.js";
import replays from "./views/replays.js";
import replay from "./views/replay.js";
import live from "./views/live.js";
import procedure, { procedureForUnit, procedureRun } from "./views/procedure.js";
import vehicles from "./views/vehicles.js";
import { workOrder } from "./views/due.js";
import thermal, { thermalRun } from "./views/thermal.js";
import batchStart from "./views/batch-start.js";
import { batchRun } from "./views/batch.js";
import { batchOrder } from "./views/batch-order.js";

const VIEWS = [units, unit, calibration, live, replays, replay, noise, noiseAnalysis, denoise, procedure, procedureForUnit, procedureRun];

VIEWS.push(fleet, fleetModel, verify, admin); // records pages (issue 8)
VIEWS.push(vehicles); // flight controllers (issue 18)
VIEWS.push(workOrder); // a batch's printable work order (issue 15)
VIEWS.push(thermal, thermalRun); // thermal chamber runs (issue 16)
VIEWS.push(batchStart, batchRun, batchOrder); // several units on one fixture (issue 17)

const $ = (id) => document.getElementById(id);
const els = {
  view: $("view"), nav: $("nav"), session: $("session"), signout: $("signout"),
  signin: $("signin"), form: $("signin-form"), token: $("signin-token"), message: $("signin-message"),
  submit: $("signin-submit"), state: $("session-state"),
};

let started = false;

function drawNav(activeSection) {
  // An entry with nav.roles (Admin) shows only to those roles.
  replace(els.nav, router.navEntries().filter((v) => !v.nav.roles || hasRole(...v.nav.roles)).map((v) => h("a", {
    href: v.nav.href || `#${v.path}`,
    "aria-current": v.section === activeSection ? "page" : undefined,
  }, v.nav.label)));
}

function onNavigate(view) {
  drawNav(view && view.section);
}

/** Land keyboard / screen-reader focus on the new page's heading once it is drawn
 *  (unless the user has already moved on to a field of the page). */
function onRendered() {
  const active = document.activeElement;
  const idle = !active || active === document.body || active === els.view || active.tagName === "A" || !active.isConnected;
  if (!idle) return;
  const target = els.view.querySelector("[data-focus]") || els.view;
  target.focus({ preventScroll: true });
}

/** Show the sign-in box (with why), hide the pages. */
function showSignIn(message, kind = "error", { token = false } = {}) {
  router.stop();
  els.view.hidden = true;
  els.nav.hidden = true;
  els.session.hidden = true;
  els.signin.hidden = false;
  if (message) {
    els.message.textContent = message;
    els.message.className = `notice notice-${kind}`;
    els.message.hidden = false;
  } else {
    els.message.hidden = true;
  }
  els.token.value = "";
  els.token.removeAttribute("aria-invalid");
  signInBox.reset({ token });
}

function showApp() {
  els.state.textContent = sessionText(getSession());
  els.signin.hidden = true;
  els.view.hidden = false;
  els.nav.hidden = false;
  els.session.hidden = false;
  if (!started) {
    started = true;
    router.start(els.view, { defaultHash: "#/units", navigate: onNavigate, rendered: onRendered });
  } else {
    router.render();
  }
}

window.addEventListener(UNAUTHORIZED, (event) => {
  const viaToken = !!getToken();
  clearToken();
  setSession(null);
  const why = event.detail && event.detail.message;
  showSignIn(viaToken ? `Please sign in again: the server did not accept the token (${why}).`
    : `Please sign in again: ${why}.`, "error", { token: viaToken });
});

els.form.addEventListener("submit", async (event) => {
  event.preventDefault();
  const token = els.token.value.trim();
  if (!token) {
    els.token.setAttribute("aria-invalid", "true");
    els.message.textContent = "Paste an API token first.";
    els.message.className = "notice notice-error";
    els.message.hidden = false;
    els.token.focus();
    return;
  }
  setToken(token);
  els.submit.disabled = true;
  try {
    // Who-am-I checks the token (a 401 raises the box again) and gives the role.
    setSession(await api.whoami({ quiet: false }));
    showApp();
  } catch (err) {
    if (err instanceof ApiError && err.status === 401) return; // the UNAUTHORIZED handler shows why
    clearToken();
    showSignIn(err.message, "error", { token: true });
  } finally {
    els.submit.disabled = false;
  }
});

els.signout.addEventListener("click", async () => {
  if (getToken()) {
    clearToken();
    setSession(null);
    showSignIn("Signed out. The token was removed from this browser.", "info", { token: true });
    return;
  }
  try { await api.logout(); } catch { /* the session is gone either way */ }
  setSession(null);
  showSignIn("Signed out. Your session has ended.", "info");
});

for (const v of VIEWS) router.register(v);
router.setFallback(notFound);

const signInBox = mountSignIn(els, { onSignedIn: () => showApp() });

/** On load: a stored token, else a live session cookie, else the sign-in box. */
async function boot() {
  const viaToken = !!getToken();
  if (!viaToken && !mayHaveSession()) { showSignIn(""); return; } // signed out: nothing to ask (no 401)
  try {
    setSession(await api.whoami({ quiet: !viaToken }));
    showApp();
  } catch (err) {
    if (viaToken && err instanceof ApiError && err.status === 401) return; // the UNAUTHORIZED handler shows why
    showSignIn(err instanceof ApiError && err.status === 401 ? "" : err.message, "error", { token: viaToken });
  }
}
boot();
