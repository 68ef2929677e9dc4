// Words for technicians. The API's messages are written for fixtures and scripts too, so they may
// name routes ("POST /api/procedures/4/actions"), files ("method.md 2.2"), field paths
// ("initial.yaw_deg") or JSON ({"action": "abort"}). The page shows the sentences without such
// jargon and names fields in words. Text only (no DOM): api.js words ApiError.message with it;
// the whole technical text goes behind the one "Technical details" disclosure of widgets/notice.js.

/** What counts as jargon in visible text (the day's browser journey fails on any of these). */
export const JARGON = [
  /\b(GET|POST|PUT|PATCH|DELETE)\s+\/\S*/, // an HTTP route
  /\/api\/\S*/, // an API path
  /\b[\w-]+\.(md|py|js|json|yaml|yml|toml|ts)\b/i, // a file name
  /\b[a-z][a-z0-9]*(?:_[a-z0-9]+)+\b/, // snake_case field names (yaw_deg, override_reason)
  /\b[a-z][a-z0-9_]+\.[a-z_+\-][a-z0-9_]*(?:\[\d+\])?/, // dotted field paths (initial.yaw_deg, faces.+y, cases.3)
  /\b[a-z_]+\[\d+\]/, // indexed fields (cases[3])
  /[{}]|"\w+"\s*:/, // JSON
];

export function hasJargon(text) {
  const s = String(text || "");
  return JARGON.some((re) => re.test(s));
}

/** Field names in words: the last part of a path, its unit suffix in brackets. */
const FIELD_WORDS = {
  imu: "IMU", table: "rate table", chamber: "temperature chamber", capture_s: "capture length", settle_s: "settling time",
  rate_hz: "sample rate", latitude_deg: "latitude", altitude_m: "altitude", gravity: "local gravity",
  serial: "serial number", model: "model", faces: "faces", cases: "rate-table cases", samples: "samples",
  yaw_deg: "initial heading", lat_deg: "latitude", lon_deg: "longitude", alt_m: "altitude", static_s: "still time at start",
  override_reason: "reason for approving anyway", comment: "comment", username: "username", password: "password",
  display_name: "name", role: "role", accel_units: "accelerometer units", gyro_units: "gyroscope units",
  units: "units", notes: "notes", temperature_c: "temperature", setpoints_c: "temperature setpoints", nmea: "GPS log",
  image: "logo", lab_name: "lab name", accreditation: "accreditation", signatory: "signatory",
  recalibration_days: "recalibration interval", bootstrap_token: "bootstrap token", kind: "kind",
};
const SUFFIX = { deg: "deg", hz: "Hz", s: "s", m: "m", c: "\u00b0C", rpm: "rpm", mg: "mg", deg_h: "deg/h" };

export function fieldLabel(path) {
  if (!path) return "";
  const parts = String(path).split(/[.[\]]+/).filter(Boolean);
  const last = parts.reverse().find((p) => !/^\d+$/.test(p)) || String(path);
  if (FIELD_WORDS[last]) return FIELD_WORDS[last];
  if (/^[+-][xyz]$/.test(last)) return `face ${last}`;
  const m = /^(.*?)_(deg_h|deg|hz|rpm|mg|s|m|c)$/.exec(last);
  const words = (m ? m[1] : last).replace(/_/g, " ");
  return m ? `${words} (${SUFFIX[m[2]]})` : words;
}

/** A check's subject in words: "cases[5]" is case 6 (cases count from 1, as the procedure's steps). */
export function subjectText(subject) {
  const s = String(subject || "");
  const m = /^cases\[(\d+)\]$/.exec(s);
  if (m) return `case ${Number(m[1]) + 1}`;
  return hasJargon(s) ? fieldLabel(s) : s;
}

/**
 * The sentences of `text` a technician can read: parenthesised jargon is dropped, then any
 * sentence that still holds jargon. "" when nothing is left.
 */
export function plainText(text) {
  const s = String(text || "").replace(/\s+/g, " ").trim();
  if (!hasJargon(s)) return s;
  const sentences = s.split(/(?<=[.;!?])\s+(?=[A-Z0-9"(])|;\s+/);
  const kept = [];
  for (let sentence of sentences) {
    sentence = sentence.replace(/\s*\([^()]*\)/g, (group) => (hasJargon(group) ? "" : group)).trim();
    // "... first (POST ...)" or "...; GET /api/devices lists them" leave a clause: drop from the jargon on.
    if (hasJargon(sentence)) {
      const cut = sentence.split(/,\s+|\s+-\s+|:\s+/).filter((c) => !hasJargon(c));
      sentence = cut.length && !hasJargon(cut[0]) && sentence.startsWith(cut[0]) ? cut[0] : "";
    }
    if (sentence) kept.push(/[.!?]$/.test(sentence) ? sentence : `${sentence}.`);
  }
  const out = kept.join(" ");
  return out.charAt(0).toUpperCase() + out.slice(1);
}
