"""Live data path: N simulated GX3-25 at 200 Hz into one DeviceManager, for S seconds.

Issue 4 asks for 8 units at 200 Hz into one server for 60 s, reporting records
lost (target 0), device-byte-to-browser-message latency p50/p95 (target p95 <=
100 ms) and server CPU. This script measures the device half of that path:

* the simulators run in a child process (like separate hardware), each on its
  own pty, logging the monotonic time at which each record's bytes were
  written to the pty; in a tree with ``simulators.SimHost`` one thread serves
  them all (it wakes on a 1 ms grid and writes every due record, each alone),
  else a thread each. They run at the bench's own priority (``nice`` as
  started), not lower: the host is made cheap instead;
* this process is the "server": a DeviceManager with one real GX3Driver
  reader thread per unit, and a subscriber per unit that timestamps every
  delivered block (where the app would hand it to the WebSocket fan-out);
* CLOCK_MONOTONIC is system-wide, so send and delivery times compare across
  processes.

Figures: records delivered / sent, records lost (sent, not delivered, not in
flight at the end), gaps flagged, latency from pty write to subscriber
(p50 / p95 / max), CPU of this process (% of one core) and of the simulators.

``--server``: the whole path. A real ``imulab serve`` (uvicorn, temporary
SQLite database) in a subprocess; the units are connected to it over REST
(``POST /api/devices`` with the simulators' pty links, as a technician would),
each is recorded into the database (``POST /api/units/{serial}/recordings``)
and watched by a WebSocket client (``/api/devices/{id}/live``, the browser's
path) in this process. Figures: records lost on the WebSocket (sent by the unit
between the first and last record a client saw, not covered by any message),
messages per second, latency from the pty write of a record to the client's
receipt of the message carrying it (newest and oldest record of each message:
the oldest waited for the block and the message to fill), the recordings'
samples and missing records, and the server's CPU (from /proc, % of one core).

"Latency" is the record's arrival at the server, i.e. the moment the simulator
wrote its bytes to the pty (logged after the write; the simulator writes each
record at its due time, so it equals the due time unless the simulator itself
ran late), to the WebSocket client's receipt of the message carrying it. The
newest record of each message is followed stamp by stamp (``STAGES``): read by
the port pump, decoded block, in the connection's event loop (after the hub's
fan-out), message sent, client's receipt.

Before the units are connected the bench waits (up to 90 s) for the idle
server's start-up work, the numba warm-up thread, to settle, so both trees of
an A/B are measured warm.

Issue 14 asks for 32 units at 200 Hz: 0 records lost, p95 <= 50 ms, server
CPU reported: ``.venv/bin/python bench/live.py --server --units 32 --seconds 60``.
For a before/after in one window, run another checkout's tree the same way right
before or after (``PYTHONPATH=<that checkout>/backend``).

Run: .venv/bin/python bench/live.py [--units 8] [--seconds 60] [--rate 200] [--server]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import shutil
import tempfile
import threading
import time

import numpy as np
import orjson


def _sim_host(links, conn):
    from imulab.devices import simulators

    # One thread writes every unit's due records (a SimHost), if this tree has it: the units stand in for
    # separate hardware, so their host should cost this machine as little as it can.
    host = simulators.SimHost() if hasattr(simulators, "SimHost") else None
    sims = [simulators.SimulatedGX3(seed=100 + i, link=link) for i, link in enumerate(links)]
    sims = [s.start(host) if host is not None else s.start() for s in sims]
    conn.send("ready" if host is None else "ready (one thread)")
    conn.recv()
    for s in sims:
        s.stop()  # stop writing before reading the logs
    if host is not None:
        host.close()
    cpu = resource.getrusage(resource.RUSAGE_SELF)
    logs = [(np.array(s.sent_timers, dtype=np.int64), np.array(s.sent_times), dict(s.stats)) for s in sims]
    for s in sims:
        s.close()
    conn.send((logs, cpu.ru_utime + cpu.ru_stime))


def _latencies(sent_timers, sent_times, got_timers, got_times):
    """Per-record latency (s) of delivered records matched to their send time by timer value."""
    order = np.argsort(sent_timers)
    st, stime = sent_timers[order], sent_times[order]
    idx = np.searchsorted(st, got_timers)
    idx = np.clip(idx, 0, len(st) - 1)
    ok = st[idx] == got_timers
    return got_times[ok] - stime[idx[ok]], int((~ok).sum())


#: The newest record's path, stamp to stamp: its due time (the simulator writes it then), the port pump's read,
#: the reader's decoded block, its arrival in the connection's event loop, the message sent, the client's receipt.
STAGES = ("due (pty write) -> read by the port pump", "-> decoded block (reader's wait)",
          "-> in the WebSocket's event loop (hub)", "-> message sent (batching, JSON)", "-> client's receipt")


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _start_server(tmp: str):
    import socket
    import subprocess
    import sys

    import httpx

    from imulab.app.auth.service import create_token
    from imulab.app.db import make_engine, make_sessionmaker, upgrade

    url = f"sqlite:///{tmp}/bench.db"
    upgrade(url)
    eng = make_engine(url)
    with make_sessionmaker(eng)() as s:
        _, token = create_token(s, role="technician", name="bench-live")
        s.commit()
    eng.dispose()
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    log = open(os.path.join(tmp, "server.log"), "wb")
    proc = subprocess.Popen([sys.executable, "-m", "imulab.cli", "serve", "--port", str(port), "--database", url],
                            stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    base = f"http://127.0.0.1:{port}"
    for _ in range(600):
        try:
            if httpx.get(f"{base}/api/health", timeout=0.5).status_code == 200:
                return proc, base, token
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    proc.kill()
    raise RuntimeError(f"the server did not start; see {tmp}/server.log")


def _settle(pid: int, below: float = 0.2, longest: float = 90.0) -> float:
    """Wait until the idle server's start-up work (the kernel warm-up thread: numba loading and compiling)
    uses less than ``below`` of a core over a second, at most ``longest`` s; returns the seconds waited.
    A server is measured as it runs for hours, not in its first minute, whichever tree it is."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < longest:
        c0 = _cpu_s(pid)
        time.sleep(1.0)
        if _cpu_s(pid) - c0 < below:
            break
    return time.monotonic() - t0


class _SchedProbe(threading.Thread):
    """How late this machine wakes a sleeping thread of this (niced) process: sleeps of 1 ms, the overshoot
    of each (ms). What every thread of the path (reader, event loop, client) pays per wake-up under load,
    none of it our code's."""

    def __init__(self):
        super().__init__(daemon=True)
        self.late: list[float] = []
        self.stop = threading.Event()

    def run(self):
        while not self.stop.is_set():
            t0 = time.monotonic()
            time.sleep(0.001)
            self.late.append((time.monotonic() - t0 - 0.001) * 1e3)


async def _ws_clients(base: str, token: str, ids: list[str], seconds: float, out: list[list]):
    """One WebSocket per device for ``seconds``; ``out[i]`` gets (recv monotonic, message) of device i.

    The receive loop only timestamps and keeps the frame; it is parsed afterwards, so the client's own
    JSON work does not delay the next receipt."""
    import asyncio

    from websockets.asyncio.client import connect

    ws_base = base.replace("http://", "ws://")

    async def client(i, did):
        async with connect(f"{ws_base}/api/devices/{did}/live?hz=50", max_size=None,
                           additional_headers={"Authorization": f"Bearer {token}"}) as ws:
            async for raw in ws:
                out[i].append((time.monotonic(), raw))

    tasks = [asyncio.create_task(client(i, d)) for i, d in enumerate(ids)]
    await asyncio.sleep(seconds)
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)


def server_main(args):
    import asyncio
    import subprocess

    import httpx

    tmp = tempfile.mkdtemp(prefix="imulab-live-")
    links = [os.path.join(tmp, f"gx3-{i}") for i in range(args.units)]
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    sim_proc = ctx.Process(target=_sim_host, args=(links, child), daemon=True)
    sim_proc.start()
    sim_mode = parent.recv()
    proc, base, token = _start_server(tmp)
    settled = _settle(proc.pid)
    h = {"Authorization": f"Bearer {token}"}
    try:
        with httpx.Client(base_url=base, headers=h, timeout=30) as c:
            ids, recs = [], []
            for i, link in enumerate(links):
                for _ in range(5):  # a loaded machine may miss the driver's reply timeouts: ask again
                    r = c.post("/api/devices", json={"port": link, "rate_hz": args.rate})
                    if r.status_code != 422:
                        break
                    time.sleep(1.0)
                if r.status_code != 201:
                    raise RuntimeError(f"POST /api/devices {link}: {r.status_code} {r.text[:300]}")
                ids.append(r.json()["id"])
                for _ in range(300):  # a loaded machine may take a while to the first streamed block
                    if c.get(f"/api/devices/{ids[-1]}").json().get("status") == "streaming":
                        break
                    time.sleep(0.1)
                serial = f"BENCH-{i}"
                c.post("/api/units", json={"serial": serial, "model": "3DM-GX3-25"}).raise_for_status()
                r = c.post(f"/api/units/{serial}/recordings",
                           json={"device": ids[-1], "seconds": args.seconds + 30, "label": "bench"})
                r.raise_for_status()
                recs.append(r.json()["id"])
            print(f"{args.units} simulated 3DM-GX3-25 at {args.rate:g} Hz -> imulab serve (SQLite), connected over "
                  f"REST, each recorded into the database and watched over a WebSocket, {args.seconds:g} s "
                  f"(load average at start {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; the idle server's "
                  f"start-up work settled after {settled:.0f} s)")
            got = [[] for _ in ids]
            probe = _SchedProbe()
            probe.start()
            load0 = os.getloadavg()[0]
            me0 = resource.getrusage(resource.RUSAGE_SELF)
            cpu0, w0 = _cpu_s(proc.pid), time.monotonic()
            asyncio.run(_ws_clients(base, token, ids, args.seconds, got))
            cpu1, w1 = _cpu_s(proc.pid), time.monotonic()
            me1 = resource.getrusage(resource.RUSAGE_SELF)
            probe.stop.set()
            load1 = os.getloadavg()[0]
            got = [[(t, orjson.loads(raw)) for t, raw in g] for g in got]
            wall_offset = time.time() - time.monotonic()  # host_time and sent_at are time.time()
            stopped = [c.post(f"/api/recordings/{r}/stop", timeout=120).json() for r in recs]
            stopped = [r if "samples" in r else {"samples": 0, "chunks": 0, "missing": 0, "gaps": 0,
                                                  "status": f"stop refused: {str(r)[:80]}"} for r in stopped]
            stats = [c.get(f"/api/devices/{d}").json()["stats"] for d in ids]
    finally:
        parent.send("stop")
        logs, sim_cpu = parent.recv()
        proc.terminate()
        try:
            proc.wait(60)  # a job still compiling its kernels on a loaded machine holds the shutdown up to 20 s
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(15)
        sim_proc.join(5)
        shutil.rmtree(tmp, ignore_errors=True)

    lost = covered = sent_n = msgs = breaks = dropped = 0
    newest, oldest, per_record = [], [], []
    stages = {k: [] for k in STAGES}
    for i, (st, stime, _) in enumerate(logs):
        data = [(t, m) for t, m in got[i] if m["type"] == "data"]
        dropped += max([m.get("dropped", 0) for _, m in got[i] if m["type"] == "stats"], default=0)
        if not data:
            lost += len(st)
            continue
        msgs += len(data)
        for (_, a), (_, b) in zip(data, data[1:]):
            breaks += b["seq"] != a["seq"] + a["n"]
        order = np.argsort(st)
        sts, stt = st[order], stime[order]

        def sent_at(timers):
            idx = np.clip(np.searchsorted(sts, timers), 0, len(sts) - 1)
            ok = sts[idx] == timers
            return np.where(ok, stt[idx], np.nan)

        recv = np.array([t for t, _ in data])
        sent_last = sent_at(np.array([m["timer_last"] for _, m in data]))
        newest.append(recv - sent_last)
        oldest.append(recv - sent_at(np.array([m["timer_first"] for _, m in data])))
        # Where the newest record's time went, stage by stage (each stamp on the server's clock, see STAGES).
        stamps = [sent_last] + [np.array([m.get(f) or np.nan for _, m in data]) - wall_offset
                                for f in ("rx_time", "host_time", "fanout_time", "sent_at")] + [recv]
        for k, a, b in zip(STAGES, stamps, stamps[1:]):
            stages[k].append(b - a)
        # Every record's own latency: the records a message covers are those the unit sent from its
        # first to its last timer (in send order).
        where = {int(v): j for j, v in enumerate(st)}
        for t_recv, m in data:
            a, b = where.get(int(m["timer_first"])), where.get(int(m["timer_last"]))
            if a is not None and b is not None and b >= a:
                per_record.append(t_recv - stime[a:b + 1])
        # Records the unit sent between the first and the last record the client saw, vs. covered.
        first = np.flatnonzero(st == data[0][1]["timer_first"])
        last = np.flatnonzero(st == data[-1][1]["timer_last"])
        if first.size and last.size:
            span = int(last[0] - first[0] + 1)
            cov = sum(m["n"] for _, m in data)
            sent_n += span
            covered += cov
            lost += max(0, span - cov)
    newest = np.concatenate(newest) * 1e3 if newest else np.zeros(1)
    oldest = np.concatenate(oldest) * 1e3 if oldest else np.zeros(1)
    newest, oldest = newest[np.isfinite(newest)], oldest[np.isfinite(oldest)]
    dur = w1 - w0
    print(f"  WebSocket: {msgs} data messages ({msgs / dur / len(ids):.1f} per second per unit), records covered "
          f"{covered} of {sent_n} sent in their span, lost {lost} (target 0), seq breaks {breaks}, "
          f"display-skipped {dropped}")
    rec = np.concatenate(per_record) * 1e3 if per_record else np.zeros(1)
    rec = rec[np.isfinite(rec)]
    pct = lambda a: f"p50 {np.percentile(a, 50):.1f} / p95 {np.percentile(a, 95):.1f} ms"  # noqa: E731
    print(f"  latency pty write -> client receipt, every record: p50 {np.percentile(rec, 50):.1f} ms, "
          f"p95 {np.percentile(rec, 95):.1f} ms, p99 {np.percentile(rec, 99):.1f} ms, max {rec.max():.1f} ms "
          f"(target p95 <= 50 ms; {len(rec)} records)")
    print(f"    per message: newest record p50 {np.percentile(newest, 50):.1f} ms, "
          f"p95 {np.percentile(newest, 95):.1f} ms; oldest record p50 {np.percentile(oldest, 50):.1f} ms, "
          f"p95 {np.percentile(oldest, 95):.1f} ms, max {oldest.max():.1f} ms")
    from imulab.app.devices.live import MAX_MESSAGES_HZ
    from imulab.devices.manager import DeviceManager

    from imulab.devices import serialio

    # The block: the port selector's tick in a tree that has one, else the reader's block_s.
    selector = getattr(serialio, "_Selector", None)
    dm_block_s, MAX_HZ = (selector.TICK_S if selector else DeviceManager().block_s), MAX_MESSAGES_HZ
    print(f"    newest record's stages (block {dm_block_s * 1e3:.0f} ms, messages at most {MAX_HZ:g}/s on average):")
    for k, x in stages.items():
        x = np.concatenate(x) * 1e3 if x else np.zeros(1)
        x = x[np.isfinite(x)]
        print(f"      {k:<42} {pct(x) if x.size else 'not stamped (older server)'}")
    late = np.array(probe.late) if probe.late else np.zeros(1)
    print(f"    this machine's wake-up delay (a 1 ms sleep in the client, niced as run): p50 "
          f"{np.percentile(late, 50):.2f} ms, p95 {np.percentile(late, 95):.2f} ms, p99 "
          f"{np.percentile(late, 99):.2f} ms; load average {load0:.1f} -> {load1:.1f} on {os.cpu_count()} cores")
    print(f"  recordings: samples {[r['samples'] for r in stopped]}, chunks {[r['chunks'] for r in stopped]}, "
          f"missing {sum(r['missing'] for r in stopped)}, gaps {sum(r['gaps'] for r in stopped)}, statuses "
          f"{sorted({r['status'] for r in stopped})}")
    print(f"  devices: missing flagged by the timer {sum(s['missing'] for s in stats)}, discarded bytes "
          f"{sum(s['discarded_bytes'] for s in stats)}, reconnects {sum(s['reconnects'] for s in stats)}, stalls "
          f"{sum(s['stalls'] for s in stats)}")
    cpu = (cpu1 - cpu0) / dur * 100
    rate = args.units * args.rate
    sim_threads = "one thread for all units" if "one" in sim_mode else "a thread per unit"
    me = (me1.ru_utime + me1.ru_stime - me0.ru_utime - me0.ru_stime) / dur * 100
    print(f"  CPU: server {cpu:.1f} % of one core ({cpu / len(ids):.2f} % per unit: reader, recorder, WebSocket; "
          f"{(cpu1 - cpu0) / (rate * dur) * 1e6:.1f} us per record at {rate:g} records/s), simulators "
          f"{sim_cpu / dur * 100:.1f} % (whole life; {sim_threads}), "
          f"this client {me:.1f} % (receipt only)")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--units", type=int, default=32)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--server", action="store_true", help="through imulab serve: REST, recording and WebSockets")
    args = ap.parse_args()
    if args.server:
        return server_main(args)

    from imulab.devices.manager import DeviceManager

    tmp = tempfile.mkdtemp(prefix="imulab-live-")
    links = [os.path.join(tmp, f"gx3-{i}") for i in range(args.units)]
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_sim_host, args=(links, child), daemon=True)
    proc.start()
    parent.recv()

    dm = DeviceManager()
    got = [[] for _ in links]
    locks = [threading.Lock() for _ in links]
    ids = []
    for i, link in enumerate(links):
        d = dm.connect(link, rate_hz=args.rate)
        ids.append(d["id"])

        def on_block(block, i=i):
            now = time.monotonic()
            with locks[i]:
                got[i].append((block.timer, now, block.missing))

        dm.subscribe(d["id"], on_block)
    print(f"{args.units} simulated 3DM-GX3-25 at {args.rate:g} Hz -> one DeviceManager, {args.seconds:g} s "
          f"(load average at start {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    w0 = time.monotonic()
    time.sleep(args.seconds)
    w1 = time.monotonic()
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    parent.send("stop")
    logs, sim_cpu = parent.recv()
    stats = [dm.get(i)["stats"] for i in ids]
    dm.shutdown()
    proc.join(5)
    shutil.rmtree(tmp, ignore_errors=True)

    lat_all, sent_n, got_n, lost_n, gaps = [], 0, 0, 0, 0
    for i, (st, stime, _) in enumerate(logs):
        with locks[i]:
            blocks = list(got[i])
        if not blocks:
            lost_n += len(st)
            continue
        gt = np.concatenate([b[0] for b in blocks])
        gtime = np.concatenate([np.full(len(b[0]), b[1]) for b in blocks])
        gaps += sum(b[2] for b in blocks)
        lat, unmatched = _latencies(st, stime, gt, gtime)
        lat_all.append(lat)
        # Count records sent between the first delivery and 0.5 s before the end.
        t_first = gtime[0]
        window = (stime >= t_first) & (stime <= w1 - 0.5)
        sent_w = set(st[window].tolist())
        lost_n += len(sent_w - set(gt.tolist()))
        sent_n += len(sent_w)
        got_n += len(gt)
    lat = np.concatenate(lat_all) * 1e3 if lat_all else np.zeros(1)
    from imulab.devices import serialio

    selector = getattr(serialio, "_Selector", None)  # the port selector's tick, in a tree that has one
    block_s = selector.TICK_S if selector else dm.block_s
    cpu = (r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime) / (w1 - w0) * 100
    print(f"  records delivered {got_n}, sent in the window {sent_n}, lost {lost_n} (target 0), "
          f"missing flagged by the timer {gaps}, discarded bytes {sum(s['discarded_bytes'] for s in stats)}, "
          f"reconnects {sum(s['reconnects'] for s in stats)}, stalls {sum(s['stalls'] for s in stats)}")
    print(f"  latency pty write -> subscriber: p50 {np.percentile(lat, 50):.1f} ms, "
          f"p95 {np.percentile(lat, 95):.1f} ms, max {lat.max():.1f} ms (block {block_s * 1e3:.0f} ms)")
    print(f"  CPU: manager process {cpu:.1f} % of one core ({cpu / args.units:.2f} % per unit); "
          f"simulators {sim_cpu / (w1 - w0) * 100:.1f} % (their whole life, start-up included)")


if __name__ == "__main__":
    main()
