// A progress bar (a job, an upload).

import { h } from "../dom.js";

/** A progress bar 0..1 (an indeterminate stripe while nothing is known yet). */
export function progressBar(fraction, { label = "Replay progress", testid = "replay-progress", indeterminate = false } = {}) {
  const pct = Math.max(0, Math.min(100, Math.round((fraction || 0) * 100)));
  const fill = h("div", { class: "progress-fill" });
  fill.style.width = `${indeterminate ? 100 : pct}%`;
  return h("div", {
    class: `progress${indeterminate ? " progress-indeterminate" : ""}`, role: "progressbar", "aria-label": label,
    "aria-valuemin": "0", "aria-valuemax": "100", "aria-valuenow": indeterminate ? undefined : String(pct),
    "aria-valuetext": indeterminate ? "waiting" : `${pct} %`, "data-testid": testid,
  }, fill);
}
