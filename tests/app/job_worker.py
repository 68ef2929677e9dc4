"""``imulab worker`` for the job-engine tests, with the noise-analysis handler slowed or broken.

Run as ``python tests/app/job_worker.py MODE -- <imulab worker arguments>``:

* ``slow:S``: the real handler, after S seconds of progress reports (0.1 s
  apart), so a test can surely kill or stop the worker mid-job;
* ``slow-pdf:S``: the same for the certificate PDF handler;
* ``gate-pdf:PATH``: the certificate PDF handler reports progress until the
  file PATH exists, then "prints" ``b"%PDF-1.4 gated"`` (no Chromium), so a
  test decides when the job ends;
* ``fail``: the handler raises, as a bug would.

Anything else about the worker is the real command (imulab.cli).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path


def _patch(mode: str) -> None:
    from imulab.app import jobs

    kind = "certificate-pdf" if mode.startswith(("slow-pdf:", "gate-pdf:")) else "noise-analysis"
    model, work = jobs.load_handlers()[kind]

    if mode.startswith(("slow:", "slow-pdf:")):
        seconds = float(mode.split(":", 1)[1])

        def slow(session, row, progress):
            t0 = time.monotonic()
            while time.monotonic() - t0 < seconds:
                progress(0.05)  # also where a stopping worker hands the job back
                time.sleep(0.1)
            return work(session, row, progress)

        jobs._HANDLERS[kind] = (model, slow)
    elif mode.startswith("gate-pdf:"):
        gate = Path(mode.split(":", 1)[1])

        def gated(session, row, progress):
            session.rollback()
            while not gate.exists():
                progress(0.05)
                time.sleep(0.1)
            return b"%PDF-1.4 gated"

        jobs._HANDLERS[kind] = (model, gated)
    elif mode == "fail":
        def fail(session, row, progress):
            raise RuntimeError("simulated fault in the analysis")

        jobs._HANDLERS["noise-analysis"] = (model, fail)
    elif mode != "real":
        raise SystemExit(f"unknown mode {mode!r}")


if __name__ == "__main__":
    mode, sep, *rest = sys.argv[1:]
    assert sep == "--"
    _patch(mode)
    from imulab.cli import main

    sys.exit(main(["worker", *rest]))
