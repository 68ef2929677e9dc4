"""An API server's devices when stations own them (relay mode): the DeviceManager's face, over pub/sub.

In relay mode (``imulab serve --workers N``, or ``--relay``) no API process
opens a serial port: each device belongs to one ``imulab station`` process
(:mod:`imulab.app.station`). :class:`RemoteDevices` answers what the routers,
the live WebSocket and the procedures ask of ``app.state.devices``:

* ``devices()`` / ``get(id)``: the stations' rows (:mod:`.registry`), read at
  most once a second;
* ``subscribe(id, cb)`` / ``add_status_listener(cb)``: the station's blocks,
  fixes and statuses from the ``imulab_live`` channel (:mod:`.wire`), so
  :class:`~imulab.app.devices.live.LiveFeed` works unchanged;
* ``disconnect(id)`` and a chamber's ``set_setpoint``: requests to the owning
  station, answered on the ``imulab_progress`` channel (:class:`StationClient`).

Connecting a port is the station's business (``imulab station --imu PORT``
on the host the cable goes to): ``connect`` says so.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
import uuid
from typing import Callable

from ...devices.errors import DeviceError
from ...devices.hub import Hub
from ...devices.manager import Subscription
from ..recordings import repository
from . import registry, wire

log = logging.getLogger("imulab.devices.relay")

#: Seconds a cached list of the stations' devices is served before it is read again.
CACHE_S = 1.0
#: Seconds an API server waits for a station's answer.
CALL_TIMEOUT_S = 10.0


class StationUnavailable(DeviceError):
    """No station answered (it is stopped, or the device has no owner)."""


class StationClient:
    """Requests to the station that owns a device, and their answers (request id -> reply)."""

    def __init__(self, bus):
        self.bus = bus
        self._lock = threading.Lock()
        self._waiting: dict[str, tuple[threading.Event, list]] = {}
        self._unsub = bus.subscribe("imulab_progress", self._on_message)

    def _on_message(self, msg: dict) -> None:
        if msg.get("type") != "reply":
            return
        with self._lock:
            w = self._waiting.get(msg.get("request"))
        if w is None:
            return
        if "part" in msg:  # a long answer (a vehicle's parameters) in parts, see reply_messages
            w[1].append(msg)
            if len(w[1]) < int(msg["parts"]):
                return
            parts = sorted(w[1], key=lambda m: int(m["part"]))
            whole = json.loads("".join(m["data"] for m in parts))
            w[1][:] = [whole]
        else:
            w[1].append(msg)
        w[0].set()

    def call(self, op: str, device: str, timeout: float = CALL_TIMEOUT_S, **args) -> dict:
        """Ask the owner of ``device`` to do ``op``; its result, or DeviceError with the station's message."""
        rid = uuid.uuid4().hex
        evt, box = threading.Event(), []
        with self._lock:
            self._waiting[rid] = (evt, box)
        try:
            if not self.bus.publish("imulab_station", {"op": "call", "name": op, "request": rid, "device": device,
                                                       "args": args}):
                raise StationUnavailable(device, "the message channel to the stations is down; try again shortly")
            if not evt.wait(timeout):
                raise StationUnavailable(device, f"the station that owns {device} did not answer within "
                                                 f"{timeout:g} s; check that it runs (imulab station)")
        finally:
            with self._lock:
                self._waiting.pop(rid, None)
        reply = box[0]
        if not reply.get("ok"):
            raise DeviceError(device, reply.get("error") or f"the station refused {op}")
        return reply.get("result") or {}

    def close(self) -> None:
        self._unsub()


#: Characters of JSON in one part of a long reply (PostgreSQL's NOTIFY takes at most 8000 bytes).
REPLY_PART_CHARS = 3000


def reply_messages(reply: dict) -> list[dict]:
    """A station's reply as the messages that carry it: itself, or in parts when it is too long for one NOTIFY.

    A part holds :data:`REPLY_PART_CHARS` characters of the reply's ASCII-only JSON
    text: quoted again inside the part, at most twice as long, under the payload
    limit. :meth:`StationClient._on_message` joins them.
    """
    text = json.dumps(reply, ensure_ascii=True, separators=(",", ":"))
    if len(text) <= REPLY_PART_CHARS:
        return [reply]
    chunks = [text[i:i + REPLY_PART_CHARS] for i in range(0, len(text), REPLY_PART_CHARS)]
    return [{"type": "reply", "request": reply.get("request"), "part": i, "parts": len(chunks), "data": c}
            for i, c in enumerate(chunks)]


class RemoteStream:
    """What the live feed reads of a stream: the rate (no settings object crosses processes)."""

    settings = None

    def __init__(self, info: dict):
        self.rate_hz = info.get("rate_hz")
        self.port = info.get("port")


class RemoteChamber:
    """A station's temperature chamber: ``set_setpoint`` is a request to its station."""

    def __init__(self, owner: "RemoteDevices", device_id: str):
        self.owner, self.device_id = owner, device_id
        self._limits: dict | None = None

    def _limit(self, name: str) -> float:
        """The driver's range and speed-up (what a thermal plan is checked against), asked of its station once."""
        if self._limits is None:
            self._limits = self.owner.client.call("chamber.limits", self.device_id)
        return float(self._limits[name])

    min_c = property(lambda self: self._limit("min_c"))
    max_c = property(lambda self: self._limit("max_c"))
    max_ramp_c_min = property(lambda self: self._limit("max_ramp_c_min"))
    speed = property(lambda self: self._limit("speed"))

    def set_setpoint(self, setpoint_c: float, ramp_c_min: float | None = None):
        self.owner.client.call("chamber.setpoint", self.device_id, setpoint_c=setpoint_c, ramp_c_min=ramp_c_min)
        self.owner.invalidate()


class RemoteDevices:
    """``app.state.devices`` of an API server in relay mode (module docstring)."""

    def __init__(self, factory, bus):
        self.factory = factory
        self.bus = bus
        self.client = StationClient(bus)
        self._lock = threading.Lock()
        self._cache: dict[str, dict] = {}
        self._cached_at = 0.0
        self._hubs: dict[str, Hub] = {}
        self._status = Hub()
        self._unsub = bus.subscribe("imulab_live", self._on_live)

    # ---------------------------------------------------------------- the stations' rows
    def invalidate(self) -> None:
        with self._lock:
            self._cached_at = 0.0

    def _rows(self) -> dict[str, dict]:
        with self._lock:
            if time.monotonic() - self._cached_at < CACHE_S:
                return self._cache
        with self.factory() as s:
            rows = {r.device_id: dict(r.info, station=r.station) for r in registry.listed(s)}
        with self._lock:
            self._cache, self._cached_at = rows, time.monotonic()
        return rows

    def devices(self) -> list[dict]:
        return [dict(d) for d in self._rows().values()]

    def get(self, device_id: str) -> dict:
        rows = self._rows()
        d = rows.get(device_id)
        if d is None:
            raise KeyError(f"no device {device_id!r}; connected: {', '.join(rows) or 'none'}")
        return dict(d)

    def stream(self, device_id: str) -> RemoteStream:
        d = self.get(device_id)
        if d["kind"] not in ("imu", "gps"):
            raise KeyError(f"device {device_id!r} ({d['kind']}) has no data stream")
        return RemoteStream(d)

    # ---------------------------------------------------------------- live data from the stations
    def _on_live(self, msg: dict) -> None:
        kind, did = msg.get("type"), msg.get("device")
        if kind == "status":
            self.invalidate()
            self._status.emit(did, msg.get("status", ""), msg.get("message", ""))
            return
        with self._lock:
            hub = self._hubs.get(did)
        if hub is None:
            return
        if kind == "block":
            hub.emit(wire.block_from_message(msg))
        elif kind == "fixes":
            hub.emit(wire.fixes_from_message(msg))

    def subscribe(self, device_id: str, callback: Callable) -> Subscription:
        self.stream(device_id)  # KeyError for an unknown device, as the DeviceManager
        with self._lock:
            hub = self._hubs.setdefault(device_id, Hub())
        return Subscription(hub.add(callback))

    def subscribe_queue(self, device_id: str, maxsize: int = 0) -> Subscription:
        q: queue.Queue = queue.Queue(maxsize)
        sub = Subscription(None, q)

        def put(block):
            try:
                q.put_nowait(block)
            except queue.Full:
                sub.dropped += 1

        sub._unsubscribe = self.subscribe(device_id, put).close
        return sub

    def add_status_listener(self, callback: Callable[[str, str, str], None]) -> Subscription:
        return Subscription(self._status.add(callback))

    # ---------------------------------------------------------------- what only a station can do
    def connect(self, port: str, **kw) -> dict:
        raise DeviceError(port, f"this workbench's serial ports belong to its stations: connect {port} on the "
                                "host its cable goes to, with 'imulab station --imu PORT' (or --gps PORT)")

    def disconnect(self, device_id: str) -> None:
        self.get(device_id)  # KeyError (404) for an unknown device
        self.client.call("device.disconnect", device_id)
        self.invalidate()

    def chamber(self, chamber_id: str) -> RemoteChamber:
        d = self.get(chamber_id)
        if d["kind"] != "chamber":
            raise KeyError(f"device {chamber_id!r} is a {d['kind']}, not a temperature chamber")
        return RemoteChamber(self, chamber_id)

    def rate_table(self, table_id: str):
        raise KeyError(f"rate table {table_id!r} is driven by its station, not by this server")

    def fixture(self, imu_id: str):
        return None

    def simulator(self, device_id: str):
        return None

    def shutdown(self) -> None:
        self._unsub()
        self.client.close()

    close = shutdown


class _RemoteWorker:
    """A recording's worker as an API server sees it: on its station (nothing buffered here)."""

    buffered = 0


class RelayRecorder:
    """``app.state.recorder`` in relay mode: recordings run on the station that owns the IMU.

    The station writes the chunks (as :class:`~imulab.app.recordings.recorder.Recorder`
    does in one process); this side asks it to start and stop, and reads the
    rows for progress.
    """

    def __init__(self, factory, devices: RemoteDevices):
        self.factory = factory
        self.devices = devices

    def start(self, recording_id: int, device_id: str, target_samples: int):
        try:
            self.devices.client.call("recording.start", device_id, recording=recording_id, target=target_samples)
        except DeviceError as e:  # the service marks the recording interrupted with this reason
            raise KeyError(e.message) from None

    def worker(self, recording_id: int):
        return _RemoteWorker()

    def stop(self, recording_id: int, reason: str, status: str = "complete", timeout: float = 10.0) -> bool:
        with self.factory() as s:
            rec = repository.get(s, recording_id)
            device = rec.device_id if rec is not None else None
        try:
            return bool(self.devices.client.call("recording.stop", device, timeout=timeout + 5.0,
                                                 recording=recording_id, reason=reason, status=status,
                                                 wait_s=timeout).get("stopped"))
        except DeviceError as e:
            with self.factory() as s:
                repository.finish(s, recording_id, "interrupted", f"{reason}; {e.message}")
                s.commit()
            return False

    def recover(self) -> list[int]:
        return []  # each station recovers its own devices' recordings

    def shutdown(self, *a, **kw) -> None:
        pass
