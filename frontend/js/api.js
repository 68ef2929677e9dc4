// The REST client: one place that adds the bearer token, turns error bodies into
// plain language, and reports a 401 so the shell can show the sign-in box.
// Routes and shapes: ../shared/CONTRACT.md ("REST API") and /openapi.json.

const TOKEN_KEY = "imulab.token";

export function getToken() {
  try { return localStorage.getItem(TOKEN_KEY) || ""; } catch { return ""; }
}
export function setToken(token) { localStorage.setItem(TOKEN_KEY, token.trim()); }
export function clearToken() { try { localStorage.removeItem(TOKEN_KEY); } catch { /* private mode */ } }

/** An HTTP failure with the API's `detail` kept whole (string, or a list for 422). */
export class ApiError extends Error {
  constructor(status, detail, message) {
    super(message);
    this.name = "ApiError";
    this.status = status;
    this.detail = detail;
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
  409: "Already exists",
  413: "Too much data in one request",
  422: "Some input needs fixing",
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

export function statusTitle(status) {
  if (STATUS_TEXT[status]) return STATUS_TEXT[status];
  return status >= 500 ? STATUS_TEXT[500] : `The request failed (HTTP ${status})`;
}

/**
 * fetch() an /api path with the token. Returns parsed JSON, or the Response when
 * `raw` is set. Throws ApiError; on 401 also dispatches UNAUTHORIZED.
 */
export async function request(path, { method = "GET", body, raw = false, signal, auth = true } = {}) {
  const headers = { Accept: "application/json" };
  const token = getToken();
  if (auth && token) headers.Authorization = `Bearer ${token}`;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let response;
  try {
    response = await fetch(path, { method, headers, signal, body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (err) {
    if (err && err.name === "AbortError") throw err;
    throw new ApiError(0, null, `${STATUS_TEXT[0]}. Check that it is running (imulab serve) and reload the page.`);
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
  const err = new ApiError(response.status, detail,
    [statusTitle(response.status), describeDetail(detail)].filter(Boolean).join(": "));
  if (response.status === 401) {
    window.dispatchEvent(new CustomEvent(UNAUTHORIZED, { detail: { message: describeDetail(detail) || "the token was not accepted" } }));
  }
  throw err;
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

export const api = {
  health: (opts) => request("/api/health", { auth: false, ...opts }),
  units: (opts) => request("/api/units", opts),
  unit: (serial, opts) => request(`/api/units/${enc(serial)}`, opts),
  createUnit: (serial, model, opts) => request("/api/units", { method: "POST", body: { serial, model }, ...opts }),
  unitCalibrations: (serial, opts) => request(`/api/units/${enc(serial)}/calibrations`, opts),
  calibration: (id, opts) => request(`/api/calibrations/${enc(id)}`, opts),
  exportFormats: (opts) => request("/api/export-formats", opts),
  /** The export file as `{blob, filename}` (the header needs the token, so no plain link). */
  async exportCalibration(id, format, opts) {
    const response = await request(`/api/calibrations/${enc(id)}/export?format=${enc(format)}`, { raw: true, ...opts });
    const blob = await response.blob();
    return { blob, filename: filenameFrom(response, `calibration-${id}.${format}`) };
  },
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
