"""Service settings, from arguments or the environment."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

DEFAULT_DATABASE_URL = "sqlite:///var/imulab.db"
#: Largest request body accepted (bytes). 6 faces x 10 s x 200 Hz is ~0.8 MB of
#: JSON and 24 rate-table cases ~3 MB; an hour of 6-channel 200 Hz data ~90 MB
#: (that goes through a capture upload, not one JSON body).
DEFAULT_MAX_BODY = 32 * 1024 * 1024
#: Seed of the simulated unit when ``IMULAB_SIMULATE_SEED`` is unset.
DEFAULT_SIMULATE_SEED = 1


@dataclass(frozen=True)
class Settings:
    database_url: str = field(default_factory=lambda: os.environ.get("IMULAB_DATABASE_URL") or DEFAULT_DATABASE_URL)
    #: Connect a simulated 3DM-GX3-25, rate table and GPS at start (``imulab serve --simulate``).
    simulate: bool = False
    #: Seed of the simulated IMU's errors (``IMULAB_SIMULATE_SEED``). Fixed by default so
    #: ``make run`` finds the same simulated unit after a restart (a procedure in
    #: progress resumes on the unit it started with); None: a new unit every start.
    simulate_seed: int | None = field(default_factory=lambda: int(os.environ.get("IMULAB_SIMULATE_SEED")
                                                                  or DEFAULT_SIMULATE_SEED))
    #: Thermal seconds per real second of the simulated chamber (``IMULAB_SIMULATE_CHAMBER_SPEED``, default 1).
    simulate_chamber_speed: float = field(default_factory=lambda: float(
        os.environ.get("IMULAB_SIMULATE_CHAMBER_SPEED") or 1.0))
    max_body_bytes: int = field(default_factory=lambda: int(os.environ.get("IMULAB_MAX_BODY_BYTES", DEFAULT_MAX_BODY)))
    #: Longest wait for the database (a lock, a pooled connection), s; then 503 (``IMULAB_DB_BUSY_TIMEOUT_S``).
    db_busy_timeout_s: float | None = None
    #: Who runs background jobs (``IMULAB_JOBS``): "auto" (the default) the job engine on PostgreSQL
    #: (``imulab worker`` processes) and the server's thread pool on SQLite; "engine", "thread" force
    #: one; "inline": in the request (tests). See jobs.py.
    jobs_mode: str = field(default_factory=lambda: os.environ.get("IMULAB_JOBS") or "auto")
    #: Queue the study's two demo drives as replays when the database has none (``imulab serve``).
    seed_demos: bool = False
    #: Relay mode (``imulab serve --workers N``, ``--relay``): the devices and the procedures' live side
    #: belong to ``imulab station`` processes; this server relays them (PostgreSQL only).
    relay: bool = False
