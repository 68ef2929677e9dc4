"""The ``imulab`` command (docs/contract.md §1).

Each subcommand imports its layer lazily, so ``imulab capture`` does not load
the web stack and ``imulab serve`` does not load the device simulators unless
asked to.
"""

from __future__ import annotations

import argparse
import sys

from .app.config import DEFAULT_DATABASE_URL, get_settings  # noqa: F401  (pydantic only, no web stack)


def database_url(arg: str | None) -> str:
    """``--database``, else ``IMULAB_DATABASE_URL``, else the embedded SQLite file."""
    return arg or get_settings().database_url


def _cmd_serve(args) -> int:
    from .app.server import serve

    return serve(host=args.host, port=args.port, database=database_url(args.database), simulate=args.simulate,
                 workers=args.workers, relay=args.relay, imus=args.imus)


def _cmd_station(args) -> int:
    from .app.station import run_station

    return run_station(database=database_url(args.database), name=args.name, simulate=args.simulate,
                       imus=args.imu, gps=args.gps, seed=args.seed, chamber_speed=args.chamber_speed,
                       id_prefix=args.id_prefix, simulated_imus=args.imus)


def _cmd_db_upgrade(args) -> int:
    from .app.db import upgrade

    url = database_url(args.database)
    upgrade(url, args.revision)
    print(f"database at {url} upgraded to {args.revision}")
    return 0


def _cmd_db_downgrade(args) -> int:
    from .app.db import downgrade

    url = database_url(args.database)
    downgrade(url, args.revision)
    print(f"database at {url} downgraded to {args.revision}")
    return 0


def _cmd_token_create(args) -> int:
    from .app.auth import create_token_cli

    token = create_token_cli(database_url(args.database), role=args.role, name=args.name)
    print(f"created {args.role} token {args.name!r}; it is shown once:")
    print(token)
    return 0


def _cmd_user_create(args) -> int:
    import getpass

    from .app.users.cli import create_user_cli

    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\n")
    else:
        password = getpass.getpass(f"password for {args.username}: ")
    create_user_cli(database_url(args.database), username=args.username, role=args.role, password=password,
                    display_name=args.display_name)
    print(f"created {args.role} user {args.username!r}")
    return 0


def _cmd_simulate_imu(args) -> int:
    from .devices.simulators import run_imu_simulator

    return run_imu_simulator(link=args.link, seed=args.seed)


def _cmd_simulate_vehicle(args) -> int:
    from .devices.sim_fc import run_vehicle_simulator

    return run_vehicle_simulator(autopilot=args.autopilot, imus=args.imus, link=args.link, udp_port=args.udp_port,
                                 seed=args.seed)


def _cmd_capture(args) -> int:
    from .devices.capture import run_capture

    return run_capture(port=args.port, seconds=args.seconds, baud=args.baud, output=args.output)


def _cmd_verify(args) -> int:
    from .app.exports.verify import run_verify

    return run_verify(args.file, database=database_url(args.database), key=args.key)


def _cmd_audit_verify(args) -> int:
    from .app.audit.verify import run_verify_cli

    return run_verify_cli(database_url(args.database), as_json=args.json)


def _cmd_worker(args) -> int:
    from .app.worker import WorkerOptions, run_worker

    return run_worker(WorkerOptions(
        database_url=database_url(args.database), concurrency=args.concurrency, name=args.name,
        heartbeat_s=args.heartbeat_s, stalled_s=args.stalled_s, recover_s=args.recover_s,
        shutdown_timeout_s=args.shutdown_timeout_s, wait_schema_s=args.wait_schema_s))


def _add_worker_parser(sub) -> None:
    w = sub.add_parser("worker", help="run background jobs (noise analyses, long replays) from the job engine "
                                      "(PostgreSQL; any number, on any host that reaches the database)")
    w.add_argument("--database", help="PostgreSQL URL (default: $IMULAB_DATABASE_URL)")
    w.add_argument("--concurrency", type=int, default=1, help="jobs run at once (default 1: they are CPU-bound)")
    w.add_argument("--name", help="the worker's name in logs (default host-pid)")
    w.add_argument("--heartbeat-s", type=float, default=10.0, help="seconds between heartbeats (default 10)")
    w.add_argument("--stalled-s", type=float, default=30.0,
                   help="a worker silent this long is taken for dead; its jobs run again elsewhere (default 30)")
    w.add_argument("--recover-s", type=float, default=10.0,
                   help="seconds between checks for stalled jobs and lost defers (default 10)")
    w.add_argument("--shutdown-timeout-s", type=float, default=60.0,
                   help="on SIGTERM, how long the current job may finish before it is handed back (default 60)")
    w.add_argument("--wait-schema-s", type=float, default=60.0,
                   help="how long to wait at start for `imulab db upgrade` (default 60)")
    w.set_defaults(func=_cmd_worker)


def _imus(text: str) -> int:
    """``--imus N``: 1 to 64."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of IMUs") from None
    if not 1 <= n <= 64:
        raise argparse.ArgumentTypeError(f"{n} IMUs: give 1 to 64")
    return n


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="imulab", description="Calibration workbench for MEMS IMUs.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("serve", help="serve the workbench (REST API and browser UI)")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=8000)
    s.add_argument("--database", help="SQLAlchemy URL (default: $IMULAB_DATABASE_URL or sqlite:///var/imulab.db)")
    s.add_argument("--simulate", action="store_true", help="connect a simulated 3DM-GX3-25, rate table, GPS, temperature chamber "
                                                            "and flight controller (PX4; IMULAB_SIMULATE_AUTOPILOT=ardupilot)")
    s.add_argument("--imus", type=_imus, default=1, metavar="N",
                   help="with --simulate: N simulated 3DM-GX3-25s (each its own errors) on one fixture, rate table "
                        "and chamber: a batch bench (docs/batches.md; default 1)")
    s.add_argument("--workers", type=int, default=1,
                   help="server processes on the one port (N > 1 needs PostgreSQL; the devices then belong to "
                        "'imulab station' processes, --simulate starts one)")
    s.add_argument("--relay", action="store_true",
                   help="one process of several (replicas): the devices belong to 'imulab station' processes "
                        "(PostgreSQL)")
    s.set_defaults(func=_cmd_serve)

    st = sub.add_parser("station", help="own a host's serial ports (devices) for the API servers (PostgreSQL)")
    st.add_argument("--database", help="SQLAlchemy URL of the central PostgreSQL database "
                                       "(default: $IMULAB_DATABASE_URL)")
    st.add_argument("--name", help="this station's name (default: host name and process id)")
    st.add_argument("--simulate", action="store_true",
                    help="own a simulated 3DM-GX3-25, rate table, GPS and temperature chamber")
    st.add_argument("--imus", type=_imus, default=1, metavar="N",
                    help="with --simulate: N simulated IMUs on one fixture, table and chamber (default 1)")
    st.add_argument("--imu", action="append", default=[], metavar="PORT", help="a 3DM-GX3-25 on PORT (repeatable)")
    st.add_argument("--gps", action="append", default=[], metavar="PORT", help="an NMEA GPS on PORT (repeatable)")
    st.add_argument("--seed", type=int, default=None, help="simulated unit's seed (default $IMULAB_SIMULATE_SEED or 1)")
    st.add_argument("--chamber-speed", type=float, default=None,
                    help="simulated chamber: thermal seconds per real second (default $IMULAB_SIMULATE_CHAMBER_SPEED or 1)")
    st.add_argument("--id-prefix", default=None,
                    help="put before every device id (several stations on one workbench: one prefix each)")
    st.set_defaults(func=_cmd_station)

    db = sub.add_parser("db", help="database migrations").add_subparsers(dest="db_command", required=True)
    u = db.add_parser("upgrade", help="apply the Alembic migrations")
    u.add_argument("--database")
    u.add_argument("--revision", default="head")
    u.set_defaults(func=_cmd_db_upgrade)
    d = db.add_parser("downgrade", help="revert migrations")
    d.add_argument("--database")
    d.add_argument("--revision", default="base")
    d.set_defaults(func=_cmd_db_downgrade)

    tok = sub.add_parser("token", help="API tokens").add_subparsers(dest="token_command", required=True)
    c = tok.add_parser("create", help="create an API token (printed once, as the last line)")
    c.add_argument("--role", required=True, choices=["fixture", "technician", "supervisor", "admin"])
    c.add_argument("--name", default="cli")
    c.add_argument("--database")
    c.set_defaults(func=_cmd_token_create)

    usr = sub.add_parser("user", help="browser users").add_subparsers(dest="user_command", required=True)
    uc = usr.add_parser("create", help="create a user who signs in with a password (e.g. the first admin)")
    uc.add_argument("--username", required=True)
    uc.add_argument("--role", required=True, choices=["technician", "supervisor", "admin"])
    uc.add_argument("--display-name", default="")
    uc.add_argument("--password-stdin", action="store_true", help="read the password from standard input")
    uc.add_argument("--database")
    uc.set_defaults(func=_cmd_user_create)

    sim = sub.add_parser("simulate", help="device simulators").add_subparsers(dest="sim_command", required=True)
    si = sim.add_parser("imu", help="a simulated 3DM-GX3-25 on a pseudo-terminal")
    si.add_argument("--link", required=True, help="path of the symlink to the pty")
    si.add_argument("--seed", type=int, default=None)
    si.set_defaults(func=_cmd_simulate_imu)
    sv = sim.add_parser("vehicle", help="a simulated PX4 / ArduPilot flight controller speaking MAVLink 2")
    sv.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    sv.add_argument("--imus", type=int, choices=(1, 2, 3), default=3)
    sv.add_argument("--link", default=None, help="serve on a pty and make this path a symlink to it")
    sv.add_argument("--udp-port", type=int, default=14560, help="else UDP on 127.0.0.1 at this port (default 14560)")
    sv.add_argument("--seed", type=int, default=None)
    sv.set_defaults(func=_cmd_simulate_vehicle)

    cap = sub.add_parser("capture", help="record 0xC2 accel/rate records to CSV")
    cap.add_argument("--port", required=True)
    cap.add_argument("--seconds", type=float, required=True)
    cap.add_argument("--baud", type=int, default=115200)
    cap.add_argument("--output", required=True)
    cap.set_defaults(func=_cmd_capture)

    aud = sub.add_parser("audit", help="the audit trail").add_subparsers(dest="audit_command", required=True)
    av = aud.add_parser("verify", help="check the audit hash chain and every approval's signature (exit 0 when "
                                       "intact, 1 naming the first broken entry, 2 when it cannot be checked)")
    av.add_argument("--database")
    av.add_argument("--json", action="store_true", help="print the full report as JSON")
    av.set_defaults(func=_cmd_audit_verify)

    v = sub.add_parser("verify", help="check the signature of an exported calibration file")
    v.add_argument("file")
    v.add_argument("--database")
    v.add_argument("--key", help="public key file (PEM or raw hex)")
    v.set_defaults(func=_cmd_verify)

    _add_worker_parser(sub)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
