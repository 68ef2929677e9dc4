// #/denoise: Butterworth, FIR or wavelet denoising of one signal column (issue 5,
// docs/method.md §1), through POST /api/denoise and
// POST /api/denoise/compare-wavelets. Nothing is stored.
//
// Load a CSV (any delimited columns; a t column gives the sample rate), pick the
// signal column and, for simulations, a clean reference column; choose the
// method and its parameters and run. The page shows raw against filtered
// (zoomable, every sample when zoomed in), the spectra before and after, the
// delay the filter adds, the measured noise reduction (or the SNRs with a clean
// reference), and the comparison of wavelet families beside the study's table.

import { api, ApiError } from "../api.js";
import { h, replace, table, loading } from "../dom.js";
import { durationText, fixed, humanize, num } from "../format.js";
import { loadPlotly, plot, purge } from "../plots/plotly.js";
import { attachEnvelope, overlayFigure, spectraFigure, waveletBars } from "../plots/spectra.js";
import { errorNotice } from "../widgets/notice.js";
import { card, pageHead } from "../widgets/page.js";
import { propsCard, summaryItem } from "../widgets/props.js";
import { FileFormatError, parseDelimited, readText, roundedRate, timing } from "../record-file.js";

/** The wavelets of the study's comparison plus one of each other family it names (imulab.core.denoise.STUDY_WAVELETS). */
const STUDY_WAVELETS = ["db1", "db4", "db8", "sym1", "sym4", "sym8", "sym10", "coif3", "bior3.5"];
/** A few more PyWavelets names for the family field (any discrete wavelet name is accepted). */
const MORE_WAVELETS = ["haar", "db2", "db3", "db6", "db10", "sym2", "sym6", "sym12", "coif1", "coif2", "coif5", "bior2.2", "bior4.4", "rbio3.5", "dmey"];
const WINDOWS = ["hamming", "hann", "blackman", "bartlett", "boxcar", "blackmanharris", "nuttall", "flattop", "cosine"];
const TIME_NAMES = ["t", "time", "t_s", "time_s"];

// ---- small helpers ------------------------------------------------------------

function field(id, label, input, { hint, error = true, className } = {}) {
  const err = error ? h("div", { id: `${id}-error`, class: "field-error", "aria-live": "polite" }) : null;
  if (err) {
    input.setAttribute("aria-describedby", `${id}-error`);
    // An edited field drops its error until the next run says otherwise.
    const clear = () => { input.removeAttribute("aria-invalid"); replace(err); };
    input.addEventListener("input", clear);
    input.addEventListener("change", clear);
  }
  return { el: h("div", { class: className }, h("label", { for: id }, label), input,
    hint ? h("div", { class: "muted small" }, hint) : null, err), input, err };
}

function numberInput(id, attrs = {}) {
  return h("input", { id, type: "number", step: "any", inputmode: "decimal", ...attrs });
}

function select(id, options, value) {
  const s = h("select", { id }, options.map((o) => (Array.isArray(o) ? h("option", { value: o[0] }, o[1]) : h("option", { value: o }, o))));
  if (value !== undefined) s.value = value;
  return s;
}

const ms = (s) => (Number.isFinite(s) ? `${Number((s * 1e3).toPrecision(3))} ms` : "\u2013");
const db = (v, d = 1) => (Number.isFinite(v) ? `${fixed(v, d)} dB` : "\u2013");
const g4 = (v) => (Number.isFinite(v) ? String(Number(v.toPrecision(4))) : "\u2013");

/**
 * A Plotly figure drawn into a fresh element once it is in the page; `after(Plotly, el)`
 * runs when it is drawn (listeners). Returns [status, el].
 */
function drawFigure(ctx, { testid, label, className = "figure", build, after, filename }) {
  const el = h("div", { class: className, "data-testid": testid, role: "img", "aria-label": label });
  const status = h("div", {}, loading("Drawing the figure"));
  const cleanups = [];
  ctx.onCleanup(() => { cleanups.forEach((f) => f()); purge(el); });
  Promise.resolve().then(async () => {
    if (!ctx.isCurrent()) return;
    try {
      const fig = build(el);
      await plot(el, fig.traces, fig.layout, { toImageButtonOptions: { format: "png", scale: 2, filename } });
      if (!ctx.isCurrent()) return;
      status.remove();
      if (after) cleanups.push(after(await loadPlotly(), el, fig) || (() => {}));
    } catch (err) {
      console.error(err);
      if (ctx.isCurrent()) replace(status, errorNotice(err, { context: "The figure" }));
    }
  });
  return [status, el];
}

// ---- page ----------------------------------------------------------------------

export default {
  path: "/denoise",
  section: "denoise",
  nav: { label: "Denoising", href: "#/denoise", order: 35 },
  title: () => "Denoising",
  async render(outlet, params, ctx) {
    /** The loaded signal: {t, columns: {name: Float64Array}, names, rate, fileName}. */
    let data = null;
    let lastRun = null; // response of the last POST /api/denoise, with what it ran on

    // -- signal card
    const file = h("input", { id: "dn-file", type: "file", accept: ".csv,.txt,.tsv,text/csv,text/plain" });
    const fileInfo = h("div", { class: "nz-file-info", "aria-live": "polite", "data-testid": "dn-file-info" },
      h("span", { class: "muted small" }, "Any delimited columns with a header; a t column (s) gives the sample rate. "
        + "A capture of ", h("code", {}, "imulab capture"), " works as it is."));
    const column = select("dn-column", [["", "load a file first"]]);
    column.disabled = true;
    const cleanCol = select("dn-clean", [["", "none (measured data)"]]);
    cleanCol.disabled = true;
    const rate = numberInput("dn-rate", { min: "0", placeholder: "Hz" });
    const fFile = field("dn-file", "Signal file (CSV)", file, { error: false, className: "full" });
    const fColumn = field("dn-column", "Signal column", column);
    const fClean = field("dn-clean", "Clean reference column", cleanCol, { hint: "simulations only: gives SNR in and out" });
    const fRate = field("dn-rate", "Sample rate (Hz)", rate);

    // -- filter card
    const methods = [["butterworth", "Butterworth (IIR)"], ["fir", "FIR (window)"], ["wavelet", "Wavelet"]];
    let method = "butterworth";
    const methodButtons = methods.map(([value, label]) => h("button", {
      type: "button", class: "nz-seg", role: "radio", "aria-checked": String(value === method), "data-method": value,
      onClick: () => setMethod(value),
    }, label));
    const methodGroup = h("div", { class: "nz-segmented", role: "radiogroup", "aria-label": "Method" }, methodButtons);

    const order = field("dn-order", "Order", numberInput("dn-order", { min: "1", max: "8", step: "1", value: "2" }), { hint: "1 to 8 (the study: 2)" });
    const cutoff = field("dn-cutoff", "Cut-off (Hz)", numberInput("dn-cutoff", { min: "0", value: "10" }), { hint: "2\u20135\u00d7 the vehicle's highest motion frequency" });
    const zeroPhase = h("input", { id: "dn-zero-phase", type: "checkbox" });
    const zp = h("div", { class: "nz-check" }, zeroPhase, h("label", { for: "dn-zero-phase" }, "Zero phase (forward-backward, offline)"));
    const firCutoff = field("dn-fir-cutoff", "Cut-off (Hz)", numberInput("dn-fir-cutoff", { min: "0", value: "10" }), { hint: "\u22126 dB point of the window design" });
    const numtaps = field("dn-numtaps", "Taps", numberInput("dn-numtaps", { min: "3", step: "2", placeholder: "auto" }), { hint: "odd; blank: 3.3 fs / (cut-off / 2)" });
    const windowSel = field("dn-window", "Window", select("dn-window", WINDOWS, "hamming"));
    const wavelet = field("dn-wavelet", "Wavelet", h("input", { id: "dn-wavelet", type: "text", value: "sym8", list: "dn-wavelet-list",
      autocomplete: "off", spellcheck: "false" }), { hint: "PyWavelets name (db4, sym8, coif3, bior3.5, \u2026)" });
    const waveletList = h("datalist", { id: "dn-wavelet-list" }, [...STUDY_WAVELETS, ...MORE_WAVELETS].map((w) => h("option", { value: w })));
    const level = field("dn-level", "Level", numberInput("dn-level", { min: "1", step: "1", placeholder: "auto" }), { hint: "blank: from the motion bandwidth" });
    const threshold = field("dn-threshold", "Threshold", select("dn-threshold", [["soft", "soft"], ["hard", "hard"]], "soft"));
    const rule = field("dn-rule", "Rule", select("dn-rule", [["universal", "universal"], ["sure", "SURE"], ["bayes", "Bayes"]], "universal"));
    const bandwidth = field("dn-bandwidth", "Motion bandwidth (Hz)", numberInput("dn-bandwidth", { min: "0", placeholder: "estimate" }), { hint: "blank: estimated from the signal" });

    const groups = {
      butterworth: h("div", { class: "nz-grid method-fields", "data-for": "butterworth" }, order.el, cutoff.el, h("div", { class: "full" }, zp)),
      fir: h("div", { class: "nz-grid method-fields", "data-for": "fir" }, firCutoff.el, numtaps.el, windowSel.el),
      wavelet: h("div", { class: "nz-grid method-fields", "data-for": "wavelet" }, wavelet.el, level.el, threshold.el, rule.el, bandwidth.el, waveletList),
    };
    const inputsByField = {
      butterworth: { order, cutoff_hz: cutoff },
      fir: { cutoff_hz: firCutoff, numtaps, window: windowSel },
      wavelet: { wavelet, level, threshold, rule, bandwidth_hz: bandwidth },
    };
    const runButton = h("button", { type: "submit", class: "button button-primary", "data-testid": "run-denoise", disabled: true }, "Run filter");
    const runStatus = h("div", { "aria-live": "polite", "data-testid": "denoise-status" });

    function setMethod(m) {
      method = m;
      for (const b of methodButtons) b.setAttribute("aria-checked", String(b.dataset.method === m));
      for (const [k, g] of Object.entries(groups)) g.hidden = k !== m;
      clearErrors();
    }

    function clearErrors() {
      for (const f of [fColumn, fClean, fRate, ...Object.values(inputsByField).flatMap((o) => Object.values(o))]) {
        if (f.err) replace(f.err);
        f.input.removeAttribute("aria-invalid");
      }
    }

    function showFieldErrors(err, fieldsMap, statusBox, context) {
      const list = err instanceof ApiError ? err.fieldErrors : [];
      const unmatched = [];
      for (const e of list) {
        const f = fieldsMap[e.field];
        if (f && f.err) { replace(f.err, e.msg); f.input.setAttribute("aria-invalid", "true"); }
        else unmatched.push(e);
      }
      if (!list.length || unmatched.length) replace(statusBox, errorNotice(err, { context }));
      const first = list.map((e) => fieldsMap[e.field]).find(Boolean);
      if (first) first.input.focus();
    }

    // -- results
    const results = h("div", { class: "section", "data-testid": "denoise-results" });

    // -- comparison card
    const famBoxes = STUDY_WAVELETS.map((w) => {
      const box = h("input", { type: "checkbox", id: `cmp-${w}`, value: w, checked: true });
      return { w, box, el: h("label", { class: "nz-chip", for: `cmp-${w}` }, box, h("span", {}, w)) };
    });
    const moreFamilies = h("input", { id: "cmp-more", type: "text", placeholder: "more, e.g. db2, coif1", autocomplete: "off", spellcheck: "false" });
    const cmpLevel = numberInput("cmp-level", { min: "1", step: "1", placeholder: "auto" });
    const cmpThreshold = select("cmp-threshold", [["soft", "soft"], ["hard", "hard"]], "soft");
    const cmpRule = select("cmp-rule", [["universal", "universal"], ["sure", "SURE"], ["bayes", "Bayes"]], "universal");
    const cmpButton = h("button", { type: "submit", class: "button", "data-testid": "run-compare", disabled: true }, "Compare wavelets");
    const cmpStatus = h("div", { "aria-live": "polite" });
    const cmpResult = h("div", { "data-testid": "compare-results" });
    const cmpErr = { families: { input: moreFamilies, err: h("div", { class: "field-error", "aria-live": "polite" }) },
      level: { input: cmpLevel, err: h("div", { class: "field-error", "aria-live": "polite" }) } };

    function ready() {
      const ok = !!(data && column.value && Number(rate.value) > 0);
      runButton.disabled = !ok;
      cmpButton.disabled = !ok;
      return ok;
    }

    async function onFile() {
      data = null;
      ready();
      const f = file.files && file.files[0];
      if (!f) return;
      replace(fileInfo, loading(`Reading ${f.name}`));
      let tbl;
      try {
        tbl = parseDelimited(await readText(f));
      } catch (err) {
        if (!ctx.isCurrent()) return;
        replace(fileInfo, h("div", { class: "notice notice-error", role: "alert", "data-testid": "file-error" },
          h("strong", {}, `${f.name} could not be used`), h("div", {}, err instanceof FileFormatError ? err.message : String(err))));
        return;
      }
      if (!ctx.isCurrent()) return;
      const lower = tbl.names.map((s) => s.trim().toLowerCase());
      const tIdx = lower.findIndex((s) => TIME_NAMES.includes(s));
      const names = tbl.names.filter((_, k) => k !== tIdx);
      if (!names.length) {
        replace(fileInfo, h("div", { class: "notice notice-error", role: "alert" }, "The file has only a time column; add the signal column."));
        return;
      }
      const columns = Object.fromEntries(tbl.names.map((nm, k) => [nm, tbl.columns[k]]));
      const tm = tIdx >= 0 ? timing(tbl.columns[tIdx]) : null;
      data = { t: tIdx >= 0 ? tbl.columns[tIdx] : null, tName: tIdx >= 0 ? tbl.names[tIdx] : null, columns, names, n: tbl.n, fileName: f.name, timing: tm };
      replace(column, names.map((nm) => h("option", { value: nm }, nm)));
      column.disabled = false;
      replace(cleanCol, h("option", { value: "" }, "none (measured data)"), names.map((nm) => h("option", { value: nm }, nm)));
      cleanCol.disabled = names.length < 2;
      if (tm && Number.isFinite(tm.rateHz)) rate.value = String(roundedRate(tm.rateHz));
      const fs = Number(rate.value);
      // Keep the default cut-off below Nyquist for slow signals.
      for (const c of [cutoff, firCutoff]) {
        if (fs > 0 && Number(c.input.value) >= fs / 2) c.input.value = String(Number((fs / 10).toPrecision(2)));
      }
      const warn = [];
      if (tm && tm.gaps) warn.push(`${tm.gaps} gap${tm.gaps === 1 ? "" : "s"} in ${data.tName} (largest ${g4(tm.largestGapS)} s): filters assume evenly spaced samples`);
      replace(fileInfo, h("div", { class: "nz-file-summary" }, h("strong", {}, f.name), ` \u00b7 ${tbl.n.toLocaleString("en-US")} rows \u00b7 `,
        `${names.length} signal column${names.length === 1 ? "" : "s"}`, fs > 0 ? ` \u00b7 ${durationText(tbl.n / fs)} at ${num(fs)} Hz` : "",
        h("div", { class: "muted small" }, tm ? `rate from the ${data.tName} column` : "no time column: enter the sample rate")),
      warn.map((w) => h("div", { class: "notice notice-warn small" }, w)));
      ready();
    }

    function signalPayload() {
      const fs = Number(rate.value);
      const y = data.columns[column.value];
      const clean = cleanCol.value && cleanCol.value !== column.value ? data.columns[cleanCol.value] : null;
      return { fs, y, clean, name: column.value, cleanName: clean ? cleanCol.value : null };
    }

    function checkSignal() {
      clearErrors();
      if (!data) { replace(runStatus, h("p", { class: "field-error" }, "Load a signal file first.")); file.focus(); return null; }
      const fs = Number(rate.value);
      if (!(fs > 0)) { replace(fRate.err, "Enter the sample rate in Hz."); rate.setAttribute("aria-invalid", "true"); rate.focus(); return null; }
      if (cleanCol.value && cleanCol.value === column.value) {
        replace(fClean.err, "The clean reference must be another column than the signal."); cleanCol.focus(); return null;
      }
      return signalPayload();
    }

    function methodParams() {
      const v = (f) => f.input.value.trim();
      const numOr = (f, int = false) => (v(f) === "" ? undefined : int ? Math.round(Number(v(f))) : Number(v(f)));
      if (method === "butterworth") return { order: numOr(order, true), cutoff_hz: numOr(cutoff), zero_phase: zeroPhase.checked };
      if (method === "fir") return { cutoff_hz: numOr(firCutoff), numtaps: numOr(numtaps, true), window: windowSel.input.value };
      return { wavelet: v(wavelet) || undefined, level: numOr(level, true), threshold: threshold.input.value, rule: rule.input.value,
        bandwidth_hz: numOr(bandwidth) };
    }

    async function onRun(event) {
      event.preventDefault();
      replace(runStatus);
      const s = checkSignal();
      if (!s) return;
      const p = methodParams();
      const body = { rate_hz: s.fs, signal: Array.from(s.y), method, ...p, spectra: true };
      if (s.clean) body.clean = Array.from(s.clean);
      runButton.disabled = true;
      replace(runStatus, h("p", { class: "loading", role: "status" }, `Filtering ${s.y.length.toLocaleString("en-US")} samples\u2026`));
      let res;
      try {
        res = await api.denoise(body, { signal: ctx.signal });
      } catch (err) {
        if (err.name === "AbortError" || !ctx.isCurrent() || (err instanceof ApiError && err.status === 401)) return;
        replace(runStatus);
        showFieldErrors(err, { ...inputsByField[method], rate_hz: fRate, signal: fColumn, clean: fClean }, runStatus, "Filtering");
        return;
      } finally {
        ready();
      }
      if (!ctx.isCurrent()) return;
      replace(runStatus);
      lastRun = { res, s, method, p };
      drawResults();
    }

    function drawResults() {
      const { res, s } = lastRun;
      const nr = res.noise_reduction || {};
      const filtered = Float64Array.from(res.filtered);
      const t = data.t && data.t.length === s.y.length ? data.t : Float64Array.from(s.y, (_, i) => i / s.fs);
      const causal = res.delay_s > 0;
      const items = [
        summaryItem("Delay added", causal ? ms(res.delay_s) : "none", "delay",
          causal ? "group delay at 0 Hz of the filter as applied: the output lags the input by this much"
            : "zero-phase / delay-compensated / offline: the output lines up with the input"),
        res.method === "wavelet"
          ? summaryItem("Real-time delay", "offline only", "inherent-delay", "wavelet denoising needs the whole record: it has no real-time form")
          : summaryItem("Real-time delay", ms(res.inherent_delay_s), "inherent-delay", "the filter's own group delay: what a causal, real-time version would add"),
        summaryItem("Noise reduction", db(nr.noise_reduction_db), "noise-reduction", "white input noise removed: 10 log10((fs/2) / ENBW) of the measured power transfer"),
        summaryItem("Above the band", db(nr.hf_attenuation_db), "hf-attenuation", `mean PSD ratio raw / filtered above ${g4(nr.band_hz)} Hz`),
        summaryItem("Input noise \u03c3", g4(nr.sigma_in), "sigma-in", "MAD of the finest Haar details (white noise assumed), signal units"),
        summaryItem("Removed RMS", g4(nr.removed_rms), "removed-rms", "rms of raw \u2212 filtered, signal units"),
      ];
      if (Number.isFinite(res.snr_in_db)) {
        items.push(summaryItem("SNR in \u2192 out", `${fixed(res.snr_in_db, 1)} \u2192 ${fixed(res.snr_out_db, 1)} dB`, "snr",
          `against the clean reference column ${s.cleanName}`));
      }
      const overlay = drawFigure(ctx, {
        testid: "overlay-figure", label: `Raw and filtered ${s.name} against time`, className: "figure figure-overlay",
        filename: `denoise-${s.name}-overlay`,
        build: () => overlayFigure({ t, raw: s.y, filtered, clean: s.clean || undefined, name: s.name, delayS: res.delay_s }),
        after: (Plotly, el, fig) => attachEnvelope(Plotly, el, t, fig.series.map((x) => x.y)),
      });
      const cutoffHz = res.params?.cutoff_hz;
      const spectra = nr.freq_hz ? drawFigure(ctx, {
        testid: "spectra-figure", label: `Power spectra of ${s.name} before and after filtering`, className: "figure figure-spectra",
        filename: `denoise-${s.name}-spectra`,
        build: () => spectraFigure(nr, { cutoffHz, name: s.name, rateHz: s.fs }),
      }) : h("p", { class: "empty" }, "No spectra in the response.");
      results.querySelectorAll(".js-plotly-plot").forEach((el) => purge(el));
      replace(results,
        h("h2", { class: "results-title" }, `${humanize(res.method)} on ${s.name}`,
          h("span", { class: "muted" }, ` \u00b7 ${s.y.length.toLocaleString("en-US")} samples at ${num(s.fs)} Hz`)),
        h("div", { class: "summary summary-denoise" }, items),
        (res.notes || []).length ? h("ul", { class: "nz-list small notes", "data-testid": "denoise-notes" }, res.notes.map((n) => h("li", {}, n))) : null,
        card("Raw and filtered", [overlay, h("p", { class: "figure-note" },
          "Drag to zoom into a stretch (every sample is drawn once zoomed in; the whole record is drawn as its min/max envelope); "
          + "double-click to zoom out. A causal filter's output visibly lags the raw signal by the delay above.")],
        { hint: "zoomable", testid: "overlay" }),
        h("div", { class: "grid grid-main section" },
          card("Spectra before and after", [spectra, h("p", { class: "figure-note" },
            `Welch power spectral density of the raw and filtered signal (log-log). ${Number.isFinite(cutoffHz) ? "Dashed: the cut-off; " : ""}`
            + `dotted: the motion band (${g4(nr.band_hz)} Hz) above which the attenuation figure is measured.`)], { hint: "log power vs Hz", testid: "spectra" }),
          paramsCard(res)));
      results.scrollIntoView({ behavior: "smooth", block: "start" });
    }

    function paramsCard(res) {
      const p = res.params || {};
      const rows = [["Method", humanize(res.method)]];
      if (res.method === "butterworth") {
        rows.push(["Order", String(p.order)], ["Cut-off (\u22123 dB)", `${g4(p.cutoff_hz)} Hz`], ["Phase", p.zero_phase ? "zero phase (filtfilt)" : "causal (lfilter)"]);
        if (Array.isArray(p.b)) rows.push(["b", h("code", { class: "coeffs" }, p.b.map((x) => x.toPrecision(6)).join(", "))]);
        if (Array.isArray(p.a)) rows.push(["a", h("code", { class: "coeffs" }, p.a.map((x) => x.toPrecision(6)).join(", "))]);
      } else if (res.method === "fir") {
        rows.push(["Taps", String(p.numtaps)], ["Window", p.window], ["Cut-off (\u22126 dB)", `${g4(p.cutoff_hz)} Hz`],
          ["Delay compensated", p.compensate ? "yes (non-causal)" : "no (causal)"]);
      } else {
        rows.push(["Wavelet", p.wavelet], ["Level", String(p.level)], ["Threshold", `${p.threshold}, ${p.rule} rule`],
          ["Noise estimate", p.noise_estimate === "level" ? "per level (MAD)" : "finest level"],
          Number.isFinite(p.bandwidth_hz) ? ["Motion bandwidth", `${g4(p.bandwidth_hz)} Hz`] : null);
        if (Array.isArray(p.sigma_per_level)) {
          rows.push(["Per level", h("table", { class: "mini" },
            h("thead", {}, h("tr", {}, h("th", {}, "level"), h("th", { class: "num" }, "\u03c3"), h("th", { class: "num" }, "\u03bb"))),
            h("tbody", {}, p.sigma_per_level.map((sg, i) => h("tr", {}, h("td", {}, String(i + 1)),
              h("td", { class: "num mono" }, g4(sg)), h("td", { class: "num mono" }, g4(p.threshold_per_level?.[i])))))) ]);
        }
      }
      rows.push(["Group delay", `${ms(res.group_delay_s)} at ${g4(res.delay_freq_hz)} Hz`], ["Phase delay", `${ms(res.phase_delay_s)} at ${g4(res.delay_freq_hz)} Hz`]);
      return propsCard("Filter as applied", rows, { testid: "filter-params" });
    }

    async function onCompare(event) {
      event.preventDefault();
      replace(cmpStatus);
      for (const f of Object.values(cmpErr)) { replace(f.err); f.input.removeAttribute("aria-invalid"); }
      const s = checkSignal();
      if (!s) return;
      const extra = moreFamilies.value.split(/[\s,;]+/).map((x) => x.trim()).filter(Boolean);
      const families = [...new Set([...famBoxes.filter((f) => f.box.checked).map((f) => f.w), ...extra])];
      if (!families.length) { replace(cmpErr.families.err, "Choose at least one wavelet."); return; }
      const body = { rate_hz: s.fs, signal: Array.from(s.y), families, threshold: cmpThreshold.value, rule: cmpRule.value };
      if (cmpLevel.value.trim() !== "") body.level = Math.round(Number(cmpLevel.value));
      if (s.clean) body.clean = Array.from(s.clean);
      cmpButton.disabled = true;
      replace(cmpStatus, h("p", { class: "loading", role: "status" }, `Denoising with ${families.length} wavelet${families.length === 1 ? "" : "s"}\u2026`));
      let res;
      try {
        res = await api.compareWavelets(body, { signal: ctx.signal });
      } catch (err) {
        if (err.name === "AbortError" || !ctx.isCurrent() || (err instanceof ApiError && err.status === 401)) return;
        replace(cmpStatus);
        const list = err instanceof ApiError ? err.fieldErrors : [];
        // An unknown family comes back as a field error naming it.
        if (list.length && list.every((e) => e.field === "wavelet" || e.field === "families" || e.field === "level")) {
          for (const e of list) {
            const f = e.field === "level" ? cmpErr.level : cmpErr.families;
            replace(f.err, e.msg); f.input.setAttribute("aria-invalid", "true");
          }
        } else replace(cmpStatus, errorNotice(err, { context: "Comparing wavelets" }));
        return;
      } finally {
        ready();
      }
      if (!ctx.isCurrent()) return;
      replace(cmpStatus);
      drawComparison(res, s);
    }

    function drawComparison(res, s) {
      const clean = res.reference === "clean";
      const head = [h("th", { scope: "col" }, "Wavelet"), h("th", { scope: "col", class: "num" }, "Level")];
      if (clean) head.push(h("th", { scope: "col", class: "num" }, "Output SNR (dB)"), h("th", { scope: "col", class: "num" }, "Gain (dB)"),
        h("th", { scope: "col", class: "num" }, "RMSE"));
      else head.push(h("th", { scope: "col", class: "num", title: "white noise removed, from the measured power transfer" }, "Noise reduction (dB)"),
        h("th", { scope: "col", class: "num" }, "Above the band (dB)"), h("th", { scope: "col", class: "num" }, "Removed RMS"));
      head.push(h("th", { scope: "col", class: "num study-col", title: "the study's output SNR at an input SNR of 3.05 dB" }, "Study SNR (dB)"));
      const rows = (res.rows || []).map((r) => h("tr", { "data-wavelet": r.wavelet, class: r.wavelet === res.best ? "best" : undefined },
        h("th", { scope: "row", class: "mono" }, r.wavelet, r.wavelet === res.best ? h("span", { class: "badge badge-pass best-badge" }, "best") : null),
        h("td", { class: "num" }, String(r.level)),
        clean
          ? [h("td", { class: "num mono strong" }, fixed(r.snr_db, 2)), h("td", { class: "num mono" }, `${r.gain_db >= 0 ? "+" : ""}${fixed(r.gain_db, 2)}`),
            h("td", { class: "num mono" }, g4(r.rmse))]
          : [h("td", { class: "num mono strong" }, fixed(r.noise_reduction_db, 2)), h("td", { class: "num mono" }, fixed(r.hf_attenuation_db, 1)),
            h("td", { class: "num mono" }, g4(r.removed_rms))],
        h("td", { class: "num mono study-col" }, r.study_snr_db != null ? fixed(r.study_snr_db, 2) : "\u2013")));
      const bars = drawFigure(ctx, {
        testid: "wavelet-figure", label: "Wavelet comparison bar chart", className: "figure figure-bars",
        filename: `denoise-${s.name}-wavelets`, build: () => waveletBars(res),
      });
      cmpResult.querySelectorAll(".js-plotly-plot").forEach((el) => purge(el));
      replace(cmpResult,
        h("p", { class: "muted small" }, clean
          ? `Against the clean column ${s.cleanName}: input SNR ${fixed(res.input_snr_db, 2)} dB (the study's: 3.05 dB), ${res.threshold} threshold, ${res.rule} rule.`
          : `No clean reference: each wavelet's measured noise reduction (${res.threshold} threshold, ${res.rule} rule). The study's column is its `
            + "output SNR on a simulated signal with a known clean reference; the two are different measures, compare rankings, not numbers."),
        h("div", { class: "grid grid-2" },
          table({ testid: "wavelet-table", className: "wavelets", head, rows }),
          h("div", {}, bars)));
    }

    file.addEventListener("change", onFile);
    rate.addEventListener("input", ready);
    column.addEventListener("change", ready);
    setMethod("butterworth");

    replace(outlet,
      pageHead({ title: "Denoising", meta: "Butterworth, FIR and wavelet filters on one signal: what they remove, the delay they add, "
        + "and how wavelet families compare (the study's method, section 1)." }),
      h("div", { class: "notice notice-info", role: "note", "data-testid": "filter-warning" },
        h("strong", {}, "Filtering changes the apparent bias and scale factor. "),
        "Compute calibrations from data passed through the same filter that navigation will use, or the corrections will not fit the data they are applied to."),
      h("form", { class: "grid grid-2", novalidate: true, onSubmit: onRun, "aria-label": "Signal and filter" },
        card("Signal", h("div", { class: "nz-grid" }, fFile.el, h("div", { class: "full" }, fileInfo), fColumn.el, fRate.el,
          h("div", { class: "span-2" }, fClean.el)), { testid: "signal" }),
        card("Filter", [methodGroup, groups.butterworth, groups.fir, groups.wavelet,
          h("div", { class: "form-actions" }, runButton), runStatus], { testid: "filter" })),
      results,
      h("div", { class: "section" }, card("Wavelet comparison", [
        h("form", { class: "compare-form", novalidate: true, onSubmit: onCompare, "aria-label": "Compare wavelets" },
          h("fieldset", { class: "nz-chips" }, h("legend", {}, "Families (the study's set)"), famBoxes.map((f) => f.el)),
          h("div", { class: "nz-grid" },
            h("div", { class: "span-2" }, h("label", { for: "cmp-more" }, "More families"), moreFamilies, cmpErr.families.err),
            h("div", {}, h("label", { for: "cmp-level" }, "Level"), cmpLevel, cmpErr.level.err),
            h("div", {}, h("label", { for: "cmp-threshold" }, "Threshold"), cmpThreshold),
            h("div", {}, h("label", { for: "cmp-rule" }, "Rule"), cmpRule),
            h("div", { class: "full form-actions end" }, cmpButton)),
          cmpStatus),
        cmpResult,
      ], { hint: "study table 2: input SNR 3.05 dB", testid: "compare" })));
  },
};
