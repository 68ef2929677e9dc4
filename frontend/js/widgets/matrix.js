// A 3x3 matrix of values with their 1-sigma (calibration matrices, misalignments).

import { h, table } from "../dom.js";
import { AXES } from "../constants.js";
import { qty } from "../format.js";

/** a[i][j]... or undefined when any level is missing. */
export const at = (a, ...idx) => idx.reduce((v, i) => (v == null ? undefined : v[i]), a);

/**
 * A 3x3 table of value +- sigma. `factor`/`unit` scale the main figure (e.g. 1000
 * and "mrad"); `alt` adds a second, muted line in other units; `diagonalUnit`
 * shows the unit diagonal of a misalignment matrix as "1" (or `diagonalText`).
 */
export function matrixTable(values, sigmas, { testid, diagonalUnit = false, diagonalText = "1", alt, factor = 1, unit } = {}) {
  const head = [h("th", { scope: "col" }, h("span", { class: "sr-only" }, "sensor")),
    ...AXES.map((a) => h("th", { scope: "col", class: "num" }, a))];
  const rows = AXES.map((rowAxis, i) => h("tr", {},
    h("th", { scope: "row", class: "axis" }, rowAxis),
    AXES.map((_, j) => {
      const v = at(values, i, j);
      const s = at(sigmas, i, j);
      if (diagonalUnit && i === j) {
        return h("td", { class: "num diag", title: "1 by definition (unit diagonal)", "data-testid": `${testid}-${i}-${j}` }, diagonalText);
      }
      return h("td", { class: "num" },
        qty(v, s, { testid: `${testid}-${i}-${j}`, factor, unit }),
        alt ? qty(v, s, { factor: alt.factor, unit: alt.unit, className: "qty qty-alt" }) : null);
    })));
  return table({ head, rows, className: "matrix", testid });
}
