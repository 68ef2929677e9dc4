"""PX4 and ArduPilot flight controllers over MAVLink 2 (pymavlink): identity, IMU streams, parameters.

:class:`VehicleLink` owns one connection (pymavlink's ``mavlink_connection``
URL: a serial device path, ``udpout:HOST:PORT``, ``udpin:HOST:PORT``,
``tcp:HOST:PORT``) and a reader thread:

* identification: the first HEARTBEAT (autopilot, vehicle type), then
  AUTOPILOT_VERSION on MAV_CMD_REQUEST_MESSAGE (firmware version, board, uid,
  the parameter encoding: bytewise for PX4, C cast for ArduPilot);
* the parameter protocol with retries and timeouts: the whole list
  (PARAM_REQUEST_LIST, then PARAM_REQUEST_READ for every index that did not
  arrive), one value (PARAM_REQUEST_READ), a write (PARAM_SET, answered by the
  PARAM_VALUE the vehicle now holds);
* the IMU streams: HIGHRES_IMU per instance (``id``; SI: m/s^2, rad/s, degC)
  requested with MAV_CMD_SET_MESSAGE_INTERVAL at the rate procedures need,
  delivered per instance as :class:`~imulab.devices.gx3.SampleBlock` s to
  :class:`VehicleImu` subscribers (the same interface as an IMU on a serial
  port, so the guided procedures run on them unchanged); SCALED_IMU* (mg,
  mrad/s, cdegC) and RAW_IMU are decoded by :func:`decode_imu` with the units
  each message defines;
* link loss: no HEARTBEAT for ``heartbeat_timeout_s`` is the state
  "disconnected" (parameter calls fail at once with
  :class:`~imulab.devices.errors.DeviceDisconnected`); when heartbeats come
  back (a reboot, a cable) the streams are requested again.

:func:`attach` registers a vehicle and its IMU instances with a
:class:`~imulab.devices.manager.DeviceManager` (kind "vehicle", and one kind
"imu" device per instance); :func:`connect_simulated` does it for a
:class:`~imulab.devices.sim_fc.SimulatedFlightController`.
"""

from __future__ import annotations

import collections
import logging
import os
import socket
import threading
import time

import numpy as np

os.environ.setdefault("MAVLINK20", "1")  # pymavlink reads it when it loads a dialect: MAVLink 2 framing

from pymavlink import mavutil  # noqa: E402

from ..core import earth  # noqa: E402
from .errors import DeviceDisconnected, DeviceError, DeviceTimeout, PortNotFound  # noqa: E402
from .gx3 import Gap, SampleBlock  # noqa: E402
from .hub import Hub, StatusMixin  # noqa: E402
from .mavproto import AUTOPILOTS, decode, encode, mav, param_id, same_value  # noqa: E402
from .ratetable import SimulatedRateTable  # noqa: E402
from .sim_fc import SimulatedFlightController, instance_names  # noqa: E402

__all__ = ["VehicleLink", "VehicleImu", "attach", "connect_simulated", "decode_imu", "ParamWrite"]

log = logging.getLogger(__name__)

_AUTOPILOT_NAMES = {v: k for k, v in AUTOPILOTS.items()}


def decode_imu(msg) -> dict:
    """One IMU message in SI: ``instance``, ``t`` (s), ``accel`` (m/s^2), ``gyro`` (rad/s), ``temperature_c``.

    HIGHRES_IMU: floats in m/s^2, rad/s, degC, ``time_usec``; SCALED_IMU,
    SCALED_IMU2, SCALED_IMU3 (instances 0, 1, 2): int16 mG and mrad/s,
    ``temperature`` cdegC (0 = not sent), ``time_boot_ms``; RAW_IMU: ArduPilot
    fills it with the same mG / mrad/s, ``id`` the instance, ``time_usec``.
    """
    t = msg.get_type()
    if t == "HIGHRES_IMU":
        return {"instance": int(getattr(msg, "id", 0)), "t": msg.time_usec * 1e-6,
                "accel": np.array([msg.xacc, msg.yacc, msg.zacc]), "gyro": np.array([msg.xgyro, msg.ygyro, msg.zgyro]),
                "temperature_c": float(msg.temperature)}
    scale_a, scale_g = earth.G0 * 1e-3, 1e-3
    if t in ("SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3"):
        inst, ts = {"SCALED_IMU": 0, "SCALED_IMU2": 1, "SCALED_IMU3": 2}[t], msg.time_boot_ms * 1e-3
    elif t == "RAW_IMU":
        inst, ts = int(getattr(msg, "id", 0)), msg.time_usec * 1e-6
    else:
        raise ValueError(f"{t} is not an IMU message")
    temp = getattr(msg, "temperature", 0)
    return {"instance": inst, "t": ts, "accel": np.array([msg.xacc, msg.yacc, msg.zacc]) * scale_a,
            "gyro": np.array([msg.xgyro, msg.ygyro, msg.zgyro]) * scale_g,
            "temperature_c": temp / 100.0 if temp else None}


#: Socket receive buffer asked for on UDP/TCP links: ~10 s of three 100 Hz HIGHRES_IMU streams
#: (a datagram costs ~1 kB of kernel buffer), so a reader thread held up on a busy host loses nothing.
RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024
#: Seconds between the entries of a vehicle IMU's temperature history (the messages carry it at the IMU rate).
TEMPERATURE_EVERY_S = 0.05


def _deepen_receive_buffer(conn) -> None:
    """Ask for :data:`RECEIVE_BUFFER_BYTES` on a network link (the kernel caps it at net.core.rmem_max).

    The default (~208 kB) holds under a second of the IMU streams: on a loaded host the datagrams
    beyond it are dropped, and the procedures see records lost on the line.
    """
    sock = getattr(conn, "port", None)
    if isinstance(sock, socket.socket):
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        except OSError:  # not allowed here: the default buffer still works on an idle host
            pass


class ParamWrite:
    """Outcome of one PARAM_SET: ``name``, ``wanted``, ``got`` (None: no answer), ``ok``."""

    def __init__(self, name: str, wanted, got, ptype: int):
        self.name, self.wanted, self.got, self.ptype = name, wanted, got, ptype
        self.ok = got is not None and same_value(wanted, got, ptype)

    def to_dict(self) -> dict:
        return {"name": self.name, "wanted": self.wanted, "got": self.got, "ok": self.ok}


class VehicleImu:
    """One IMU instance of a vehicle, with the stream interface of :class:`~imulab.devices.manager.ImuStream`."""

    kind = "imu"
    info = None  # no GX3 identity (the manager asks)

    def __init__(self, link: "VehicleLink", index: int, device_id: int | None):
        self.link, self.index, self.device_id = link, index, device_id
        # The vehicle streams its IMUs while someone listens (a procedure, a recording, the live page).
        self.blocks = Hub(on_change=link._streams_changed)
        self.settings = None
        self.temperature: dict | None = None
        #: (host monotonic time, C) of the IMU's temperature, every TEMPERATURE_EVERY_S (a thermal run's record).
        self.temperature_history: collections.deque = collections.deque(maxlen=100_000)
        #: Kept for the thermal runner, which sets it on every IMU stream: the temperature comes with each sample.
        self.temperature_hz = 1.0
        self.records = 0
        self.gaps = 0
        self.missing = 0
        self._seq = 0
        self._t0: float | None = None
        self._last_t: float | None = None
        self._buf: list = []

    @property
    def port(self) -> str:
        return self.link.port

    @property
    def status(self) -> str:
        return self.link.status

    @property
    def message(self) -> str:
        return self.link.message

    @property
    def rate_hz(self) -> float:
        return self.link.imu_rate_hz

    @property
    def serial(self) -> str | None:
        """Unit serial of this IMU: the autopilot's uid and the sensor's device id (both stable across boots)."""
        if self.link.uid is None:
            return None
        return f"{self.link.uid:016X}-{self.device_id if self.device_id is not None else self.index}"

    def wait_status(self, statuses, timeout: float) -> str:
        return self.link.wait_status(statuses, timeout)

    def add(self, d: dict):
        t = d["t"]
        if self._last_t is not None and t <= self._last_t:  # the vehicle rebooted: a new clock
            self._t0 = None
        if self._t0 is None:
            self._t0 = t
        self._buf.append((t, d["accel"], d["gyro"]))
        self._last_t = t
        if d.get("temperature_c") is not None:
            now = time.monotonic()
            if not self.temperature_history or now - self.temperature_history[-1][0] >= TEMPERATURE_EVERY_S:
                self.temperature_history.append((now, d["temperature_c"]))
            self.temperature = {"imu_c": d["temperature_c"], "host_time": now}

    def flush(self):
        if not self._buf:
            return
        buf, self._buf = self._buf, []
        t_abs = np.array([b[0] for b in buf])
        t = t_abs - self._t0
        accel = np.array([b[1] for b in buf])
        gyro = np.array([b[2] for b in buf])
        gaps = []
        fs = self.link.imu_rate_hz
        prev = getattr(self, "_prev_t", None)
        steps = np.diff(np.concatenate([[prev], t_abs])) if prev is not None else np.r_[0.0, np.diff(t_abs)]
        for i in np.flatnonzero(steps > 1.5 / fs):
            miss = int(round(steps[i] * fs)) - 1
            if miss > 0:
                gaps.append(Gap(int(i), miss, float(t[i] - steps[i]), float(t[i])))
        self._prev_t = float(t_abs[-1])
        us = np.round(t_abs * 1e6).astype(np.int64)
        block = SampleBlock(seq=self._seq, t=t, accel=accel, gyro=gyro, timer=us, ticks=us, gaps=tuple(gaps),
                            host_time=time.time())
        self._seq += len(t)
        self.records += len(t)
        self.gaps += len(gaps)
        self.missing += sum(g.missing for g in gaps)
        self.blocks.emit(block)

    def stop(self, timeout: float = 0.0):
        pass  # the vehicle's link owns the thread

    def to_dict(self) -> dict:
        ln = self.link
        return {"port": ln.port, "status": ln.status, "message": ln.message,
                "model": f"{ln.autopilot_label} IMU {self.index}", "serial": self.serial,
                "firmware": ln.firmware, "rate_hz": ln.imu_rate_hz, "settings": None,
                "vehicle": ln.device_id, "instance": self.index, "sensor_device_id": self.device_id,
                "temperature_c": self.temperature["imu_c"] if self.temperature else None,
                "stats": {"records": self.records, "gaps": self.gaps, "missing": self.missing,
                          "discarded_bytes": 0, "reconnects": ln.reconnects, "stalls": 0}}


class VehicleLink(StatusMixin):
    """One flight controller on a MAVLink connection (see the module docstring).

    Parameters
    ----------
    url : str
        pymavlink connection string (a serial device path, ``udpout:``, ``udpin:``, ``tcp:``).
    baud : int
        Serial line speed (serial URLs only).
    imu_rate_hz : float
        HIGHRES_IMU rate requested per instance (what the procedures capture at).
    heartbeat_timeout_s : float
        Silence after which the link is "disconnected".
    param_timeout_s, param_retries
        Per PARAM_SET / PARAM_REQUEST_READ: the wait for the PARAM_VALUE, and how many times it is sent.
    """

    kind = "vehicle"

    def __init__(self, url: str, *, baud: int = 57600, imu_rate_hz: float = 100.0, heartbeat_timeout_s: float = 3.0,
                 param_timeout_s: float = 0.5, param_retries: int = 4, block_s: float = 0.05, on_status=None):
        self.url = url
        self.baud = baud
        self.imu_rate_hz = float(imu_rate_hz)
        self.heartbeat_timeout_s = float(heartbeat_timeout_s)
        self.param_timeout_s = float(param_timeout_s)
        self.param_retries = int(param_retries)
        self.block_s = float(block_s)
        self.device_id: str | None = None
        self.sim = None  # the simulator, for a simulated vehicle (its truth goes into the device dict)
        self.extra_ids: list[str] = []
        self.status = "connecting"
        self.message = ""
        self.reconnects = 0
        self.autopilot: str | None = None
        self.vehicle_type: int | None = None
        self.target = (1, 1)
        self.uid: int | None = None
        self.firmware: str | None = None
        self.board_version: int | None = None
        self.bytewise = True
        self.params: dict[str, tuple[float, int]] = {}
        self.param_count = 0
        self.imus: list[VehicleImu] = []
        self.status_hub = Hub()
        if on_status is not None:
            self.status_hub.add(on_status)
        self._conn = None
        self._send_lock = threading.Lock()
        self._cv = threading.Condition()
        self._status_cv = self._cv  # the status shares the link's condition (its waits wake on status too)
        self._param_events: dict[str, int] = {}  # name -> arrivals counter (a waiter waits for the next one)
        self._acks: dict[int, int] = {}
        self._version_msg = None
        self._last_heartbeat = 0.0
        self._streaming = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ---------------------------------------------------------------- status
    @property
    def port(self) -> str:
        return self.url

    @property
    def autopilot_label(self) -> str:
        return {"px4": "PX4", "ardupilot": "ArduPilot"}.get(self.autopilot or "", "MAVLink")

    @property
    def alive(self) -> bool:
        return time.monotonic() - self._last_heartbeat < self.heartbeat_timeout_s

    def _require_link(self):
        if self._conn is None or not self.alive:
            raise DeviceDisconnected(self.url, f"the vehicle on {self.url} is not answering (no heartbeat for "
                                               f"{self.heartbeat_timeout_s:g} s); check its cable or radio")

    # ---------------------------------------------------------------- connect
    def connect_once(self, timeout: float = 10.0):
        """Open, wait for a heartbeat, identify, read every parameter, start the IMU streams (raises DeviceError)."""
        self._set_status("connecting", f"opening {self.url}")
        if not (":" in self.url.split("/")[0]) and not os.path.exists(self.url):
            raise PortNotFound(self.url, f"{self.url} does not exist; check the cable and the device path")
        try:
            self._conn = mavutil.mavlink_connection(self.url, baud=self.baud, source_system=255, source_component=190,
                                                    dialect="common", autoreconnect=True)
        except Exception as e:  # pymavlink raises plain OSErrors and its own exceptions
            raise DeviceError(self.url, f"cannot open {self.url}: {e}") from None
        _deepen_receive_buffer(self._conn)
        self._thread = threading.Thread(target=self._run, name=f"vehicle-{self.url}", daemon=True)
        self._thread.start()
        end = time.monotonic() + timeout
        while not self.alive:
            self._send_heartbeat()
            if time.monotonic() > end:
                self.stop()
                raise DeviceTimeout(self.url, f"no MAVLink heartbeat on {self.url} in {timeout:g} s; is the "
                                              "flight controller powered and the link (baud, port) right?")
            time.sleep(0.1)
        self._identify()
        self.fetch_parameters()
        self._build_imus()
        self._request_streams()
        self._set_status("streaming", f"{self.autopilot_label} {self.firmware or ''} on {self.url}".replace("  ", " "))

    def _identify(self):
        for _ in range(3):
            self._version_msg = None
            self.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, wait_ack=False)
            with self._cv:
                self._cv.wait_for(lambda: self._version_msg is not None, 1.0)
            if self._version_msg is not None:
                break
        v = self._version_msg
        if v is None:  # an old firmware: identify from the heartbeat only
            log.warning("%s sent no AUTOPILOT_VERSION; assuming the %s parameter encoding", self.url, self.autopilot)
            self.bytewise = self.autopilot == "px4"
            return
        sw = v.flight_sw_version
        self.firmware = f"{(sw >> 24) & 0xFF}.{(sw >> 16) & 0xFF}.{(sw >> 8) & 0xFF}"
        self.board_version = v.board_version
        self.uid = int(v.uid)
        self.bytewise = bool(v.capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)

    def _build_imus(self):
        if self.imus:
            return
        for i in range(3):
            names = instance_names(self.autopilot or "px4", i)
            if names["acc_id"] not in self.params:
                break
            did = int(self.params[names["acc_id"]][0])
            self.imus.append(VehicleImu(self, i, did or None))

    def _request_streams(self):
        """HIGHRES_IMU at ``imu_rate_hz`` while any IMU instance has a subscriber, else off (MAVLink: -1).

        Streaming only on demand keeps an idle link (and the decoding in this process) quiet.
        """
        wanted = any(len(i.blocks) for i in self.imus)
        if wanted and not self._streaming:
            for i in self.imus:
                i._prev_t = None  # the pause between streams is not a gap
        self._streaming = wanted
        self.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_HIGHRES_IMU,
                     1e6 / self.imu_rate_hz if wanted else -1, wait_ack=False)

    def _streams_changed(self):
        if self._conn is None or not self.alive:
            return  # asked again when the link is (back) up
        wanted = any(len(i.blocks) for i in self.imus)
        if wanted != self._streaming:
            try:
                self._request_streams()
            except DeviceError:
                pass

    # ---------------------------------------------------------------- sending
    def _send(self, fn, *args):
        if self._conn is None:
            raise DeviceDisconnected(self.url, f"{self.url} is closed")
        with self._send_lock:
            try:
                fn(*args)
            except OSError as e:
                raise DeviceDisconnected(self.url, f"{self.url}: {e}") from None

    def _send_heartbeat(self):
        self._send(self._conn.mav.heartbeat_send, mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def command(self, cmd: int, *params, wait_ack: bool = True, timeout: float = 1.0) -> int | None:
        """COMMAND_LONG; with ``wait_ack`` the MAV_RESULT (retried on silence), else None."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(3 if wait_ack else 1):
            with self._cv:
                before = self._acks.get(cmd)
            self._send(self._conn.mav.command_long_send, *self.target, cmd, attempt, *p)
            if not wait_ack:
                return None
            with self._cv:
                if self._cv.wait_for(lambda: self._acks.get(cmd) is not None and self._acks.get(cmd) != before
                                     or self._stop.is_set(), timeout):
                    return self._acks.get(cmd)
        return None

    # ---------------------------------------------------------------- parameters
    def fetch_parameters(self, timeout: float = 10.0) -> dict[str, float]:
        """Every parameter (PARAM_REQUEST_LIST, then the missing indices one by one); ``{NAME: value}``."""
        self._require_link()
        with self._cv:
            self._indices: dict[int, str] = {}
            self.param_count = 0
        self._send(self._conn.mav.param_request_list_send, *self.target)
        end = time.monotonic() + timeout
        last = -1
        quiet_since = time.monotonic()
        while time.monotonic() < end:
            with self._cv:
                self._cv.wait(0.1)
                n, count = len(self._indices), self.param_count
            if count and n >= count:
                break
            if n != last:
                last, quiet_since = n, time.monotonic()
            elif time.monotonic() - quiet_since > 0.5 and count:
                # Lost PARAM_VALUEs (a radio drops packets): ask for each missing index.
                with self._cv:
                    missing = [i for i in range(count) if i not in self._indices]
                for i in missing[:50]:
                    self._send(self._conn.mav.param_request_read_send, *self.target, b"", i)
                quiet_since = time.monotonic()
            self._require_link()
        with self._cv:
            if not self.param_count or len(self._indices) < self.param_count:
                raise DeviceTimeout(self.url, f"the parameter list of the vehicle on {self.url} did not arrive "
                                              f"({len(self._indices)} of {self.param_count or '?'} in {timeout:g} s)")
            return {k: v for k, (v, _) in self.params.items()}

    def _wait_param(self, name: str, before: int, timeout: float) -> bool:
        with self._cv:
            return self._cv.wait_for(lambda: self._param_events.get(name, 0) > before or self._stop.is_set(),
                                     timeout)

    def read_param(self, name: str) -> float:
        """One parameter read from the vehicle now (PARAM_REQUEST_READ, retried); KeyError when unknown."""
        for _ in range(self.param_retries):
            self._require_link()
            with self._cv:
                before = self._param_events.get(name, 0)
            self._send(self._conn.mav.param_request_read_send, *self.target, name.encode(), -1)
            if self._wait_param(name, before, self.param_timeout_s):
                return self.params[name][0]
        self._require_link()
        if name not in self.params:
            raise KeyError(name)
        raise DeviceTimeout(self.url, f"the vehicle did not answer the read of {name} "
                                      f"({self.param_retries} tries, {self.param_timeout_s:g} s each)")

    def set_param(self, name: str, value: float) -> ParamWrite:
        """PARAM_SET ``name`` to ``value`` (the type the vehicle declared), retried until a PARAM_VALUE answers.

        Returns a :class:`ParamWrite` with the value the vehicle now holds
        (``got``); raises KeyError for a name the vehicle does not have and
        :class:`~imulab.devices.errors.DeviceDisconnected` when the link is lost.
        """
        if name not in self.params:
            raise KeyError(name)
        ptype = self.params[name][1]
        raw = encode(value, ptype, self.bytewise)
        for _ in range(self.param_retries):
            self._require_link()
            with self._cv:
                before = self._param_events.get(name, 0)
            self._send(self._conn.mav.param_set_send, *self.target, name.encode(), raw, ptype)
            if self._wait_param(name, before, self.param_timeout_s):
                return ParamWrite(name, value, self.params[name][0], ptype)
        self._require_link()
        return ParamWrite(name, value, None, ptype)

    def param_type(self, name: str) -> int:
        return self.params[name][1]

    # ---------------------------------------------------------------- reader
    def _run(self):
        next_beat = 0.0
        next_flush = time.monotonic() + self.block_s
        was_alive = False
        while not self._stop.is_set():
            try:
                msg = self._conn.recv_match(blocking=True, timeout=0.02)
            except Exception as e:  # a serial port that vanished, a socket error: the heartbeat check says so
                log.debug("%s: %s", self.url, e)
                msg = None
                self._stop.wait(0.1)
            now = time.monotonic()
            if msg is not None:
                self._dispatch(msg)
            if now >= next_flush:
                next_flush = now + self.block_s
                for imu in self.imus:
                    imu.flush()
            if now >= next_beat:
                next_beat = now + 1.0
                try:
                    self._send_heartbeat()
                except DeviceError:
                    pass
            alive = self.alive
            if was_alive and not alive and self.status == "streaming":
                self._set_status("disconnected", f"no heartbeat from the vehicle on {self.url} for "
                                                 f"{self.heartbeat_timeout_s:g} s; check its cable or radio")
            elif alive and not was_alive and self.status == "disconnected":
                self.reconnects += 1
                threading.Thread(target=self._resume, daemon=True).start()
            was_alive = alive

    def _resume(self):
        """Heartbeats are back (a reboot or the cable): streams again, then "streaming"."""
        try:
            self._request_streams()
        except DeviceError:
            return
        self._set_status("streaming", f"{self.autopilot_label} {self.firmware or ''} on {self.url} (link back)")

    def _dispatch(self, msg):
        t = msg.get_type()
        if t == "BAD_DATA":
            return
        if t == "HEARTBEAT":
            if msg.autopilot == mav.MAV_AUTOPILOT_INVALID:  # another ground station or a peripheral
                return
            self._last_heartbeat = time.monotonic()
            if self.autopilot is None:
                self.autopilot = _AUTOPILOT_NAMES.get(msg.autopilot, "px4")
                self.vehicle_type = msg.type
                self.target = (msg.get_srcSystem(), msg.get_srcComponent())
            return
        if t == "HIGHRES_IMU":
            d = decode_imu(msg)
            if 0 <= d["instance"] < len(self.imus):
                self.imus[d["instance"]].add(d)
            return
        if t == "PARAM_VALUE":
            name = param_id(msg.param_id)
            with self._cv:
                self.params[name] = (decode(msg.param_value, msg.param_type, self.bytewise), msg.param_type)
                if msg.param_count and msg.param_count < 65535:
                    self.param_count = msg.param_count
                if msg.param_index < 65535:
                    getattr(self, "_indices", {})[msg.param_index] = name
                self._param_events[name] = self._param_events.get(name, 0) + 1
                self._cv.notify_all()
            return
        if t == "COMMAND_ACK":
            with self._cv:
                self._acks[msg.command] = msg.result
                self._cv.notify_all()
            return
        if t == "AUTOPILOT_VERSION":
            with self._cv:
                self._version_msg = msg
                self._cv.notify_all()

    # ---------------------------------------------------------------- shutdown
    def start(self):
        return self  # the reader thread starts with connect_once

    def stop(self, timeout: float = 3.0):
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        self._thread = None
        if self._conn is not None:
            try:
                self._conn.close()
            except Exception:
                pass
            self._conn = None
        self._set_status("stopped", "closed")

    def to_dict(self) -> dict:
        return {"port": self.url, "status": self.status, "message": self.message, "autopilot": self.autopilot,
                "model": f"{self.autopilot_label} flight controller", "firmware": self.firmware,
                "uid": f"{self.uid:016X}" if self.uid is not None else None,
                "board_version": self.board_version, "imus": [i.link_id for i in self.imus if hasattr(i, "link_id")],
                "parameter_count": len(self.params),
                **({"truth": {i.link_id: self.sim.truth(i.index) for i in self.imus if hasattr(i, "link_id")}}
                   if self.sim is not None else {}),
                "stats": {"reconnects": self.reconnects}}

    @property
    def child_ids(self) -> list[str]:
        """Devices registered with this vehicle (its IMU instances, a simulated table): they go with it."""
        return [i.link_id for i in self.imus if hasattr(i, "link_id")] + list(self.extra_ids)


class _InstanceSim:
    """What the device manager asks of a simulated IMU (truth, pose, fixture), for one instance of a simulated FC."""

    def __init__(self, fc, index: int):
        self.fc, self.index = fc, index
        self.pose, self.fixture, self._rng_place = fc.pose, fc.fixture, fc._rng_place
        self.seed = fc.seed

    def truth(self) -> dict:
        t = self.fc.truth(self.index)
        t["after_vehicle_calibration"] = self.fc.corrected_truth(self.index)
        return t

    def close(self):
        pass  # the vehicle's entry closes the simulator


def attach(dm, link: VehicleLink, *, device_id: str | None = None, simulated: bool = False, sim=None,
           table: bool = False) -> list[dict]:
    """Register a connected ``link`` with the device manager ``dm``: the vehicle, one "imu" per instance.

    IMU ids are ``<vehicle id>-imu<i>``; each takes a procedure's ``imu``. With
    ``table`` (a simulated FC) a simulated rate table carrying the vehicle is
    added too. Returns the new device dicts (vehicle first).
    """
    vid = device_id or dm._new_id("vehicle")
    link.device_id = vid
    link.sim = sim
    entries = [dm.register(vid, "vehicle", f"{link.autopilot_label} flight controller", simulated, stream=link,
                           sim=sim)]
    for imu in link.imus:
        imu.link_id = f"{vid}-imu{imu.index}"
        entries.append(dm.register(imu.link_id, "imu", imu.to_dict()["model"], simulated, stream=imu,
                                   sim=_InstanceSim(sim, imu.index) if sim is not None else None))
    for did in [vid] + [m.link_id for m in link.imus]:
        link.status_hub.add(dm._on_status(did))
    if table and sim is not None:
        tid = f"{vid}-table"
        dm.add_rate_table(SimulatedRateTable(sim), tid)
        link.extra_ids.append(tid)
        entries.append(tid)
    return [dm.get(e) for e in entries]


def connect(dm, url: str, *, baud: int = 57600, imu_rate_hz: float = 100.0, device_id: str | None = None) -> list[dict]:
    """Connect a real flight controller on ``url`` and register it (see :func:`attach`)."""
    link = VehicleLink(url, baud=baud, imu_rate_hz=imu_rate_hz)
    try:
        link.connect_once()
        return attach(dm, link, device_id=device_id)
    except BaseException:
        link.stop()
        raise


def connect_simulated(dm, *, seed: int | None = None, autopilot: str = "px4", imus: int = 3,
                      imu_rate_hz: float = 100.0, transport: str = "udp", link: str | None = None,
                      table: bool = True, device_id: str | None = None, **kwargs) -> tuple[list[dict], object]:
    """Start a :class:`~imulab.devices.sim_fc.SimulatedFlightController`, connect it by MAVLink, register it.

    Returns (device dicts, the simulator) so tests can inject faults.
    """
    fc = SimulatedFlightController(seed, autopilot=autopilot, imus=imus, transport=transport, link=link).start()
    ln = VehicleLink(fc.url, imu_rate_hz=imu_rate_hz, **kwargs)
    try:
        ln.connect_once()
    except BaseException:
        ln.stop()
        fc.close()
        raise
    try:
        return attach(dm, ln, device_id=device_id, simulated=True, sim=fc, table=table), fc
    except BaseException:
        ln.stop()
        fc.close()
        raise
