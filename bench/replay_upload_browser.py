"""A 1 h drive uploaded as files in Chromium: from the upload to the first plot.

The drive of bench/replay.py (``long_drive(60)``: 720,001 samples at 200 Hz,
1 Hz RMC + GGA) written as a capture CSV (``t,ax,ay,az,gx,gy,gz``, as
``imulab capture`` writes it) and an NMEA log (``t,sentence``), uploaded through
the replays page's form of a real ``imulab serve`` (temporary SQLite) in
headless Debian Chromium driven by Playwright (the browser tests' executable and
arguments), the study's sequence ("compare") on as the form has it.

Times, all on the page's clock (``performance.now()``; no polling of the page
from here): the upload request's start and end (Resource Timing of
``POST /api/replays/upload``: the files are read, sent and parsed, the capture
stored, the replay queued), the first figure drawn (the trajectory figure's
Plotly graph in the page) and the last (the error figure only with a truth). "Upload end" is taken at the
request's *start* (Resource Timing has no end-of-body mark), so the figure given
for the target bounds it from above. Target: upload end -> first plot <= 5 s.

Run: .venv/bin/python bench/replay_upload_browser.py [--minutes 60] [--runs 1]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT))

from replay import long_drive  # noqa: E402
from restclient import server  # noqa: E402
from tests.e2e.conftest import CHROMIUM, CHROMIUM_ARGS  # noqa: E402  (the browser tests' Chromium and flags)

FIGURES = ("trajectory-figure", "error-figure", "attitude-figure", "uncertainty-figure")

#: Page-side marks: when each figure's Plotly graph first appears (the graph div gets .js-plotly-plot once drawn).
MARKS = """
window.__marks = {};
new MutationObserver(() => {
  for (const id of %s) {
    if (!(id in window.__marks) && document.querySelector(`[data-testid="${id}"].js-plotly-plot .main-svg`)) {
      window.__marks[id] = performance.now();
    }
  }
}).observe(document, { childList: true, subtree: true, attributes: true, attributeFilter: ["class"] });
""" % list(FIGURES)


def write_files(drive, folder: Path) -> tuple[Path, Path]:
    csv = folder / "drive.csv"
    rows = np.column_stack([drive.t, drive.accel, drive.gyro])
    with open(csv, "w") as f:
        f.write("t,ax,ay,az,gx,gy,gz\n")
        np.savetxt(f, rows, fmt="%.9g", delimiter=",")
    log = folder / "drive.nmea"
    log.write_text("\n".join(f"{t:.3f},{s}" for t, s in drive.nmea) + "\n")
    return csv, log


def one_upload(page, base, drive, csv, log, name) -> dict:
    page.goto(f"{base}/#/replays")
    page.wait_for_selector("#replay-imu")
    page.set_input_files("#replay-imu", str(csv))
    page.set_input_files("#replay-nmea", str(log))
    init = drive.initial
    for key in ("lat_deg", "lon_deg", "alt_m", "yaw_deg"):
        page.fill(f"#replay-{key}", f"{init[key]}")
    page.fill("#replay-static_s", f"{drive.static_s}")
    page.fill("#replay-name", name)
    server_pid = getattr(page, "_bench_server_pid", None)
    browsers = _descendants(os.getpid()) - ({server_pid} | _descendants(server_pid or -1))
    cpu0 = (_cpu_s([server_pid]), _cpu_s(browsers))
    cdp = page.context.new_cdp_session(page)
    cdp.send("Performance.enable")
    task0 = {m["name"]: m["value"] for m in cdp.send("Performance.getMetrics")["metrics"]}
    page.evaluate("() => { window.__marks = {}; performance.clearResourceTimings(); }")
    t_click = page.evaluate("() => performance.now()")
    with page.expect_response(lambda r: r.url.endswith("/api/replays/upload"), timeout=600_000) as up:
        page.locator('[data-testid="upload-submit"]').click()
    if up.value.status not in (201, 202):
        raise RuntimeError(f"upload: {up.value.status} {up.value.text()[:300]}")
    page.wait_for_selector('[data-testid="trajectory-figure"].js-plotly-plot', timeout=600_000)
    page.wait_for_selector('[data-testid="uncertainty"]', timeout=600_000)  # the last card of a done replay
    page.wait_for_function(f"() => {list(FIGURES)}.every((id) => id in window.__marks"
                           " || !document.querySelector(`[data-testid='${id}']`))", timeout=600_000)
    res = page.evaluate("""() => {
      const timing = (e) => Object.fromEntries((e.serverTiming || []).map((x) => [x.name, x.duration]));
      const e = performance.getEntriesByType('resource').find((r) => r.name.endsWith('/api/replays/upload'));
      const looks = performance.getEntriesByType('resource').filter((r) => /\\/api\\/replays\\/\\d+(\\?|$)/.test(r.name))
        .map((r) => ({ start: r.startTime, first_byte: r.responseStart, end: r.responseEnd, server: timing(r),
                       bytes: r.encodedBodySize }));
      return { start: e.requestStart || e.startTime, end: e.responseEnd, sent: e.responseStart, server: timing(e),
               marks: window.__marks, looks,
               gl: document.querySelectorAll('.js-plotly-plot .gl-container canvas').length };
    }""")
    task1 = {m["name"]: m["value"] for m in cdp.send("Performance.getMetrics")["metrics"]}
    cpu = {"server": _cpu_s([server_pid]) - cpu0[0], "browser": _cpu_s(browsers) - cpu0[1]}
    first = min(res["marks"].values())
    rid = up.value.json()["id"]
    return {"status": up.value.status, "click": t_click, "start": res["start"], "end": res["end"], "first": first,
            "last": max(res["marks"].values()), "marks": res["marks"], "gl": res["gl"], "looks": res["looks"],
            "server": res["server"], "id": rid, "polls": len(res["looks"]),
            "cpu": cpu, "page_cpu": {k: task1[k] - task0[k] for k in ("TaskDuration", "ScriptDuration", "LayoutDuration")}}


def _cpu_s(pids) -> float:
    """User + system CPU seconds of the processes ``pids`` (Linux /proc; gone ones count 0)."""
    total = 0.0
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, IndexError):
            pass
    return total


def _descendants(root: int) -> set[int]:
    """Process ids below ``root`` (Linux /proc)."""
    parent = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    parent[int(d)] = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError):
                pass
    out, todo = set(), [root]
    while todo:
        p = todo.pop()
        for c, pp in parent.items():
            if pp == p and c not in out:
                out.add(c)
                todo.append(c)
    return out


def stages(r: dict, job_s: float | None) -> str:
    """Where the time from the click to the first plot went (page clock; server stages from Server-Timing)."""
    ms = lambda a, b: (b - a) / 1e3  # noqa: E731
    sv = r["server"]
    done = r["looks"][-1] if r["looks"] else None
    lines = [f"    upload request {ms(r['start'], r['end']):.2f} s: body sent and multipart form parsed "
             f"{sv.get('form', float('nan')) / 1e3:.2f} s, files read {sv.get('read', float('nan')) / 1e3:.2f} s, "
             f"CSV + NMEA parsed and checked {sv.get('parse', float('nan')) / 1e3:.2f} s, capture stored and job "
             f"queued {sv.get('store', float('nan')) / 1e3:.2f} s"]
    if done is not None:
        first_look = r["looks"][0]
        lines.append(f"    answer -> first look at the replay {ms(r['end'], first_look['start']):.2f} s; job (created -> "
                     f"finished, server clock) {job_s if job_s is not None else float('nan'):.2f} s; {len(r['looks'])} "
                     f"looks (long polls); the one that saw it done had waited "
                     f"{done['server'].get('wait', float('nan')) / 1e3:.2f} s of its 1 s")
        lines.append(f"    the look that saw it done: {ms(done['start'], done['end']):.2f} s (render "
                     f"{done['server'].get('render', float('nan')) / 1e3:.2f} s, {done['bytes'] / 1e6:.2f} MB), "
                     f"then decode + figures -> first plot {ms(done['end'], r['first']):.2f} s")
    c = r["page_cpu"]
    lines.append(f"    the page's main thread, click to the last figure (Chromium's task times, wall): tasks "
                 f"{c['TaskDuration']:.2f} s (script {c['ScriptDuration']:.2f} s, layout {c['LayoutDuration']:.2f} s)")
    cpu = r["cpu"]
    lines.append(f"    CPU, click to the last figure: server {cpu['server']:.2f} s, Chromium (all its processes) "
                 f"{cpu['browser']:.2f} s: on a quiet machine with a core for each, the wall time is about the "
                 f"larger of the two plus the transfers")
    return "\n".join(lines)


def job_seconds(base, headers, rid) -> float | None:
    """The replay's created -> finished (server clock): the job's queue wait, computation and storing."""
    import datetime

    import httpx

    r = httpx.get(f"{base}/api/replays/{rid}", params={"max_points": 100}, headers=headers, timeout=60).json()
    if not r.get("finished_at"):
        return None
    t = [datetime.datetime.fromisoformat(r[k].replace("Z", "+00:00")) for k in ("created_at", "finished_at")]
    return (t[1] - t[0]).total_seconds()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--runs", type=int, default=1)
    args = ap.parse_args(argv if argv is not None else [a for a in sys.argv[1:] if a != "--upload-browser"])
    from playwright.sync_api import sync_playwright

    drive = long_drive(int(args.minutes))
    with tempfile.TemporaryDirectory() as tmp:
        csv, log = write_files(drive, Path(tmp))
        print(f"{args.minutes:g} min drive: {len(drive.t)} samples at {drive.fs:.0f} Hz, capture CSV "
              f"{csv.stat().st_size / 1e6:.1f} MB, NMEA log {log.stat().st_size / 1e6:.2f} MB ({len(drive.nmea)} "
              f"lines); load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
        with server(role="technician", with_pid=True) as (base, headers, _, pid), sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True)
            ctx = browser.new_context(viewport={"width": 1280, "height": 800})
            token = headers["Authorization"].split(" ", 1)[1]
            ctx.add_init_script(f"window.localStorage.setItem('imulab.token', {token!r})")
            ctx.add_init_script(MARKS)
            page = ctx.new_page()
            page._bench_server_pid = pid
            for i in range(args.runs):
                w0 = time.monotonic()
                r = one_upload(page, base, drive, csv, log, f"bench 1 h upload {i + 1}")
                ms = lambda a, b: (r[b] - r[a]) / 1e3  # noqa: E731
                print(f"  run {i + 1} ({r['status']}): click -> upload request start {ms('click', 'start'):.2f} s, "
                      f"request {ms('start', 'end'):.2f} s (send, parse, store, queue), answer -> first plot "
                      f"{ms('end', 'first'):.2f} s, all {ms('end', 'last'):.2f} s; {r['polls']} looks at the "
                      f"replay, wall {time.monotonic() - w0:.1f} s")
                print(f"  upload end -> first plot <= {ms('start', 'first'):.2f} s (from the request's start; "
                      f"target <= 5 s); load average now {os.getloadavg()[0]:.1f}")
                print(stages(r, job_seconds(base, headers, r["id"])))
            browser.close()


if __name__ == "__main__":
    main()
