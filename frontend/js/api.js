// The REST client: one place that adds the credentials (a bearer token from local
// storage, or the HttpOnly session cookie plus its X-CSRF-Token on unsafe methods),
// turns error bodies into plain language, and reports a 401 so the shell can show
// the sign-in box.
// Routes and shapes: docs/contract.md §2 and /openapi.json (the API docs at /docs).

import { fieldLabel, plainText } from "./plain.js";

const TOKEN_KEY = "imulab.token";
const SESSION_HINT_KEY = "imulab.signed-in";

export function getToken() {
  try { return localStorage.getItem(TOKEN_KEY) || ""; } catch { return ""; }
}
export function setToken(token) { localStorage.setItem(TOKEN_KEY, token.trim()); }
export function clearToken() { try { localStorage.removeItem(TOKEN_KEY); } catch { /* private mode */ } }

/**
 * A WebSocket to a device's live feed. The credentials never go into the URL (URLs
 * end up in server logs): a signed-in browser sends its session cookie by itself; a
 * stored API token travels as the subprotocol "imulab.bearer.<token>" beside "imulab",
 * the one header a browser lets a page set on a WebSocket.
 */
export function openLiveSocket(deviceId, hz) {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const url = `${proto}://${location.host}/api/devices/${encodeURIComponent(deviceId)}/live?hz=${encodeURIComponent(hz)}`;
  const token = getToken();
  return new WebSocket(url, token ? ["imulab", `imulab.bearer.${token}`] : ["imulab"]);
}

/**
 * Who is signed in: `{authenticated_by: "session"|"token", name, role, user?, csrf_token?}`
 * as GET/POST /api/session answered, or null. The CSRF token lives in memory only
 * (a reloaded page gets it back from GET /api/session).
 */
let current = null;
export function getSession() { return current; }
export function setSession(s) {
  current = s || null;
  // Whether a session cookie may exist (the cookie is HttpOnly, so the page cannot look):
  // a signed-out page load then shows the sign-in box without asking the server (no 401).
  try {
    if (current && current.authenticated_by === "session") localStorage.setItem(SESSION_HINT_KEY, "1");
    else if (!current) localStorage.removeItem(SESSION_HINT_KEY);
  } catch { /* private mode */ }
}
/** True when this browser signed in with a password and has not signed out since. */
export function mayHaveSession() {
  try { return localStorage.getItem(SESSION_HINT_KEY) === "1"; } catch { return true; }
}
/** True when the signed-in caller has one of `roles`. */
export function hasRole(...roles) { return !!current && roles.includes(current.role); }

const UNSAFE = new Set(["POST", "PUT", "PATCH", "DELETE"]);

/**
 * An HTTP failure. `message` is the sentence a technician reads; `detail` is the
 * API's answer kept whole (string, or a list for 422); `technical` (what was asked,
 * the status, the raw detail) is for the "Technical details" disclosure only.
 */
export class ApiError extends Error {
  constructor(status, detail, message, { method = "", path = "" } = {}) {
    super(message);
    this.name = "ApiError";
    this.status = status;
    this.detail = detail;
    this.method = method;
    this.path = path;
  }
  /** What was asked and what came back, for a support request (never the headline). */
  get technical() {
    const asked = this.path ? `${this.method || "GET"} ${this.path}` : "";
    const answer = this.status ? `HTTP ${this.status}` : "no answer";
    const raw = this.detail === null || this.detail === undefined ? ""
      : typeof this.detail === "string" ? this.detail : JSON.stringify(this.detail);
    return [asked ? `${asked} \u2192 ${answer}` : answer, raw].filter(Boolean).join("\n");
  }
  /** 422 items `{loc, field, msg}` as `{field, msg}`; [] for other errors. */
  get fieldErrors() {
    if (!Array.isArray(this.detail)) return [];
    return this.detail.map((d) => ({
      field: d.field || (Array.isArray(d.loc) ? d.loc.filter((p) => p !== "body").join(".") : ""),
      msg: d.msg || String(d),
    }));
  }
}

/** Fired on window when the server answers 401: `event.detail.message` says why. */
export const UNAUTHORIZED = "imulab:unauthorized";

const STATUS_TEXT = {
  0: "The workbench server did not answer",
  400: "The request was not accepted",
  401: "Sign-in needed",
  403: "Your role may not do this",
  404: "Not found",
  409: "Not possible as things stand",
  413: "Too much data in one request",
  422: "Some input needs fixing",
  429: "Too many attempts",
  500: "The server failed",
};

/** One sentence for any error detail shape (string, list of field errors, object). */
export function describeDetail(detail) {
  if (detail === undefined || detail === null || detail === "") return "";
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) {
    return detail.map((d) => (typeof d === "object" && d !== null)
      ? `${d.field || (d.loc || []).join(".")}: ${d.msg}` : String(d)).join("; ");
  }
  if (typeof detail === "object" && detail.message) return String(detail.message);
  return JSON.stringify(detail);
}

/** describeDetail() in a technician's words: fields named in words, routes, files and field paths dropped (plain.js). */
export function plainDetail(detail) {
  if (Array.isArray(detail)) {
    return detail.map((d) => (typeof d === "object" && d !== null)
      ? `${fieldLabel(d.field || (d.loc || []).join(".")) || "input"}: ${plainText(d.msg) || "not accepted"}`
      : plainText(String(d))).filter(Boolean).join("; ");
  }
  return plainText(describeDetail(detail));
}

export function statusTitle(status) {
  if (STATUS_TEXT[status]) return STATUS_TEXT[status];
  return status >= 500 ? STATUS_TEXT[500] : `The request failed (HTTP ${status})`;
}

const NO_ANSWER = `${STATUS_TEXT[0]}. Check that it is running (imulab serve) and reload the page.`;

/** The ApiError of an answer that is not 2xx; a 401 also tells the shell (UNAUTHORIZED) unless `quiet`. */
function failure(status, detail, { method, path, retryAfter = null, quiet = false }) {
  const err = new ApiError(status, detail,
    [statusTitle(status), plainDetail(detail)].filter(Boolean).join(": "), { method, path });
  err.retryAfter = retryAfter;
  if (status === 401 && !quiet) {
    window.dispatchEvent(new CustomEvent(UNAUTHORIZED, { detail: { message: plainDetail(detail) || "the token was not accepted" } }));
  }
  return err;
}

/** The credentials of a request: the bearer token, else the session's CSRF header on unsafe methods. */
function authHeaders(method, auth = true) {
  const headers = {};
  const token = getToken();
  if (auth && token) headers.Authorization = `Bearer ${token}`;
  else if (auth && UNSAFE.has(method) && current && current.csrf_token) headers["X-CSRF-Token"] = current.csrf_token;
  return headers;
}

/**
 * fetch() an /api path with the token (or the session cookie and CSRF header).
 * Returns parsed JSON, or the Response when `raw` is set. `bytes` sends a Blob /
 * ArrayBuffer as the body as it is. Throws ApiError; on 401 also dispatches
 * UNAUTHORIZED unless `quiet` is set.
 */
export async function request(path, { method = "GET", body, bytes, raw = false, signal, auth = true, quiet = false } = {}) {
  const headers = { Accept: "application/json", ...authHeaders(method, auth) };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  else if (bytes !== undefined) headers["Content-Type"] = "application/octet-stream";
  let response;
  try {
    response = await fetch(path, {
      method, headers, signal, credentials: "same-origin",
      body: body !== undefined ? JSON.stringify(body) : bytes,
    });
  } catch (err) {
    if (err && err.name === "AbortError") throw err;
    throw new ApiError(0, null, NO_ANSWER, { method, path });
  }
  if (response.ok) {
    if (raw) return response;
    if (response.status === 204) return null;
    return response.json();
  }
  let detail = null;
  try {
    const text = await response.text();
    try { detail = JSON.parse(text).detail; } catch { detail = text.slice(0, 300); }
  } catch { /* body unreadable: keep the status */ }
  // The page that asked is gone (navigation, or another request's 401 already
  // signed out): report nothing more.
  if (signal && signal.aborted) throw new DOMException("request cancelled", "AbortError");
  throw failure(response.status, detail, { method, path, quiet, retryAfter: Number(response.headers.get("Retry-After")) || null });
}

/**
 * POST a multipart form (FormData) with the caller's credentials, reporting upload
 * progress (XMLHttpRequest: fetch reports none). Resolves `{status, body}` (201 done, 202 queued);
 * throws ApiError as request() does.
 */
function upload(path, form, { onProgress, signal } = {}) {
  const method = "POST";
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open(method, path);
    xhr.setRequestHeader("Accept", "application/json");
    // The session cookie goes by itself (same origin); the rest as request() sends it.
    for (const [k, v] of Object.entries(authHeaders(method))) xhr.setRequestHeader(k, v);
    if (onProgress) xhr.upload.onprogress = (e) => { if (e.lengthComputable) onProgress(e.loaded / e.total); };
    xhr.onload = () => {
      let body = null;
      try { body = JSON.parse(xhr.responseText); } catch { /* not JSON */ }
      if (xhr.status >= 200 && xhr.status < 300) { resolve({ status: xhr.status, body }); return; }
      const detail = body && typeof body === "object" && "detail" in body ? body.detail : (xhr.responseText || "").slice(0, 300);
      reject(failure(xhr.status, detail, { method, path }));
    };
    xhr.onerror = () => reject(new ApiError(0, null, NO_ANSWER, { method, path }));
    xhr.onabort = () => reject(new DOMException("upload cancelled", "AbortError"));
    if (signal) signal.addEventListener("abort", () => xhr.abort(), { once: true });
    xhr.send(form);
  });
}

/** GET a file: `{blob, filename}` (a bearer token cannot ride on a plain link). */
async function download(path, fallback, opts) {
  const response = await request(path, { raw: true, ...opts });
  const blob = await response.blob();
  return { blob, filename: filenameFrom(response, fallback) };
}

const enc = encodeURIComponent;

/** File name from a Content-Disposition header, else `fallback`. */
function filenameFrom(response, fallback) {
  const cd = response.headers.get("Content-Disposition") || "";
  const star = /filename\*=UTF-8''([^;]+)/i.exec(cd);
  if (star) return decodeURIComponent(star[1]);
  const plain = /filename="?([^";]+)"?/i.exec(cd);
  return plain ? plain[1] : fallback;
}

const q = (params) => {
  const s = new URLSearchParams(Object.entries(params).filter(([, v]) => v !== undefined && v !== null && v !== ""));
  return s.toString() ? `?${s}` : "";
};

export const api = {
  // session (cookie sign-in); login and the silent who-am-I never raise the sign-in box themselves
  login: (username, password, opts) => request("/api/session", { method: "POST", body: { username, password }, auth: false, quiet: true, ...opts }),
  whoami: (opts) => request("/api/session", { quiet: true, ...opts }),
  logout: (opts) => request("/api/session", { method: "DELETE", quiet: true, ...opts }),
  changePassword: (current_password, new_password, opts) => request("/api/session/password", { method: "PUT", body: { current_password, new_password }, ...opts }),
  // records
  approve: (id, body, opts) => request(`/api/calibrations/${enc(id)}/approve`, { method: "POST", body, ...opts }),
  annotate: (id, body, opts) => request(`/api/calibrations/${enc(id)}`, { method: "PATCH", body, ...opts }),
  unitHistory: (serial, opts) => request(`/api/units/${enc(serial)}/history`, opts),
  audit: (params, opts) => request(`/api/audit${q(params)}`, opts),
  models: (opts) => request("/api/models", opts),
  limits: (model, opts) => request(`/api/models/${enc(model)}/limits`, opts),
  setLimits: (model, body, opts) => request(`/api/models/${enc(model)}/limits`, { method: "PUT", body, ...opts }),
  fleet: (model, kind, basis, opts) => request(`/api/models/${enc(model)}/fleet${q({ kind, basis })}`, opts),
  signingKey: (opts) => request("/api/signing-key", opts),
  verifyExport: (blob, opts) => request("/api/exports/verify", { method: "POST", bytes: blob, ...opts }),
  /** The certificate (html or pdf) as `{blob, filename}`: with a bearer token a plain link cannot carry the header. */
  certificate: (id, format, opts) => download(`/api/calibrations/${enc(id)}/certificate${q({ format })}`, `certificate-${id}.${format}`, opts),
  /** The certificate's address, for a plain link (a session cookie travels by itself). */
  certificateUrl: (id, format) => `/api/calibrations/${enc(id)}/certificate${q({ format })}`,
  // users and tokens (admin)
  users: (opts) => request("/api/users", opts),
  createUser: (body, opts) => request("/api/users", { method: "POST", body, ...opts }),
  updateUser: (username, body, opts) => request(`/api/users/${enc(username)}`, { method: "PATCH", body, ...opts }),
  tokens: (opts) => request("/api/tokens", opts),
  createToken: (body, opts) => request("/api/tokens", { method: "POST", body, ...opts }),
  revokeToken: (id, opts) => request(`/api/tokens/${enc(id)}`, { method: "DELETE", ...opts }),
  health: (opts) => request("/api/health", { auth: false, ...opts }),
  units: (opts) => request("/api/units", opts),
  unit: (serial, opts) => request(`/api/units/${enc(serial)}`, opts),
  createUnit: (serial, model, opts) => request("/api/units", { method: "POST", body: { serial, model }, ...opts }),
  unitCalibrations: (serial, opts) => request(`/api/units/${enc(serial)}/calibrations`, opts),
  calibration: (id, opts) => request(`/api/calibrations/${enc(id)}`, opts),
  exportFormats: (opts) => request("/api/export-formats", opts),
  // first start, lab settings, recalibration due dates (issue 15)
  setupState: (opts) => request("/api/setup", { auth: false, quiet: true, ...opts }),
  createFirstAdmin: (body, opts) => request("/api/setup", { method: "POST", body, auth: false, quiet: true, ...opts }),
  lab: (opts) => request("/api/lab", opts),
  updateLab: (body, opts) => request("/api/lab", { method: "PATCH", body, ...opts }),
  setLabLogo: (image, opts) => request("/api/lab/logo", { method: "PUT", body: { image }, ...opts }),
  deleteLabLogo: (opts) => request("/api/lab/logo", { method: "DELETE", ...opts }),
  recalibrationDue: (withinDays, opts) => request(`/api/recalibration-due${q({ within_days: withinDays })}`, opts),
  /** The export file as `{blob, filename}` (the header needs the token, so no plain link). */
  exportCalibration: (id, format, opts) => download(`/api/calibrations/${enc(id)}/export${q({ format })}`, `calibration-${id}.${format}`, opts),
  // devices and recordings
  devices: (opts) => request("/api/devices", opts),
  connectDevice: (body, opts) => request("/api/devices", { method: "POST", body, ...opts }),
  disconnectDevice: (id, opts) => request(`/api/devices/${enc(id)}`, { method: "DELETE", ...opts }),
  startRecording: (serial, body, opts) => request(`/api/units/${enc(serial)}/recordings`, { method: "POST", body, ...opts }),
  recording: (id, opts) => request(`/api/recordings/${enc(id)}`, opts),
  stopRecording: (id, opts) => request(`/api/recordings/${enc(id)}/stop`, { method: "POST", ...opts }),
  // flight controllers (vehicles): their parameters, and writing a calibration into one
  deviceParameters: (id, opts) => request(`/api/devices/${enc(id)}/parameters`, opts),
  applyCalibration: (id, body, opts) => request(`/api/calibrations/${enc(id)}/apply`, { method: "POST", body, ...opts }),
  vehicleWrites: (id, opts) => request(`/api/devices/${enc(id)}/writes`, opts),
  undoVehicleWrite: (id, body, opts) => request(`/api/vehicles/writes/${enc(id)}/undo`, { method: "POST", body, ...opts }),
  recordingData: (id, format, opts) => download(`/api/recordings/${enc(id)}/data${q({ format })}`, `recording-${id}.${format}`, opts),
  // guided procedures; `known` + `wait_s` make procedure() a long poll (answers on a change or after wait_s)
  activeProcedures: (opts) => request(`/api/procedures${q({ active: true })}`, opts),
  startProcedure: (serial, body, opts) => request(`/api/units/${enc(serial)}/procedures`, { method: "POST", body, ...opts }),
  /** A batch: several units (`slots` [{serial, imu}]) on one fixture, table or chamber (docs/batches.md). */
  startBatch: (body, opts) => request("/api/procedures", { method: "POST", body, ...opts }),
  procedure: (id, { known, wait_s } = {}, opts) => request(`/api/procedures/${enc(id)}${q({ known, wait_s })}`, opts),
  procedureAction: (id, body, opts) => request(`/api/procedures/${enc(id)}/actions`, { method: "POST", body, ...opts }),
  // noise analyses and denoising
  startNoiseAnalysis: (serial, body, opts) => request(`/api/units/${enc(serial)}/noise-analyses`, { method: "POST", body, ...opts }),
  noiseAnalyses: (serial, opts) => request(`/api/units/${enc(serial)}/noise-analyses`, opts),
  noiseAnalysis: (id, opts) => request(`/api/noise-analyses/${enc(id)}`, opts),
  noiseExport: (id, format, fallback, opts) => download(`/api/noise-analyses/${enc(id)}/export${q({ format })}`, fallback, opts),
  denoise: (body, opts) => request("/api/denoise", { method: "POST", body, ...opts }),
  compareWavelets: (body, opts) => request("/api/denoise/compare-wavelets", { method: "POST", body, ...opts }),
  // navigation replays
  replays: (opts) => request("/api/replays", opts),
  replay: (id, { max_points, wait_s } = {}, opts) => request(`/api/replays/${enc(id)}${q({ max_points, wait_s })}`, opts),
  /** A drive from files (FormData: capture CSV, NMEA log, start); `onProgress(fraction)` while it uploads. */
  uploadReplay: (form, opts) => upload("/api/replays/upload", form, opts),
};

/** Save a Blob as a file through a temporary object URL. */
export function saveBlob(blob, filename) {
  const url = URL.createObjectURL(blob);
  const a = document.createElement("a");
  a.href = url;
  a.download = filename;
  a.hidden = true;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}
