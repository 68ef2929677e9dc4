"""Errors of the device layer, written for the technician at the bench.

Every message says what happened on which port and what to try next. The app
maps them to HTTP answers (a missing port or a wrong device is the user's to
fix; a device that stops answering is a 503-like condition).
"""

from __future__ import annotations

__all__ = [
    "DeviceError",
    "PortNotFound",
    "DeviceTimeout",
    "DeviceMismatch",
    "BaudMismatch",
    "DeviceDisconnected",
    "CommandRejected",
]


class DeviceError(Exception):
    """Base class: ``port`` names the serial port, ``message`` the fix."""

    def __init__(self, port: str, message: str):
        super().__init__(message)
        self.port = port
        self.message = message

    def to_dict(self) -> dict:
        return {"port": self.port, "error": type(self).__name__, "message": self.message}


class PortNotFound(DeviceError):
    """The port path does not exist or cannot be opened."""


class DeviceTimeout(DeviceError):
    """The unit did not answer a command (or stopped streaming) in time."""


class DeviceMismatch(DeviceError):
    """Another kind of device answers on the port (ID string mismatch)."""


class BaudMismatch(DeviceError):
    """Bytes arrive but none forms a valid record: the line speed is wrong."""


class DeviceDisconnected(DeviceError):
    """The port went away (cable pulled, pty closed)."""


class CommandRejected(DeviceError):
    """The unit answered 0x21 0x00 0x21 (wrong confirm bytes) or an invalid value."""
