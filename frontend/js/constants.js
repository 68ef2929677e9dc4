// Numbers and names the pages share: units, rates, limits and colours. One place,
// so a figure, a table and a form never disagree (docs/conventions.md for the
// units; the server's own values are in its answers, these are display choices).

// ---- units ----------------------------------------------------------------

/** Standard gravity (m/s^2): 1 mg = 1e-3 * G0, by definition of the unit "g". */
export const G0 = 9.80665;
/** m/s^2 -> mg. */
export const MS2_TO_MG = 1000 / G0;
/** m/s^2/sqrt(Hz) -> ug/sqrt(Hz). */
export const MS2_TO_UG = 1e6 / G0;
export const RAD_TO_DEG = 180 / Math.PI;
export const DEG_TO_RAD = Math.PI / 180;
/** rad/s -> deg/h. */
export const RAD_TO_DEG_H = RAD_TO_DEG * 3600;
/** rad/sqrt(s) -> deg/sqrt(h). */
export const RAD_TO_DEG_RTH = RAD_TO_DEG * 60;
/** Earth's rotation rate (rad/s, WGS-84). */
export const OMEGA_IE = 7.292115e-5;
/** WGS-84 ellipsoid: semi-major axis (m) and first eccentricity squared. */
export const WGS84_A = 6378137.0;
export const WGS84_E2 = 6.69437999014e-3;

/** Sensor axes, in the order of every vector the API sends. */
export const AXES = ["x", "y", "z"];
/** The six channels of a capture, as `imulab capture` writes them after `t`. */
export const CHANNELS = ["ax", "ay", "az", "gx", "gy", "gz"];
/** The header `imulab capture` writes (docs/formats.md). */
export const CSV_HEADER = "t,ax,ay,az,gx,gy,gz";

// ---- live data ------------------------------------------------------------

/** Points per second asked of the device WebSocket by the devices page and by a procedure. */
export const LIVE_DISPLAY_HZ = 50;
export const PROCEDURE_DISPLAY_HZ = 25;
/** Seconds of live data the figures keep. */
export const LIVE_WINDOW_S = 10;

// ---- polling (poll.js) and reconnecting (live-socket.js) ------------------

/** Pause between two looks, per page (each look is one small GET). */
export const POLL_MS = {
  devices: 2000,
  recording: 500,
  procedure: 250, // at least this long between two reads of an active procedure (a long poll)
  procedureIdle: 3000,
  replays: 1500,
  replay: 500, // a long replay: the figures appear within half a second of the job ending
  noise: 500,
  thermal: 1000, // a chamber run: temperatures move slowly
  thermalIdle: 30_000, // a finished or aborted run
};
/**
 * One backoff for every poller and the WebSocket: after the n-th failure in a row
 * wait min(base * 2^n, MAX_MS); give up (and say so) after MAX_MISSES.
 */
export const BACKOFF = { MAX_MS: 15_000, MAX_MISSES: 8 };
/** First pause before a dropped live connection is reopened. */
export const RECONNECT_MS = 2000;

// ---- colours --------------------------------------------------------------

/** Text and quiet lines of figures (the page's --ink and --muted). */
export const INK = "#1b2430";
export const MUTED = "#5b6775";
/** Axis colours, used the same way in every figure: x red, y green, z blue. */
export const AXIS_COLORS = { x: "#c2410c", y: "#2f855a", z: "#1f5f99" };
