// Label / value displays: a cell of a page's summary strip, a definition-list card.

import { h } from "../dom.js";
import { card } from "./page.js";

/** One cell of the summary strip. */
export function summaryItem(label, value, testid, title) {
  return h("div", { class: "item", title }, h("span", { class: "label" }, label),
    h("span", { class: "value", "data-testid": testid }, value));
}

/** A definition-list card: rows = [[label, value], ...] (null rows are skipped). */
export function propsCard(title, rows, { testid = "conditions", hint } = {}) {
  return card(title, h("dl", { class: "props", "data-testid": testid },
    rows.filter(Boolean).map(([label, value]) => [h("dt", {}, label), h("dd", {}, value)])), { hint });
}
