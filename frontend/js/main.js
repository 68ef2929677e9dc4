// The workbench shell: sign-in, navigation, and the page views.
//
// Each page is one module in views/ (path, title, render; `nav` for a menu
// entry). A new page (gyro rate table, noise / Allan, live devices, replays,
// guided procedures) is one more module and one more line in VIEWS.

import { api, ApiError, UNAUTHORIZED, clearToken, getToken, setToken } from "./api.js";
import { h, replace } from "./dom.js";
import * as router from "./router.js";
import units from "./views/units.js";
import unit from "./views/unit.js";
import calibration from "./views/calibration.js";
import notFound from "./views/notfound.js";

const VIEWS = [units, unit, calibration];

const $ = (id) => document.getElementById(id);
const els = {
  view: $("view"), nav: $("nav"), session: $("session"), signout: $("signout"),
  signin: $("signin"), form: $("signin-form"), token: $("signin-token"), message: $("signin-message"),
  submit: $("signin-submit"),
};

let started = false;

function drawNav(activeSection) {
  replace(els.nav, router.navEntries().map((v) => h("a", {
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
function showSignIn(message, kind = "error") {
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
  els.token.focus();
}

function showApp() {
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
  clearToken();
  const why = event.detail && event.detail.message;
  showSignIn(`Please sign in again: the server did not accept the token (${why}).`);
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
    // A cheap authenticated call checks the token before any page loads.
    await api.exportFormats();
    showApp();
  } catch (err) {
    if (err instanceof ApiError && err.status === 401) return; // the UNAUTHORIZED handler shows why
    clearToken();
    showSignIn(err.message);
  } finally {
    els.submit.disabled = false;
  }
});

els.signout.addEventListener("click", () => {
  clearToken();
  showSignIn("Signed out. The token was removed from this browser.", "info");
});

for (const v of VIEWS) router.register(v);
router.setFallback(notFound);

if (getToken()) showApp();
else showSignIn("");
