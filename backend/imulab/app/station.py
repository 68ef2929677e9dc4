"""``imulab station``: the process that owns a fixture host's serial ports (docs/multiprocess.md).

With several API processes (``imulab serve --workers N``, replicas behind a
proxy), no API process opens a port. A station, on the host the cables go to,
against the central PostgreSQL database:

* connects its devices (``--imu PORT``, ``--gps PORT``, or ``--simulate``:
  the simulated GX3-25, rate table, GPS and chamber of ``serve --simulate``)
  and owns each exclusively (a PostgreSQL advisory lock per device id,
  :mod:`imulab.app.devices.registry`); a second station asking for the same
  id is refused and exits naming the owner;
* writes its devices to ``station_devices`` every second (what ``GET
  /api/devices`` of every API process lists);
* publishes every sample block, fix and status on ``imulab_live``
  (:mod:`imulab.app.devices.wire`), which any API process relays to its
  WebSocket clients;
* runs the procedures of its IMUs: the same
  :class:`~imulab.app.procedures.engine.ProcedureEngine` and runner threads
  as one process, so captures, checks and transitions are committed here; the
  runners' keys and live hints go out on ``imulab_progress``. Operators'
  actions, committed by any API process, arrive as ``{"op": "procedure"}`` on
  ``imulab_station``; every :data:`RECONCILE_S` the station also compares its
  runners with the rows, so a missed message delays a step by seconds and
  loses nothing;
* answers requests for its devices (disconnect, a chamber setpoint, stop a
  procedure's table).

SIGTERM / SIGINT: the runners stop, a procedure that was capturing goes back
to positioning of its step (the partial capture is dropped; every finished
step is committed), the device rows are removed and the locks released. A
station killed outright (SIGKILL) loses the same and no more: its locks go
with its connection, its rows go stale in :data:`~imulab.app.devices.registry.STALE_S`,
and the next station to start on that host resumes its procedures.
"""

from __future__ import annotations

import logging
import os
import queue
import signal
import socket
import sys
import threading
import time
from types import SimpleNamespace

from sqlalchemy.engine import make_url

from ..core.errors import InputError
from ..devices.errors import DeviceError
from ..devices.manager import DeviceManager
from .config import Settings
from . import models as _tables  # noqa: F401  (every table, so foreign keys such as audit_events.user_id resolve)
from .db import current_revision, head_revision, make_engine, make_sessionmaker
from .devices import wire
from .devices.registry import OwnedElsewhere, StationRegistry
from .devices.relay import reply_messages
from .devices.service import check_port
from .devices.service import connect_simulated_vehicle as connect_vehicle
from .procedures import repository, service
from .procedures.engine import ProcedureEngine
from .procedures.models import ACTIVE_STATES
from .procedures.handback import hand_back
from .pubsub import PgBus
from .recordings.recorder import Recorder
from .vehicles import relay as vehicles_relay

log = logging.getLogger("imulab.station")

#: Seconds between the station's comparisons of its runners with the procedure rows.
RECONCILE_S = 2.0
#: Seconds between rewrites of the device rows (heartbeat).
HEARTBEAT_S = 1.0
#: Fewest seconds between two live hints of one procedure on the channel.
LIVE_S = 0.2


class Station:
    """The station's parts, started by :meth:`start` and stopped by :meth:`stop` (usable in tests).

    Parameters
    ----------
    database : str
        PostgreSQL URL.
    name : str
        This station's name (owner shown in ``station_devices``).
    id_prefix : str
        Put before the device ids it generates (several stations: several prefixes).
    """

    def __init__(self, database: str, *, name: str, id_prefix: str = ""):
        self.database = database
        self.name = name
        self.engine = make_engine(database)
        self.factory = make_sessionmaker(self.engine)
        self.bus = PgBus(database)
        self.devices = DeviceManager(id_prefix=id_prefix)
        self.registry = StationRegistry(database, self.factory, name)
        self.state = SimpleNamespace(devices=self.devices)
        self.recorder = Recorder(self.factory, self.devices)
        self.procedures = ProcedureEngine(SimpleNamespace(state=self.state), self.factory)
        self.procedures.on_key = self._on_key
        self.procedures.on_live = self._on_live
        self._stop = threading.Event()
        self._commands: queue.Queue = queue.Queue()
        self._live_lock = threading.Lock()
        self._live_pending: dict[int, dict] = {}
        self._live_sent: dict[int, float] = {}
        self._threads: list[threading.Thread] = []
        self._subs = []

    # ---------------------------------------------------------------- devices
    def connect_simulated(self, *, seed: int | None, chamber_speed: float = 1.0, imus: int = 1) -> list[dict]:
        devs = self.devices.connect_simulated(seed=seed, rate_hz=200.0, chamber_speed=chamber_speed, imus=imus)
        self.connect_simulated_vehicle(seed)
        return devs

    def connect_simulated_vehicle(self, seed: int | None) -> None:
        """``serve --simulate``'s flight controller too (IMULAB_SIMULATE_AUTOPILOT: px4, ardupilot or none)."""
        connect_vehicle(self.devices, seed, device_id=f"{self.devices.id_prefix}vehicle-1")

    def connect(self, port: str, kind: str, **kw) -> dict:
        check_port(port)
        return self.devices.connect(port, kind=kind, **kw)

    def _claim_all(self) -> None:
        """Own every connected device (OwnedElsewhere when another station has one of them)."""
        for d in self.devices.devices():
            self.registry.claim(d["id"])
        self.registry.refresh(self.devices.devices())

    def _publish_streams(self) -> None:
        """One publisher thread per IMU / GPS: its blocks from a bounded queue onto ``imulab_live``."""
        for d in self.devices.devices():
            if d["kind"] not in ("imu", "gps"):
                continue
            sub = self.devices.subscribe_queue(d["id"], maxsize=400)  # ~10 s; live data is for display
            self._subs.append(sub)

            def pump(did=d["id"], kind=d["kind"], q=sub.queue):
                while not self._stop.is_set():
                    try:
                        item = q.get(timeout=0.5)
                    except queue.Empty:
                        continue
                    msgs = wire.block_messages(did, item) if kind == "imu" else [wire.fixes_message(did, item)]
                    for m in msgs:
                        self.bus.publish("imulab_live", m)

            self._spawn(pump, f"publish-{d['id']}")
        self._subs.append(self.devices.add_status_listener(
            lambda did, status, message: self.bus.publish("imulab_live", {"type": "status", "device": did,
                                                                          "status": status, "message": message})))

    # ---------------------------------------------------------------- procedures
    def _on_key(self, pid: int, key: tuple) -> None:
        self.bus.publish("imulab_progress", {"type": "key", "id": pid, "key": list(key)})

    def _on_live(self, pid: int, live: dict) -> None:
        with self._live_lock:
            self._live_pending[pid] = live

    def _live_pump(self) -> None:
        while not self._stop.wait(LIVE_S / 2):
            now = time.monotonic()
            with self._live_lock:
                due = {p: v for p, v in self._live_pending.items() if now - self._live_sent.get(p, 0.0) >= LIVE_S}
                for p in due:
                    del self._live_pending[p]
                    self._live_sent[p] = now
            for p, live in due.items():
                self.bus.publish("imulab_progress", {"type": "live", "id": p, "live": live})

    def _owns(self, proc) -> bool:
        return proc.imu_device in self.registry.owned

    def sync(self, pid: int, place: bool = False) -> None:
        """Bring the runner of procedure ``pid`` in line with its row (if this station owns its IMU)."""
        with self.procedures.lock(pid), self.factory() as s:
            proc = repository.get(s, pid)
            if proc is None or not self._owns(proc):
                return
            key = (proc.state, proc.step_index, proc.attempt)
            have = self.procedures.runner_key(pid)
            if proc.state in ACTIVE_STATES:
                if have == key and not place:
                    return
                # Positioning is entered with a placement in one process too (service._act).
                self.procedures.notify(proc, place=place or (have != key and proc.state == "positioning"))
            elif pid in self.procedures.runner_ids():
                self.procedures.notify(proc)
                self.procedures.release(proc)

    def _resume(self) -> None:
        with self.factory() as s:
            ids = [p.id for p in repository.listing(s, active=True, limit=10_000) if self._owns(p)]
        for pid in ids:
            try:
                service.resume_on_start(self.factory, self.procedures, pid)
            except Exception:
                log.exception("resuming procedure %s failed", pid)
        if ids:
            log.info("resumed %d procedure(s): %s", len(ids), ", ".join(map(str, ids)))

    def _reconcile_loop(self) -> None:
        while not self._stop.wait(RECONCILE_S):
            try:
                with self.factory() as s:
                    active = {p.id for p in repository.listing(s, active=True, limit=10_000) if self._owns(p)}
                for pid in sorted(active | set(self.procedures.runner_ids())):
                    self.sync(pid)
            except Exception:
                log.exception("comparing the runners with the database failed")

    # ---------------------------------------------------------------- requests from the API servers
    def _on_command(self, msg: dict) -> None:
        self._commands.put(msg)  # never block the listener thread

    def _command_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._commands.get(timeout=0.5)
            except queue.Empty:
                continue
            try:
                self._handle(msg)
            except Exception:
                log.exception("request %r failed", msg)

    def _handle(self, msg: dict) -> None:
        op = msg.get("op")
        if op == "procedure":
            self.sync(int(msg["id"]), bool(msg.get("place")))
        elif op == "release":
            with self.factory() as s:
                proc = repository.get(s, int(msg["id"]))
            owned = self.registry.owned
            if proc is not None and (proc.table_device in owned or proc.chamber_device in owned):
                self.procedures.release(proc)  # a thermal run's chamber goes to its end temperature
        elif op == "call" and msg.get("device") in self.registry.owned:
            # In a thread of its own: stopping a recording waits for its last chunk.
            threading.Thread(target=self._reply, args=(msg,), name="station-call", daemon=True).start()

    def _reply(self, msg: dict) -> None:
        name, did, args = msg.get("name"), msg["device"], msg.get("args") or {}
        out = {"type": "reply", "request": msg.get("request"), "ok": True, "result": {}}
        try:
            if name == "device.disconnect":
                self.devices.disconnect(did)
                self.registry.release(did)
            elif name == "recording.start":
                self.recorder.start(int(args["recording"]), did, int(args["target"]))
            elif name == "recording.stop":
                out["result"] = {"stopped": self.recorder.stop(int(args["recording"]), str(args["reason"]),
                                                               str(args.get("status") or "complete"),
                                                               float(args.get("wait_s") or 10.0))}
            elif name == "chamber.setpoint":
                self.devices.chamber(did).set_setpoint(float(args["setpoint_c"]), args.get("ramp_c_min"))
                self.registry.refresh(self.devices.devices())
            elif name == "chamber.limits":  # a thermal procedure created by an API server checks its plan
                drv = self.devices.chamber(did)
                out["result"] = {"min_c": float(drv.min_c), "max_c": float(drv.max_c),
                                 "max_ramp_c_min": float(drv.max_ramp_c_min),
                                 "speed": float(getattr(drv, "speed", 1.0) or 1.0)}
            elif name.startswith("vehicle."):  # parameters, apply: the link is here (app/vehicles/relay.py)
                out["result"] = vehicles_relay.answer(self.factory, self.devices, name, did, args)
            else:
                out = {**out, "ok": False, "error": f"the station does not know the request {name!r}"}
        except DeviceError as e:
            out = {**out, "ok": False, "error": e.message}
        except (KeyError, ValueError) as e:
            out = {**out, "ok": False, "error": str(e)}
        for m in reply_messages(out):  # a vehicle's parameter list is longer than one NOTIFY
            self.bus.publish("imulab_progress", m)

    # ---------------------------------------------------------------- lifecycle
    def _spawn(self, target, name: str) -> None:
        t = threading.Thread(target=target, name=name, daemon=True)
        t.start()
        self._threads.append(t)

    def _heartbeat_loop(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            try:
                self.registry.refresh(self.devices.devices())
            except Exception:
                log.exception("writing the device rows failed")

    def start(self) -> "Station":
        """Claim the connected devices, then publish, listen, resume and reconcile."""
        self.bus.start()
        if not self.bus.connected:
            raise RuntimeError("the station cannot listen on PostgreSQL (LISTEN/NOTIFY); is the database up?")
        self._claim_all()
        self._publish_streams()
        self._subs.append(SimpleNamespace(close=self.bus.subscribe("imulab_station", self._on_command)))
        for target, name in ((self._command_loop, "station-commands"), (self._heartbeat_loop, "station-heartbeat"),
                             (self._live_pump, "station-live"), (self._reconcile_loop, "station-reconcile")):
            self._spawn(target, name)
        self.recorder.recover(only_devices=set(self.registry.owned))
        self._resume()
        return self

    def stop(self) -> None:
        """Hand back: runners stop, capturing/positioning procedures wait at positioning, devices released."""
        self._stop.set()
        running = self.procedures.runner_ids()
        self.procedures.shutdown()  # first: no runner moves a procedure on after it was handed back
        self._hand_back(running)
        self.recorder.shutdown(reason=f"the station {self.name} stopped while recording")
        for sub in self._subs:
            try:
                sub.close()
            except Exception:
                pass
        for t in self._threads:
            t.join(2.0)
        self.registry.close()
        self.devices.shutdown()
        self.bus.close()
        self.engine.dispose()

    def _hand_back(self, ids) -> None:
        hand_back(self.procedures, self.factory, ids, action="station-stop",
                  message=f"The station {self.name} stopped during the capture; it starts again when the station "
                          "is back.",
                  notify=lambda proc: self.bus.publish("imulab_progress", {
                      "type": "key", "id": proc.id, "key": [proc.state, proc.step_index, proc.attempt]}))


def run_station(*, database: str, name: str | None, simulate: bool, imus: list[str], gps: list[str],
                seed: int | None, chamber_speed: float | None, id_prefix: str | None, simulated_imus: int = 1) -> int:
    """``imulab station`` (the CLI); runs until SIGTERM / SIGINT. Exit 2 on a refusal (with the reason)."""
    if make_url(database).get_backend_name() != "postgresql":
        print("imulab station needs PostgreSQL (--database postgresql+psycopg://...): it shares the devices with "
              "the API servers through the database's LISTEN/NOTIFY, which SQLite does not have. With SQLite, "
              "'imulab serve --simulate' runs the devices inside the one server process.", file=sys.stderr)
        return 2
    if not (simulate or imus or gps):
        print("nothing to own: give --simulate, --imu PORT or --gps PORT", file=sys.stderr)
        return 2
    probe = make_engine(database)
    try:
        current, head = current_revision(probe), head_revision()
    except Exception as e:
        print(f"imulab station: cannot reach the database ({type(e).__name__}: {e})", file=sys.stderr)
        return 2
    finally:
        probe.dispose()
    if current != head:
        print(f"imulab station: the database schema is at {current or 'nothing'}, not {head}; run "
              "'imulab db upgrade' (or start an API server, which applies the migrations) first", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(process)d %(levelname)s %(name)s: %(message)s")
    defaults = Settings(database_url=database)
    seed = defaults.simulate_seed if seed is None else seed
    chamber_speed = defaults.simulate_chamber_speed if chamber_speed is None else chamber_speed
    name = name or f"{socket.gethostname()}-{os.getpid()}"
    station = Station(database, name=name, id_prefix=id_prefix if id_prefix is not None else "")
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        if simulate:
            station.connect_simulated(seed=seed, chamber_speed=chamber_speed, imus=simulated_imus)
        for port in imus:
            station.connect(port, "imu", rate_hz=200.0)
        for port in gps:
            station.connect(port, "gps")
        station.start()
    except OwnedElsewhere as e:
        print(f"imulab station {name}: {e}", file=sys.stderr)
        station.stop()
        return 2
    except (DeviceError, InputError, RuntimeError) as e:
        print(f"imulab station {name}: {getattr(e, 'message', e)}", file=sys.stderr)
        station.stop()
        return 2
    ids = ", ".join(f"{d['id']} ({d['model']})" for d in station.devices.devices())
    print(f"imulab station {name}: owns {ids}; database {make_url(database).render_as_string()}", file=sys.stderr,
          flush=True)
    stop.wait()
    print(f"imulab station {name}: stopping (procedures handed back)", file=sys.stderr, flush=True)
    station.stop()
    return 0
