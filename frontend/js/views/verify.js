// #/verify: check an exported calibration file against this workbench's signing
// key. The file's bytes go as they are to POST /api/exports/verify (the server
// knows every key it has signed with); the page says intact / tampered /
// unknown key / unsigned in plain words, and whether the revision is the
// approved one in force (a draft or a superseded file is intact but not for a vehicle), and offers the public key for
// `imulab verify FILE --key KEY.pem` on a machine without the workbench.

import { api, ApiError } from "../api.js";
import { h, replace, loading } from "../dom.js";
import { href } from "../router.js";
import { errorNotice } from "../widgets/notice.js";
import { card, pageHead } from "../widgets/page.js";

const VERDICT = {
  valid: ["ok", "\u2713 Intact: signed by this workbench and unchanged since"],
  tampered: ["error", "\u2717 Tampered: the file changed after it was signed"],
  untrusted: ["warn", "! Signed with a key this workbench does not know"],
  unsigned: ["warn", "! No signature found in this file"],
};

/** An intact file whose revision may not go into a vehicle: what to say instead of "valid". */
const STANDING = {
  draft: ["warn", "! Intact, but a draft: not approved yet, do not load it into a vehicle"],
  superseded: ["warn", "! Intact, but superseded: a newer approved revision of this unit exists, use that one"],
  unknown: ["warn", "! Intact, but this workbench has no record of the revision (exported from another database?)"],
};

function resultNotice(file, result) {
  const standing = result.valid && result.standing ? result.standing.verdict : null;
  const [kind, title] = (standing && STANDING[standing])
    || VERDICT[result.code] || (result.valid ? VERDICT.valid : ["error", "\u2717 Not valid"]);
  const facts = [
    // The file's name is a value the technician chose, not a word addressed to them: shown as one.
    ["File", [h("code", {}, file.name), ` (${file.size.toLocaleString("en-US")} bytes)`]],
    result.kind ? ["Kind", result.kind === "document" ? "signed document (JSON / YAML)" : "text file with a signature line"] : null,
    result.key_id ? ["Key id", h("code", {}, result.key_id)] : null,
    result.unit ? ["Unit", h("span", { class: "mono" }, result.unit)] : null,
    standing ? ["Record", result.standing.message] : null,
    result.calibration && result.calibration.id != null ? ["Calibration", h("a", { href: href("/calibrations", String(result.calibration.id)) },
      `#${result.calibration.id} (${result.calibration.kind}, r${result.calibration.revision}, ${result.calibration.status})`)] : null,
    standing === "superseded" && result.standing.in_force_id != null ? ["In force", h("a", {
      href: href("/calibrations", String(result.standing.in_force_id)), "data-testid": "in-force" },
      `#${result.standing.in_force_id} (revision ${result.standing.in_force_revision}, approved)`)] : null,
  ].filter(Boolean);
  return h("div", { class: `notice notice-${kind}`, role: "status", "data-testid": "verify-result", "data-code": result.code, "data-valid": String(!!result.valid),
    "data-standing": standing || "" },
    h("strong", {}, title),
    h("div", {}, result.message),
    h("dl", { class: "props" }, facts.map(([k, v]) => [h("dt", {}, k), h("dd", {}, v)])));
}

export default {
  path: "/verify",
  section: "verify",
  nav: { label: "Verify", order: 80 },
  title: "Verify an export",
  async render(outlet, _params, ctx) {
    const input = h("input", { id: "verify-file", type: "file", "aria-describedby": "verify-hint", "data-testid": "verify-file" });
    const button = h("button", { type: "submit", class: "button button-primary", "data-testid": "verify-submit" }, "Check the signature");
    const result = h("div", { "aria-live": "polite", class: "section" });
    const form = h("form", { class: "replay-upload", novalidate: true },
      h("label", { for: "verify-file" }, "Exported file"), input,
      h("p", { class: "field-hint", id: "verify-hint" }, "A file this workbench exported: JSON or YAML (signed document), "
        + "PX4 / ArduPilot parameters, C header or MicroStrain commands (signature line). It is checked on the server; nothing is stored."),
      h("div", { class: "form-actions" }, button));
    const keyBox = h("div", {}, loading("Loading the signing key"));
    replace(outlet,
      pageHead({ title: "Verify an exported file", meta: "Ed25519 signature against this workbench's keys" }),
      h("div", { class: "grid grid-main" },
        card("Check a file", [form, result], { testid: "verify" }),
        card("Signing key", keyBox, { hint: "public" })));

    async function check(event) {
      event.preventDefault();
      const file = input.files && input.files[0];
      if (!file) {
        input.setAttribute("aria-invalid", "true");
        replace(result, h("p", { class: "field-error" }, "Choose the exported file first."));
        input.focus();
        return;
      }
      input.removeAttribute("aria-invalid");
      button.disabled = true;
      replace(result, loading("Checking the file"));
      try {
        const res = await api.verifyExport(file, { signal: ctx.signal });
        if (!ctx.isCurrent()) return;
        replace(result, resultNotice(file, res));
      } catch (err) {
        if (err.name === "AbortError" || !ctx.isCurrent() || (err instanceof ApiError && err.status === 401)) return;
        replace(result, errorNotice(err, { context: "Verification" }));
      } finally {
        button.disabled = false;
      }
    }
    form.addEventListener("submit", check);
    input.addEventListener("change", () => { if (input.files && input.files[0]) replace(result); });

    try {
      const key = await api.signingKey({ signal: ctx.signal });
      if (!ctx.isCurrent()) return;
      replace(keyBox,
        h("dl", { class: "props", "data-testid": "signing-key" },
          h("dt", {}, "Algorithm"), h("dd", {}, key.algorithm),
          h("dt", {}, "Key id"), h("dd", {}, h("code", {}, key.key_id)),
          h("dt", {}, "Public key"), h("dd", {}, h("code", { class: "mono small", style: "word-break: break-all" }, key.public_key_base64))),
        h("p", { class: "muted small" }, "Offline: save the PEM below as ", h("code", {}, "imulab-signing-key.pem"), " and run ",
          h("code", {}, "imulab verify FILE --key imulab-signing-key.pem"), "."),
        h("pre", { class: "mono small", style: "white-space: pre-wrap; overflow-wrap: anywhere" }, key.public_key_pem));
    } catch (err) {
      if (err.name === "AbortError" || !ctx.isCurrent() || (err instanceof ApiError && err.status === 401)) return;
      replace(keyBox, errorNotice(err, { context: "Signing key" }));
    }
  },
};
