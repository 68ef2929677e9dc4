// A figure box: a Plotly figure with a "Drawing" placeholder that turns into an
// error notice if it fails, purged when the page is left (plots/plotly.js).

import { h, loading, replace } from "../dom.js";
import { plot, purge } from "../plots/plotly.js";
import { errorNotice } from "./notice.js";

/**
 * A figure element drawn by Plotly once the bundle is loaded, with a "Drawing"
 * placeholder that turns into an error notice if it fails. Returns [status, el].
 * `build(el)` gives {traces, layout}; it runs once the element is in the page, so
 * it may read the element's width.
 */
export function figure(ctx, { id, testid, label, build, filename, className = "figure" }) {
  const el = h("div", { class: className, id, "data-testid": testid, role: "img", "aria-label": label });
  const status = h("div", {}, loading("Drawing the figure"));
  ctx.onCleanup(() => purge(el));
  // After the caller has put the element in the page (build may read its width).
  Promise.resolve().then(() => {
    if (!ctx.isCurrent()) return;
    let fig;
    try {
      fig = build(el);
    } catch (err) {
      console.error(err);
      replace(status, errorNotice(err, { context: "The figure" }));
      return;
    }
    plot(el, fig.traces, fig.layout, { toImageButtonOptions: { format: "png", scale: 2, filename } })
      .then(() => status.remove())
      .catch((err) => { if (ctx.isCurrent()) replace(status, errorNotice(err, { context: "The figure" })); });
  });
  return [status, el];
}
