// Hash routing: "#/units", "#/units/<serial>", "#/calibrations/<id>", ...
// A view module exports { path, section, nav?, title(params), render(outlet, params, ctx) }.
// `path` uses ":name" segments; each navigation gets a fresh ctx with an AbortSignal
// (requests of a page left behind are cancelled) and onCleanup() for plots/timers.

const routes = [];
let outlet = null;
let current = null; // { view, params, controller, cleanups }
let fallbackView = null;
let stopped = false;
let onNavigate = () => {};
let onRendered = () => {};

function compile(path) {
  const keys = [];
  const source = path.split("/").map((seg) => {
    if (seg.startsWith(":")) { keys.push(seg.slice(1)); return "([^/]+)"; }
    return seg.replace(/[.*+?^${}()|[\]\\]/g, "\\$&");
  }).join("/");
  return { regex: new RegExp(`^${source}/?$`), keys };
}

/** Register a view module. */
export function register(view) {
  routes.push({ view, ...compile(view.path) });
}

/** The view shown for an unknown hash. */
export function setFallback(view) { fallbackView = view; }

/** Registered views that asked for a nav entry, in `nav.order`. */
export function navEntries() {
  return routes.map((r) => r.view).filter((v) => v.nav).sort((a, b) => (a.nav.order ?? 0) - (b.nav.order ?? 0));
}

export function match(hash) {
  const path = (hash || "").replace(/^#/, "") || "/";
  for (const r of routes) {
    const m = r.regex.exec(path);
    if (m) {
      const params = {};
      r.keys.forEach((k, i) => { params[k] = decodeURIComponent(m[i + 1]); });
      return { view: r.view, params, path };
    }
  }
  return { view: fallbackView, params: { path }, path };
}

/** Build a hash for a path with encoded segments: href("/units", serial). */
export function href(...segments) {
  return "#" + segments.map((s, i) => (i === 0 ? s : encodeURIComponent(s))).join("/");
}

function teardown() {
  if (!current) return;
  current.controller.abort();
  for (const fn of current.cleanups.splice(0)) {
    try { fn(); } catch (err) { console.error(err); }
  }
}

/** Render the view for the current hash (again). */
export async function render() {
  if (!outlet) return;
  stopped = false;
  teardown();
  const { view, params } = match(location.hash);
  if (!view) return;
  const controller = new AbortController();
  const cleanups = [];
  const me = { view, params, controller, cleanups };
  current = me;
  const ctx = {
    signal: controller.signal,
    onCleanup: (fn) => cleanups.push(fn),
    isCurrent: () => current === me && !controller.signal.aborted,
    rerender: () => render(),
  };
  document.title = `${typeof view.title === "function" ? view.title(params) : view.title || ""} \u00b7 imulab`.replace(/^ \u00b7 /, "");
  outlet.replaceChildren();
  onNavigate(view, params);
  try {
    await view.render(outlet, params, ctx);
  } catch (err) {
    if (err && err.name === "AbortError") return;
    if (!ctx.isCurrent()) return;
    // A bug in a view: say so on the page instead of leaving it blank.
    console.error(err);
    const box = document.createElement("div");
    box.className = "notice notice-error";
    box.setAttribute("role", "alert");
    box.textContent = `This page could not be shown (${err && err.message ? err.message : err}). Reload the page; if it persists, report it with the address.`;
    outlet.replaceChildren(box);
    return;
  }
  if (ctx.isCurrent()) onRendered(view, params);
}

/**
 * Start listening to hash changes; `defaultHash` is used when the hash is empty.
 * `navigate(view)` runs as a page starts (menu state), `rendered(view)` once it is drawn.
 */
export function start(el, { defaultHash = "#/units", navigate, rendered } = {}) {
  outlet = el;
  if (navigate) onNavigate = navigate;
  if (rendered) onRendered = rendered;
  window.addEventListener("hashchange", () => { if (!stopped) render(); });
  if (!location.hash || location.hash === "#" || location.hash === "#/") {
    history.replaceState(null, "", defaultHash);
  }
  return render();
}

/** Stop the current page (sign-out, 401) without leaving its hash. */
export function stop() {
  stopped = true;
  teardown();
  current = null;
  if (outlet) outlet.replaceChildren();
}
