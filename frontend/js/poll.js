// The one polling loop of the pages, and the one page timer.
//
// A page that waits for the server (a queued job, a running procedure, the device
// list) hands `poll` one look; the loop runs it again after a pause, backs off the
// same way everywhere when a look fails, and stops by itself when the page is left
// (the router aborts ctx.signal and runs the cleanups).

import { BACKOFF } from "./constants.js";

/** A look's answer that ends the loop (the job is done, nothing left to wait for). */
export const STOP = Symbol("stop polling");

/** Pause after the n-th failure in a row (n >= 1): base * 2^n, at most BACKOFF.MAX_MS. */
export function backoffDelay(baseMs, misses) {
  return Math.min(baseMs * 2 ** misses, BACKOFF.MAX_MS);
}

/** A failure worth another look: no answer, or the server busy or restarting (5xx). */
export const transient = (err) => !!err && (err.status === 0 || err.status >= 500);

const quietEnd = (err, ctx) => !ctx.isCurrent() || (err && (err.name === "AbortError" || err.status === 401));

/**
 * Run `look()` now (or after `delayMs`) and again until it returns STOP or the page
 * is left. `look` resolves STOP, a number (ms until the next look), or anything else
 * (the next look after `intervalMs`).
 *
 * A look that throws: a cancelled request, a page left or a 401 (the shell shows the
 * sign-in box) end the loop quietly. Otherwise, while `retry(err)` holds (default:
 * no answer or a 5xx) and fewer than `maxMisses` looks failed in a row, `onMiss(err,
 * waitMs, misses)` is told and the next look waits backoffDelay(intervalMs, misses);
 * else `onError(err)` is told and the loop ends. `skipHidden` skips the looks (not
 * the loop) while the browser tab is hidden.
 *
 * Returns `{stop(), now(), ready}`: `now()` looks at once (e.g. after an action
 * failed); `ready` settles when the first look has been drawn (a page's render awaits it).
 */
export function poll(look, { ctx, intervalMs, delayMs = 0, retry = transient, maxMisses = BACKOFF.MAX_MISSES,
  onMiss = () => {}, onError = () => {}, skipHidden = false }) {
  let timer = 0;
  let misses = 0;
  let running = false;
  let again = false;
  let stopped = false;

  const stop = () => { stopped = true; clearTimeout(timer); };
  const live = () => !stopped && ctx.isCurrent();
  const schedule = (ms) => { clearTimeout(timer); if (live()) timer = setTimeout(run, Math.max(0, ms)); };

  async function run() {
    clearTimeout(timer);
    if (!live()) return;
    if (running) { again = true; return; } // now() during a look: look again right after it
    if (skipHidden && document.hidden) { schedule(intervalMs); return; }
    running = true;
    let next = intervalMs;
    try {
      const answer = await look();
      misses = 0;
      if (answer === STOP) { stop(); return; }
      if (typeof answer === "number") next = answer;
    } catch (err) {
      if (quietEnd(err, ctx)) { stop(); return; }
      if (retry(err) && misses < maxMisses) {
        misses += 1;
        next = backoffDelay(intervalMs, misses);
        onMiss(err, next, misses);
      } else {
        stop();
        onError(err);
        return;
      }
    } finally {
      running = false;
    }
    if (again) { again = false; next = 0; }
    schedule(next);
  }

  ctx.onCleanup(stop);
  let ready = Promise.resolve();
  if (delayMs > 0) schedule(delayMs); else ready = run();
  return { stop, now: () => { if (live()) run(); }, ready };
}

/** Call `fn` every `ms` until the page is left (a countdown, not a request: requests poll). */
export function every(ctx, ms, fn) {
  const id = setInterval(() => { if (ctx.isCurrent()) fn(); }, ms);
  ctx.onCleanup(() => clearInterval(id));
  return () => clearInterval(id);
}
