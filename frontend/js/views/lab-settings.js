// The lab's settings card on #/admin: certificate branding (lab name, address, accreditation,
// signatory, logo), the four-eyes approval rule, and recalibration intervals (the lab's and
// per model), which give every unit its due date on the Units page.

import { api, ApiError } from "../api.js";
import { h, replace, loading } from "../dom.js";
import { dateTime } from "../format.js";
import { errorNotice } from "../widgets/notice.js";
import { card } from "../widgets/page.js";

const TEXT_FIELDS = [
  ["lab_name", "Lab name", 200], ["address", "Address", 400],
  ["accreditation", "Accreditation (body and number)", 200], ["signatory", "Authorised signatory", 200],
];

function notice(err) {
  return err instanceof ApiError && err.status === 401 ? null : errorNotice(err);
}

/** "3DM-GX3-25: 180" lines <-> {model: days}. */
function parseIntervals(text) {
  const out = {};
  for (const [i, line] of text.split("\n").entries()) {
    if (!line.trim()) continue;
    const m = /^(.+?)\s*[:=]\s*(\d+)\s*$/.exec(line);
    if (!m || Number(m[2]) < 1 || Number(m[2]) > 3650) {
      throw new Error(`Line ${i + 1} ("${line.trim()}"): write a model, a colon and a number of days from 1 to 3650, e.g. "3DM-GX3-25: 180".`);
    }
    out[m[1].trim()] = Number(m[2]);
  }
  return out;
}

export function labCard(ctx) {
  const body = h("div", {}, loading("Loading the lab settings"));

  function draw(lab) {
    const inputs = {};
    const texts = TEXT_FIELDS.map(([key, label, max]) => {
      const input = h("input", { id: `lab-${key}`, type: "text", maxlength: String(max), value: lab[key] || "" });
      inputs[key] = input;
      return h("div", {}, h("label", { for: `lab-${key}` }, label), input);
    });
    const fourEyes = h("input", { id: "lab-four-eyes", type: "checkbox", checked: lab.four_eyes });
    const days = h("input", { id: "lab-days", type: "number", min: "1", max: "3650", step: "1", value: String(lab.recalibration_days) });
    const perModel = h("textarea", { id: "lab-model-days", rows: "3", placeholder: "3DM-GX3-25: 180" },
      Object.entries(lab.model_recalibration_days || {}).map(([m, d]) => `${m}: ${d}`).join("\n"));
    const status = h("div", { "aria-live": "polite" });
    const save = h("button", { type: "submit", class: "button button-primary", "data-testid": "lab-save" }, "Save lab settings");
    const logoFile = h("input", { id: "lab-logo", type: "file", accept: "image/png,image/jpeg" });
    const logoStatus = h("div", { "aria-live": "polite" });
    const removeLogo = h("button", { type: "button", class: "button button-small", hidden: !lab.has_logo,
      onClick: async () => {
        try { draw(await api.deleteLabLogo({ signal: ctx.signal })); } catch (err) { if (err.name !== "AbortError") replace(logoStatus, notice(err)); }
      } }, "Remove logo");
    logoFile.addEventListener("change", () => {
      const f = logoFile.files[0];
      if (!f) return;
      if (f.size > 256 * 1024) { replace(logoStatus, h("p", { class: "field-error" }, `${f.name} is ${Math.round(f.size / 1024)} KiB; choose a PNG or JPEG of at most 256 KiB.`)); return; }
      const reader = new FileReader();
      reader.onload = async () => {
        try {
          draw(await api.setLabLogo(reader.result, { signal: ctx.signal }));
        } catch (err) { if (err.name !== "AbortError") replace(logoStatus, notice(err)); }
      };
      reader.readAsDataURL(f);
    });
    const form = h("form", { novalidate: true, "data-testid": "lab-form" },
      h("fieldset", { class: "form-grid" }, h("legend", {}, "Printed on every certificate"), texts,
        h("div", {}, h("label", { for: "lab-logo" }, lab.has_logo ? "Logo (set; choose a file to replace it)" : "Logo (PNG or JPEG, at most 256 KiB)"),
          logoFile, removeLogo, logoStatus)),
      h("fieldset", {}, h("legend", {}, "Approval"),
        h("label", { class: "checkbox" }, fourEyes, " Four-eyes rule: whoever recorded a calibration or ran its procedure may not approve it"),
        lab.four_eyes_source === "default" ? h("p", { class: "muted small" }, "Not set here yet: the workbench's default applies.") : null),
      h("fieldset", { class: "form-grid" }, h("legend", {}, "Recalibration"),
        h("div", {}, h("label", { for: "lab-days" }, "Interval (days)"), days),
        h("div", {}, h("label", { for: "lab-model-days" }, "Other interval per model (one \u201cmodel: days\u201d a line)"), perModel)),
      lab.updated_by ? h("p", { class: "muted small" }, `Last changed by ${lab.updated_by} ${dateTime(lab.updated_at)}.`) : null,
      h("div", { class: "form-actions" }, save), status);
    form.addEventListener("submit", async (event) => {
      event.preventDefault();
      let intervals;
      try { intervals = parseIntervals(perModel.value); } catch (err) {
        perModel.setAttribute("aria-invalid", "true");
        replace(status, h("p", { class: "field-error" }, err.message));
        return;
      }
      const n = Number(days.value);
      if (!Number.isInteger(n) || n < 1 || n > 3650) {
        days.setAttribute("aria-invalid", "true");
        replace(status, h("p", { class: "field-error" }, "Interval: enter a whole number of days from 1 to 3650."));
        return;
      }
      const out = { four_eyes: fourEyes.checked, recalibration_days: n, model_recalibration_days: intervals };
      for (const [key, input] of Object.entries(inputs)) out[key] = input.value.trim() || null;
      save.disabled = true;
      try {
        draw(await api.updateLab(out, { signal: ctx.signal }));
        body.prepend(h("p", { class: "notice notice-ok", "data-testid": "lab-saved" }, "Saved the lab settings."));
      } catch (err) {
        if (err.name !== "AbortError") replace(status, notice(err));
      } finally {
        save.disabled = false;
      }
    });
    replace(body, form);
  }

  api.lab({ signal: ctx.signal }).then((lab) => { if (ctx.isCurrent()) draw(lab); })
    .catch((err) => { if (err.name !== "AbortError" && ctx.isCurrent()) replace(body, notice(err)); });
  return card("Lab settings", body, { testid: "lab", hint: "admin" });
}
