"""MAVLink 2 pieces shared by the flight-controller driver and its simulator.

One place for the dialect (pymavlink's generated ``common`` dialect, MAVLink 2
framing), the parameter value encodings and the per-type comparison.

Parameter values travel in the ``float param_value`` field of PARAM_VALUE and
PARAM_SET whatever their type (MAVLink parameter protocol,
https://mavlink.io/en/services/parameter.html):

* PX4 encodes integers *bytewise*: the int's bytes are copied into the float
  (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``);
* ArduPilot *casts*: the float holds the integer's value
  (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST``).

The autopilot says which in AUTOPILOT_VERSION.capabilities; :func:`encode`
and :func:`decode` take that flag.
"""

from __future__ import annotations

import math
import struct

from pymavlink.dialects.v20 import common as mav

__all__ = ["mav", "PARAM_TYPES", "INT_TYPES", "encode", "decode", "same_value", "param_id", "AUTOPILOTS",
           "IMU_MESSAGES"]

#: MAV_PARAM_TYPE -> (name, struct format) for the types autopilots use.
PARAM_TYPES = {
    mav.MAV_PARAM_TYPE_UINT8: ("UINT8", "<B"), mav.MAV_PARAM_TYPE_INT8: ("INT8", "<b"),
    mav.MAV_PARAM_TYPE_UINT16: ("UINT16", "<H"), mav.MAV_PARAM_TYPE_INT16: ("INT16", "<h"),
    mav.MAV_PARAM_TYPE_UINT32: ("UINT32", "<I"), mav.MAV_PARAM_TYPE_INT32: ("INT32", "<i"),
    mav.MAV_PARAM_TYPE_REAL32: ("REAL32", "<f"),
}
INT_TYPES = frozenset(t for t in PARAM_TYPES if t != mav.MAV_PARAM_TYPE_REAL32)

#: autopilot name -> MAV_AUTOPILOT
AUTOPILOTS = {"px4": mav.MAV_AUTOPILOT_PX4, "ardupilot": mav.MAV_AUTOPILOT_ARDUPILOTMEGA}

#: Message ids of the IMU streams the driver decodes.
IMU_MESSAGES = {"HIGHRES_IMU": mav.MAVLINK_MSG_ID_HIGHRES_IMU, "SCALED_IMU": mav.MAVLINK_MSG_ID_SCALED_IMU,
                "SCALED_IMU2": mav.MAVLINK_MSG_ID_SCALED_IMU2, "SCALED_IMU3": mav.MAVLINK_MSG_ID_SCALED_IMU3,
                "RAW_IMU": mav.MAVLINK_MSG_ID_RAW_IMU}


def f32(x: float) -> float:
    """``x`` rounded to IEEE single precision (what a REAL32 parameter can hold)."""
    return struct.unpack("<f", struct.pack("<f", float(x)))[0]


def encode(value: float, ptype: int, bytewise: bool) -> float:
    """The float to put in ``param_value`` for ``value`` of MAV_PARAM_TYPE ``ptype``."""
    if ptype == mav.MAV_PARAM_TYPE_REAL32:
        return f32(value)
    iv = int(round(float(value)))
    if not bytewise:
        return float(iv)
    fmt = PARAM_TYPES[ptype][1]
    raw = struct.pack(fmt, iv).ljust(4, b"\0")
    return struct.unpack("<f", raw)[0]


def decode(param_value: float, ptype: int, bytewise: bool) -> float | int:
    """The parameter's value from the ``param_value`` float of a PARAM_VALUE."""
    if ptype == mav.MAV_PARAM_TYPE_REAL32:
        return f32(param_value)
    if not bytewise:
        return int(round(param_value))
    fmt = PARAM_TYPES.get(ptype, ("", "<i"))[1]
    raw = struct.pack("<f", param_value)[:struct.calcsize(fmt)]
    return struct.unpack(fmt, raw)[0]


def same_value(wanted: float, got: float, ptype: int) -> bool:
    """Did the parameter take ``wanted``? Integers exactly; REAL32 to its own precision.

    A REAL32 holds ``wanted`` rounded to single precision (relative spacing
    2**-23 ~ 1.19e-7), so a read-back within 2 ulp of float32(wanted) took;
    anything further was changed (rounded or clamped) by the autopilot.
    """
    if ptype in INT_TYPES:
        return int(round(float(wanted))) == int(round(float(got)))
    w, g = f32(wanted), f32(got)
    if w == g:
        return True
    if not (math.isfinite(w) and math.isfinite(g)):
        return False
    return abs(w - g) <= 2.0 * 2.0 ** -23 * max(abs(w), abs(g), 1e-30)


def param_id(raw) -> str:
    """PARAM_VALUE's 16-char id as text (pymavlink gives str or bytes, NUL padded when shorter)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\0", 1)[0]
