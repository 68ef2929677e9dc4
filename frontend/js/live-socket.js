// The one live-data connection of the pages: a device's WebSocket that reopens
// itself when it drops (server restart, network), with the same backoff as the
// pollers, and closes when the page is left. The address and the credentials are
// api.js's (openLiveSocket: never a token in the URL).

import { openLiveSocket } from "./api.js";
import { RECONNECT_MS } from "./constants.js";
import { backoffDelay } from "./poll.js";

/** Close codes after which reopening cannot help: not signed in, no such device, device removed. */
export const FINAL_CODES = new Set([4401, 4404, 4410]);

/**
 * Stream `deviceId`'s live feed at `hz` display points per second. `onMessage(msg)`
 * gets each parsed JSON message; `onDrop(waitMs)` is told before a reopen;
 * `onEnd(code)` when the server closed for good (FINAL_CODES). `ctx` (the page's)
 * closes it when the page is left. Returns `{close()}`.
 */
export function liveSocket(deviceId, hz, { ctx, onMessage, onDrop = () => {}, onEnd = () => {} }) {
  let ws = null;
  let timer = 0;
  let misses = 0;
  let closed = false;

  function open() {
    if (closed || !ctx.isCurrent()) return;
    const sock = openLiveSocket(deviceId, hz);
    ws = sock;
    sock.onmessage = (event) => {
      if (ws !== sock || closed || !ctx.isCurrent()) return;
      let msg;
      try { msg = JSON.parse(event.data); } catch { return; }
      misses = 0; // a connection that delivers is a good one: the next drop starts the backoff afresh
      onMessage(msg);
    };
    sock.onclose = (event) => {
      if (ws !== sock || closed || !ctx.isCurrent()) return;
      ws = null;
      if (FINAL_CODES.has(event.code)) { onEnd(event.code); return; }
      reopen();
    };
  }

  function reopen() {
    const wait = misses === 0 ? RECONNECT_MS : backoffDelay(RECONNECT_MS, misses);
    misses += 1;
    onDrop(wait);
    timer = setTimeout(() => {
      try { open(); } catch { reopen(); } // the page cannot open one now (offline): later
    }, wait);
  }

  function close() {
    closed = true;
    clearTimeout(timer);
    if (ws) { ws.onclose = null; ws.close(); ws = null; }
  }

  ctx.onCleanup(close);
  open();
  return { close };
}
