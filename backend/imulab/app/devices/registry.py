"""Which station owns which device: a PostgreSQL advisory lock per device, and a row others read.

Ownership is exclusive: a station takes ``pg_try_advisory_lock`` on a key
derived from the device id, on a connection it keeps open for as long as it
owns the device. A second station that asks for the same device id is
refused (with the owner's name); a station that dies (SIGKILL, power, network)
loses its connection, and PostgreSQL releases its locks at once, so a
restarted station (or another host) can take the devices over.

The ``station_devices`` rows (:class:`~.models.StationDevice`) are what API
servers read (``GET /api/devices``): the owner rewrites its devices about
every second (``heartbeat_at`` from the database clock, so hosts' clocks do
not matter); rows older than :data:`STALE_S` are not listed.
"""

from __future__ import annotations

import logging
import threading

import orjson
import sqlalchemy as sa
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.orm import Session

from ..pubsub import libpq_dsn
from .models import StationDevice

log = logging.getLogger("imulab.stations")

#: A device whose station has not refreshed it for this long is not listed (s).
STALE_S = 10.0
#: First half of every advisory-lock key of a device (the second is hashtext(device id)).
LOCK_CLASS = 0x1A3B


class OwnedElsewhere(Exception):
    """Another station holds the device."""

    def __init__(self, device_id: str, owner: str | None):
        self.device_id, self.owner = device_id, owner
        super().__init__(f"device {device_id} is owned by station {owner or '(unknown)'}; give this station "
                         "other device ids (imulab station --name) or stop that station first")


def _jsonable(d: dict) -> dict:
    return orjson.loads(orjson.dumps(d, option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS))


class StationRegistry:
    """The station's side: claim, refresh and release its devices.

    Parameters
    ----------
    url : str
        PostgreSQL URL (SQLAlchemy form).
    factory : sessionmaker
        Sessions for the rows.
    station : str
        This station's name (shown as the owner).
    """

    def __init__(self, url: str, factory, station: str):
        self.dsn = libpq_dsn(url)
        self.factory = factory
        self.station = station
        self._lock = threading.Lock()
        self._conn = None
        self.owned: set[str] = set()

    def _lock_conn(self):
        # psycopg only on PostgreSQL (a station's lock connection): a SQLite workbench never loads it
        import psycopg

        if self._conn is None or self._conn.closed:
            self._conn = psycopg.connect(self.dsn, autocommit=True, application_name=f"imulab-station-{self.station}")
            for device_id in sorted(self.owned):  # a new connection holds no locks: take them again
                if not self._try_lock(device_id):
                    log.error("device %s was taken by another station while the connection was down", device_id)
                    self.owned.discard(device_id)
        return self._conn

    def _try_lock(self, device_id: str) -> bool:
        row = self._conn.execute("SELECT pg_try_advisory_lock(%s, hashtext(%s))", (LOCK_CLASS, device_id)).fetchone()
        return bool(row[0])

    def owner(self, device_id: str) -> str | None:
        with self.factory() as s:
            row = s.get(StationDevice, device_id)
            return row.station if row is not None else None

    def claim(self, device_id: str) -> None:
        """Own ``device_id`` (raises :class:`OwnedElsewhere` when another station does)."""
        with self._lock:
            self._lock_conn()
            if device_id in self.owned:
                return
            if not self._try_lock(device_id):
                raise OwnedElsewhere(device_id, self.owner(device_id))
            self.owned.add(device_id)

    def release(self, device_id: str) -> None:
        with self._lock:
            with self.factory() as s:
                s.execute(sa.delete(StationDevice).where(StationDevice.device_id == device_id,
                                                         StationDevice.station == self.station))
                s.commit()
            if device_id in self.owned and self._conn is not None and not self._conn.closed:
                self._conn.execute("SELECT pg_advisory_unlock(%s, hashtext(%s))", (LOCK_CLASS, device_id))
            self.owned.discard(device_id)

    def refresh(self, devices: list[dict]) -> None:
        """Rewrite the rows of the owned devices among ``devices`` (heartbeat = the database's now())."""
        with self._lock:
            try:
                self._lock_conn()  # a lost lock connection is reopened (and the locks taken again) here
            except Exception as e:
                log.warning("station %s: the ownership connection is down (%s)", self.station, e)
                return
            rows = [d for d in devices if d["id"] in self.owned]
        if not rows:
            return
        with self.factory() as s:
            for d in rows:
                stmt = pg_insert(StationDevice).values(device_id=d["id"], station=self.station, kind=d["kind"],
                                                       info=_jsonable(d), started_at=sa.func.now(),
                                                       heartbeat_at=sa.func.now())
                s.execute(stmt.on_conflict_do_update(
                    index_elements=[StationDevice.device_id],
                    set_={"station": self.station, "kind": d["kind"], "info": stmt.excluded.info,
                          "heartbeat_at": sa.func.now()}))
            s.commit()

    def close(self) -> None:
        """Remove this station's rows and give up its locks."""
        with self._lock:
            try:
                if self.owned:
                    with self.factory() as s:
                        s.execute(sa.delete(StationDevice).where(StationDevice.station == self.station,
                                                                 StationDevice.device_id.in_(self.owned)))
                        s.commit()
            except Exception:
                log.exception("station %s: removing its device rows failed", self.station)
            if self._conn is not None:
                try:
                    self._conn.close()  # releases every advisory lock of the session
                except Exception:
                    pass
                self._conn = None
            self.owned.clear()


def listed(session: Session) -> list[StationDevice]:
    """The devices of every running station (fresh heartbeat), in id order."""
    fresh = StationDevice.heartbeat_at > sa.func.now() - sa.func.make_interval(0, 0, 0, 0, 0, 0, STALE_S)
    return list(session.scalars(sa.select(StationDevice).where(fresh).order_by(StationDevice.device_id)))
