"""``imulab capture``: record 0xC2 continuous mode to CSV (docs/contract.md §1).

CSV header ``t,ax,ay,az,gx,gy,gz``: t in seconds from the device timer
(unwrapped, 0 at the first record), accelerations in m/s^2, rates in rad/s.
Rows are written as they arrive (a capture cut short keeps what was
received). A pulled cable is waited for (``reconnect_s``) and the capture
continues; gaps, restarts and discarded bytes are reported on stderr.

Exit codes: 0 done (gaps are reported, not fatal), 1 the unit could not be
used (no port, no answer, wrong model or baud), 2 bad arguments, 3 the unit
went away and did not come back (the file holds what was captured).
"""

from __future__ import annotations

import math
import sys
import threading
import time


from ..core import capture_csv
from .errors import DeviceError
from .manager import ImuStream

__all__ = ["run_capture", "HEADER"]

HEADER = capture_csv.HEADER


def run_capture(port: str, seconds: float, baud: int = 115200, output: str = "capture.csv", *,
                rate_hz: float | None = None, reconnect_s: float = 10.0, stderr=None) -> int:
    """Record ``seconds`` of 0xC2 samples from ``port`` into ``output``; returns the exit code.

    Parameters
    ----------
    rate_hz : float or None
        Set this output rate first; None keeps the unit's setting.
    reconnect_s : float
        How long to wait for a unit that disappears mid-capture.
    """
    err = stderr or sys.stderr

    def say(msg):
        print(f"imulab capture: {msg}", file=err, flush=True)

    if not (seconds > 0 and math.isfinite(seconds)):
        say(f"--seconds must be a positive number of seconds, got {seconds}")
        return 2
    stream = ImuStream(port, baud=baud, rate_hz=rate_hz, block_s=0.05, reconnect_s=0.25)
    try:
        stream.connect_once()
    except DeviceError as e:
        say(e.message)
        return 1
    info, s = stream.info, stream.settings
    say(f"{info.model} serial {info.serial} (firmware {info.firmware_version}) on {port}: "
        f"{seconds:g} s of 0xC2 at {s.rate_hz:g} Hz (decimation {s.decimation}, window {s.window}) -> {output}")

    done = threading.Event()
    state = {"rows": 0, "gaps": [], "restarts": 0, "discarded": 0, "lost_since": None}
    lock = threading.Lock()
    try:
        fh = open(output, "w", newline="")
    except OSError as e:
        stream.stop()
        say(f"cannot write {output}: {e.strerror}; choose another --output path")
        return 2
    capture_csv.write(fh)  # the header

    def on_block(block):
        if done.is_set():
            return
        keep = block.t < seconds
        n = int(keep.sum())
        with lock:
            state["discarded"] += block.discarded_bytes
            state["restarts"] += len(block.restarts)
            for g in block.gaps:
                if g.index < n:
                    state["gaps"].append(g)
                    say(f"gap: {g.missing} record(s) missing between t={g.t_before:.4f} s and t={g.t_after:.4f} s")
            if n:
                capture_csv.write(fh, block.samples()[:n], header=False)
                fh.flush()
                state["rows"] += n
        if n < len(block):
            done.set()

    def on_status(_stream, status, message):
        if status == "streaming":
            if state["lost_since"] is not None:
                say(f"unit back: {message}; capture continues")
            state["lost_since"] = None
        elif status in ("disconnected", "error"):
            if state["lost_since"] is None:
                state["lost_since"] = time.monotonic()
                say(f"{message} (waiting up to {reconnect_s:g} s)")

    stream.blocks.add(on_block)
    stream.status_hub.add(on_status)
    stream.start()
    code = 0
    # Host-side backstop: the device timer runs at 62.5 kHz +-0.01 %, so S seconds of
    # records take S seconds of wall time plus reconnect waits.
    give_up = time.monotonic() + seconds + 5.0
    try:
        while not done.wait(0.1):
            lost = state["lost_since"]
            if lost is not None:
                give_up = max(give_up, time.monotonic() + 5.0)
                if time.monotonic() - lost > reconnect_s:
                    say(f"the unit did not come back within {reconnect_s:g} s; stopping. "
                        f"{output} holds the {state['rows']} records captured")
                    code = 3
                    break
            elif time.monotonic() > give_up:
                say(f"only {state['rows']} records arrived in {seconds + 5.0:g} s; stopping")
                code = 3
                break
    except KeyboardInterrupt:
        say(f"interrupted; {output} holds the {state['rows']} records captured")
        code = 130
    finally:
        done.set()
        stream.stop()
        with lock:
            fh.close()
    gaps = state["gaps"]
    missing = sum(g.missing for g in gaps)
    say(f"wrote {state['rows']} records to {output}; "
        f"{len(gaps)} gap(s), {missing} record(s) missing, {state['restarts']} timer restart(s), "
        f"{state['discarded']} bad byte(s) discarded, {stream.reconnects} reconnect(s)")
    if missing:
        say("WARNING: the capture has gaps (the t column shows them); retake it if the analysis needs "
            "continuous data")
    return code
