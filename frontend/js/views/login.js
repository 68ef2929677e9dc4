// The sign-in box: username and password (a browser session: HttpOnly cookie,
// CSRF token in memory), with the API token form of index.html kept below it as
// "Use an API token instead" for scripts' tokens and the first-start admin token.
//
// main.js owns showing/hiding the box; this module builds the password form
// once (mountSignIn) and resets it for each showing (box.reset).

import { api, ApiError, clearToken, setSession } from "../api.js";
import { h } from "../dom.js";

function minutes(seconds) {
  const m = Math.ceil(seconds / 60);
  return `${m} minute${m === 1 ? "" : "s"}`;
}

/** Plain-language text of a refused login. */
export function loginFailure(err) {
  if (!(err instanceof ApiError)) return (err && err.message) || String(err);
  // The server answers an unknown name, a wrong password and a locked account alike (no hint for a guesser).
  if (err.status === 401) {
    return "Wrong username or password. Check both and try again (the password is case-sensitive). "
      + "After 5 wrong passwords in a row the account is locked for 15 minutes; an admin can unlock it on the Admin page.";
  }
  if (err.status === 429) {
    const wait = err.retryAfter ? ` Try again in ${minutes(err.retryAfter)}.` : " Try again later.";
    return `Too many failed sign-ins from this computer.${wait}`;
  }
  if (err.status === 422) return "Enter both a username and a password.";
  return err.message;
}

/**
 * Build the password form into the #signin section. `els` are main.js's elements
 * (signin section, token form, message, token input). `onSignedIn(session)` runs
 * after a successful password sign-in. Returns `{reset({token}), focus()}`.
 */
export function mountSignIn(els, { onSignedIn }) {
  const username = h("input", {
    id: "signin-username", name: "username", type: "text", autocomplete: "username",
    autocapitalize: "off", spellcheck: "false", required: true,
  });
  const password = h("input", {
    id: "signin-password", name: "password", type: "password", autocomplete: "current-password", required: true,
  });
  const submit = h("button", { type: "submit", class: "button button-primary", id: "login-submit" }, "Sign in");
  const loginError = h("p", { class: "notice notice-error", role: "alert", id: "login-error", hidden: true });

  // The token form becomes the fallback: its heading goes (the new card has it), its
  // message notice moves up so every reason (session ended, signed out) shows on top.
  const oldTitle = els.form.querySelector("h1");
  if (oldTitle) oldTitle.remove();
  const tokenBox = h("details", { class: "signin-token-box", id: "signin-token-box" },
    h("summary", {}, "Use an API token instead"), els.form);
  els.form.classList.remove("card");

  const loginForm = h("form", { id: "login-form", class: "card signin-card", novalidate: true },
    h("h1", { id: "signin-title" }, "Sign in"),
    els.message,
    h("p", { class: "muted" }, "Sign in with the username and password an administrator gave you."),
    loginError,
    h("label", { for: "signin-username" }, "Username"), username,
    h("label", { for: "signin-password" }, "Password"), password,
    h("div", { class: "form-actions" }, submit),
    h("p", { class: "muted small" }, "The session lasts until you sign out or it expires; the browser keeps it in an "
      + "HttpOnly cookie that page scripts cannot read."),
    tokenBox);
  els.signin.prepend(loginForm);

  function showError(text, field) {
    loginError.textContent = text;
    loginError.hidden = false;
    for (const input of [username, password]) input.removeAttribute("aria-invalid");
    if (field) { field.setAttribute("aria-invalid", "true"); field.focus(); }
  }

  loginForm.addEventListener("submit", async (event) => {
    event.preventDefault();
    const name = username.value.trim();
    if (!name) return showError("Enter your username.", username);
    if (!password.value) return showError("Enter your password.", password);
    submit.disabled = true;
    try {
      const session = await api.login(name, password.value);
      clearToken(); // a token in local storage would win over the cookie
      setSession(session);
      password.value = "";
      loginError.hidden = true;
      onSignedIn(session);
    } catch (err) {
      showError(loginFailure(err), err instanceof ApiError && err.status === 401 ? password : null);
      if (err instanceof ApiError && err.status === 401) password.select();
    } finally {
      submit.disabled = false;
    }
  });

  const firstStart = mountFirstStart(els.signin, loginForm, { onSignedIn });

  return {
    /** Ready the box for a new sign-in; `token` opens the token form (a token was just refused). */
    reset({ token = false } = {}) {
      firstStart.check({ token });
      loginError.hidden = true;
      password.value = "";
      for (const input of [username, password]) input.removeAttribute("aria-invalid");
      tokenBox.open = token;
      (token ? els.token : (username.value ? password : username)).focus();
    },
  };
}

/** "Signed in as alice (supervisor)" for the header. */
export function sessionText(session) {
  if (!session) return "Signed in";
  return session.authenticated_by === "token"
    ? `Signed in with token \u201c${session.name}\u201d (${session.role})`
    : `Signed in as ${session.name} (${session.role})`;
}

/**
 * First start: while no administrator exists, the sign-in box offers to create one (the server
 * allows it from its own machine, or with the bootstrap token it printed on its terminal).
 * Returns `{check()}`: asks the server whether it is the first start and shows the form if so.
 */
function mountFirstStart(signin, loginForm, { onSignedIn }) {
  const field = (id, label, attrs) => [h("label", { for: id }, label), h("input", { id, name: id, ...attrs })];
  const [lUser, user] = field("setup-username", "Username", { type: "text", autocomplete: "username", autocapitalize: "off", spellcheck: "false" });
  const [lName, name] = field("setup-name", "Your name (printed on certificates)", { type: "text", autocomplete: "name" });
  const [lPass, pass] = field("setup-password", "Password (at least 10 characters)", { type: "password", autocomplete: "new-password" });
  const [lPass2, pass2] = field("setup-password2", "Password again", { type: "password", autocomplete: "new-password" });
  const [lTok, tok] = field("setup-token", "Bootstrap token (printed on the server's terminal at its first start)", { type: "password", autocomplete: "off", spellcheck: "false" });
  const tokenPart = h("div", { hidden: true }, h("p", { class: "muted small" }, "You are not on the server's own "
    + "computer, so the workbench asks for the token the server printed when it started for the first time."), lTok, tok);
  const error = h("p", { class: "notice notice-error", role: "alert", id: "setup-error", hidden: true });
  const submit = h("button", { type: "submit", class: "button button-primary", id: "setup-submit" }, "Create administrator and sign in");
  const form = h("form", { id: "setup-form", class: "card signin-card", novalidate: true, hidden: true },
    h("h1", {}, "Welcome: create the first administrator"),
    h("p", { class: "muted" }, "This workbench has no administrator yet. Choose a username and password for "
      + "yourself; you can then add technicians and supervisors on the Admin page."),
    error, lUser, user, lName, name, lPass, pass, lPass2, pass2, tokenPart,
    h("div", { class: "form-actions" }, submit));
  signin.prepend(form);

  const show = (msg) => { error.textContent = msg; error.hidden = false; };
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    error.hidden = true;
    if (!user.value.trim()) { show("Choose a username."); user.focus(); return; }
    if (pass.value.length < 10) { show("Use a password of at least 10 characters."); pass.focus(); return; }
    if (pass.value !== pass2.value) { show("The two passwords differ; type the same password twice."); pass2.focus(); return; }
    if (!tokenPart.hidden && !tok.value.trim()) { show("Paste the bootstrap token from the server's terminal."); tok.focus(); return; }
    submit.disabled = true;
    try {
      const body = { username: user.value.trim(), display_name: name.value.trim(), password: pass.value };
      if (!tokenPart.hidden) body.bootstrap_token = tok.value.trim();
      const session = await api.createFirstAdmin(body);
      clearToken();
      setSession(session);
      pass.value = pass2.value = tok.value = "";
      form.hidden = true;
      loginForm.hidden = false;
      onSignedIn(session);
    } catch (err) {
      if (err instanceof ApiError && err.status === 409) { form.hidden = true; loginForm.hidden = false; return; }
      if (err instanceof ApiError && err.status === 403) {
        tokenPart.hidden = false;
        show("The workbench needs the bootstrap token printed on the server's terminal (or open this page on the server itself).");
      } else if (err instanceof ApiError && err.fieldErrors.length) {
        show(err.fieldErrors.map((e) => e.msg).join(" "));
      } else {
        show(err.message);
      }
    } finally {
      submit.disabled = false;
    }
  });

  // Users but no admin yet: the sign-in stays first, the first admin is a second choice.
  const offer = h("p", { class: "muted small", id: "setup-offer", hidden: true }, "No administrator yet? ",
    h("button", { type: "button", class: "link-button", onClick: () => { form.hidden = false; loginForm.hidden = true; user.focus(); } },
      "Create the first administrator"));
  loginForm.append(offer);
  form.append(h("p", { class: "muted small" }, h("button", { type: "button", class: "link-button", id: "setup-cancel",
    onClick: () => { form.hidden = true; loginForm.hidden = false; } }, "Sign in instead")));

  return {
    async check({ token = false } = {}) {
      try {
        const state = await api.setupState();
        // A refused token brings the token form back, never the first-start form over it.
        const first = state.needed && !state.has_users && !token;
        form.hidden = !first;
        loginForm.hidden = first;
        offer.hidden = !(state.needed && (state.has_users || token));
        tokenPart.hidden = state.local;
        if (first) user.focus();
      } catch { form.hidden = true; loginForm.hidden = false; } // an older server: the usual sign-in
    },
  };
}
