"""The study's two demo drives, shipped as ready replays on a new database.

Path 1: a level loop starting at heading -112 deg, about 220 s; path 2: a
sloped path at heading 72 deg, 140 s, turning a full circle
(docs/method.md §5), simulated with :mod:`imulab.core.drives` at
MEMS ("commercial") grade with a mounting misalignment, so the replay shows
the study's sequence: raw INS, denoised, denoised + mounting removed, INS/GPS.
They are created as background jobs (kind ``replay``, told apart by
``params["demo"]``) on the first start of ``imulab serve``.
"""

from __future__ import annotations

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session, sessionmaker

from ...core import drives
from ..captures import repository as captures
from . import repository
from .models import Replay
from .service import run

#: Mounting misalignment of the demo IMU (roll, pitch, yaw of C_s^b, deg).
DEMO_MOUNTING_DEG = (0.8, -1.2, 2.5)
DEMOS = {
    "loop": "Demo: study path 1, level loop from heading -112 deg (220 s, MEMS grade)",
    "slope": "Demo: study path 2, sloped path from heading 72 deg, full circle (140 s, MEMS grade)",
}


def seed(factory: sessionmaker[Session], runner) -> int:
    """Queue the demo replays that the database does not have yet."""
    made = []
    with factory() as s:
        if s.get_bind().dialect.name == "postgresql":
            # Several server processes start at once (serve --workers N): one seeds, the others then find them.
            s.execute(sa.text("SELECT pg_advisory_xact_lock(hashtext('imulab.demo-seed'))"))
        have = repository.names_like(s, "Demo:%")
        for path, name in DEMOS.items():
            if name in have:
                continue
            row = repository.add(s, name=name, status="queued", progress=0.0, params={"demo": path}, nmea=[],
                                 created_by="imulab (demo)")
            made.append(row.id)
        s.commit()
    for row_id in made:
        runner.submit("replay", row_id)
    return len(made)


def work(session: Session, row: Replay, progress) -> dict:
    """The job of a demo row (called by the replay handler): simulate the drive once, then replay it.

    Run again (a worker killed mid-job), it reuses the capture the first run
    stored (the simulation is seeded, so the samples are the same).
    """
    path = row.params["demo"]
    d = drives.demo_drive(path, grade="commercial", seed=1, mounting_deg=DEMO_MOUNTING_DEG)
    body = d.to_request()
    params = {"initial": body["initial"], "static_s": body["static_s"], "rate_hz": body["imu"]["rate_hz"],
              "compare": True, "truth": d.truth.to_dict(), "demo": path,
              # The mounting is known for the simulated IMU; a real drive estimates it
              # (mounting {run_start_s, run_end_s}).
              "mounting": {"roll_deg": DEMO_MOUNTING_DEG[0], "pitch_deg": DEMO_MOUNTING_DEG[1],
                           "yaw_deg": DEMO_MOUNTING_DEG[2]}}
    samples = np.asarray(body["imu"]["samples"])
    if row.imu_capture_id is None:
        cap = captures.add(session, unit_id=None, label=f"demo-{path}", rate_hz=d.fs, units="s|m/s^2|rad/s",
                           samples=samples)
        session.flush()
        row.imu_capture_id, row.params, row.nmea = cap.id, params, body["nmea"]
    session.commit()
    progress(0.1)
    return run(samples, body["nmea"], params, progress)
