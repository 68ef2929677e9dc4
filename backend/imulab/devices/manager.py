"""Device manager: what the app uses to connect, list, stream and reconnect devices.

Free of FastAPI and SQLAlchemy: the app adapts it. Each IMU gets a reader
thread (:class:`ImuStream`) running the real :class:`~imulab.devices.gx3.GX3Driver`
(also for simulated units, which sit on a pty): it connects, configures,
polls the temperature, runs calls and reconnects by itself when the port
disappears and comes back. While a unit streams, the process's one port
selector thread (:mod:`.serialio`) reads every unit's port each 10 ms tick,
and its one dispatch thread then decodes each port's bytes with the
vectorised decoder and delivers the :class:`~imulab.devices.gx3.SampleBlock` s
to subscribers, all units of a tick at once (one wake-up of an event loop
per tick, :func:`.hub.batched`). Status changes go to status
listeners. Each GPS gets an :class:`GpsStream` delivering lists of
:class:`~imulab.devices.nmea.GpsFix`.

Subscriber callbacks run in the port dispatch thread (or the reader thread):
keep them short (append to a queue, :func:`.hub.call_soon` into an event loop).
:meth:`DeviceManager.subscribe_queue` does that for you.

Device dicts (``GET /api/devices``): ``id``, ``kind`` ("imu", "rate-table",
"gps"), ``model``, ``simulated``, ``status``, ``port``, ``message`` and per
kind ``serial``/``firmware``/``rate_hz``/``stats`` (IMU), ``state`` (table),
``last_fix``/``counts`` (GPS); a simulated IMU adds ``truth`` {``accel``
{``bias``, ``matrix``, ...}, ``gyro`` {...}}.
"""

from __future__ import annotations

import collections
import itertools
import logging
import os
import queue
import shutil
import tempfile
import threading
import time
from concurrent.futures import Future
from typing import Callable

from ..core.errors import InputError
from . import gx3
from .chamber import SimulatedChamber
from .errors import DeviceDisconnected, DeviceError, DeviceTimeout, PortNotFound
from .hub import Hub, StatusMixin
from .nmea import GpsFix, NmeaReader, SimulatedGps
from .ratetable import RateTable, SimulatedRateTable
from .simulators import SimHost, SimulatedGX3

__all__ = ["DeviceManager", "ImuStream", "GpsStream", "Subscription", "STATUSES"]

log = logging.getLogger(__name__)

#: Device statuses. "disconnected": the port is gone, retrying; "error": the port
#: answers wrongly (timeout, baud, model), retrying more slowly; "stopped": closed.
#: IMU reading granularity (s) of a port without a descriptor (read in its stream's thread). A port with one
#: is read by the process's port selector every serialio._Selector.TICK_S (10 ms) and its block handed out
#: in the same tick.
BLOCK_S = 0.025
STATUSES = ("connecting", "streaming", "disconnected", "error", "stopped", "ready")


class Subscription:
    """Handle returned by ``subscribe*``; ``close()`` unsubscribes. ``queue`` for queue subscriptions."""

    def __init__(self, unsubscribe: Callable[[], None], q: queue.Queue | None = None):
        self._unsubscribe = unsubscribe
        self.queue = q
        self.dropped = 0

    def close(self):
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _Worker(StatusMixin):
    """Common thread, status and call machinery of the streams."""

    kind = "device"

    def __init__(self, port: str, *, reconnect_s: float = 0.5, on_status=None):
        self.port = port
        self.reconnect_s = float(reconnect_s)
        self.status = "connecting"
        self.message = ""
        self.reconnects = 0
        self.connected_once = False
        self.blocks = Hub()
        self.status_hub = Hub()
        if on_status is not None:
            self.status_hub.add(on_status)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._calls: queue.Queue = queue.Queue()
        self._wake = threading.Event()  # a call queued, a stop, a failure seen by the dispatch thread
        self._status_cv = threading.Condition()

    def start(self):
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name=f"{self.kind}-{self.port}", daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout: float = 3.0):
        self._stop.set()
        self._wake.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)
        # A reader still inside a read (a starved host) closes the port itself when the read
        # returns (the end of _run): closing it under its feet crashed the thread.
        if thread is None or thread is threading.current_thread() or not thread.is_alive():
            self._close()
        self._set_status("stopped", "closed")

    def _try_connect(self) -> bool:
        """One connection attempt; on failure report it and wait before the next (the port may come back)."""
        try:
            self.connect_once()
            return True
        except (PortNotFound, DeviceDisconnected) as e:
            self._set_status("disconnected", e.message)
            self._sleep(self.reconnect_s)
        except DeviceError as e:
            self._set_status("error", e.message)
            self._sleep(4 * self.reconnect_s)
        except Exception as e:  # unexpected: report, keep trying
            log.exception("%s connect failed", self.port)
            self._set_status("error", f"{self.port}: {e}")
            self._sleep(4 * self.reconnect_s)
        return False

    def _sleep(self, s: float):
        self._stop.wait(s)

    def _run(self):  # pragma: no cover - overridden
        raise NotImplementedError

    def _close(self):  # pragma: no cover - overridden
        pass


class _Ask:
    """A command sent inside the stream by the dispatch thread; ``done`` is set when its reply is found."""

    def __init__(self, command: bytes, reply: int):
        self.command, self.reply = command, reply
        self.sent = False
        self.result = None
        self.done = threading.Event()


class ImuStream(_Worker):
    """One 3DM-GX3-25: connect, configure, stream 0xC2, reconnect; SampleBlocks to subscribers.

    Parameters
    ----------
    port : str
    baud : int
    rate_hz : float or None
        Output rate to set on every (re)connect; None keeps the unit's setting.
    window : int or None
        Onboard filter window to set (None keeps it).
    block_s : float
        Reading granularity: a block holds the records decoded within about block_s, so a record waits
        up to block_s in the reader (25 ms: five records at 200 Hz; see BLOCK_S).
    reconnect_s : float
        Delay between reconnect attempts while the port is gone.
    temperature_hz : float
        How often the 0xD1 temperatures are polled alongside the stream (0 = never).
    """

    kind = "imu"

    def __init__(self, port: str, *, baud: int = 115200, rate_hz: float | None = 200.0, window: int | None = None,
                 timeout: float = 0.5, block_s: float = BLOCK_S, reconnect_s: float = 0.5,
                 expected_model: str | None = gx3.GX3Driver.MODEL, on_status=None, temperature_hz: float = 1.0):
        super().__init__(port, reconnect_s=reconnect_s, on_status=on_status)
        self.temperature_hz = float(temperature_hz)
        #: Latest 0xD1 reading (``GX3Driver.read_temperature`` plus ``host_time``), None before the first.
        self.temperature: dict | None = None
        #: (host monotonic time, inertial-sensor temperature C) of recent readings.
        self.temperature_history: collections.deque = collections.deque(maxlen=100_000)
        self._next_temperature = 0.0
        self._temperature_failures = 0
        self.baud = baud
        self.rate_hz = rate_hz
        self.window = window
        self.timeout = timeout
        self.block_s = block_s
        self.expected_model = expected_model
        self.driver: gx3.GX3Driver | None = None
        self.info: gx3.DeviceInfo | None = None
        self.settings: gx3.SamplingSettings | None = None
        self.decoder = gx3.SampleDecoder()
        self.discarded_bytes = 0
        self.stalls = 0
        self.last_block_time = 0.0
        #: time.time() at which the port pump received the newest bytes of the block being emitted (0: no pump).
        self.rx_time = 0.0
        self._fault: DeviceError | None = None  # the dispatch thread's news of a failed port
        self._ask: _Ask | None = None  # a command for the dispatch thread to send inside the stream

    # ---------------------------------------------------------------- connect
    def connect_once(self):
        """Connect, identify, configure and start streaming in the calling thread (raises DeviceError)."""
        if self.status not in ("disconnected", "error"):  # retries keep the reason visible
            self._set_status("connecting", f"opening {self.port}")
        drv = gx3.connect(self.port, self.baud, timeout=self.timeout, expected_model=self.expected_model)
        swapped = ""
        if self.info is not None and drv.info.serial != self.info.serial:
            # Another unit on the same port: its data must not continue the old clock.
            swapped = f"; a different unit (serial {drv.info.serial}, was {self.info.serial})"
            self.decoder = gx3.SampleDecoder()
        try:
            if self.rate_hz is not None or self.window is not None:
                self.settings = drv.set_sampling(rate_hz=self.rate_hz, window=self.window)
            else:
                self.settings = drv.read_settings()
            drv.start_streaming(0xC2, decoder=self.decoder)
        except BaseException:
            drv.close()
            raise
        self.driver, self.info = drv, drv.info
        if self.connected_once:
            self.reconnects += 1
        self.connected_once = True
        self._set_status("streaming", f"{self.settings.rate_hz:g} Hz on {self.port}{swapped}")

    def _close(self):
        if self.driver is not None:
            self.driver.close()
            self.driver = None

    def subscribe(self, callback: Callable[[gx3.SampleBlock], None]) -> Subscription:
        return Subscription(self.blocks.add(lambda b: callback(b)))

    def call(self, fn: Callable[[gx3.GX3Driver], object], timeout: float = 10.0):
        """Run ``fn(driver)`` in the reader thread with streaming paused; returns its result."""
        fut: Future = Future()
        if self._thread is None:
            raise DeviceError(self.port, f"{self.port} is not running")
        self._calls.put((fn, fut))
        self._wake.set()
        return fut.result(timeout)

    # ---------------------------------------------------------------- thread
    def _run(self):
        while not self._stop.is_set():
            if self.driver is None and not self._try_connect():
                continue
            try:
                self._serve_calls()
                self._poll_temperature()
                if self.driver.port_pump is not None:
                    self._watch()
                else:  # no descriptor (a pyserial URL): read and decode in this thread
                    self._emit(self.driver.read_samples(self.block_s))
            except DeviceDisconnected as e:
                self._close()
                self._set_status("disconnected", e.message)
                continue
            except DeviceTimeout as e:
                # Silence on an open port: nudge the unit back into continuous mode
                # without closing (closing would flush the bytes in flight).
                log.warning("%s; re-sending the continuous-mode command", e.message)
                self.stalls += 1
                try:
                    self.driver.start_streaming(0xC2, decoder=self.decoder)
                except DeviceDisconnected as e2:
                    self._close()
                    self._set_status("disconnected", e2.message)
                except DeviceError as e2:
                    self._close()
                    self._set_status("error", f"{e.message}; {e2.message}")
                    self._sleep(self.reconnect_s)
                continue
            except DeviceError as e:  # garbled (baud) or rejected: reopen from scratch
                self._close()
                self._set_status("error", e.message)
                self._sleep(self.reconnect_s)
                continue
        self._close()

    def _emit(self, block):
        if block is not None and len(block):
            self.discarded_bytes += block.discarded_bytes
            self.last_block_time = time.monotonic()
            self.blocks.emit(block)

    def _watch(self):
        """While streaming, the port dispatch thread decodes and emits (:meth:`_consume`, once per tick);
        this thread waits for a call, the temperature poll, a stop, a failed port or a stall, and raises the
        last two as the reading loop did (the blocks before a failure were emitted before it is raised)."""
        drv = self.driver
        pump = drv.port_pump
        self._fault = None
        self._emit(drv.feed_stream(b""))  # stream records kept by the last command
        pump.attach(self._consume)
        try:
            while not self._stop.is_set() and self._calls.empty() and self._fault is None:
                left = self._next_temperature - time.monotonic() if self.temperature_hz > 0 else 0.5
                if left <= 0:
                    self._poll_temperature(in_stream=True)
                    continue
                self._wake.wait(min(left, 0.5))
                self._wake.clear()
                if self._fault is None and not pump.waiting:  # bytes not handed over yet: the host lags, not the unit
                    drv.check_stall()
        finally:
            pump.detach()  # returns once a consumer call under way has finished: the driver is this thread's
        if self._fault is not None:
            raise self._fault

    def _consume(self, data: bytes | None, rx):
        """In the port dispatch thread: decode the bytes handed over and emit the block; ``data`` None: the
        port failed (``rx`` the error), told to the reader thread."""
        drv = self.driver
        try:
            if data is None:
                raise DeviceDisconnected(self.port, f"port {self.port} disappeared ({rx}); the cable was "
                                         "probably pulled; plug it back in")
            ask = self._ask
            if ask is not None and not ask.sent:
                ask.sent = True
                drv.ask_in_stream(ask.command, ask.reply)
            elif ask is None and len(drv.parser.kinds) > 1:  # an ask given up: the stream alone again
                drv.parser.kinds = {drv.streaming}
            block = drv.feed_stream(data)
            if ask is not None and ask.sent and (r := drv.take_reply(ask.reply)) is not None:
                ask.result = r
                ask.done.set()
        except DeviceError as e:
            self._fault = e
            self._wake.set()
            return
        self.rx_time = rx  # for the latency budget (bench/live.py)
        self._emit(block)

    def _temperature_in_stream(self) -> dict:
        """0xD1 asked and answered inside the stream (the dispatch thread writes it and picks the reply out
        of the bytes it decodes): the stream's records flow on meanwhile instead of waiting for the reply."""
        ask = _Ask(gx3.cmd_temperatures(), 0xD1)
        self._ask = ask
        try:
            if not ask.done.wait(self.timeout):
                raise DeviceTimeout(self.port, f"no reply from {self.port} to the temperature poll within "
                                    f"{self.timeout:g} s")
        finally:
            self._ask = None
        return gx3.temperature_reading(ask.result)

    def _poll_temperature(self, in_stream: bool = False):
        """0xD1 at ``temperature_hz`` (``in_stream``: while the dispatch thread decodes the stream, else
        between stream reads); a unit that does not answer is asked less often."""
        if self.temperature_hz <= 0:
            return
        now = time.monotonic()
        if now < self._next_temperature:
            return
        self._next_temperature = now + 1.0 / self.temperature_hz
        try:
            r = self._temperature_in_stream() if in_stream else self.driver.read_temperature()
        except DeviceTimeout:
            self._temperature_failures += 1
            if self._temperature_failures == 3:
                log.warning("%s: no reply to the temperature poll while streaming; asking less often", self.port)
            self._next_temperature = now + min(30.0, 2.0 ** self._temperature_failures)
            return
        self._temperature_failures = 0
        r["host_time"] = now
        self.temperature = r
        self.temperature_history.append((now, r["imu_c"]))

    def _serve_calls(self):
        while not self._calls.empty():
            fn, fut = self._calls.get_nowait()
            drv = self.driver
            try:
                drv.stop_streaming()
                fut.set_result(fn(drv))
            except BaseException as e:
                fut.set_exception(e)
            finally:
                if drv.settings is not None:
                    self.settings = drv.settings
                drv.start_streaming(0xC2, decoder=self.decoder)

    def to_dict(self) -> dict:
        d = self.decoder
        s = self.settings
        return {"port": self.port, "status": self.status, "message": self.message,
                "model": self.info.model if self.info else gx3.GX3Driver.MODEL,
                "serial": self.info.serial if self.info else None,
                "firmware": self.info.firmware_version if self.info else None,
                "rate_hz": s.rate_hz if s else self.rate_hz,
                "settings": s.to_dict() if s else None, "baud": self.baud,
                "temperature_c": self.temperature["imu_c"] if self.temperature else None,
                "stats": {"records": d.count, "gaps": d.gaps, "missing": d.missing, "restarts": d.restarts,
                          "discarded_bytes": self.discarded_bytes, "reconnects": self.reconnects,
                          "stalls": self.stalls}}


class GpsStream(_Worker):
    """One NMEA GPS on a serial port: fixes (lists of GpsFix) to subscribers, reconnects."""

    kind = "gps"

    def __init__(self, port: str, *, baud: int = 9600, block_s: float = 0.1, reconnect_s: float = 0.5,
                 on_status=None):
        super().__init__(port, reconnect_s=reconnect_s, on_status=on_status)
        self.baud = baud
        self.block_s = block_s
        self.reader: NmeaReader | None = None
        self.last_fix: GpsFix | None = None
        self._counts = None

    def connect_once(self):
        if self.status not in ("disconnected", "error"):
            self._set_status("connecting", f"opening {self.port}")
        r = NmeaReader(self.port, self.baud)
        if self._counts is not None:
            r.decoder.counts = self._counts
        r.open()
        self._counts = r.decoder.counts
        self.reader = r
        if self.connected_once:
            self.reconnects += 1
        self.connected_once = True
        self._set_status("streaming", f"NMEA at {self.baud} baud on {self.port}")

    def _close(self):
        if self.reader is not None:
            self.reader.close()
            self.reader = None

    def _run(self):
        while not self._stop.is_set():
            if self.reader is None and not self._try_connect():
                continue
            try:
                fixes = self.reader.read_fixes(self.block_s)
            except DeviceDisconnected as e:
                self._close()
                self._set_status("disconnected", e.message)
                continue
            if fixes:
                self.last_fix = fixes[-1]
                self.blocks.emit(fixes)
        self._close()

    def to_dict(self) -> dict:
        return {"port": self.port, "status": self.status, "message": self.message, "baud": self.baud,
                "last_fix": self.last_fix.to_dict() if self.last_fix else None,
                "counts": self._counts.to_dict() if self._counts else None,
                "stats": {"reconnects": self.reconnects}}


class _Entry:
    def __init__(self, id, kind, model, simulated, stream=None, sim=None, table=None):
        self.id, self.kind, self.model, self.simulated = id, kind, model, simulated
        self.stream, self.sim, self.table = stream, sim, table


class DeviceManager:
    """Connected devices, their reader threads and subscribers.

    Parameters
    ----------
    reconnect_s : float
        Retry period while a port is gone.
    block_s : float
        IMU reading granularity (blocks delivered about every block_s).
    id_prefix : str
        Prefix of the generated device ids (a station's ``--name``); "" in one process.

    Examples
    --------
    >>> with DeviceManager() as dm:                      # doctest: +SKIP
    ...     ids = {d["kind"]: d["id"] for d in dm.connect_simulated(seed=1)}
    ...     sub = dm.subscribe_queue(ids["imu"])
    ...     block = sub.queue.get(timeout=1)              # a SampleBlock
    ...     dm.rate_table(ids["rate-table"]).set_rate(60, "ccw")
    """

    def __init__(self, *, reconnect_s: float = 0.5, block_s: float = BLOCK_S, id_prefix: str = ""):
        #: Put before every generated device id ("bench3." -> "bench3.imu-1"): stations on several
        #: hosts of one workbench then never generate the same id.
        self.id_prefix = id_prefix
        self.reconnect_s = reconnect_s
        self.block_s = block_s
        self._lock = threading.RLock()
        self._devices: dict[str, _Entry] = {}
        self._ids = itertools.count(1)
        self._status = Hub()
        self._tmpdirs: list[str] = []
        self._sim_host: SimHost | None = None  # one thread for every simulated IMU of this manager

    # ---------------------------------------------------------------- connect
    def _new_id(self, kind: str) -> str:
        return f"{self.id_prefix}{kind}-{next(self._ids)}"

    def _on_status(self, device_id):
        return lambda stream, status, message: self._status.emit(device_id, status, message)

    def connect(self, port: str, *, kind: str = "imu", baud: int | None = None, rate_hz: float | None = 200.0,
                window: int | None = None, device_id: str | None = None, simulated: bool = False,
                _sim=None) -> dict:
        """Connect a device on ``port`` and start its reader thread; returns its dict.

        The first connection happens now and raises
        :class:`~imulab.devices.errors.DeviceError` with a technician's message
        (no such port, no answer, wrong model, wrong baud); later losses are
        retried in the background.
        """
        if kind not in ("imu", "gps"):
            raise InputError("kind", f"{kind!r} cannot be connected on a port; use 'imu' or 'gps'")
        with self._lock:
            for e in self._devices.values():
                if e.stream is not None and os.path.realpath(e.stream.port) == os.path.realpath(port) \
                        and e.stream.status != "stopped":
                    raise DeviceError(port, f"{port} is already connected as {e.id}; disconnect it first")
        did = device_id or self._new_id(kind)
        if kind == "imu":
            stream = ImuStream(port, baud=baud or 115200, rate_hz=rate_hz, window=window,
                               block_s=self.block_s, reconnect_s=self.reconnect_s, on_status=self._on_status(did))
            stream.connect_once()
            model = stream.info.model if stream.info else gx3.GX3Driver.MODEL
        else:
            stream = GpsStream(port, baud=baud or 9600, reconnect_s=self.reconnect_s, on_status=self._on_status(did))
            stream.connect_once()
            model = _sim.model if _sim is not None else "NMEA GPS"
        entry = _Entry(did, kind, model, simulated, stream=stream, sim=_sim)
        with self._lock:
            self._devices[did] = entry
        stream.start()
        return self.get(did)

    def connect_simulated(self, *, seed: int | None = None, rate_hz: float = 200.0, gps: bool = True,
                          table: bool = True, link_dir: str | None = None, gps_trajectory=None,
                          gps_rate_hz: float = 1.0, chamber: bool = True, chamber_speed: float = 1.0,
                          imus: int = 1, **sim_kwargs) -> list[dict]:
        """Simulated 3DM-GX3-25s (each on its own pty, read by the real driver), a rate table, GPS and chamber.

        ``imus`` units (a batch fixture): unit k (0-based) has seed ``seed + k``
        (its own errors, its own serial), ids ``imu-<n>`` .. ``imu-<n + imus - 1>``;
        they share the fixture (the procedures turn them together), the one rate
        table (it carries them all) and the one chamber (its air is every unit's
        ambient; ``chamber_speed`` thermal seconds pass per real second). The
        GPS follows the first unit's seed.

        The IMUs sit on the simulated fixture until the table is commanded.
        ``sim_kwargs`` go to :class:`~imulab.devices.simulators.SimulatedGX3`.
        Returns the new device dicts (IMUs first).
        """
        if not 1 <= int(imus) <= 64:
            raise ValueError(f"imus={imus}: give 1 to 64 simulated IMUs")
        d = link_dir
        if d is None:
            d = tempfile.mkdtemp(prefix="imulab-sim-")
            self._tmpdirs.append(d)
        n = next(self._ids)
        table_id, gps_id, chamber_id = (f"{self.id_prefix}{k}-{n}" for k in ("rate-table", "gps", "chamber"))
        sims, out = [], []
        for k in range(int(imus)):
            m = n if k == 0 else next(self._ids)
            sim = SimulatedGX3(None if seed is None else seed + k, link=os.path.join(d, f"gx3-{m}"),
                               **sim_kwargs).start(self._simulator_host())
            try:
                out.append(self._connect_simulated_imu(sim, rate_hz, f"{self.id_prefix}imu-{m}"))
            except BaseException:
                sim.close()
                raise
            sims.append(sim)
        if table:
            t = SimulatedRateTable(sims)
            with self._lock:
                self._devices[table_id] = _Entry(table_id, "rate-table", t.model, True, table=t)
            out.append(self.get(table_id))
        if gps:
            g = SimulatedGps(gps_trajectory, link=os.path.join(d, f"gps-{n}"), seed=sims[0].seed,
                             rate_hz=gps_rate_hz).start()
            try:
                out.append(self.connect(g.port, kind="gps", device_id=gps_id, simulated=True, _sim=g))
            except BaseException:
                g.stop()
                raise
        if chamber:
            c = SimulatedChamber(sims, speed=chamber_speed, seed=sims[0].seed)
            out.append(self.add_chamber(c, chamber_id))
        return out

    def _simulator_host(self) -> SimHost:
        """The thread that serves this manager's simulated IMUs (they stand in for hardware: in a server with
        --simulate a thread each would take turns at the GIL with the readers, 200 times a second each)."""
        with self._lock:
            if self._sim_host is None:
                self._sim_host = SimHost()
            return self._sim_host

    def _connect_simulated_imu(self, sim, rate_hz: float, device_id: str, attempts: int = 4) -> dict:
        """Connect a simulator just started; on a loaded machine (many units starting at once) its first
        answers may come late or in parts, so the connection is tried again (a real unit's failure is the
        operator's to see at once)."""
        for k in range(attempts):
            try:
                return self.connect(sim.port, kind="imu", rate_hz=rate_hz, device_id=device_id, simulated=True,
                                    _sim=sim)
            except DeviceError as e:
                if k == attempts - 1:
                    raise
                log.warning("simulated %s did not connect (%s); trying again", device_id, e.message)
        raise AssertionError("unreachable")

    def add_chamber(self, chamber, device_id: str | None = None) -> dict:
        """Register a temperature-chamber driver (:class:`~imulab.devices.chamber.Chamber`)."""
        did = device_id or self._new_id("chamber")
        with self._lock:
            self._devices[did] = _Entry(did, "chamber", chamber.model, chamber.simulated, table=chamber)
        return self.get(did)

    def chamber(self, chamber_id: str):
        e = self._entry(chamber_id)
        if e.kind != "chamber":
            raise KeyError(f"device {chamber_id!r} is a {e.kind}, not a temperature chamber")
        return e.table

    def add_rate_table(self, table: RateTable, device_id: str | None = None) -> dict:
        """Register a rate-table driver (real or simulated)."""
        did = device_id or self._new_id("rate-table")
        with self._lock:
            self._devices[did] = _Entry(did, "rate-table", table.model, table.simulated, table=table)
        return self.get(did)

    def register(self, device_id: str, kind: str, model: str, simulated: bool, *, stream=None, sim=None,
                 table=None) -> str:
        """Register a device whose driver lives in its own module (e.g. :mod:`.mavlink`: a vehicle and
        its IMU instances). ``stream`` needs ``to_dict()``, ``stop()`` and, for kind "imu", ``blocks``
        and ``wait_status``; ``sim`` ``truth()``, ``pose`` and ``close()``. Returns ``device_id``."""
        with self._lock:
            if device_id in self._devices:
                raise DeviceError(device_id, f"a device {device_id!r} is connected already")
            self._devices[device_id] = _Entry(device_id, kind, model, simulated, stream=stream, sim=sim, table=table)
        return device_id

    # ---------------------------------------------------------------- query
    def _entry(self, device_id: str) -> _Entry:
        with self._lock:
            e = self._devices.get(device_id)
        if e is None:
            raise KeyError(f"no device {device_id!r}; connected: {', '.join(self._devices) or 'none'}")
        return e

    def get(self, device_id: str) -> dict:
        """One device as a dict (docs/contract.md §2.4's /api/devices item); KeyError if unknown."""
        e = self._entry(device_id)
        d = {"id": e.id, "kind": e.kind, "model": e.model, "simulated": e.simulated}
        if e.stream is not None:
            d.update(e.stream.to_dict())
            if e.kind == "imu" and getattr(e.stream, "info", None) is not None:
                d["model"] = e.stream.info.model
        if e.table is not None:
            d.update(status="ready", port=None, message="", state=e.table.state())
        if e.kind == "imu" and e.sim is not None:
            d["truth"] = e.sim.truth()
            d["pose"] = e.sim.pose.state()
        return d

    def devices(self) -> list[dict]:
        with self._lock:
            ids = list(self._devices)
        return [self.get(i) for i in ids]

    def stream(self, device_id: str) -> ImuStream | GpsStream:
        e = self._entry(device_id)
        if e.stream is None:
            raise KeyError(f"device {device_id!r} ({e.kind}) has no data stream")
        return e.stream

    def simulator(self, device_id: str):
        """The simulator behind a simulated IMU or GPS (None for hardware)."""
        return self._entry(device_id).sim

    def fixture(self, imu_id: str):
        """The simulated fixture of a simulated IMU (None for hardware: ask the operator)."""
        sim = self._entry(imu_id).sim
        return getattr(sim, "fixture", None)

    def rate_table(self, table_id: str) -> RateTable:
        e = self._entry(table_id)
        if e.table is None or e.kind != "rate-table":
            raise KeyError(f"device {table_id!r} is a {e.kind}, not a rate table")
        return e.table

    # ---------------------------------------------------------------- data
    def subscribe(self, device_id: str, callback: Callable) -> Subscription:
        """``callback(SampleBlock)`` (IMU) or ``callback(list[GpsFix])`` (GPS), in the reader thread."""
        return Subscription(self.stream(device_id).blocks.add(callback))

    def subscribe_queue(self, device_id: str, maxsize: int = 0) -> Subscription:
        """Blocks into a ``queue.Queue`` (``sub.queue``); when full the oldest block is dropped
        (counted in ``sub.dropped``). Use maxsize=0 (unbounded) for recording: then a
        ``queue.SimpleQueue`` (put, get, get_nowait, qsize, empty), whose put in the reader thread
        costs a tenth of a Queue's (no Condition to notify: 32 recordings put 6400 blocks a second)."""
        if maxsize <= 0:
            sq: queue.SimpleQueue = queue.SimpleQueue()
            sub = Subscription(None, sq)
            sub._unsubscribe = self.stream(device_id).blocks.add(sq.put)
            return sub
        q: queue.Queue = queue.Queue(maxsize)
        sub = Subscription(None, q)

        def put(block):
            while True:
                try:
                    q.put_nowait(block)
                    return
                except queue.Full:
                    try:
                        q.get_nowait()
                        sub.dropped += 1
                    except queue.Empty:
                        pass

        sub._unsubscribe = self.stream(device_id).blocks.add(put)
        return sub

    def add_status_listener(self, callback: Callable[[str, str, str], None]) -> Subscription:
        """``callback(device_id, status, message)`` on every status change."""
        return Subscription(self._status.add(callback))

    def call(self, device_id: str, fn: Callable, timeout: float = 10.0):
        """Run ``fn(driver)`` on an IMU's driver in its reader thread (streaming paused)."""
        s = self.stream(device_id)
        if not isinstance(s, ImuStream):
            raise KeyError(f"device {device_id!r} is not an IMU")
        return s.call(fn, timeout)

    def wait_status(self, device_id: str, statuses=("streaming",), timeout: float = 5.0) -> str:
        return self.stream(device_id).wait_status(tuple(statuses), timeout)

    # ---------------------------------------------------------------- shutdown
    def disconnect(self, device_id: str):
        e = self._entry(device_id)
        with self._lock:
            self._devices.pop(device_id, None)
            for child in getattr(e.stream, "child_ids", ()):  # a vehicle's IMU instances and table go with it
                self._devices.pop(child, None)
        if e.stream is not None:
            e.stream.stop()
        if e.sim is not None:
            e.sim.close()
        if e.table is not None:
            e.table.close()

    def shutdown(self):
        """Stop every reader and simulator; remove temporary links."""
        with self._lock:
            ids = list(self._devices)
        for i in ids:
            with self._lock:
                if i not in self._devices:  # went with its vehicle
                    continue
            try:
                self.disconnect(i)
            except Exception:
                log.exception("error while disconnecting %s", i)
        for d in self._tmpdirs:
            shutil.rmtree(d, ignore_errors=True)
        self._tmpdirs.clear()
        with self._lock:
            host, self._sim_host = self._sim_host, None
        if host is not None:
            host.close()

    close = shutdown

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.shutdown()
