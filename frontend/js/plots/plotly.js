// The one wrapper around window.Plotly.
//
// The bundle is served by the app from the installed plotly Python package
// (/vendor/plotly.min.js, ~5 MB) and loaded here by a classic <script> tag on
// first use, so pages without a figure never pay for it. No CDN, no MathJax,
// no fonts from the network. Views call plot(el, traces, layout) and purge(el).

import { INK } from "../constants.js";
import { decimateTrace } from "./decimate.js";

const SRC = "/vendor/plotly.min.js";
let loading = null;

/** window.Plotly, loading the bundle once. */
export function loadPlotly() {
  if (window.Plotly) return Promise.resolve(window.Plotly);
  if (!loading) {
    loading = new Promise((resolve, reject) => {
      const script = document.createElement("script");
      script.src = SRC;
      script.async = true;
      script.onload = () => (window.Plotly ? resolve(window.Plotly)
        : reject(new Error("the plotting library loaded but did not start")));
      script.onerror = () => {
        loading = null;
        script.remove();
        reject(new Error(`the plotting library (${SRC}) could not be loaded; reload the page`));
      };
      document.head.append(script);
    });
  }
  return loading;
}

// The axis colours (x red, y green, z blue) are defined in constants.js; figures take them from here too.
export { AXIS_COLORS } from "../constants.js";

const FONT = 'system-ui, -apple-system, "Segoe UI", Roboto, "Noto Sans", "DejaVu Sans", Arial, sans-serif';

const AXIS_THEME = {
  gridcolor: "#e3e7ec",
  zerolinecolor: "#8a96a3",
  zerolinewidth: 1,
  linecolor: "#b9c1cb",
  ticks: "outside",
  tickcolor: "#b9c1cb",
  automargin: true,
};

/** Layout defaults of the workbench: light, quiet grid, legend on top. */
export function themed(layout = {}) {
  const out = {
    font: { family: FONT, size: 13, color: INK },
    paper_bgcolor: "#ffffff",
    plot_bgcolor: "#ffffff",
    margin: { l: 64, r: 16, t: 36, b: 44 },
    hoverlabel: { font: { family: FONT, size: 12 } },
    legend: { orientation: "h", x: 1, xanchor: "right", y: 1.02, yanchor: "bottom", font: { size: 12 } },
    ...layout,
  };
  for (const key of Object.keys(out)) {
    if (/^[xy]axis\d*$/.test(key)) out[key] = { ...AXIS_THEME, ...out[key] };
  }
  return out;
}

/** Interaction: resize with the page, no logo, no link out, only the buttons a technician uses. */
export const CONFIG = {
  responsive: true,
  displaylogo: false,
  scrollZoom: false,
  modeBarButtons: [["toImage", "zoom2d", "resetScale2d"]],
  toImageButtonOptions: { format: "png", scale: 2 },
};

/**
 * The traces as drawn: long lines decimated keeping their extremes
 * (plots/decimate.js), so figures of hour-long records stay interactive as SVG.
 * Not WebGL (scattergl): Plotly's WebGL traces compile their shaders with eval,
 * which the Content-Security-Policy (script-src 'self') refuses.
 */
export function drawable(traces) {
  return traces.map((trace) => decimateTrace(trace));
}

/** The figures waiting to be drawn, one after the other (see plot). */
let drawing = Promise.resolve();
const nextTask = () => new Promise((resolve) => { setTimeout(resolve, 0); });

/**
 * Draw (or redraw) a figure into `el`. Returns the Plotly graph div.
 *
 * Figures are drawn one per task, in the order asked, so the browser can
 * show the first (a page's main figure) before it draws the next: a replay's
 * four figures of an hour would otherwise all appear only once the last is done.
 */
export function plot(el, traces, layout = {}, config = {}) {
  const done = drawing.then(nextTask).then(loadPlotly)
    .then((Plotly) => Plotly.react(el, drawable(traces), themed(layout), { ...CONFIG, ...config }));
  drawing = done.catch(() => {});
  return done;
}

/** Free a figure's listeners (call when its page goes away). */
export function purge(el) {
  if (window.Plotly && el) window.Plotly.purge(el);
}
