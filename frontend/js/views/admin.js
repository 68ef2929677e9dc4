// #/admin (admins): users (create, change role, disable, unlock, reset password),
// API tokens (create, shown once; revoke), and the pass/fail limits per model in
// the units a technician reads (mg, deg/h, ppm, mrad, ug/sqrt(Hz), deg/sqrt(h)),
// converted to the API's SI on save.

import { api, ApiError, getSession } from "../api.js";
import { h, replace, table, loading } from "../dom.js";
import { dateTime, num } from "../format.js";
import { badge } from "../widgets/badges.js";
import { errorNotice } from "../widgets/notice.js";
import { card, pageHead } from "../widgets/page.js";
import { labCard } from "./lab-settings.js";

import { MS2_TO_MG, MS2_TO_UG, RAD_TO_DEG_H, RAD_TO_DEG_RTH } from "../constants.js";
const USER_ROLES = ["technician", "supervisor", "admin"];
const TOKEN_ROLES = ["fixture", "technician", "supervisor", "admin"];

/** Limits shown per kind: [key, label, unit shown, factor from SI to the unit shown]. */
const LIMIT_FIELDS = {
  accel: [
    ["bias_max", "Largest |bias|", "mg", MS2_TO_MG],
    ["scale_error_max", "Largest |scale \u2212 1|", "ppm", 1e6],
    ["misalignment_max", "Largest |misalignment|", "mrad", 1e3],
    ["noise_max", "Largest noise density (VRW)", "\u00b5g/\u221aHz", MS2_TO_UG],
  ],
  gyro: [
    ["bias_max", "Largest |bias|", "deg/h", RAD_TO_DEG_H],
    ["scale_error_max", "Largest |scale \u2212 1|", "ppm", 1e6],
    ["misalignment_max", "Largest |misalignment|", "mrad", 1e3],
    // rad/s/sqrt(Hz) = rad/sqrt(s); x 180/pi x 60 = deg/sqrt(h) (ARW).
    ["noise_max", "Largest noise density (ARW)", "deg/\u221ah", RAD_TO_DEG_RTH],
  ],
};

const select = (id, options, value) => h("select", { id }, options.map((o) => h("option", { value: o, selected: o === value }, o)));

function fieldError(err) {
  return err instanceof ApiError && err.status === 401 ? null : errorNotice(err);
}

/** The reload of a card's list: `load({ signal })`, then `list` shows `render(data)` (or the error). */
function listLoader(ctx, list, load, render) {
  return async function reload() {
    try {
      const data = await load({ signal: ctx.signal });
      if (!ctx.isCurrent()) return;
      replace(list, render(data));
    } catch (err) {
      if (err.name === "AbortError" || !ctx.isCurrent()) return;
      replace(list, fieldError(err));
    }
  };
}

/**
 * A card's "create" form: on submit, `required` (the input that must not be empty) is checked first
 * (`hint` says what to enter), then `send()` runs with the button disabled; its error shows in `status`.
 */
function onCreate(form, { button, status, required, hint, send }) {
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    if (!required.value.trim()) {
      required.setAttribute("aria-invalid", "true");
      replace(status, h("p", { class: "field-error" }, hint));
      required.focus();
      return;
    }
    required.removeAttribute("aria-invalid");
    button.disabled = true;
    try {
      await send();
    } catch (err) {
      if (err.name === "AbortError") return;
      replace(status, fieldError(err));
    } finally {
      button.disabled = false;
    }
  });
}

// ---- users ------------------------------------------------------------------

function userRow(u, reload, ctx) {
  const me = getSession();
  const role = select(`role-${u.username}`, USER_ROLES, u.role);
  role.setAttribute("aria-label", `Role of ${u.username}`);
  const status = h("div", { "aria-live": "polite" });
  const patch = async (body, what) => {
    replace(status, loading(what));
    try {
      await api.updateUser(u.username, body, { signal: ctx.signal });
      reload();
    } catch (err) {
      if (err.name === "AbortError") return;
      replace(status, fieldError(err));
    }
  };
  // A role grants or takes away approval rights: choosing one only proposes it;
  // an explicit confirm (or cancel) applies it.
  const applyRole = h("button", { type: "button", class: "button button-small button-primary", hidden: true,
    "data-testid": `role-apply-${u.username}`, onClick: () => patch({ role: role.value }, "Changing the role") }, "Change role");
  const cancelRole = h("button", { type: "button", class: "button button-small", hidden: true,
    onClick: () => { role.value = u.role; syncRole(); } }, "Cancel");
  function syncRole() {
    const changed = role.value !== u.role;
    applyRole.hidden = cancelRole.hidden = !changed;
    applyRole.textContent = `Make ${u.username} ${role.value}`;
  }
  role.addEventListener("change", syncRole);
  const locked = u.locked_until && new Date(u.locked_until) > new Date();
  return h("tr", { "data-user": u.username },
    h("th", { scope: "row", class: "mono" }, u.username, me && me.name === u.username ? h("span", { class: "muted small" }, " (you)") : null),
    h("td", {}, u.display_name || h("span", { class: "muted" }, "\u2013")),
    h("td", {}, h("div", { class: "role-edit" }, role, applyRole, cancelRole)),
    h("td", {}, u.disabled ? badge("disabled", "fail") : locked ? badge("locked", "warn", { title: `until ${u.locked_until}` }) : badge("active", "pass"),
      u.failed_logins ? h("span", { class: "muted small" }, ` ${u.failed_logins} failed`) : null),
    h("td", {}, u.last_login_at ? dateTime(u.last_login_at) : h("span", { class: "muted" }, "never")),
    h("td", { class: "row-actions" },
      h("button", { type: "button", class: "button button-small", onClick: () => patch({ disabled: !u.disabled }, u.disabled ? "Enabling" : "Disabling") },
        u.disabled ? "Enable" : "Disable"),
      locked || u.failed_logins ? h("button", { type: "button", class: "button button-small", onClick: () => patch({ unlock: true }, "Unlocking") }, "Unlock") : null,
      h("button", {
        type: "button", class: "button button-small",
        onClick: () => {
          const pw = window.prompt(`New password for ${u.username} (at least 10 characters):`);
          if (pw) patch({ password: pw }, "Setting the password");
        },
      }, "Reset password"),
      status));
}

function usersCard(ctx) {
  const list = h("div", {}, loading("Loading the users"));
  const inputs = {
    username: h("input", { id: "user-username", type: "text", autocomplete: "off", autocapitalize: "off", spellcheck: "false", maxlength: "64" }),
    display_name: h("input", { id: "user-display", type: "text", maxlength: "120" }),
    role: select("user-role", USER_ROLES, "technician"),
    password: h("input", { id: "user-password", type: "password", autocomplete: "new-password", "aria-describedby": "user-password-hint" }),
  };
  const status = h("div", { "aria-live": "polite" });
  const button = h("button", { type: "submit", class: "button button-primary", "data-testid": "user-create" }, "Create user");
  const form = h("form", { class: "form-grid", novalidate: true, "data-testid": "user-form" },
    h("div", {}, h("label", { for: "user-username" }, "Username"), inputs.username),
    h("div", {}, h("label", { for: "user-display" }, "Display name"), inputs.display_name),
    h("div", {}, h("label", { for: "user-role" }, "Role"), inputs.role),
    h("div", {}, h("label", { for: "user-password" }, "Initial password"), inputs.password,
      h("p", { class: "field-hint", id: "user-password-hint" }, "At least 10 characters; tell the user to change it.")),
    h("div", { class: "form-actions full" }, button),
    h("div", { class: "full" }, status));

  const reload = listLoader(ctx, list, api.users, (users) => (users.length ? table({
    testid: "users-table",
    head: ["Username", "Name", "Role", "State", "Last sign-in", ""].map((t) => h("th", { scope: "col" }, t)),
    rows: users.map((u) => userRow(u, reload, ctx)),
  }) : h("p", { class: "empty" }, "No users yet: everyone signs in with API tokens.")));

  onCreate(form, {
    button, status, required: inputs.username, hint: "Enter a username (letters, digits, . _ @ -).",
    send: async () => {
      const body = {
        username: inputs.username.value.trim(), display_name: inputs.display_name.value.trim(),
        role: inputs.role.value, password: inputs.password.value,
      };
      const u = await api.createUser(body, { signal: ctx.signal });
      replace(status, h("p", { class: "notice notice-ok", "data-testid": "user-created" }, `Created ${u.username} (${u.role}).`));
      inputs.username.value = ""; inputs.display_name.value = ""; inputs.password.value = "";
      reload();
    },
  });
  reload();
  return card("Users", [list, h("h3", {}, "New user"), form], { testid: "users", hint: "browser sign-in" });
}

// ---- tokens -----------------------------------------------------------------

function tokensCard(ctx) {
  const list = h("div", {}, loading("Loading the tokens"));
  const name = h("input", { id: "token-name", type: "text", maxlength: "120", placeholder: "rig 3 fixture" });
  const role = select("token-role", TOKEN_ROLES, "fixture");
  const status = h("div", { "aria-live": "polite" });
  const button = h("button", { type: "submit", class: "button button-primary", "data-testid": "token-create" }, "Create token");
  const form = h("form", { class: "form-grid", novalidate: true, "data-testid": "token-form" },
    h("div", { class: "span-2" }, h("label", { for: "token-name" }, "What uses it"), name),
    h("div", {}, h("label", { for: "token-role" }, "Role"), role),
    h("div", { class: "form-actions full" }, button),
    h("div", { class: "full" }, status));

  const reload = listLoader(ctx, list, api.tokens, (tokens) => table({
    testid: "tokens-table",
    head: ["Name", "Role", "Starts with", "Created", "State", ""].map((t) => h("th", { scope: "col" }, t)),
    rows: tokens.map((t) => {
      const rowStatus = h("span", { "aria-live": "polite" });
      const revoke = async () => {
        if (!window.confirm(`Revoke the token \u201c${t.name}\u201d? Whatever uses it stops working at once.`)) return;
        try { await api.revokeToken(t.id, { signal: ctx.signal }); reload(); } catch (err) {
          if (err.name !== "AbortError") replace(rowStatus, fieldError(err));
        }
      };
      return h("tr", { "data-token": t.id },
        h("th", { scope: "row" }, t.name),
        h("td", {}, t.role),
        h("td", {}, h("code", {}, `${t.prefix}\u2026`)),
        h("td", {}, dateTime(t.created_at), t.created_by ? h("span", { class: "muted small" }, ` ${t.created_by}`) : null),
        h("td", {}, t.revoked_at ? badge("revoked", "neutral", { title: t.revoked_at }) : badge("active", "pass")),
        h("td", { class: "row-actions" }, t.revoked_at ? null
          : h("button", { type: "button", class: "button button-small", onClick: revoke }, "Revoke"), rowStatus));
    }),
  }));

  onCreate(form, {
    button, status, required: name, hint: "Say what will use the token, e.g. \u201crig 3 fixture\u201d.",
    send: async () => {
      const t = await api.createToken({ name: name.value.trim(), role: role.value }, { signal: ctx.signal });
      const value = h("input", { type: "text", readonly: true, value: t.token, class: "mono", "data-testid": "token-value", "aria-label": "The new token" });
      const copy = h("button", {
        type: "button", class: "button button-small",
        onClick: async () => {
          value.select();
          try { await navigator.clipboard.writeText(t.token); copy.textContent = "Copied"; } catch { document.execCommand("copy"); copy.textContent = "Copied"; }
        },
      }, "Copy");
      replace(status, h("div", { class: "notice notice-warn", "data-testid": "token-created" },
        h("strong", {}, `Token \u201c${t.name}\u201d (${t.role}): copy it now, it is shown only once.`),
        h("div", { class: "inline-form" }, value, copy),
        h("div", { class: "small" }, "Only its SHA-256 is stored; if it is lost, revoke it and create another.")));
      value.select();
      name.value = "";
      reload();
    },
  });
  reload();
  return card("API tokens", [list, h("h3", {}, "New token"), form], { testid: "tokens", hint: "fixtures and scripts" });
}

// ---- limits -----------------------------------------------------------------

function limitsCard(ctx) {
  const body = h("div", {}, loading("Loading the models"));
  let models = [];

  async function show(model) {
    replace(body, loading(`Loading the limits of ${model}`));
    let lim;
    try {
      lim = await api.limits(model, { signal: ctx.signal });
    } catch (err) {
      if (err.name === "AbortError" || !ctx.isCurrent()) return;
      replace(body, fieldError(err));
      return;
    }
    if (!ctx.isCurrent()) return;
    const picker = select("limits-model", models.map((m) => m.model), model);
    picker.addEventListener("change", () => show(picker.value));
    const inputs = {};
    const kinds = Object.entries(LIMIT_FIELDS).map(([kind, fields]) => h("fieldset", { class: "form-grid", "data-kind": kind },
      h("legend", {}, kind === "accel" ? "Accelerometer" : "Gyroscope"),
      fields.map(([key, label, unit, factor]) => {
        const si = lim[kind] && lim[kind][key];
        const id = `limit-${kind}-${key}`;
        const input = h("input", { id, type: "number", step: "any", min: "0", value: si != null ? num(si * factor, 6) : "", placeholder: "not checked" });
        inputs[id] = { kind, key, factor, input };
        return h("div", {}, h("label", { for: id }, `${label} (${unit})`), input);
      })));
    const status = h("div", { "aria-live": "polite" });
    const button = h("button", { type: "submit", class: "button button-primary", "data-testid": "limits-save" }, "Save limits");
    const form = h("form", { novalidate: true, "data-testid": "limits-form" },
      h("div", { class: "inline-field" }, h("label", { for: "limits-model" }, "Model"), picker),
      h("p", { class: "muted small" }, "An empty field is not checked. Every draft's verdict follows at once; approved "
        + "calibrations keep the verdict frozen at their approval.",
        lim.updated_by ? [" Last set by ", lim.updated_by, " ", dateTime(lim.updated_at), "."] : null),
      kinds, h("div", { class: "form-actions" }, button), status);
    form.addEventListener("submit", async (event) => {
      event.preventDefault();
      const out = { accel: {}, gyro: {} };
      for (const [id, { kind, key, factor, input }] of Object.entries(inputs)) {
        input.removeAttribute("aria-invalid");
        const t = input.value.trim();
        if (t === "") continue;
        const v = Number(t);
        if (!Number.isFinite(v) || v <= 0) {
          input.setAttribute("aria-invalid", "true");
          input.focus();
          replace(status, h("p", { class: "field-error" }, `${id.replace("limit-", "").replace("-", " ")}: enter a positive number, or leave it empty.`));
          return;
        }
        out[kind][key] = v / factor;
      }
      const bodyOut = {};
      for (const kind of ["accel", "gyro"]) if (Object.keys(out[kind]).length) bodyOut[kind] = out[kind];
      button.disabled = true;
      try {
        await api.setLimits(model, bodyOut, { signal: ctx.signal });
        replace(status, h("p", { class: "notice notice-ok", "data-testid": "limits-saved" }, `Saved the limits of ${model}.`));
      } catch (err) {
        if (err.name === "AbortError") return;
        replace(status, fieldError(err));
      } finally {
        button.disabled = false;
      }
    });
    replace(body, form);
  }

  api.models({ signal: ctx.signal }).then((list) => {
    if (!ctx.isCurrent()) return;
    models = list;
    if (!list.length) replace(body, h("p", { class: "empty" }, "No units are registered yet; limits are set per model of a registered unit."));
    else show(list[0].model);
  }).catch((err) => { if (err.name !== "AbortError" && ctx.isCurrent()) replace(body, fieldError(err)); });
  return card("Pass/fail limits per model", body, { testid: "limits", hint: "admin" });
}

export default {
  path: "/admin",
  section: "admin",
  nav: { label: "Admin", href: "#/admin", order: 90, roles: ["admin"] },
  title: "Admin",
  async render(outlet, _params, ctx) {
    const me = getSession();
    if (!me || me.role !== "admin") {
      replace(outlet, pageHead({ title: "Admin" }),
        h("div", { class: "notice notice-error", role: "alert", "data-testid": "error" },
          h("strong", {}, "Your role may not do this"),
          h("div", {}, `Users, tokens and limits are for admins; you are signed in as ${me ? me.role : "nobody"}.`)));
      return;
    }
    replace(outlet,
      pageHead({ title: "Admin", meta: "Users, API tokens and the pass/fail limits of each model" }),
      h("div", { class: "grid grid-2" }, usersCard(ctx), tokensCard(ctx)),
      h("div", { class: "section" }, limitsCard(ctx)),
      h("div", { class: "section" }, labCard(ctx)));
  },
};
