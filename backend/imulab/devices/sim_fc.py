"""A simulated PX4 or ArduPilot flight controller speaking MAVLink 2 on UDP or TCP (127.0.0.1) or a pty.

It answers what a ground station uses, with the real message definitions
(pymavlink's ``common`` dialect):

* HEARTBEAT (1 Hz, once a peer has spoken), AUTOPILOT_VERSION on
  MAV_CMD_REQUEST_MESSAGE (firmware version, board, uid, the parameter
  encoding capability: bytewise for PX4, C cast for ArduPilot);
* the parameter protocol: PARAM_REQUEST_LIST (every parameter, paced),
  PARAM_REQUEST_READ (by name or index), PARAM_SET answered by PARAM_VALUE with
  the value now held (a refused write echoes the old value, as both firmwares
  do); parameters persist within a run, also across a simulated reboot;
* IMU streams per instance on MAV_CMD_SET_MESSAGE_INTERVAL: HIGHRES_IMU with
  ``id`` = instance (SI floats, degC), SCALED_IMU / SCALED_IMU2 / SCALED_IMU3
  (mg, mrad/s, cdegC) and RAW_IMU with ``id`` (ArduPilot's scaling, mg and
  mrad/s).

Each IMU instance has hidden errors drawn from the seed
(:meth:`imulab.core.sim.ImuModel.gx3_25`, a MEMS unit of that class), the
truth of docs/conventions.md §3, and a thermal model (bias(T) polynomials of
:class:`~imulab.core.sim.ThermalModel`, a die temperature that follows the air
through the lags of :mod:`~imulab.devices.thermal_sim`, reported in every IMU
message's temperature field); a :class:`~imulab.devices.chamber.SimulatedChamber`
can hold the vehicle. The IMU messages carry the sensor data as each firmware
publishes it, after its calibration parameters (:mod:`~imulab.devices.fc_firmware`:
PX4 ``CAL_ACCn_*`` / ``CAL_GYROn_*`` for the sensor whose id they name and
``TC_An_*`` / ``TC_Gn_*`` when ``TC_A_ENABLE`` / ``TC_G_ENABLE``; ArduPilot
``INS_ACCnOFFS`` / ``INS_ACCnSCAL`` / ``INS_GYRnOFFS`` and ``INS_TCALn_*``),
in float32 as on the vehicle: HIGHRES_IMU and SCALED_IMU* on both, RAW_IMU on
ArduPilot (PX4's RAW_IMU is the sensor before its calibration). With the
parameters of a fresh vehicle (offsets 0, scales 1, thermal off) that is the
bare sensor, whose errors ``truth`` reports: what a calibration estimates. A
write is visible in the data, so a procedure run again after it measures what
is left.

All instances sit in one vehicle: one pose (:class:`~imulab.devices.simulators.SimPose`),
one six-face fixture, one rate table. Faults for tests: dropped packets,
a reboot, a parameter that refuses writes, a parameter the firmware rounds,
a link that goes silent after N parameter writes.
"""

from __future__ import annotations

import dataclasses
import math
import os
import select
import signal
import socket
import sys
import threading
import time

import numpy as np

from ..core import earth
from ..core import sim as coresim
from . import fc_firmware
from .mavproto import AUTOPILOTS, decode, encode, f32, mav, param_id
from .serialio import PtyLink
from .simulators import SimPose, SimulatedFixture, _Noise
from .thermal_sim import ThermalLag, apply_thermal

__all__ = ["SimulatedFlightController", "default_parameters", "instance_names"]

_REAL, _I32, _I8, _I16 = (mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_INT32, mav.MAV_PARAM_TYPE_INT8,
                          mav.MAV_PARAM_TYPE_INT16)

#: Board names per autopilot (board_version carries a vendor/product id; these are for the device list).
BOARDS = {"px4": "simulated Pixhawk 6C (PX4 1.14.3)", "ardupilot": "simulated CubeOrange (ArduCopter 4.5.7)"}
#: flight_sw_version: major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_OFFICIAL (255).
FIRMWARE = {"px4": (1, 14, 3), "ardupilot": (4, 5, 7)}


def _devid(bus_type: int, bus: int, address: int, devtype: int) -> int:
    """A sensor device id as both firmwares pack it (bus type, bus, address, device type)."""
    return (devtype << 16) | (address << 8) | (bus << 3) | bus_type


def instance_names(autopilot: str, i: int) -> dict:
    """Parameter name prefixes of IMU instance ``i`` (0-based) in the firmware's conventions."""
    if autopilot == "px4":
        return {"acc_id": f"CAL_ACC{i}_ID", "gyro_id": f"CAL_GYRO{i}_ID", "acc_off": f"CAL_ACC{i}_{{a}}OFF",
                "acc_scale": f"CAL_ACC{i}_{{a}}SCALE", "gyro_off": f"CAL_GYRO{i}_{{a}}OFF"}
    n = "" if i == 0 else str(i + 1)
    return {"acc_id": f"INS_ACC{n}_ID", "gyro_id": f"INS_GYR{n}_ID", "acc_off": f"INS_ACC{n}OFFS_{{a}}",
            "acc_scale": f"INS_ACC{n}SCAL_{{a}}", "gyro_off": f"INS_GYR{n}OFFS_{{a}}"}


def default_parameters(autopilot: str, devids: list[int]) -> dict[str, tuple[float, int]]:
    """The calibration-related parameters of a fresh vehicle: name -> (value, MAV_PARAM_TYPE), in order."""
    p: dict[str, tuple[float, int]] = {}
    if autopilot == "px4":
        p["MAV_SYS_ID"] = (1, _I32)
        p["SYS_AUTOSTART"] = (4001, _I32)
        p["SENS_BOARD_ROT"] = (0, _I32)
        for i, did in enumerate(devids):
            p[f"CAL_ACC{i}_ID"] = (did, _I32)  # PX4 keeps a slot per detected sensor, keyed by its device id
            p[f"CAL_ACC{i}_PRIO"] = (50, _I32)
            for a in "XYZ":
                p[f"CAL_ACC{i}_{a}OFF"] = (0.0, _REAL)
            for a in "XYZ":
                p[f"CAL_ACC{i}_{a}SCALE"] = (1.0, _REAL)
            p[f"CAL_GYRO{i}_ID"] = (did, _I32)
            for a in "XYZ":
                p[f"CAL_GYRO{i}_{a}OFF"] = (0.0, _REAL)
        for s in "AG":
            p[f"TC_{s}_ENABLE"] = (0, _I32)
            for i, did in enumerate(devids):
                p[f"TC_{s}{i}_ID"] = (0, _I32)
                for k in range(4):
                    for j in range(3):
                        p[f"TC_{s}{i}_X{k}_{j}"] = (0.0, _REAL)
                for n, v in (("TREF", 25.0), ("TMIN", 0.0), ("TMAX", 100.0)):
                    p[f"TC_{s}{i}_{n}"] = (v, _REAL)
        return p
    p["SYSID_THISMAV"] = (1, _I16)
    p["AHRS_ORIENTATION"] = (0, _I8)
    for i, did in enumerate(devids):
        names = instance_names("ardupilot", i)
        p[names["acc_id"]] = (did, _I32)
        p[names["gyro_id"]] = (did, _I32)
        for a in "XYZ":
            p[names["acc_off"].format(a=a)] = (0.0, _REAL)
        for a in "XYZ":
            p[names["acc_scale"].format(a=a)] = (1.0, _REAL)
        for a in "XYZ":
            p[names["gyro_off"].format(a=a)] = (0.0, _REAL)
        p[f"INS_ACC{i + 1}_CALTEMP"] = (-300.0, _REAL)
        p[f"INS_GYR{i + 1}_CALTEMP"] = (-300.0, _REAL)
    for i in range(len(devids)):
        t = f"INS_TCAL{i + 1}_"
        p[t + "ENABLE"] = (0, _I8)
        p[t + "TMIN"] = (0.0, _REAL)
        p[t + "TMAX"] = (70.0, _REAL)
        for s in ("ACC", "GYR"):
            for k in (1, 2, 3):
                for a in "XYZ":
                    p[f"{t}{s}{k}_{a}"] = (0.0, _REAL)
    return p


class _Udp:
    """The vehicle's end of a UDP link on 127.0.0.1: answers whoever spoke last (as PX4/ArduPilot ports do)."""

    def __init__(self, port: int = 0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.peer = None
        self.url = f"udpout:127.0.0.1:{self.sock.getsockname()[1]}"

    def fileno(self):
        return self.sock.fileno()

    def recv(self) -> bytes:
        try:
            data, self.peer = self.sock.recvfrom(65535)
            return data
        except (BlockingIOError, InterruptedError):
            return b""

    def send(self, data: bytes):
        if self.peer is not None:
            try:
                self.sock.sendto(data, self.peer)
            except OSError:  # the host went away: it reconnects by speaking again
                pass

    @property
    def connected(self) -> bool:
        return self.peer is not None

    def close(self):
        self.sock.close()


class _Tcp:
    """The vehicle's end of a TCP link: listens on 127.0.0.1 (as SITL and companion-computer bridges do).

    One ground station at a time; when it closes, the next to connect takes its place.
    ``url`` is pymavlink's ``tcp:127.0.0.1:PORT``.
    """

    def __init__(self, port: int = 0):
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", port))
        self.server.listen(1)
        self.server.setblocking(False)
        self.client: socket.socket | None = None
        self.url = f"tcp:127.0.0.1:{self.server.getsockname()[1]}"

    def fileno(self):
        return (self.client or self.server).fileno()

    def _drop(self):
        if self.client is not None:
            self.client.close()
            self.client = None

    def recv(self) -> bytes:
        if self.client is None:
            try:
                self.client, _ = self.server.accept()
                self.client.settimeout(1.0)  # reads follow select(); a send stuck 1 s is a dead peer
                self.client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except (BlockingIOError, InterruptedError):
                pass
            return b""
        try:
            data = self.client.recv(65535)
        except InterruptedError:
            return b""
        except OSError:  # reset by the peer, or a timeout on a line select() called readable
            data = b""
        if not data:  # the ground station closed: wait for the next one
            self._drop()
        return data

    def send(self, data: bytes):
        if self.client is None:
            return
        try:
            self.client.sendall(data)
        except OSError:  # the peer is gone (or stopped reading for 1 s): wait for the next one
            self._drop()

    @property
    def connected(self) -> bool:
        return self.client is not None

    def close(self):
        self._drop()
        self.server.close()


class _Pty:
    """The vehicle's end of a serial cable (a pty; the host opens ``url``, the slave or its symlink)."""

    def __init__(self, link: str | None):
        self.link = PtyLink(link)
        self.link.plug()
        self.url = self.link.path

    def fileno(self):
        return self.link.master

    def recv(self) -> bytes:
        try:
            return os.read(self.link.master, 65535)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:  # EIO: no host has the slave open
            return b""

    def send(self, data: bytes):
        try:
            os.write(self.link.master, data)
        except (BlockingIOError, OSError):  # a full or closed line drops bytes, like a UART
            pass

    connected = True

    def close(self):
        self.link.close()


class _Instance:
    """One IMU of the vehicle: its errors, its thermal model and lag, noise and stream bookkeeping.

    The die runs ``self_heat_c`` above what it would be unpowered (the board's own heat):
    ``T_die = lag(air) + self_heat_c``, with the case and die lags of ``thermal``
    (:class:`~imulab.devices.thermal_sim.ThermalLag`). The thermal model's
    ``reference_c`` is the die temperature in a room at ``room_c``, so at rest in
    the room the errors are the truth's bias and matrix exactly.
    """

    def __init__(self, index: int, devid: int, model: coresim.ImuModel, rng_a, rng_g, *,
                 thermal: coresim.ThermalModel, t0: float, self_heat_c: float, room_c: float = 25.0):
        self.index, self.devid, self.model = index, devid, model
        self.rng_a, self.rng_g = rng_a, rng_g
        self.self_heat_c = float(self_heat_c)
        self.thermal = dataclasses.replace(thermal, reference_c=float(room_c) + self.self_heat_c)
        self.lag = ThermalLag(self.thermal, t0, room_c)
        self.noise: tuple | None = None
        self.fs = 0.0
        self.k = 0
        self.t0 = 0.0

    def die_c(self, t_clock) -> np.ndarray:
        """The die temperature (C, what the IMU messages report) at clock times ``t_clock``."""
        return self.lag.at(t_clock)[1] + self.self_heat_c


class SimulatedFlightController:
    """A PX4- or ArduPilot-flavoured flight controller with ``imus`` IMU instances.

    Parameters
    ----------
    seed : int or None
        Seeds every instance's errors (instance i: ``ImuModel.gx3_25([seed, i])``),
        their noise and the fixture's placements.
    autopilot : "px4" or "ardupilot"
    imus : int
        Number of IMU instances (1-3).
    transport : "udp", "tcp" or "pty"
        UDP on 127.0.0.1 (``url`` is pymavlink's ``udpout:127.0.0.1:PORT``), a TCP
        server on 127.0.0.1 (``tcp:127.0.0.1:PORT``; ``udp_port`` is then its port)
        or a pseudo-terminal (``url`` is its path, the symlink ``link`` when given).
    latitude_deg, gravity
        As for :class:`~imulab.devices.simulators.SimulatedGX3`.
    """

    def __init__(self, seed: int | None = None, *, autopilot: str = "px4", imus: int = 3, transport: str = "udp",
                 link: str | None = None, udp_port: int = 0, latitude_deg: float | None = None,
                 gravity: float = earth.G0, placement_error_deg: float = 0.05, clock=time.monotonic):
        if autopilot not in AUTOPILOTS:
            raise ValueError(f"autopilot must be one of {', '.join(AUTOPILOTS)}, not {autopilot!r}")
        if not 1 <= int(imus) <= 3:
            raise ValueError("a simulated flight controller has 1 to 3 IMUs")
        if seed is None:
            seed = int(np.random.SeedSequence().entropy % (2**31))
        self.seed = int(seed)
        self.autopilot = autopilot
        self.clock = clock
        self._t_boot = clock()
        ss = np.random.SeedSequence([self.seed, 0xFC])
        rngs = [np.random.default_rng(s) for s in ss.spawn(2 + 2 * int(imus))]
        self._rng_place, self._rng_fault = rngs[0], rngs[1]
        self.uid = int(np.random.default_rng([self.seed, 0x01D]).integers(1, 2**63))
        # Sensor chips of a typical board (SPI, bus 1..3; device types of ICM-42688 / BMI088 / ICM-20602 class).
        devtypes = (0x26, 0x2B, 0x22)
        # Each die runs 15-19 C above its air; its bias(T) is a MEMS unit's (ThermalModel.gx3_25).
        self.instances = [
            _Instance(i, _devid(2, i + 1, 0, devtypes[i]),
                      coresim.ImuModel.gx3_25([self.seed, i]), rngs[2 + 2 * i], rngs[3 + 2 * i],
                      thermal=coresim.ThermalModel.gx3_25([self.seed, i, 0x7E]), t0=self._t_boot,
                      self_heat_c=15.0 + 2.0 * i)
            for i in range(int(imus))]
        self.pose = SimPose(self.device_time, gravity=gravity, latitude_deg=latitude_deg)
        self.fixture = SimulatedFixture(self, placement_error_deg=placement_error_deg)
        self.fixture.set_face("-z")
        self.params: dict[str, list] = {k: [v, t] for k, (v, t) in
                                        default_parameters(autopilot, [x.devid for x in self.instances]).items()}
        self._names = list(self.params)
        self.bytewise = autopilot == "px4"
        self.transport_kind = transport
        if transport not in ("udp", "tcp", "pty"):
            raise ValueError(f"transport must be one of udp, tcp, pty, not {transport!r}")
        self._link = {"udp": _Udp, "tcp": _Tcp}[transport](udp_port) if transport != "pty" else _Pty(link)
        self.url = self._link.url
        self._mav = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        self._mav.robust_parsing = True
        self._intervals: dict[int, float] = {}  # message id -> interval s (streams the host asked for)
        self._next_due: dict[int, float] = {}
        self._pending_list: list[int] = []
        self._next_heartbeat = 0.0
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # faults
        self.refuse: set[str] = set()          # names whose writes are refused (old value echoed)
        self.round_to: dict[str, int] = {}     # name -> decimals the firmware keeps
        self.drop_rate = 0.0                   # share of outgoing packets dropped
        self.silent_after_sets: int | None = None  # go silent after this many PARAM_SETs
        self.silent = False
        self._booting_until = 0.0
        self.stats = {"sent": 0, "dropped": 0, "received": 0, "param_sets": 0, "reboots": 0}

    # ---------------------------------------------------------------- truth
    @property
    def port(self) -> str:
        return self.url

    def device_time(self) -> float:
        return self.clock() - self._t_boot

    def truth(self, i: int) -> dict:
        """Instance ``i``'s errors as HIGHRES_IMU shows them (docs/conventions.md §3, SI), with ``thermal``
        (bias(T) polynomials about the die's room temperature, as a SimulatedGX3's)."""
        x = self.instances[i]
        t = x.model.truth()
        t["thermal"] = x.thermal.bias_poly(x.model)
        return t

    def thermal_lags(self) -> list[ThermalLag]:
        """What a simulated chamber holding the vehicle puts in its air: every IMU instance's lag."""
        return [x.lag for x in self.instances]

    def temperatures(self, i: int) -> dict:
        """Instance ``i``'s true die temperature now (C)."""
        with self._lock:
            return {"sensor_c": float(self.instances[i].die_c(self.clock())[0])}

    def corrected_truth(self, i: int) -> dict:
        """Instance ``i``'s errors after the calibration parameters the firmware applies now, at its die
        temperature now (what HIGHRES_IMU and SCALED_IMU* carry): ``S (b(T) - c(T))`` and ``S (1 + s(T)) M``
        (:func:`~imulab.devices.fc_firmware.correction`; ``b(T)``, ``s(T)`` the thermal model's)."""
        x = self.instances[i]
        with self._lock:  # the lag's history is advanced by whoever asks first (the stream thread too)
            die = x.die_c(np.array([self.clock()]))
        ba, bg = self.residual_bias(i, die)
        sc_a = self._correction(x, die)[1]
        sa, sg = x.thermal.scale_change(die)
        m = x.model
        s = np.diag(sc_a.astype(float))
        return {"accel": {"bias": ba[0].tolist(), "matrix": (s @ ((1.0 + sa[0])[:, None] * m.accel.matrix)).tolist()},
                "gyro": {"bias": bg[0].tolist(), "matrix": ((1.0 + sg[0])[:, None] * m.gyro.matrix).tolist()}}

    def residual_bias(self, i: int, die_c) -> tuple[np.ndarray, np.ndarray]:
        """Instance ``i``'s accel and gyro bias left after the parameters in force, at die temperatures
        ``die_c`` (n, 3 each): ``S (b(T) - c_a(T))`` and ``b_g(T) - c_g(T)`` (what a calibration should zero)."""
        x = self.instances[i]
        die = np.atleast_1d(np.asarray(die_c, dtype=float))
        c_a, sc_a, c_g = self._correction(x, die)
        da, dg = x.thermal.offsets(die)
        return ((x.model.accel.bias + da - c_a) * sc_a.astype(float)[None, :], x.model.gyro.bias + dg - c_g)

    def _correction(self, x: _Instance, die_c):
        """The firmware's (c_a, s_a, c_g) for instance ``x`` at die temperatures ``die_c`` (fc_firmware)."""
        with self._lock:
            values = {k: v[0] for k, v in self.params.items()}
        return fc_firmware.correction(self.autopilot, values, x.index, x.devid, die_c)

    def _corrected(self, x: _Instance, a, g, die):
        """Samples as the firmware publishes them: ``(a - c_a) s_a``, ``g - c_g`` in float32."""
        c_a, sc_a, c_g = self._correction(x, die)
        a = (np.asarray(a, dtype=np.float32) - c_a) * sc_a
        g = np.asarray(g, dtype=np.float32) - c_g
        return a.astype(float), g.astype(float)

    def value(self, name: str):
        with self._lock:
            return self.params[name][0]

    # ---------------------------------------------------------------- faults
    def reboot(self, down_s: float = 1.0):
        """Reboot: silent for ``down_s``, streams and the host's requests forgotten, parameters kept."""
        with self._lock:
            self._booting_until = self.clock() + down_s
            self._intervals.clear()
            self._next_due.clear()
            self._pending_list.clear()
            for x in self.instances:  # the sensors start afresh with the firmware
                x.noise = None
            self.stats["reboots"] += 1

    def set_silent(self, silent: bool = True):
        """The link goes quiet (cable pulled, radio out of range); False brings it back."""
        with self._lock:
            self.silent = bool(silent)
            if not silent:
                self.silent_after_sets = None

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> "SimulatedFlightController":
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name=f"sim-fc-{self.autopilot}-{self.seed}",
                                            daemon=True)
            self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def close(self):
        self.stop()
        try:
            self._link.close()
        except OSError:
            pass

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    # ---------------------------------------------------------------- I/O
    def _send(self, msg):
        with self._lock:
            if self.silent or self.clock() < self._booting_until:
                return
            if self.drop_rate and self._rng_fault.random() < self.drop_rate:
                self.stats["dropped"] += 1
                self._mav.seq = (self._mav.seq + 1) % 256  # the receiver sees the gap in seq
                return
            buf = msg.pack(self._mav)
            self._mav.seq = (self._mav.seq + 1) % 256
            self.stats["sent"] += 1
        self._link.send(buf)

    def _run(self):
        while not self._stop.is_set():
            try:
                r, _, _ = select.select([self._link], [], [], 0.01)
            except (OSError, ValueError):
                break
            if r:
                data = self._link.recv()
                if data:
                    self._receive(data)
            self._tick()

    def _receive(self, data: bytes):
        try:
            msgs = self._mav.parse_buffer(data) or []
        except mav.MAVError:
            return
        with self._lock:
            if self.silent or self.clock() < self._booting_until:
                return
        for m in msgs:
            self.stats["received"] += 1
            t = m.get_type()
            if t == "PARAM_REQUEST_LIST":
                with self._lock:
                    self._pending_list = list(range(len(self._names)))
            elif t == "PARAM_REQUEST_READ":
                name = param_id(m.param_id)
                idx = m.param_index
                if idx >= 0 and idx < len(self._names):
                    self._param_value(self._names[idx])
                elif name in self.params:
                    self._param_value(name)
            elif t == "PARAM_SET":
                self._param_set(param_id(m.param_id), m.param_value, m.param_type)
            elif t == "COMMAND_LONG":
                self._command(m)

    def _param_value(self, name: str):
        with self._lock:
            v, ptype = self.params[name]
            idx = self._names.index(name)
        self._send(mav.MAVLink_param_value_message(name.encode(), encode(v, ptype, self.bytewise), ptype,
                                                   len(self._names), idx))

    def _param_set(self, name: str, raw: float, ptype_sent: int):
        with self._lock:
            self.stats["param_sets"] += 1
            if self.silent_after_sets is not None and self.stats["param_sets"] > self.silent_after_sets:
                self.silent = True
                return
            if name not in self.params:
                return  # both firmwares ignore an unknown name (the host times out and says so)
            v_old, ptype = self.params[name]
            value = decode(raw, ptype, self.bytewise)
            if not (isinstance(value, int) or math.isfinite(value)):
                value = v_old
            if name in self.refuse:
                value = v_old
            elif name in self.round_to:
                value = f32(round(float(value), self.round_to[name]))
            self.params[name][0] = value
        self._param_value(name)

    def _command(self, m):
        cmd = m.command
        result = mav.MAV_RESULT_ACCEPTED
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, us = int(m.param1), float(m.param2)
            with self._lock:
                if us <= 0:
                    self._intervals.pop(msg_id, None)
                else:
                    # The same request again (a ground station that reconnected, a retry) changes nothing:
                    # the sensors keep their sample clock, as a real autopilot's do.
                    again = self._intervals.get(msg_id) == us * 1e-6
                    self._intervals[msg_id] = us * 1e-6
                    if not again:
                        self._next_due[msg_id] = self.device_time()
                    if msg_id == mav.MAVLINK_MSG_ID_HIGHRES_IMU and not again:
                        self._start_streams(1e6 / us)
        elif cmd == mav.MAV_CMD_REQUEST_MESSAGE and int(m.param1) == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._autopilot_version()
        elif cmd == mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN and int(m.param1) == 1:
            self._send(mav.MAVLink_command_ack_message(cmd, result))
            self.reboot()
            return
        else:
            result = mav.MAV_RESULT_UNSUPPORTED
        self._send(mav.MAVLink_command_ack_message(cmd, result))

    def _autopilot_version(self):
        ma, mi, pa = FIRMWARE[self.autopilot]
        caps = mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | \
            mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        caps |= (mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE if self.bytewise
                 else mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
        self._send(mav.MAVLink_autopilot_version_message(
            caps, (ma << 24) | (mi << 16) | (pa << 8) | 255, 0, 0, 53 if self.autopilot == "px4" else 140,
            [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0035, self.uid, [0] * 18))

    def _start_streams(self, fs: float):
        """Stream at ``fs``. At the rate the sensors already ran at, they go on from where they are:
        the same sample grid and the same in-run bias wander (the samples of the pause are skipped, not
        redrawn), so a stream paused and asked for again is one continuous sensor record."""
        now = self.device_time()
        for x in self.instances:
            if x.noise is not None and x.fs == float(fs):
                k_now = max(x.k, int(math.floor((now - x.t0) * x.fs)))
                for nz in x.noise:
                    nz.skip(k_now - x.k)
                x.k = k_now
                continue
            x.fs = float(fs)
            x.k = 0
            x.t0 = now
            x.noise = (_Noise(x.model.accel, fs, x.rng_a), _Noise(x.model.gyro, fs, x.rng_g))

    # ---------------------------------------------------------------- streams
    def _tick(self):
        now_c = self.clock()
        with self._lock:
            if self.silent or now_c < self._booting_until or not self._link.connected:
                return
            beat = now_c >= self._next_heartbeat
            if beat:
                self._next_heartbeat = now_c + 1.0
            pending = self._pending_list[:40]  # ~40 parameters per 10 ms tick: a list takes a fraction of a second
            del self._pending_list[:40]
            intervals = dict(self._intervals)
        if beat:
            mav_type = mav.MAV_TYPE_QUADROTOR
            self._send(mav.MAVLink_heartbeat_message(mav_type, AUTOPILOTS[self.autopilot], 0, 0,
                                                     mav.MAV_STATE_STANDBY, 3))
        for idx in pending:
            self._param_value(self._names[idx])
        if mav.MAVLINK_MSG_ID_HIGHRES_IMU in intervals:
            self._stream_highres()
        t = self.device_time()
        for msg_id, dt in intervals.items():
            if msg_id == mav.MAVLINK_MSG_ID_HIGHRES_IMU:
                continue
            due = self._next_due.get(msg_id, t)
            if t >= due:
                self._next_due[msg_id] = max(due + dt, t)
                self._stream_scaled(msg_id, t)

    def _samples(self, x: _Instance, ts: np.ndarray):
        """Raw (before calibration) accel and gyro of instance x at device times ts, and its die temperature."""
        f, w = self.pose.inputs(ts)
        n = len(ts)
        a = x.model.accel.deterministic(f) + x.noise[0].draw(n)
        g = x.model.gyro.deterministic(w, specific_force=f) + x.noise[1].draw(n)
        with self._lock:  # a chamber may be changing the lag's air
            die = x.die_c(ts + self._t_boot)
        a, g = apply_thermal(x.model, x.thermal, die, a, g, f, w)
        return a, g, die

    def _stream_highres(self):
        t = self.device_time()
        for x in self.instances:
            if x.noise is None:
                continue
            k_end = int(math.floor((t - x.t0) * x.fs)) + 1
            if k_end <= x.k:
                continue
            ks = np.arange(x.k, min(k_end, x.k + 200))
            x.k = int(ks[-1]) + 1
            ts = x.t0 + ks / x.fs
            a, g, die = self._samples(x, ts)
            a, g = self._corrected(x, a, g, die)  # PX4's and ArduPilot's HIGHRES_IMU: after the calibration
            for j in range(len(ks)):
                self._send(mav.MAVLink_highres_imu_message(
                    int(round(ts[j] * 1e6)), *a[j].tolist(), *g[j].tolist(), 0.21, 0.0, 0.42, 1013.25, 0.0, 0.0,
                    float(die[j]), 0x103F, x.index))

    def _stream_scaled(self, msg_id: int, t: float):
        ids = {mav.MAVLINK_MSG_ID_SCALED_IMU: 0, mav.MAVLINK_MSG_ID_SCALED_IMU2: 1, mav.MAVLINK_MSG_ID_SCALED_IMU3: 2}
        if msg_id == mav.MAVLINK_MSG_ID_RAW_IMU:
            for x in self.instances:
                a, g, die = self._one(x, t)
                if self.autopilot == "ardupilot":  # ArduPilot's RAW_IMU is the corrected sensor; PX4's is raw
                    a, g = (v[0] for v in self._corrected(x, a[None], g[None], np.array([die])))
                self._send(mav.MAVLink_raw_imu_message(int(t * 1e6), *_mg(a), *_mrad(g), 0, 0, 0, x.index,
                                                       int(round(die * 100))))
            return
        i = ids.get(msg_id)
        if i is None or i >= len(self.instances):
            return
        x = self.instances[i]
        a, g, die = self._one(x, t)
        a, g = (v[0] for v in self._corrected(x, a[None], g[None], np.array([die])))
        cls = {0: mav.MAVLink_scaled_imu_message, 1: mav.MAVLink_scaled_imu2_message,
               2: mav.MAVLink_scaled_imu3_message}[i]
        self._send(cls(int(t * 1e3) & 0xFFFFFFFF, *_mg(a), *_mrad(g), 0, 0, 0, int(round(die * 100))))

    def _one(self, x: _Instance, t: float):
        """Noise-free accel, gyro (with the thermal errors) and die temperature of instance x at device time t."""
        f, w = self.pose.inputs(np.array([t]))
        a, g = x.model.accel.deterministic(f), x.model.gyro.deterministic(w, specific_force=f)
        with self._lock:
            die = x.die_c(np.array([t + self._t_boot]))
        a, g = apply_thermal(x.model, x.thermal, die, a, g, f, w)
        return a[0], g[0], float(die[0])


def _mg(a) -> list[int]:
    return [int(np.clip(round(v / earth.G0 * 1000.0), -32768, 32767)) for v in a]


def _mrad(g) -> list[int]:
    return [int(np.clip(round(v * 1000.0), -32768, 32767)) for v in g]


def run_vehicle_simulator(*, autopilot: str = "px4", imus: int = 3, link: str | None = None, udp_port: int = 0,
                          seed: int | None = None, tcp_port: int | None = None) -> int:
    """``imulab simulate vehicle``: a simulated flight controller until SIGTERM/SIGINT.

    On a pty (``link`` given: the symlink to it), a TCP server on 127.0.0.1
    (``tcp_port`` given, 0 = any) or UDP 127.0.0.1 (``udp_port``, 0 = any);
    prints where a ground station or ``POST /api/devices`` (kind vehicle) reaches it.
    """
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        try:
            transport = "pty" if link else "tcp" if tcp_port is not None else "udp"
            fc = SimulatedFlightController(seed, autopilot=autopilot, imus=imus, transport=transport, link=link,
                                           udp_port=tcp_port if transport == "tcp" else udp_port)
        except (ValueError, OSError) as e:
            print(f"imulab simulate vehicle: {e}", file=sys.stderr)
            return 2
        with fc:
            print(f"simulated {autopilot} flight controller (seed {fc.seed}, {imus} IMUs, uid {fc.uid:016X}) on "
                  f"{fc.url}. Stop with SIGTERM or Ctrl-C.", file=sys.stderr, flush=True)
            while not stop.wait(0.2):
                pass
        return 0
    finally:
        for s, h in old.items():
            signal.signal(s, h)
