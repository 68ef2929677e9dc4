"""Batches on the simulator (issue 17): machine time of an N-slot six-face batch vs one unit, N units
streaming at 200 Hz without a lost record, and every slot's result against its truth.

    .venv/bin/python bench/batch.py [--slots 8] [--capture 2] [--stream-s 30] [--seed 11] [--sims-process]

In-process (a temporary SQLite database, ``imulab serve --simulate --imus N``
devices): N simulated 3DM-GX3-25s, each on its own pseudo-terminal, read by
the real driver in its own reader thread.

1. Machine time: one six-face procedure of slot 0 alone, then one batch of all
   N slots, the same capture and settle lengths; the time from the first Ready
   to the result (every step's Ready sent as soon as the step is reviewed).
   The bar: the batch takes <= 1.2x the single unit.
2. Streaming: every IMU subscribed for ``--stream-s`` seconds; records counted
   per unit against the device timer span (t_last - t_first) x 200 + 1, plus
   the decoder's gaps (records the timer says are missing).
3. Accuracy: each slot's accelerometer bias and matrix against its simulator
   truth, max |estimate - truth| / stated 1-sigma over the parameters, then over
   the slots.

``--sims-process``: the N simulators run in a child process of their own (their
ptys, their noise, their pacing), and the server opens the pty paths as it
opens real serial ports; the fixture, the truth and the counters are asked
over a pipe. That is the real line: a lab's IMUs are hardware outside the
server, whose bytes come whatever the server's process is doing (the default,
everything in one process under one GIL, makes the server pay for the units).

``--sweep 1,2,4,8``: instead, one batch of each size in one run (all N units
streaming throughout), each with its wall time, the process's CPU and that CPU
by thread group (the simulators, the IMUs' data threads, their port pumps, and
the rest: server, the procedure's runner, database), and the load.
"""

from __future__ import annotations

import argparse
import atexit
import multiprocessing
import os
import sys
import tempfile
import threading
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "backend"))


def _serve_sims(conn, n: int, seed: int, link_dir: str) -> None:
    """The child process of ``--sims-process``: N simulators (seeds seed .. seed + N - 1, as ``--simulate
    --imus N``), then one request at a time from the pipe: (unit, part or None, name, args) -> its result."""
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "backend"))
    from imulab.devices.simulators import SimulatedGX3

    sims = [SimulatedGX3(seed + k, link=os.path.join(link_dir, f"gx3-{k + 1}")).start() for k in range(n)]
    conn.send([(s.port, s.serial) for s in sims])
    try:
        while True:
            try:
                k, part, name, args = conn.recv()
            except EOFError:
                break
            obj = sims[k] if part is None else getattr(sims[k], part)
            try:
                r = getattr(obj, name)
                conn.send(("ok", r(*args) if callable(r) else r))
            except Exception as e:  # the parent raises it
                conn.send(("error", e))
    finally:
        for s in sims:
            s.close()
        os.rmdir(link_dir)  # its links went with the simulators


class _Pipe:
    """The parent's end: one request at a time (the runner, the requests and the bench share it)."""

    def __init__(self, conn):
        self.conn, self.lock = conn, threading.Lock()

    def call(self, k: int, part, name: str, *args):
        with self.lock:
            self.conn.send((k, part, name, args))
            status, r = self.conn.recv()
        if status == "error":
            raise r
        return r


class _Part:
    """A simulator's fixture or pose in the child process (its methods called over the pipe)."""

    def __init__(self, pipe: _Pipe, k: int, part):
        self._pipe, self._k, self._part = pipe, k, part

    def __getattr__(self, name):
        return lambda *args: self._pipe.call(self._k, self._part, name, *args)


class _RemoteSim:
    """What the device manager and the engine use of a simulator (truth, pose, fixture, stats)."""

    def __init__(self, pipe: _Pipe, k: int, serial: str):
        self.serial, self._pipe, self._k = serial, pipe, k
        self.fixture, self.pose = _Part(pipe, k, "fixture"), _Part(pipe, k, "pose")

    def truth(self) -> dict:
        return self._pipe.call(self._k, None, "truth")

    @property
    def stats(self) -> dict:
        return self._pipe.call(self._k, None, "stats")

    def close(self) -> None:  # the child closes its simulators when the pipe closes
        pass


_CHILD: list[int] = []  # the simulators' process (--sims-process), for its CPU


def _connect_sims_process(dm, n: int, seed: int):
    """Start the child process of N simulators and connect each pty as a real port (ids imu-1 .. imu-N)."""
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_serve_sims, args=(child, n, seed, tempfile.mkdtemp(prefix="imulab-batch-sims-")),
                       daemon=True)
    proc.start()
    _CHILD.append(proc.pid)
    # at exit (the server stopped): the closed pipe ends the child, which closes its ptys and links
    atexit.register(lambda: (parent.close(), proc.join(5.0)))
    ports = parent.recv()
    pipe = _Pipe(parent)
    for k, (port, serial) in enumerate(ports):
        dm.connect(port, kind="imu", rate_hz=200.0, device_id=f"imu-{k + 1}", simulated=True,
                   _sim=_RemoteSim(pipe, k, serial))


def _client(n: int, seed: int, sims_process: bool = False):
    from fastapi.testclient import TestClient

    from imulab.app.auth.service import create_token
    from imulab.app.config import Settings
    from imulab.app.db import make_engine, make_sessionmaker, upgrade
    from imulab.app.main import create_app

    url = f"sqlite:///{tempfile.mkdtemp(prefix='imulab-batch-bench-')}/bench.db"
    upgrade(url)
    eng = make_engine(url)
    with make_sessionmaker(eng)() as s:
        _, token = create_token(s, role="fixture", name="bench")
        s.commit()
    eng.dispose()
    os.environ.setdefault("IMULAB_SIMULATE_AUTOPILOT", "none")  # IMUs only: the flight controller is not measured
    # --sims-process: no simulated bench in the server (the IMUs are connected as ports after start-up)
    app = create_app(Settings(database_url=url, simulate=not sims_process, simulate_seed=seed, simulate_imus=n,
                              seed_demos=False))
    return TestClient(app), {"Authorization": f"Bearer {token}"}


def _run(c, h, slots, capture_s: float, settle_s: float) -> tuple[float, dict]:
    dm = c.app.state.devices
    for s in slots:  # a starved reader may be reconnecting its unit: wait until every IMU streams
        dm.wait_status(s["imu"], ("streaming",), timeout=15.0)
    r = c.post("/api/procedures", headers=h, json={"kind": "six-face", "slots": slots, "capture_s": capture_s,
                                                   "settle_s": settle_s})
    if r.status_code != 201:
        raise SystemExit(f"the procedure was refused: {r.status_code} {r.text}")
    pid = r.json()["id"]
    retakes = [0]
    t0, cpu0 = time.monotonic(), time.process_time()
    c.post(f"/api/procedures/{pid}/actions", json={"action": "ready"}, headers=h).raise_for_status()
    known = "positioning:0:1"
    while True:
        # the long poll a fixture uses: the answer comes when (state, step, attempt) changes
        p = c.get(f"/api/procedures/{pid}?known={known}&wait_s=5", headers=h).json()
        known = f"{p['state']}:{p['step']['index']}:{p['step']['attempt']}"
        if p["state"] == "awaiting_acceptance":
            wall, cpu = time.monotonic() - t0, time.process_time() - cpu0
            break
        if p["state"] == "reviewing":
            r = c.post(f"/api/procedures/{pid}/actions", json={"action": "ready"}, headers=h)
            if r.status_code == 409:  # a slot failed its checks (the machine too loaded to keep it still?)
                print(f"  step {p['step']['index']}: {r.json()['detail']}; retaking the failed slots")
                c.post(f"/api/procedures/{pid}/actions", json={"action": "retake"}, headers=h).raise_for_status()
                retakes[0] += 1
            else:
                r.raise_for_status()
        elif p["state"] == "aborted":
            raise SystemExit(f"procedure {pid} aborted: {p['message']}")
    done = c.post(f"/api/procedures/{pid}/actions", json={"action": "accept"}, headers=h).json()
    done["retakes"], done["cpu_s"] = retakes[0], cpu
    return wall, done


def _stream(dm, ids, seconds: float) -> list[dict]:
    subs = {i: dm.subscribe_queue(i) for i in ids}
    time.sleep(seconds)
    out = []
    for i, sub in subs.items():
        sub.close()
        blocks = []
        while not sub.queue.empty():
            blocks.append(sub.queue.get_nowait())
        t = np.concatenate([b.t for b in blocks])
        n = int(t.size)
        expected = int(round((t[-1] - t[0]) * 200.0)) + 1
        gaps = sum(int(b.missing) for b in blocks[1:]) + sum(gp.missing for gp in blocks[0].gaps if gp.index > 0)
        sim = dm.simulator(i).stats
        st = dm.get(i)["stats"]
        out.append({"id": i, "records": n, "expected": expected, "lost": expected - n, "gaps": gaps,
                    "dropped": sub.dropped, "overflow_bytes": sim.get("bytes_overflow", 0),
                    "stalls": st["stalls"], "reconnects": st["reconnects"], "restarts": st["restarts"]})
    return out


def _thread_cpu() -> dict:
    """CPU seconds so far of this process's simulator, IMU reader and port pump threads (by their names), and
    of the whole process (``"process"``), from /proc (Linux)."""
    import collections
    import threading

    names = {t.native_id: t.name for t in threading.enumerate()}
    out: dict = collections.Counter()
    tick = os.sysconf("SC_CLK_TCK")
    for tid in os.listdir("/proc/self/task"):
        try:
            f = open(f"/proc/self/task/{tid}/stat").read().rsplit(")", 1)[1].split()
        except OSError:  # the thread ended meanwhile
            continue
        name = names.get(int(tid), "")
        group = next((g for p, g in (("sim-gx3", "simulators"), ("gx3-pump", "port pumps"), ("imu-", "IMU readers"))
                      if name.startswith(p)), None)
        if group is None:  # the rest is the process's CPU less these (a thread that ended is gone from /proc)
            continue
        out[group] += (int(f[11]) + int(f[12])) / tick
    out["process"] = time.process_time()
    for pid in _CHILD:  # its threads are all simulators (and its pipe server)
        f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
        out["simulators' process"] = (int(f[11]) + int(f[12])) / tick
    return out


def _sweep(c, h, serials, ids, sizes, capture_s: float, settle_s: float) -> None:
    for k in sizes:
        load = os.getloadavg()[0]
        before = _thread_cpu()
        wall, done = _run(c, h, [{"serial": s, "imu": i} for s, i in zip(serials[:k], ids[:k])], capture_s, settle_s)
        after = _thread_cpu()
        d = {g: after[g] - before.get(g, 0.0) for g in after}
        child = d.pop("simulators' process", None)
        d["server, runner, database"] = d.pop("process") - sum(d.values())
        if child is not None:
            d["simulators' process"] = child
        groups = ", ".join(f"{g} {v:.1f}" for g, v in d.items())
        print(f"{k} slot{'s' if k > 1 else ''}: machine time {wall:.1f} s, process CPU {done['cpu_s']:.1f} s "
              f"({groups}), retakes {done['retakes']}, load {load:.1f} -> {os.getloadavg()[0]:.1f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--slots", type=int, default=8)
    ap.add_argument("--capture", type=float, default=2.0)
    ap.add_argument("--settle", type=float, default=0.25)
    ap.add_argument("--stream-s", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--sweep", default=None, help="batch sizes to time in one run, e.g. 1,2,4,8 (up to --slots)")
    ap.add_argument("--sims-process", action="store_true",
                    help="the simulated IMUs in a child process, opened as serial ports (the real line)")
    a = ap.parse_args()
    c, h = _client(a.slots, a.seed, a.sims_process)
    with c:
        dm = c.app.state.devices
        if a.sims_process:
            _connect_sims_process(dm, a.slots, a.seed)
        ids = [f"imu-{k + 1}" for k in range(a.slots)]
        serials = []
        for k in range(a.slots):
            serials.append(f"BATCH-{k + 1}")
            c.post("/api/units", json={"serial": serials[-1], "model": "3DM-GX3-25"}, headers=h).raise_for_status()
        print(f"{a.slots} simulated 3DM-GX3-25 at 200 Hz "
              f"({'in a child process' if a.sims_process else 'in the server process'}), six-face, {a.capture:g} s captures, settle {a.settle:g} s "
              f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
        if a.sweep:
            _sweep(c, h, serials, ids, [int(x) for x in a.sweep.split(",")], a.capture, a.settle)
            return
        stream = _stream(dm, ids, a.stream_s)
        lost = sum(s["lost"] for s in stream)
        print(f"streaming {a.stream_s:g} s: " + ", ".join(f"{s['id']} {s['records']}/{s['expected']}" for s in stream)
              + f"; records lost {lost}, timer gaps {sum(s['gaps'] for s in stream)}, queue drops "
              f"{sum(s['dropped'] for s in stream)}")
        for s in stream:
            if s["lost"]:
                print(f"  {s['id']}: lost {s['lost']}: simulator's line overflow {s['overflow_bytes']} bytes, reader "
                      f"stalls {s['stalls']}, reconnects {s['reconnects']}, decoder restarts {s['restarts']}")
        single, one = _run(c, h, [{"serial": serials[0], "imu": ids[0]}], a.capture, a.settle)
        batch, done = _run(c, h, [{"serial": s, "imu": i} for s, i in zip(serials, ids)], a.capture, a.settle)
        print(f"machine time: 1 unit {single:.1f} s, {a.slots}-slot batch {batch:.1f} s: {batch / single:.2f}x "
              f"(bar <= 1.2x); per unit {batch / a.slots:.1f} s vs {single:.1f} s; retakes in the batch "
              f"{done['retakes']}; CPU of this process (all {a.slots} units streaming throughout) "
              f"{one['cpu_s']:.1f} s vs {done['cpu_s']:.1f} s")
        zs = []
        for s in done["slots"]:
            cal = c.get(f"/api/calibrations/{s['calibration_id']}", headers=h).json()
            truth = dm.get(s["imu"])["truth"]["accel"]
            z = max(float(np.max(np.abs(np.array(cal[k]) - np.array(truth[k])) / np.array(cal["uncertainty"][k])))
                    for k in ("bias", "matrix"))
            zs.append(z)
        print("max |err|/sigma per slot (accel bias and matrix vs truth): " + " ".join(f"{z:.2f}" for z in zs)
              + f"; over slots {max(zs):.2f}")


if __name__ == "__main__":
    main()
