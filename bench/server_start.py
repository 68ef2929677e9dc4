"""How long a server takes to start: its imports, and ``imulab serve`` to the first 200 of /api/health.

Run from the repository root (``PYTHONPATH=backend``); ``--peer DIR`` is another tree's ``backend``
directory (e.g. main's), measured in the same run, alternating with this tree's, so both meet the same load:

    PYTHONPATH=backend python bench/server_start.py --peer /path/to/main/backend --runs 5

For each tree and run, in fresh processes:

* import: ``python -c "import imulab.app.main"`` (the app, every router and the core it imports), its CPU
  seconds (the child's rusage: barely moved by other jobs on the machine) and wall seconds;
* serve: ``python -m imulab.cli serve`` on a fresh SQLite file, the wall seconds from the start to the first
  200 of ``GET /api/health``, and the server's CPU seconds at that moment (/proc/PID/stat).

It prints the median of each with the load average before and after (wall times stretch with the load;
CPU seconds much less).
"""

from __future__ import annotations

import argparse
import os
import resource
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

HERE = Path(__file__).resolve().parents[1] / "backend"
TICK = os.sysconf("SC_CLK_TCK")


def _env(backend: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("IMULAB_")}
    env["PYTHONPATH"] = str(backend)
    return env


def import_once(backend: Path) -> tuple[float, float]:
    """(CPU s, wall s) of importing imulab.app.main in a fresh interpreter."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import imulab.app.main"], env=_env(backend), check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime), wall


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK  # utime, stime (fields 14, 15 of the whole line)


def serve_once(backend: Path, timeout_s: float = 300.0) -> tuple[float, float]:
    """(wall s to the first 200 of /api/health, the server's CPU s then) of ``imulab serve`` on fresh SQLite."""
    port = _free_port()
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "imulab.cli", "serve", "--host", "127.0.0.1", "--port", str(port),
               "--database", f"sqlite:///{tmp}/start.db"]
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, env=_env(backend), cwd=tmp, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            while True:
                try:
                    with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/health", timeout=5) as r:
                        if r.status == 200:
                            return time.perf_counter() - t0, _cpu_s(proc.pid)
                except OSError:
                    pass
                if proc.poll() is not None or time.perf_counter() - t0 > timeout_s:
                    raise SystemExit(f"the server of {backend} did not answer (exit {proc.poll()})")
                time.sleep(0.02)
        finally:
            proc.kill()
            proc.wait()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--peer", type=Path, help="another tree's backend directory, measured alternately")
    p.add_argument("--runs", type=int, default=5)
    args = p.parse_args()
    trees = {"this tree": HERE} | ({"peer": args.peer.resolve()} if args.peer else {})
    figures = {name: {"import cpu": [], "import wall": [], "serve wall": [], "serve cpu": []} for name in trees}
    load0 = os.getloadavg()[0]
    for _ in range(args.runs):
        for name, backend in trees.items():
            cpu, wall = import_once(backend)
            figures[name]["import cpu"].append(cpu)
            figures[name]["import wall"].append(wall)
            wall, cpu = serve_once(backend)
            figures[name]["serve wall"].append(wall)
            figures[name]["serve cpu"].append(cpu)
    load1 = os.getloadavg()[0]
    print(f"load average {load0:.1f} -> {load1:.1f} on {os.cpu_count()} cores; medians of {args.runs} runs, s")
    print(f"{'tree':<10} {'import CPU':>10} {'import wall':>11} {'serve->200 wall':>15} {'server CPU then':>15}")
    for name, f in figures.items():
        med = {k: statistics.median(v) for k, v in f.items()}
        print(f"{name:<10} {med['import cpu']:>10.2f} {med['import wall']:>11.2f} {med['serve wall']:>15.2f} "
              f"{med['serve cpu']:>15.2f}")
    if args.peer:
        a, b = figures["this tree"], figures["peer"]
        print("peer / this tree: import CPU {:.2f}x, serve wall {:.2f}x".format(
            statistics.median(b["import cpu"]) / statistics.median(a["import cpu"]),
            statistics.median(b["serve wall"]) / statistics.median(a["serve wall"])))


if __name__ == "__main__":
    main()
