// The frame of every page: breadcrumb trail, heading with badges and actions, cards.

import { h } from "../dom.js";

/** Breadcrumb trail: [["Units", "#/units"], ["GX3-1", "#/units/GX3-1"], ["Calibration 3"]]. */
export function breadcrumbs(items) {
  return h("nav", { class: "breadcrumbs", "aria-label": "Breadcrumb" },
    h("ol", {}, items.map(([label, link], i) => h("li", {},
      link && i < items.length - 1 ? h("a", { href: link }, label) : h("span", { "aria-current": "page" }, label)))));
}

/** Page heading; the h1 takes focus after navigation (keyboard and screen-reader users land on it). */
export function pageHead({ title, badges = [], meta, actions }) {
  return h("div", { class: "page-head" },
    h("div", {},
      h("h1", { tabindex: "-1", "data-focus": "" }, h("span", {}, title), badges),
      meta ? h("div", { class: "meta" }, meta) : null),
    actions ? h("div", { class: "actions" }, actions) : null);
}

/** A card with a heading. */
export function card(title, children, { hint, testid, className = "" } = {}) {
  return h("section", { class: `card ${className}`.trim(), "data-testid": testid, "aria-label": title },
    h("h2", {}, h("span", {}, title), hint ? h("span", { class: "hint" }, hint) : null),
    children);
}
