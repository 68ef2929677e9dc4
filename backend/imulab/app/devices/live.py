"""``/api/devices/{id}/live``: a device's data and status to a browser over a WebSocket.

The caller is authenticated, in this order, by an ``Authorization: Bearer``
header (scripts), by an API token offered as the WebSocket subprotocol
``imulab.bearer.<token>`` beside ``imulab`` (a browser cannot set other
headers on a WebSocket: ``new WebSocket(url, ["imulab", "imulab.bearer." +
token])``; the server answers with the subprotocol ``imulab``, never echoing
the token), or by the session cookie (then the ``Origin`` must be this
server, against cross-site WebSocket hijacking). Never by the URL: a
``token`` query parameter is refused (4401), since URLs end up in access logs,
proxies and browser history (OWASP ASVS 3.1.1, 8.3.1). The
answer to a refused caller is a JSON ``{"type": "error", "status": 401, ...}``
message and close code 4401 (4404: unknown device; 4410: the device was
disconnected from the workbench), so the page can say why.

Messages (JSON text):

* ``hello`` once: ``device`` (as GET /api/devices/{id}), ``decimation`` k and
  ``display_hz`` (rate / k);
* ``data`` (IMU) as soon as a block completes a display point (the port
  selector delivers a block every 10 ms, all units of a tick in one wake-up
  of the loop), at most ``MAX_MESSAGES_HZ`` a second on average (up to ``BURST``
  back to back after a late one): the means
  of each k consecutive samples, ``t`` (s, device clock), ``accel`` [[x...],
  [y...], [z...]] m/s^2, ``gyro`` rad/s, ``norm`` |accel| (mean of the
  per-sample norms), with ``seq``/``n`` (raw samples covered), ``missing``,
  ``discarded_bytes``, ``timer_first``/``timer_last`` (raw device timer of the
  first / last sample covered, for latency measurement), ``host_time``,
  ``rx_time``, ``fanout_time`` and ``sent_at`` (server time.time() at which the
  newest block was decoded, its bytes read from the port, it reached this
  connection, and the message was sent: the latency budget of bench/live.py);
* ``fixes`` (GPS): the new fixes;
* ``status`` on every status change, with the device;
* ``stats`` every 0.5 s: the device's counters, the measured rate, and
  ``dropped`` (samples this connection skipped because the browser read too
  slowly; the recording path never drops).

A pulled cable shows as ``status`` "disconnected", then "streaming" again when
the manager has reconnected; the WebSocket stays open throughout.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import math
import time
from urllib.parse import urlsplit

import numpy as np
import orjson
from fastapi import WebSocket
from starlette.concurrency import run_in_threadpool

from ...devices.hub import call_soon
from ..auth.service import authenticate
from ..users import service as users
from .service import with_links

#: The measured rate is the record count over this many seconds of host time, shown once it spans RATE_MIN_SPAN_S.
RATE_WINDOW_S = 5.0
RATE_MIN_SPAN_S = 2.0

log = logging.getLogger("imulab.devices.live")

MAX_MESSAGES_HZ = 50.0
#: Messages that may go back to back after a late one (the pacer's bucket), still MAX_MESSAGES_HZ on average.
BURST = 3
STATS_S = 0.5
#: Seconds of samples held for a slow browser before the oldest are skipped.
BUFFER_S = 2.0
#: 10**decimals of each display column (t, accel x3, gyro x3, norm): 0.1 ms, 1 um/s^2, 0.1 urad/s.
_SCALE = 10.0 ** np.array([4, 6, 6, 6, 7, 7, 7, 6])


SUBPROTOCOL = "imulab"
BEARER_PROTOCOL = "imulab.bearer."


def _offered_token(websocket: WebSocket) -> str | None:
    """The API token of an ``Authorization: Bearer`` header or an ``imulab.bearer.<token>`` subprotocol."""
    scheme, _, value = websocket.headers.get("authorization", "").partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip()
    for proto in websocket.scope.get("subprotocols") or ():
        if proto.startswith(BEARER_PROTOCOL) and len(proto) > len(BEARER_PROTOCOL):
            return proto[len(BEARER_PROTOCOL):]
    return None


def _authenticate(app, websocket: WebSocket):
    """(principal, None) or (None, reason). Opens and closes its own session (a WebSocket lives long)."""
    if "token" in websocket.query_params:
        return None, ("a token in the WebSocket URL is refused (URLs end up in logs): send it as "
                      "'Authorization: Bearer <token>', or as the subprotocol 'imulab.bearer.<token>' beside "
                      "'imulab', or sign in so the session cookie is sent")
    token = _offered_token(websocket)
    with app.state.sessionmaker() as s:
        if token:
            p = authenticate(s, token.strip())
            return (p, None) if p is not None else (None, "invalid or revoked token")
        cookie = websocket.cookies.get(users.COOKIE)
        if not cookie:
            return None, ("missing credentials: send 'Authorization: Bearer <token>' or the subprotocol "
                          "'imulab.bearer.<token>', or sign in so the session cookie is sent")
        origin = websocket.headers.get("origin")
        if origin and urlsplit(origin).netloc != websocket.headers.get("host"):
            return None, f"origin {origin} may not use this server's session cookie"
        found = users.authenticate_session(s, cookie)
        if found is None:
            return None, "session expired or ended; log in again (POST /api/session)"
        return found[0], None


def _dumps(msg: dict) -> str:
    return orjson.dumps(msg, option=orjson.OPT_SERIALIZE_NUMPY).decode()


_SCALES = tuple(float(x) for x in _SCALE)
#: Beyond 2**52 every double is an integer (rint is the identity); NaN and inf fail the test too and are divided
#: back as they are (a NaN from the device reaches the browser as null, as numpy's did).
_INTEGRAL = 2.0 ** 52


class _Points:
    """The running group of one feed's display points: the sums of the < k samples seen of the next point,
    the seq it expects next (a block that does not continue it restarts the group: a hole) and the seq and
    timer of the group's first sample.

    A few samples (a message's usual one or two points) are summed in plain Python; the whole groups of a
    long block (a slow browser's backlog, up to :data:`BUFFER_S`, its blocks joined first: :func:`_runs`)
    with numpy: 2 s of 200 Hz in one block ~0.4 ms, in its 200 ticks' blocks ~2 ms (all in Python ~3 ms).
    Both sum each group's samples in order from the first (numpy sums over the groups' axis row by row,
    the 8 columns being the contiguous one), so a point is the same bits whichever path made it.
    """

    __slots__ = ("k", "sums", "count", "next_seq", "first")

    #: Blocks at least this long go through numpy for their whole groups.
    VECTOR_MIN = 32

    def __init__(self, k: int):
        self.k = k
        self.sums = [0.0] * 8
        self.count = 0
        self.next_seq = -1
        self.first = (0, 0)

    def add(self, b, cols: list) -> tuple | None:
        """Add block ``b``'s samples; each point it completes is appended to ``cols`` (8 lists: t, accel x3,
        gyro x3, norm). Returns ((seq, timer) of the first point's first sample, timer of the last point's
        last sample), or None if it completed none."""
        if b.seq != self.next_seq:
            self.sums, self.count = [0.0] * 8, 0
        n, k = len(b), self.k
        self.next_seq = b.seq + n
        if n < self.VECTOR_MIN:
            return self._python(b, 0, n, cols)
        head = (k - self.count) % k  # the samples that complete the group under way
        whole = (n - head) // k * k
        made = [self._python(b, 0, head, cols), self._numpy(b, head, head + whole, cols),
                self._python(b, head + whole, n, cols)]
        made = [m for m in made if m is not None]
        return (made[0][0], made[-1][1]) if made else None

    def _python(self, b, lo: int, hi: int, cols: list) -> tuple | None:
        if lo >= hi:
            return None
        k, sums, count = self.k, self.sums, self.count
        first = last = None
        timers = b.timer[lo:hi].tolist()
        rows = zip(b.t[lo:hi].tolist(), b.accel[lo:hi].tolist(), b.gyro[lo:hi].tolist())
        for i, (t, (ax, ay, az), (gx, gy, gz)) in enumerate(rows):
            if count == 0:
                self.first = (b.seq + lo + i, timers[i])
            s0, s1, s2, s3, s4, s5, s6, s7 = sums
            sums = [s0 + t, s1 + ax, s2 + ay, s3 + az, s4 + gx, s5 + gy, s6 + gz,
                    s7 + math.sqrt(ax * ax + ay * ay + az * az)]
            count += 1
            if count == k:
                for c, (s, sc) in enumerate(zip(sums, _SCALES)):
                    y = s / k * sc
                    cols[c].append(round(y) / sc if -_INTEGRAL < y < _INTEGRAL else y / sc)
                if first is None:
                    first = self.first
                last = timers[i]
                sums, count = [0.0] * 8, 0
        self.sums, self.count = sums, count
        return (first, last) if first is not None else None

    def _numpy(self, b, lo: int, hi: int, cols: list) -> tuple | None:
        """The whole groups of samples lo..hi (a multiple of k, none under way)."""
        if lo >= hi:
            return None
        k = self.k
        x = np.empty((hi - lo, 8))
        x[:, 0] = b.t[lo:hi]
        x[:, 1:4] = a = b.accel[lo:hi]
        x[:, 4:7] = b.gyro[lo:hi]
        x[:, 7] = np.sqrt(np.add.reduce(a * a, axis=1))  # np.linalg.norm(a, axis=1)
        m = np.rint(x.reshape(-1, k, 8).sum(1) / k * _SCALE) / _SCALE
        for c, col in enumerate(m.T.tolist()):
            cols[c].extend(col)
        return (b.seq + lo, int(b.timer[lo])), int(b.timer[hi - 1])


class _Run:
    """Consecutive blocks joined into one (what :class:`_Points` reads of a block)."""

    __slots__ = ("seq", "t", "accel", "gyro", "timer")

    def __init__(self, blocks: list):
        self.seq = blocks[0].seq
        self.t = np.concatenate([b.t for b in blocks])
        self.accel = np.concatenate([b.accel for b in blocks])
        self.gyro = np.concatenate([b.gyro for b in blocks])
        self.timer = np.concatenate([b.timer for b in blocks])

    def __len__(self) -> int:
        return len(self.timer)


def _runs(blocks: list) -> list:
    """``blocks`` with each stretch of consecutive ones (each seq where the last ended) joined into one."""
    out, run = [], [blocks[0]]
    for b in blocks[1:]:
        if b.seq == run[-1].seq + len(run[-1]):
            run.append(b)
        else:
            out.append(run)
            run = [b]
    out.append(run)
    return [r[0] if len(r) == 1 else _Run(r) for r in out]


class LiveFeed:
    """Blocks and statuses of one device, handed from the reader thread to this connection's event loop."""

    def __init__(self, loop: asyncio.AbstractEventLoop, devices, device: dict, hz: float):
        self.loop = loop
        self.devices = devices
        self.id = device["id"]
        self.kind = device["kind"]
        self.hz = float(hz)
        self.stream = devices.stream(self.id) if self.kind in ("imu", "gps") else None
        self.blocks: collections.deque = collections.deque()
        self.buffered = 0
        self.statuses: collections.deque = collections.deque()
        self.event = asyncio.Event()
        self.dropped = 0
        self._points: _Points | None = None  # the display points' running group (< k samples)
        #: time.time() of the newest block's bytes at the port pump and of its arrival in this loop.
        self._rx_time = self._fanout_time = 0.0
        self._inbox: collections.deque = collections.deque()  # (block, pump time) from the reader thread
        self._wake_pending = False
        self._subs = []
        #: (host time, records received) over the last RATE_WINDOW_S, for the measured rate.
        self._counts: collections.deque = collections.deque()

    # ---------------------------------------------------------------- threads -> loop
    def _post(self, fn, *args):
        # In the port selector's tick the calls of every unit go to the loop in one call_soon_threadsafe.
        call_soon(self.loop, fn, *args)

    def _from_reader(self, block):
        """In the reader thread: queue the block, and wake the loop only if no wake-up is pending (when the
        loop runs late, the blocks that came meanwhile cost one callback, not one each)."""
        self._inbox.append((block, getattr(self.stream, "rx_time", 0.0)))  # its pump time, noted just before
        if not self._wake_pending:
            self._wake_pending = True
            self._post(self._take_inbox)

    def _take_inbox(self):
        self._wake_pending = False  # before draining: a block queued from now on posts a new wake-up
        while self._inbox:
            self._on_block(*self._inbox.popleft())
        if self.ready():  # the send loop wakes for a message, not for every block
            self.event.set()

    def _on_block(self, block, rx_time: float = 0.0):
        self.blocks.append(block)
        self.buffered += len(block)
        self._rx_time, self._fanout_time = rx_time, time.time()
        limit = max(1, int(BUFFER_S * self.rate_hz())) if self.kind == "imu" else 100
        while self.buffered > limit and len(self.blocks) > 1:
            old = self.blocks.popleft()
            self.buffered -= len(old)
            self.dropped += len(old)
            self._points = None  # the averaging restarts after a hole

    def _on_status(self, device_id, status, message):
        if device_id == self.id:
            self.statuses.append((status, message))
            self.event.set()

    def start(self):
        if self.stream is not None:
            self._subs.append(self.devices.subscribe(self.id, self._from_reader))
        self._subs.append(self.devices.add_status_listener(
            lambda did, status, message: did == self.id and self._post(self._on_status, did, status, message)))
        return self

    def close(self):
        for s in self._subs:
            s.close()
        self._subs.clear()

    # ---------------------------------------------------------------- messages
    def rate_hz(self) -> float:
        s = getattr(self.stream, "settings", None)
        return float(s.rate_hz) if s is not None else float(getattr(self.stream, "rate_hz", None) or 100.0)

    def decimation(self) -> int:
        return max(1, math.ceil(self.rate_hz() / self.hz - 1e-9))

    def device(self) -> dict | None:
        try:
            return with_links(self.devices.get(self.id))
        except KeyError:
            return None

    def hello(self, principal) -> dict:
        k = self.decimation() if self.kind == "imu" else 1
        return {"type": "hello", "device": self.device(), "decimation": k,
                "display_hz": self.rate_hz() / k if self.kind == "imu" else None,
                "caller": {"name": principal.name, "role": principal.role}}

    def ready(self) -> bool:
        """Whether :meth:`take_data` would make a message: some fixes, or at least one full group of k samples
        (the rest waits for its group anyway, so waking the send loop for it would only cost CPU)."""
        if not self.blocks:
            return False
        if self.kind != "imu":
            return True
        pts = self._points
        carried = pts.count if pts is not None and pts.k == self.decimation() else 0
        return self.buffered + carried >= self.decimation()

    def take_data(self) -> dict | None:
        blocks = list(self.blocks)
        self.blocks.clear()
        self.buffered = 0
        if not blocks:
            return None
        if self.kind == "gps":
            return {"type": "fixes", "fixes": [f.to_dict() for batch in blocks for f in batch],
                    "sent_at": time.time()}
        return self._imu_data(blocks)

    def _imu_data(self, blocks: list) -> dict | None:
        """The display points of ``blocks`` (after the samples carried from the last message): the means of
        each k consecutive samples, rounded; None while no group of k is complete (its samples wait).

        In plain Python, sample by sample, from each block's ``tolist()``: a message holds one or two points
        of a few samples, where numpy's per-call cost was the price (two dozen calls): a message with its
        hand-over and JSON costs about half what it did (bench/live_message.py: 25-52 against 54-93 us of
        CPU in interleaved runs). The arithmetic is numpy's: the k samples summed in order, divided by k,
        then ``rint(x * 10**d) / 10**d`` per column (what ``np.round(x, d)`` computes; Python's ``round`` of a
        float is the same half-to-even); |accel| is ``sqrt((x*x + y*y) + z*z)`` per sample.
        """
        k = self.decimation()
        pts = self._points
        if pts is None or pts.k != k:
            pts = self._points = _Points(k)
        cols: list[list[float]] = [[] for _ in range(8)]
        first = None  # (seq, timer) of the first sample of the first point made here
        last_timer = 0
        missing = restarts = discarded = 0
        host_time = 0.0
        for b in blocks:
            missing, restarts, discarded = missing + b.missing, restarts + len(b.restarts), discarded + b.discarded_bytes
            host_time = max(host_time, b.host_time)
        if len(blocks) > 1 and sum(len(b) for b in blocks) >= _Points.VECTOR_MIN:  # a backlog: its blocks as one
            blocks = _runs(blocks)
        for b in blocks:
            made = pts.add(b, cols)
            if made is not None:
                if first is None:
                    first = made[0]
                last_timer = made[1]
        if first is None:
            return None
        n = len(cols[0]) * k
        return {"type": "data", "seq": int(first[0]), "n": n, "decimation": k,
                "t": cols[0], "accel": cols[1:4], "gyro": cols[4:7], "norm": cols[7],
                "missing": int(missing), "restarts": int(restarts), "discarded_bytes": int(discarded),
                "timer_first": int(first[1]), "timer_last": int(last_timer),
                "host_time": float(host_time), "rx_time": self._rx_time,
                "fanout_time": self._fanout_time, "sent_at": time.time()}

    def measured_rate(self, count: int, now: float) -> float | None:
        """Records per second over the last :data:`RATE_WINDOW_S` (None until it spans
        :data:`RATE_MIN_SPAN_S`): one stats interval alone reads 0 or far too much when the
        serial reads come in bursts (the issue's 0.0 / 210.7 Hz)."""
        self._counts.append((now, count))
        while len(self._counts) > 2 and now - self._counts[1][0] >= RATE_WINDOW_S:
            self._counts.popleft()
        (t0, c0), (t1, c1) = self._counts[0], self._counts[-1]
        if t1 - t0 < RATE_MIN_SPAN_S or c1 < c0:  # too short a window, or the driver restarted its count
            if c1 < c0:
                self._counts.clear()
                self._counts.append((now, count))
            return None
        return (c1 - c0) / (t1 - t0)

    def stats(self, dt: float) -> dict:
        d = self.device()
        msg = {"type": "stats", "status": d["status"] if d else "stopped", "dropped": self.dropped, "t": time.time()}
        if d is None:
            return msg
        if self.kind == "imu":
            msg.update(stats=d["stats"], rate_hz=d.get("rate_hz"),
                       measured_hz=self.measured_rate(d["stats"]["records"], time.monotonic()))
        elif self.kind == "gps":
            msg.update(stats=d.get("stats"), counts=d.get("counts"), last_fix=d.get("last_fix"))
        else:
            msg.update(state=d.get("state"))
        return msg


async def live_endpoint(websocket: WebSocket, device_id: str, hz: float = 100.0):
    """Live data of one device (see the module docstring)."""
    # A browser that offered subprotocols fails the handshake unless one is chosen; never echo the token one.
    offered = websocket.scope.get("subprotocols") or ()
    await websocket.accept(subprotocol=SUBPROTOCOL if SUBPROTOCOL in offered else None)

    async def refuse(status: int, code: int, detail: str):
        await websocket.send_text(_dumps({"type": "error", "status": status, "detail": detail}))
        await websocket.close(code=code, reason=detail[:120])

    principal, why = await run_in_threadpool(_authenticate, websocket.app, websocket)
    if principal is None:
        return await refuse(401, 4401, why)
    if not (1.0 <= hz <= 1000.0):
        return await refuse(422, 4422, f"hz must be between 1 and 1000 display points per second, not {hz:g}")
    devices = websocket.app.state.devices
    try:
        device = devices.get(device_id)
    except KeyError:
        known = ", ".join(d["id"] for d in devices.devices()) or "none"
        return await refuse(404, 4404, f"no device {device_id!r} is connected (connected: {known})")
    feed = LiveFeed(asyncio.get_running_loop(), devices, device, hz).start()
    try:
        await websocket.send_text(_dumps(feed.hello(principal)))
        sender = asyncio.create_task(_send_loop(websocket, feed))
        receiver = asyncio.create_task(_receive_until_closed(websocket))
        done, pending = await asyncio.wait({sender, receiver}, return_when=asyncio.FIRST_COMPLETED)
        for task in pending:
            task.cancel()
        for task in done:
            if not task.cancelled() and task.exception() is not None and task is sender:
                exc = task.exception()
                if type(exc).__name__ not in ("WebSocketDisconnect", "ClientDisconnected", "ConnectionClosed"):
                    log.warning("live feed of %s ended: %r", device_id, exc)
    finally:
        feed.close()


async def _receive_until_closed(websocket: WebSocket):
    while True:
        msg = await websocket.receive()
        if msg["type"] == "websocket.disconnect":
            return


class _Pacer:
    """A token bucket: at most ``rate`` messages a second on average, up to ``burst`` back to back.

    A fixed gap after the last message (as before) let one late message push every later one late, until two
    display points shared a message: the delay piled up (bench/live.py, per-record p95). With the bucket a
    point that completes on time goes at once when the last one was late, and the mean rate keeps its bound.
    """

    __slots__ = ("rate", "burst", "tokens", "t")

    def __init__(self, rate: float, burst: int, now: float):
        self.rate, self.burst, self.tokens, self.t = rate, float(burst), float(burst), now

    def wait(self, now: float) -> float:
        """Seconds until a message may go (0: now)."""
        self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        self.t = now
        return 0.0 if self.tokens >= 1.0 else (1.0 - self.tokens) / self.rate

    def take(self, now: float) -> None:
        self.wait(now)
        self.tokens -= 1.0


async def _send_loop(websocket: WebSocket, feed: LiveFeed):
    loop = asyncio.get_running_loop()
    pacer = _Pacer(MAX_MESSAGES_HZ, BURST, loop.time())
    last_stats = loop.time()
    await websocket.send_text(_dumps(feed.stats(0.0)))
    while True:
        # The stats deadline sets the event, so the wait needs no task of its own (wait_for makes one each time).
        timer = loop.call_at(last_stats + STATS_S, feed.event.set)
        await feed.event.wait()
        timer.cancel()
        feed.event.clear()
        while feed.statuses:
            status, message = feed.statuses.popleft()
            device = feed.device()
            await websocket.send_text(_dumps({"type": "status", "status": status, "message": message,
                                              "device": device, "t": time.time()}))
            if device is None:  # removed from the workbench (DELETE /api/devices/{id})
                await websocket.close(code=4410, reason="the device was disconnected from the workbench")
                return
        if feed.ready():
            # Woken by the block that completed a display point; wait only if the bucket is empty (more blocks
            # join this message meanwhile).
            gap = pacer.wait(loop.time())
            if gap > 0:
                await asyncio.sleep(gap)
            msg = feed.take_data()
            if msg is not None:
                await websocket.send_text(_dumps(msg))
                pacer.take(loop.time())
        now = loop.time()
        if now - last_stats >= STATS_S:
            await websocket.send_text(_dumps(feed.stats(now - last_stats)))
            last_stats = now
