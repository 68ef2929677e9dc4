// A disclosure: a closed <details> whose summary says what is inside. Used for what a
// technician may skip (the technical details of an error, a long list).

import { h } from "../dom.js";

/** `<details><summary>summary</summary>...content</details>`, closed unless `open`. */
export function disclosure(summary, content, { open = false, className = "disclosure", testid } = {}) {
  return h("details", { class: className, open, "data-testid": testid }, h("summary", {}, summary), content);
}
