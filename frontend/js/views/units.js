// #/units: every registered unit, and a form to register one (POST /api/units).

import { api, ApiError } from "../api.js";
import { h, replace, table, loading } from "../dom.js";
import { dateTime } from "../format.js";
import { href } from "../router.js";
import { errorNotice } from "../widgets/notice.js";
import { card, pageHead } from "../widgets/page.js";
import { dueCard } from "./due.js";

// Same rule as the API (app/text.py), checked here first so the message is plain.
const SERIAL_PATTERN = /^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$/;

function unitRows(units, filter) {
  const f = filter.trim().toLowerCase();
  const shown = f ? units.filter((u) => u.serial.toLowerCase().includes(f) || u.model.toLowerCase().includes(f)) : units;
  if (!shown.length) {
    return [h("tr", {}, h("td", { colspan: 4, class: "empty" },
      units.length ? `No unit matches \u201c${filter}\u201d.` : "No units yet. Register the first one below."))];
  }
  return shown.map((u) => h("tr", { "data-serial": u.serial },
    h("th", { scope: "row" }, h("a", { href: href("/units", u.serial), class: "mono" }, u.serial)),
    h("td", {}, u.model),
    h("td", {}, dateTime(u.created_at)),
    h("td", { class: "num" }, String(u.calibrations ?? 0))));
}

function registerForm(onCreated) {
  const serial = h("input", { id: "unit-serial", name: "serial", type: "text", autocomplete: "off", spellcheck: "false",
    required: true, maxlength: 64, placeholder: "e.g. 6225-01234", "aria-describedby": "unit-serial-error" });
  const model = h("input", { id: "unit-model", name: "model", type: "text", autocomplete: "off", required: true,
    maxlength: 64, value: "3DM-GX3-25", "aria-describedby": "unit-model-error" });
  const serialError = h("div", { id: "unit-serial-error", class: "field-error", "aria-live": "polite" });
  const modelError = h("div", { id: "unit-model-error", class: "field-error", "aria-live": "polite" });
  const status = h("div", { "aria-live": "polite" });
  const submit = h("button", { type: "submit", class: "button button-primary" }, "Register unit");

  const fields = { serial: [serial, serialError], model: [model, modelError] };
  function setError(name, msg) {
    const [input, box] = fields[name];
    replace(box, msg || "");
    if (msg) input.setAttribute("aria-invalid", "true"); else input.removeAttribute("aria-invalid");
  }

  async function onSubmit(event) {
    event.preventDefault();
    setError("serial", ""); setError("model", ""); replace(status);
    const s = serial.value.trim();
    const m = model.value.trim();
    let bad = false;
    if (!s) { setError("serial", "Enter the serial number printed on the unit."); bad = true; }
    else if (!SERIAL_PATTERN.test(s)) {
      setError("serial", "Use up to 64 letters, digits and . _ - only, starting with a letter or digit."); bad = true;
    }
    if (!m) { setError("model", "Enter the model, e.g. 3DM-GX3-25."); bad = true; }
    if (bad) { (serial.getAttribute("aria-invalid") ? serial : model).focus(); return; }
    submit.disabled = true;
    try {
      const unit = await api.createUnit(s, m);
      serial.value = "";
      replace(status, h("p", { class: "notice notice-ok", role: "status" }, "Registered ",
        h("a", { href: href("/units", unit.serial), class: "mono" }, unit.serial), "."));
      onCreated(unit);
    } catch (err) {
      if (err instanceof ApiError && err.status === 401) return;
      const matched = err instanceof ApiError ? err.fieldErrors.filter((e) => fields[e.field]) : [];
      if (matched.length) matched.forEach((e) => setError(e.field, e.msg));
      else if (err instanceof ApiError && err.status === 409) {
        setError("serial", ["A unit with this serial is registered already: ",
          h("a", { href: href("/units", s) }, `open ${s}`), "."]);
      }
      else replace(status, errorNotice(err, { context: "Registering the unit" }));
      serial.focus();
    } finally {
      submit.disabled = false;
    }
  }

  return h("form", { class: "register", onSubmit, novalidate: true, "aria-label": "Register a unit" },
    h("div", { class: "form-row" },
      h("div", {}, h("label", { for: "unit-serial" }, "Serial number"), serial, serialError),
      h("div", {}, h("label", { for: "unit-model" }, "Model"), model, modelError),
      h("div", { class: "form-actions" }, submit)),
    status);
}

export default {
  path: "/units",
  section: "units",
  nav: { label: "Units", href: "#/units", order: 10 },
  title: () => "Units",
  async render(outlet, params, ctx) {
    const listBox = h("div", {}, loading("Loading units"));
    const countHint = h("span", {});
    let units = [];
    let filterText = "";
    const search = h("input", { type: "search", id: "unit-filter", placeholder: "Filter by serial or model",
      "aria-label": "Filter units by serial or model", autocomplete: "off",
      onInput: (e) => { filterText = e.target.value; draw(); } });

    function draw() {
      countHint.textContent = `${units.length} unit${units.length === 1 ? "" : "s"}`;
      replace(listBox, table({
        testid: "units-table",
        head: [h("th", { scope: "col" }, "Serial"), h("th", { scope: "col" }, "Model"),
          h("th", { scope: "col" }, "Registered"), h("th", { scope: "col", class: "num" }, "Calibrations")],
        rows: unitRows(units, filterText),
      }));
    }

    async function load() {
      replace(listBox, loading("Loading units"));
      try {
        units = await api.units({ signal: ctx.signal });
      } catch (err) {
        if (err.name === "AbortError" || !ctx.isCurrent() || err.status === 401) return;
        replace(listBox, errorNotice(err, { retry: load, context: "Loading the units" }));
        return;
      }
      if (ctx.isCurrent()) draw();
    }

    const dueBox = h("div", { class: "section" }, dueCard(ctx)); // a new unit joins the list as never approved
    replace(outlet,
      pageHead({ title: "Units", meta: "Inertial measurement units registered on this workbench, newest first." }),
      card("Registered units", [h("div", { class: "toolbar" }, search, countHint), listBox], { testid: "units" }),
      dueBox,
      h("div", { class: "section" },
        card("Register a unit", registerForm(() => { load(); replace(dueBox, dueCard(ctx)); }),
          { hint: "Fixtures on the production line register units by themselves" })));
    await load();
  },
};
