from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class DeviceConnect(BaseModel):
    """Connect an instrument on a serial port of the workbench host."""

    model_config = ConfigDict(extra="forbid")

    port: str = Field(..., min_length=1, max_length=400, description="Device path, e.g. /dev/ttyUSB0 (or a symlink); "
                      "a vehicle also on udpin:HOST:PORT (listen), udpout:HOST:PORT or tcp:HOST:PORT")
    kind: Literal["imu", "gps", "vehicle"] = Field("imu", description="imu (3DM-GX3-25), gps (NMEA) or vehicle (a "
                                                                  "PX4 / ArduPilot flight controller over MAVLink)")
    baud: int | None = Field(None, gt=0, le=4_000_000, description="Line speed (IMU 115200, GPS 9600 if omitted)")
    rate_hz: float | None = Field(None, gt=0, le=1000, description="IMU output rate to set (200 Hz if omitted)")


class ChamberSetpoint(BaseModel):
    """Where a temperature chamber goes next."""

    model_config = ConfigDict(extra="forbid")

    setpoint_c: float = Field(ge=-100, le=200, description="Air temperature to reach and hold, C")
    ramp_c_min: float | None = Field(None, gt=0, le=50, description="Ramp rate, C/min (the chamber's default if "
                                                                   "omitted)")


class SensorTruth(BaseModel):
    model_config = ConfigDict(extra="allow")

    bias: list[float]
    matrix: list[list[float]]


class ThermalTruth(BaseModel):
    """bias(T) = sum c_k (T - reference_c)^k per axis (m/s^2, rad/s), c_0 the bias at reference_c."""

    model_config = ConfigDict(extra="allow")

    reference_c: float
    accel_bias_poly: list[list[float]]
    gyro_bias_poly: list[list[float]]


class DeviceTruth(BaseModel):
    """The simulator's true error model (docs/conventions.md §3 ``measured = bias + matrix @ true``, SI)."""

    model_config = ConfigDict(extra="allow")

    accel: SensorTruth
    gyro: SensorTruth
    thermal: ThermalTruth | None = None


class DevicePublic(BaseModel):
    """A connected device. IMUs add ``serial``, ``firmware``, ``rate_hz``, ``settings``, ``stats``; rate tables
    ``state``; GPS ``last_fix``, ``counts``; chambers ``state`` (``setpoint_c``, ``air_c``, ``stable``);
    simulated IMUs ``truth`` and ``pose``; IMUs ``temperature_c`` (0xD1, the inertial boards). Vehicles (flight
    controllers over MAVLink) ``autopilot`` ("px4" | "ardupilot"), ``firmware``, ``uid``, ``imus`` (the ids of
    their IMU instances, each an "imu" device with ``vehicle`` and ``instance``)."""

    model_config = ConfigDict(extra="allow")

    id: str
    kind: Literal["imu", "rate-table", "gps", "chamber", "vehicle"]
    model: str
    simulated: bool
    status: str = Field(description="connecting | streaming | disconnected | error | stopped | ready")
    message: str = ""
    port: str | None = None
    truth: DeviceTruth | dict[str, DeviceTruth] | None = Field(
        None, description="Simulated IMU: its truth; simulated vehicle: the truth of each IMU instance by id")
    live: str | None = Field(None, description="WebSocket path of the live data (IMU and GPS)")
