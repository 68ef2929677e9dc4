"""A real workbench server on a temporary SQLite database, for REST round-trip benches.

Used by bench/sixface.py and bench/ratetable.py: starts ``imulab serve`` in a
subprocess (uvicorn, the same code path as ``make run``), creates a token,
and times POSTs end to end (JSON encode, HTTP, validation, solve, storage
with compressed captures, commit, response).
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import time

import httpx
import numpy as np


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def live_server():
    """Yield (base_url, headers) of a fresh server on a temporary SQLite database; stop it afterwards."""
    with server() as (base, headers, _):
        yield base, headers


@contextlib.contextmanager
def server(database: str | None = None, *, demos: bool = False, workers: int = 1, with_pid: bool = False,
           log: str | None = None, role: str = "fixture"):
    """Yield (base_url, headers, database_url) of a server on ``database`` (default: a temporary SQLite file).

    ``demos``: let ``imulab serve`` queue its two demo replays (off: they would
    compete for the CPU with what is measured). ``workers``: ``imulab serve
    --workers N`` (N server processes on the port; PostgreSQL). ``with_pid``: the server's process id
    is yielded fourth (bench/line.py counts its CPU). ``log``: a file for the server's log (else discarded).
    ``role``: of the token.
    """
    from imulab.app.auth.service import create_token
    from imulab.app.db import make_engine, make_sessionmaker, upgrade

    with tempfile.TemporaryDirectory() as tmp:
        url = database or f"sqlite:///{tmp}/bench.db"
        upgrade(url)
        eng = make_engine(url)
        with make_sessionmaker(eng)() as s:
            _, token = create_token(s, role=role, name="bench")
            s.commit()
        eng.dispose()
        port = _free_port()
        env = {**os.environ, "IMULAB_DEMOS": "1" if demos else "0"}
        cmd = [sys.executable, "-m", "imulab.cli", "serve", "--port", str(port), "--database", url]
        if workers > 1:
            cmd += ["--workers", str(workers)]
        err = open(log, "wb") if log else subprocess.DEVNULL
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, env=env)
        base = f"http://127.0.0.1:{port}"
        try:
            ready, deadline = 0, time.monotonic() + 600  # a loaded machine starts N processes slowly
            while ready < 3 * workers:  # answered several times in a row: every worker process is up
                try:
                    ok = httpx.get(f"{base}/api/health", timeout=2).status_code == 200
                except httpx.HTTPError:
                    ok = False
                ready = ready + 1 if ok else 0
                if time.monotonic() > deadline:
                    raise RuntimeError("server did not start")
                time.sleep(0.1 if not ok else 0.5 if workers > 1 else 0.0)
            headers = {"Authorization": f"Bearer {token}", "Content-Type": "application/json"}
            yield (base, headers, url, proc.pid) if with_pid else (base, headers, url)
        finally:
            proc.terminate()
            try:
                proc.wait(60)  # a graceful stop (several processes on a loaded machine take a while)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
            if log:
                err.close()


def time_posts(base, headers, path, body: dict, n: int = 50, warmup: int = 3):
    """p50/p95 (ms) of ``n`` POSTs of ``body`` (pre-encoded once, as a fixture would)."""
    payload = json.dumps(body).encode()
    times = []
    with httpx.Client(base_url=base, headers=headers, timeout=60) as c:
        for i in range(n + warmup):
            t0 = time.perf_counter()
            r = c.post(path, content=payload)
            dt = time.perf_counter() - t0
            if r.status_code != 201:
                raise RuntimeError(f"{path}: {r.status_code} {r.text[:300]}")
            if i >= warmup:
                times.append(dt * 1e3)
    t = np.array(times)
    return {"p50_ms": float(np.percentile(t, 50)), "p95_ms": float(np.percentile(t, 95)),
            "body_mb": len(payload) / 1e6, "n": n}


def bench_calibration_post(kind: str, body: dict, *, n: int, label: str, target: str = "") -> dict:
    """Register a unit on a fresh server and print p50/p95 of ``n`` POSTs of a ``kind`` calibration."""
    serial = f"BENCH-{kind.upper()}"
    with live_server() as (base, headers):
        httpx.post(f"{base}/api/units", json={"serial": serial, "model": "3DM-GX3-25"}, headers=headers)
        r = time_posts(base, headers, f"/api/units/{serial}/{kind}-calibrations", body, n=n)
    print(f"REST round trip ({label}, {r['body_mb']:.2f} MB JSON): p50 {r['p50_ms']:.0f} ms, "
          f"p95 {r['p95_ms']:.0f} ms over {r['n']} requests{target}")
    return r
