"""Live data path: N simulated GX3-25 at 200 Hz into one DeviceManager, for S seconds.

Issue 4 asks for 8 units at 200 Hz into one server for 60 s, reporting records
lost (target 0), device-byte-to-browser-message latency p50/p95 (target p95 <=
100 ms) and server CPU. This script measures the device half of that path:

* the simulators run in a child process (like separate hardware), each on its
  own pty, logging the monotonic time at which each record's bytes were
  written to the pty;
* this process is the "server": a DeviceManager with one real GX3Driver
  reader thread per unit, and a subscriber per unit that timestamps every
  delivered block (where the app would hand it to the WebSocket fan-out);
* CLOCK_MONOTONIC is system-wide, so send and delivery times compare across
  processes.

Figures: records delivered / sent, records lost (sent, not delivered, not in
flight at the end), gaps flagged, latency from pty write to subscriber
(p50 / p95 / max), CPU of this process (% of one core) and of the simulators.

TODO (lead, app wiring): ``--server URL`` mode, connecting the same units to a
running ``imulab serve`` and timing WebSocket messages in a client, then
subtracting the send times the same way (``_latencies``).

Run: .venv/bin/python bench/live.py [--units 8] [--seconds 60] [--rate 200]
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


def _sim_host(links, conn):
    from imulab.devices.simulators import SimulatedGX3

    sims = [SimulatedGX3(seed=100 + i, link=link).start() for i, link in enumerate(links)]
    conn.send("ready")
    conn.recv()
    for s in sims:
        s.stop()  # stop writing before reading the logs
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


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--units", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=200.0)
    args = ap.parse_args()

    from imulab.devices.manager import DeviceManager

    tmp = tempfile.mkdtemp(prefix="imulab-live-")
    links = [os.path.join(tmp, f"gx3-{i}") for i in range(args.units)]
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_sim_host, args=(links, child), daemon=True)
    proc.start()
    assert parent.recv() == "ready"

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
    cpu = (r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime) / (w1 - w0) * 100
    print(f"  records delivered {got_n}, sent in the window {sent_n}, lost {lost_n} (target 0), "
          f"missing flagged by the timer {gaps}, discarded bytes {sum(s['discarded_bytes'] for s in stats)}, "
          f"reconnects {sum(s['reconnects'] for s in stats)}, stalls {sum(s['stalls'] for s in stats)}")
    print(f"  latency pty write -> subscriber: p50 {np.percentile(lat, 50):.1f} ms, "
          f"p95 {np.percentile(lat, 95):.1f} ms, max {lat.max():.1f} ms (block_s {dm.block_s * 1e3:.0f} ms)")
    print(f"  CPU: manager process {cpu:.1f} % of one core ({cpu / args.units:.2f} % per unit); "
          f"simulators {sim_cpu / (w1 - w0) * 100:.1f} % (their whole life, start-up included)")


if __name__ == "__main__":
    main()
