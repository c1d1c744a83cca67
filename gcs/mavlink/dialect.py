"""The ONE place where the MAVLink wire version and dialect are chosen.

Sets ``MAVLINK20=1`` before pymavlink's ``mavutil`` is imported (and re-selects the
dialect if somebody imported mavutil first). Every gcs module takes ``mavutil`` and the
generated dialect module ``mavlink`` from here (or from :mod:`gcs.mavlink.link`, which
re-exports both).
"""

from __future__ import annotations

import os
from typing import Any

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # (must follow MAVLINK20)

if mavutil.mavlink is None or getattr(mavutil.mavlink, "WIRE_PROTOCOL_VERSION", "") != "2.0":
    mavutil.set_dialect(getattr(mavutil, "current_dialect", None) or os.environ.get("MAVLINK_DIALECT", "all"))

mavlink: Any = mavutil.mavlink
"""The generated pymavlink dialect module (MAVLink 2): message classes, enums, constants."""

__all__ = ["mavlink", "mavutil"]
