"""One pub/sub channel between the processes of a workbench: PostgreSQL LISTEN/NOTIFY.

What crosses processes (docs/multiprocess.md): a station's live device data
and statuses, procedure progress (state changes and the live hints), and the
API servers' requests to a station (a procedure changed, stop a table, set a
chamber, disconnect a device). Every message is a small JSON object on one of
a few channels (:data:`CHANNELS`).

Why LISTEN/NOTIFY and not Redis: the workbench already needs PostgreSQL to
run more than one process, and NOTIFY needs nothing else to install, secure,
back up or monitor on a lab server; a notification sent inside a transaction
is delivered only if it commits; the rates are small (an IMU's blocks, ~40
messages a second of < 2 KB; procedure changes a few a second), far below
what one PostgreSQL delivers (tens of thousands a second). Its limits, and
what we do about them: a payload is at most 8000 bytes (the live encoder
splits larger blocks, :mod:`imulab.app.devices.wire`); a listener that is
disconnected misses what was sent meanwhile, so nothing that must not be lost
travels only here: procedure state is in the database and the station
reconciles against it every couple of seconds; live samples are for display
(recordings and captures are written by the station itself).

:class:`LocalBus` is the same interface inside one process (SQLite, tests,
``imulab serve --simulate`` with its embedded station).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable

import orjson
from sqlalchemy.engine import make_url

log = logging.getLogger("imulab.pubsub")

#: live: device data and statuses (station -> API); progress: procedure keys and live hints
#: (station or API -> API); station: requests to the stations (API -> station).
CHANNELS = ("imulab_live", "imulab_progress", "imulab_station")
#: PostgreSQL's limit on a NOTIFY payload is 8000 bytes; stay below it.
MAX_PAYLOAD = 7900


class _Subscribers:
    def __init__(self):
        self._lock = threading.Lock()
        self._subs: dict[str, list[Callable[[dict], None]]] = {}

    def add(self, channel: str, cb: Callable[[dict], None]) -> Callable[[], None]:
        with self._lock:
            self._subs.setdefault(channel, []).append(cb)

        def remove():
            with self._lock:
                lst = self._subs.get(channel, [])
                if cb in lst:
                    lst.remove(cb)

        return remove

    def emit(self, channel: str, msg: dict) -> None:
        with self._lock:
            subs = list(self._subs.get(channel, ()))
        for cb in subs:
            try:
                cb(msg)
            except Exception:  # one subscriber's bug must not stop the channel
                log.exception("subscriber of %s failed", channel)


class LocalBus:
    """The bus inside one process: ``publish`` calls the subscribers at once, in the caller's thread."""

    kind = "local"

    def __init__(self):
        self._subs = _Subscribers()

    @property
    def connected(self) -> bool:
        return True

    def publish(self, channel: str, msg: dict) -> bool:
        self._subs.emit(channel, msg)
        return True

    def subscribe(self, channel: str, cb: Callable[[dict], None]) -> Callable[[], None]:
        return self._subs.add(channel, cb)

    def start(self) -> "LocalBus":
        return self

    def close(self) -> None:
        pass


def libpq_dsn(url: str) -> str:
    """A libpq connection string from a SQLAlchemy URL (``postgresql+psycopg://`` -> ``postgresql://``)."""
    return make_url(url).set(drivername="postgresql").render_as_string(hide_password=False)


class PgBus:
    """LISTEN/NOTIFY on PostgreSQL (psycopg 3), one listening connection and one sending connection.

    Subscribers are called in the listener thread, in the order the
    notifications were committed: keep them short (hand over to a queue or an
    event loop). A lost connection is reopened every ``retry_s``; ``connected``
    says whether the listener is up (readiness, ``/api/ready``).

    Parameters
    ----------
    url : str
        The database URL (SQLAlchemy form).
    channels : sequence of str
        What to LISTEN to (default all of :data:`CHANNELS`).
    """

    kind = "postgresql"

    def __init__(self, url: str, channels=CHANNELS, *, retry_s: float = 1.0):
        self.dsn = libpq_dsn(url)
        self.channels = tuple(channels)
        self.retry_s = float(retry_s)
        self._subs = _Subscribers()
        self._send_lock = threading.Lock()
        self._send_conn = None
        self._listen_conn = None
        self._stop = threading.Event()
        self._up = threading.Event()
        self._thread: threading.Thread | None = None
        self.sent = 0
        self.received = 0
        self.failed_sends = 0

    @property
    def connected(self) -> bool:
        return self._up.is_set()

    def start(self, wait_s: float = 10.0) -> "PgBus":
        if self._thread is None:
            self._thread = threading.Thread(target=self._listen, name="pubsub-listen", daemon=True)
            self._thread.start()
            self._up.wait(wait_s)
        return self

    def subscribe(self, channel: str, cb: Callable[[dict], None]) -> Callable[[], None]:
        return self._subs.add(channel, cb)

    def publish(self, channel: str, msg: dict) -> bool:
        """Send ``msg`` (JSON) now, outside any transaction; False (logged) when it could not be sent."""
        payload = orjson.dumps(msg, option=orjson.OPT_SERIALIZE_NUMPY).decode()
        if len(payload.encode()) > MAX_PAYLOAD:
            log.error("message on %s of %d bytes is over the NOTIFY limit; not sent", channel, len(payload))
            return False
        # psycopg (~0.2 s to load) only once a bus talks to PostgreSQL: a SQLite workbench never loads it
        import psycopg

        with self._send_lock:
            for attempt in (1, 2):
                try:
                    if self._send_conn is None or self._send_conn.closed:
                        self._send_conn = psycopg.connect(self.dsn, autocommit=True,
                                                          application_name="imulab-pubsub-send")
                    self._send_conn.execute("SELECT pg_notify(%s, %s)", (channel, payload))
                    self.sent += 1
                    return True
                except psycopg.Error as e:
                    self._close_send()
                    if attempt == 2:
                        self.failed_sends += 1
                        log.warning("publishing on %s failed: %s", channel, e)
        return False

    def _close_send(self):
        try:
            if self._send_conn is not None:
                self._send_conn.close()
        except Exception:
            pass
        self._send_conn = None

    def _listen(self):
        # psycopg only on PostgreSQL (see publish)
        import psycopg

        while not self._stop.is_set():
            try:
                conn = psycopg.connect(self.dsn, autocommit=True, application_name="imulab-pubsub-listen")
            except psycopg.Error as e:
                log.warning("pub/sub: cannot connect to PostgreSQL (%s); retrying", e)
                self._stop.wait(self.retry_s)
                continue
            self._listen_conn = conn
            try:
                for ch in self.channels:
                    conn.execute(f"LISTEN {ch}")
                self._up.set()
                log.info("pub/sub: listening on %s", ", ".join(self.channels))
                while not self._stop.is_set():
                    for n in conn.notifies(timeout=0.5):
                        self.received += 1
                        try:
                            msg = orjson.loads(n.payload)
                        except orjson.JSONDecodeError:
                            log.warning("pub/sub: a message on %s is not JSON; ignored", n.channel)
                            continue
                        self._subs.emit(n.channel, msg)
                        if self._stop.is_set():
                            break
            except psycopg.Error as e:
                if not self._stop.is_set():
                    log.warning("pub/sub: the listening connection was lost (%s); reconnecting", e)
            finally:
                self._up.clear()
                self._listen_conn = None
                try:
                    conn.close()
                except Exception:
                    pass
            if not self._stop.is_set():
                time.sleep(self.retry_s)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(3.0)
            self._thread = None
        with self._send_lock:
            self._close_send()


def make_bus(url: str):
    """:class:`PgBus` for a PostgreSQL URL, :class:`LocalBus` otherwise (not started)."""
    if make_url(url).get_backend_name() == "postgresql":
        return PgBus(url)
    return LocalBus()
