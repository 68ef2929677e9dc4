// Tiny DOM helpers. Every string goes in as a text node, never as HTML, so data
// from the API (serials, check details, names) cannot inject markup.

/**
 * Build an element: h("td", {class: "num", title: "..."}, "text", childNode, [more]).
 * Attributes: `class`, `text`, `dataset` (object), `on<Event>` (listener),
 * booleans (true sets the attribute, false/null/undefined omit it), anything else via setAttribute.
 */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs || {})) {
    if (value === undefined || value === null || value === false) continue;
    if (key === "class") el.className = value;
    else if (key === "text") el.textContent = value;
    else if (key === "dataset") Object.assign(el.dataset, value);
    else if (key.startsWith("on") && typeof value === "function") el.addEventListener(key.slice(2).toLowerCase(), value);
    else if (value === true) el.setAttribute(key, "");
    else el.setAttribute(key, String(value));
  }
  append(el, children);
  return el;
}

function append(el, children) {
  for (const child of children) {
    if (child === undefined || child === null || child === false) continue;
    if (Array.isArray(child)) append(el, child);
    else if (child instanceof Node) el.append(child);
    else el.append(document.createTextNode(String(child)));
  }
}

/** Replace all children of `el`. */
export function replace(el, ...children) {
  el.replaceChildren();
  append(el, children);
  return el;
}

/** A table inside a horizontally scrollable wrapper (tablets). */
export function table({ caption, head, rows, className, testid }) {
  return h("div", { class: "table-wrap" },
    h("table", { class: className, "data-testid": testid },
      caption ? h("caption", {}, caption) : null,
      head ? h("thead", {}, h("tr", {}, head)) : null,
      h("tbody", {}, rows)));
}

/** A loading placeholder. */
export function loading(what = "Loading") {
  return h("p", { class: "loading", role: "status" }, `${what}\u2026`);
}
