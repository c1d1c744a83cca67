"""How an integer parameter's value travels in the float of PARAM_VALUE and PARAM_SET.

Two encodings (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE / _C_CAST):

* ``"c_cast"`` (ArduPilot): the float is the integer's value, ``(float) value``;
* ``"bytewise"`` (PX4): the float's four bytes are the integer's little-endian bytes
  (padded with zeros), i.e. the integer reinterpreted as a float.

Floats (MAV_PARAM_TYPE_REAL32) travel as themselves in both. Pure functions on plain
numbers, no pymavlink: the station's :mod:`gcs.mavlink.commands` and the mock
vehicle's parameter store both use them (a mock process need not import the
station's link layer for them).
"""

from __future__ import annotations

import math
import struct
from typing import Literal

__all__ = ["ParamEncoding", "decode_param_value", "encode_param_value"]

ParamEncoding = Literal["c_cast", "bytewise"]
"""How integer parameters travel in PARAM_VALUE's float."""

_INT_FORMATS = {
    1: "<B",  # MAV_PARAM_TYPE_UINT8
    2: "<b",  # MAV_PARAM_TYPE_INT8
    3: "<H",  # MAV_PARAM_TYPE_UINT16
    4: "<h",  # MAV_PARAM_TYPE_INT16
    5: "<I",  # MAV_PARAM_TYPE_UINT32
    6: "<i",  # MAV_PARAM_TYPE_INT32
}
"""struct format of each integer MAV_PARAM_TYPE that fits the 4-byte float (the
64-bit types do not; they and REAL32/REAL64 travel as floats)."""


def encode_param_value(value: float, param_type: int, encoding: ParamEncoding) -> float:
    """The float to put in PARAM_SET for ``value`` of MAV_PARAM_TYPE ``param_type``."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None or encoding == "c_cast":
        return float(value)
    raw = struct.pack(fmt, int(value)).ljust(4, b"\x00")
    return struct.unpack("<f", raw)[0]


def decode_param_value(raw: float, param_type: int, encoding: ParamEncoding) -> float:
    """The parameter's value from PARAM_VALUE's float ``raw``; ``ValueError`` for an
    integer parameter whose c-cast float is NaN or infinite."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        return float(raw)
    if encoding == "c_cast":
        if not math.isfinite(raw):
            raise ValueError(f"{raw} is not an integer")
        return float(round(raw))
    size = struct.calcsize(fmt)
    return float(struct.unpack(fmt, struct.pack("<f", raw)[:size])[0])
