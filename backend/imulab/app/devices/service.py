"""Devices: the DeviceManager's answers as API answers, and its errors as 4xx a technician can act on."""

from __future__ import annotations

import logging
import os
import re
import stat

from ..config import get_settings
from ...core.errors import InputError
from ...devices.errors import BaudMismatch, DeviceError, DeviceMismatch, DeviceTimeout, PortNotFound
from ...devices.manager import DeviceManager
from ..errors import Conflict, FieldError, ImulabError, NotFound
from ..pubsub import LocalBus, make_bus
from ..recordings.recorder import Recorder
from .relay import RelayRecorder, RemoteDevices

log = logging.getLogger("imulab.devices")

#: Device errors -> (HTTP status, field the technician fixes, error type).
_ERRORS = [
    (PortNotFound, 422, "port", "port_not_found"),
    (DeviceTimeout, 422, "port", "device_timeout"),
    (DeviceMismatch, 422, "port", "device_mismatch"),
    (BaudMismatch, 422, "baud", "baud_mismatch"),
]


def device_error(exc: DeviceError) -> ImulabError:
    """A 4xx whose detail is the driver's message (it names the port, the problem and the fix)."""
    if "already connected" in exc.message:
        return Conflict(exc.message)
    for cls, status, field, kind in _ERRORS:
        if isinstance(exc, cls):
            break
    else:
        status, field, kind = 422, "port", "device_error"
    return FieldError(field, exc.message, type=kind, status_code=status)


def with_links(d: dict) -> dict:
    if d["kind"] in ("imu", "gps"):
        d["live"] = f"/api/devices/{d['id']}/live"
    return d


def list_devices(devices) -> list[dict]:
    return [with_links(d) for d in devices.devices()]


def get(devices, device_id: str) -> dict:
    try:
        return with_links(devices.get(device_id))
    except KeyError:
        raise NotFound(f"device {device_id!r}") from None


def check_port(port: str) -> None:
    """Only device paths: no pyserial URLs (socket://, rfc2217://: the server would dial out), no files."""
    if "://" in port or port.startswith("spy:") or port.startswith("loop:"):
        raise InputError("port", f"{port!r} is a URL; give the device path of the serial port, e.g. /dev/ttyUSB0")
    if not os.path.isabs(port):
        raise InputError("port", f"{port!r} is not an absolute path; give the full device path, e.g. /dev/ttyUSB0")
    if os.path.lexists(port):
        try:
            mode = os.stat(port).st_mode
        except OSError:
            return  # a dangling link: the driver says "does not exist"
        if not stat.S_ISCHR(mode):
            raise InputError("port", f"{port} is not a serial device (not a character device); give the device "
                                     "path of the serial port, e.g. /dev/ttyUSB0 (ls /dev/serial/by-id/ lists them)")


#: MAVLink links a vehicle may use besides a serial port (pymavlink's connection strings).
#: The host is an IPv4 address (or localhost): no name lookups on behalf of a request.
VEHICLE_URL = re.compile(r"^(udpin|udpout|tcp):(localhost|[0-9]{1,3}(\.[0-9]{1,3}){3}):[0-9]{1,5}$")


def connect(devices, *, port: str, kind: str, baud: int | None, rate_hz: float | None) -> dict:
    if kind == "vehicle" and VEHICLE_URL.match(port):
        pass  # a network link: pymavlink opens it
    elif kind == "vehicle" and "://" not in port and ":" in port.split("/")[0]:
        raise InputError("port", f"{port!r} is not a link a vehicle can use; give a serial device path "
                                 "(/dev/ttyACM0), udpin:0.0.0.0:14550, udpout:IP:PORT or tcp:IP:PORT (an IPv4 address)")
    else:
        check_port(port)
    try:
        if kind == "vehicle":
            if rate_hz is not None and not 1 <= rate_hz <= 400:
                raise InputError("rate_hz", "a vehicle streams its IMUs at 1 to 400 Hz; 100 Hz if omitted")
            # pymavlink (~1 s to import) only once a vehicle connects: a server starts without it
            from ...devices import mavlink

            return with_links(mavlink.connect(devices, port, baud=baud or 57600,
                                              imu_rate_hz=rate_hz if rate_hz is not None else 100.0)[0])
        if kind == "imu":
            d = devices.connect(port, kind="imu", baud=baud, rate_hz=rate_hz if rate_hz is not None else 200.0)
        else:
            if rate_hz is not None:
                raise InputError("rate_hz", "a GPS sends at its own rate; leave rate_hz out for kind 'gps'")
            d = devices.connect(port, kind="gps", baud=baud)
    except DeviceError as e:
        log.info("connecting %s failed: %s", port, e.message)
        raise device_error(e) from None
    return with_links(d)


def set_chamber(devices, device_id: str, *, setpoint_c: float, ramp_c_min: float | None) -> dict:
    """Send a temperature chamber to ``setpoint_c`` (at ``ramp_c_min``); the device with its new state."""
    try:
        chamber = devices.chamber(device_id)
    except KeyError:
        try:
            kind = devices.get(device_id)["kind"]
        except KeyError:
            raise NotFound(f"device {device_id!r}") from None
        raise InputError("device", f"device {device_id!r} is a {kind}, not a temperature chamber") from None
    try:
        chamber.set_setpoint(setpoint_c, ramp_c_min)
    except DeviceError as e:
        raise device_error(e) from None
    return get(devices, device_id)


def disconnect(devices, device_id: str) -> None:
    try:
        devices.disconnect(device_id)
    except KeyError:
        raise NotFound(f"device {device_id!r}") from None


# ---------------------------------------------------------------- app lifecycle
def create_state(app, settings, session_factory) -> None:
    """``app.state.bus``, ``app.state.devices`` (a DeviceManager) and ``app.state.recorder``; nothing connects yet.

    In relay mode (``settings.relay``) the devices are the stations' (:mod:`.relay`) and the bus is
    PostgreSQL's LISTEN/NOTIFY (:mod:`imulab.app.pubsub`); otherwise everything stays in this process.
    """
    if getattr(settings, "relay", False):
        app.state.bus = make_bus(settings.database_url)
        app.state.devices = RemoteDevices(session_factory, app.state.bus)
        app.state.recorder = RelayRecorder(session_factory, app.state.devices)
        return
    app.state.bus = LocalBus()
    app.state.devices = DeviceManager()
    app.state.recorder = Recorder(session_factory, app.state.devices)


def startup(app) -> None:
    """Mark recordings a stopped server left behind; with ``--simulate`` connect the simulated bench."""
    app.state.bus.start()
    app.state.recorder.recover()
    settings = app.state.settings
    if getattr(settings, "relay", False):
        return
    if settings.simulate:
        devs = app.state.devices.connect_simulated(seed=settings.simulate_seed, rate_hz=200.0,
                                                   chamber_speed=settings.simulate_chamber_speed,
                                                   imus=settings.simulate_imus)
        log.info("simulated devices: %s", ", ".join(f"{d['id']} ({d['model']})" for d in devs))
        knock_simulated(app.state.devices, get_settings().simulate_knock)
        connect_simulated_vehicle(app.state.devices, settings.simulate_seed)


def knock_simulated(dm, spec: str | None) -> None:
    """IMULAB_SIMULATE_KNOCK ``imu-2:+y,imu-3:-x``: each named unit rattles the first time it is turned that face up."""
    for item in filter(None, (x.strip() for x in (spec or "").split(","))):
        imu, _, face = (x.strip() for x in item.partition(":"))
        try:
            fixture = dm.fixture(imu)
        except KeyError:
            fixture = None
        if fixture is None or not face:
            log.warning("IMULAB_SIMULATE_KNOCK %r: no simulated IMU %r on a fixture, or no face; ignored", item, imu)
            continue
        try:
            fixture.knock_on(face)
        except InputError as e:
            log.warning("IMULAB_SIMULATE_KNOCK %r: %s; ignored", item, e)
            continue
        log.info("simulated %s rattles the first time it is turned %s up", imu, face)


def connect_simulated_vehicle(dm, seed, device_id: str = "vehicle-1") -> None:
    """``--simulate``'s flight controller (docs/vehicles.md): PX4; IMULAB_SIMULATE_AUTOPILOT=ardupilot or none.

    It goes into the first simulated chamber (IMULAB_SIMULATE_VEHICLE_IN_CHAMBER=0: it stays outside)."""
    autopilot = get_settings().simulate_autopilot
    if autopilot == "none":  # the bench without a vehicle
        return
    # pymavlink (~1 s to import) only once a vehicle connects: a server starts without it
    from ...devices import mavlink

    try:
        devs, fc = mavlink.connect_simulated(dm, seed=seed, autopilot=autopilot, device_id=device_id)
    except (DeviceError, ValueError) as e:  # the bench still serves its other devices
        log.warning("the simulated flight controller did not connect: %s", e)
        return
    if get_settings().simulate_vehicle_in_chamber:  # its IMUs follow the chamber's air (a thermal procedure)
        for d in dm.devices():
            if d["kind"] == "chamber" and d["simulated"]:
                dm.chamber(d["id"]).attach(fc)
                log.info("simulated vehicle %s is in the chamber %s", device_id, d["id"])
                break
    log.info("simulated vehicle: %s", ", ".join(f"{d['id']} ({d['model']})" for d in devs))


def shutdown(app) -> None:
    """Write and close every recording (interrupted), then stop every device."""
    app.state.recorder.shutdown()
    app.state.devices.shutdown()
    app.state.bus.close()
