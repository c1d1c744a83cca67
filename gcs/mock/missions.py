"""The mock's answers to the MISSION_* protocol: it flies no missions, fences or rally
points, and says so in the protocol's own terms so that a ground station that asks
(MAVSDK, MAVProxy, QGroundControl connect by downloading the mission) does not wait
for a timeout:

* MISSION_REQUEST_LIST: MISSION_COUNT 0 for the asked mission_type (as ArduCopter SITL
  answers an empty vehicle);
* MISSION_COUNT (an upload): count 0 is a clear, MISSION_ACK ACCEPTED; more items,
  MISSION_ACK MAV_MISSION_UNSUPPORTED;
* MISSION_CLEAR_ALL: MISSION_ACK ACCEPTED (nothing to clear);
* MISSION_REQUEST_INT / MISSION_REQUEST (an item of a download that has none):
  MISSION_ACK MAV_MISSION_INVALID_SEQUENCE (ArduCopter SITL's answer);
* MISSION_ITEM_INT / MISSION_ITEM outside an upload: MISSION_ACK MAV_MISSION_UNSUPPORTED.

Every answer goes to the sender (target_system/component = its ids) and echoes the
mission_type.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

MISSION_MESSAGES = frozenset(
    {
        "MISSION_REQUEST_LIST",
        "MISSION_COUNT",
        "MISSION_CLEAR_ALL",
        "MISSION_REQUEST_INT",
        "MISSION_REQUEST",
        "MISSION_ITEM_INT",
        "MISSION_ITEM",
    }
)
"""Message types :func:`mission_answer` handles."""


def mission_answer(msg: mavlink.MAVLink_message, mav: mavlink.MAVLink) -> list[mavlink.MAVLink_message]:
    """The reply to one MISSION_* message addressed to the vehicle (see the module docstring)."""
    t = msg.get_type()
    src, comp = msg.get_srcSystem(), msg.get_srcComponent()
    mtype = int(getattr(msg, "mission_type", mavlink.MAV_MISSION_TYPE_MISSION))
    if t == "MISSION_REQUEST_LIST":
        return [mav.mission_count_encode(src, comp, 0, mtype)]
    if t == "MISSION_COUNT":
        result = mavlink.MAV_MISSION_ACCEPTED if msg.count == 0 else mavlink.MAV_MISSION_UNSUPPORTED
    elif t == "MISSION_CLEAR_ALL":
        result = mavlink.MAV_MISSION_ACCEPTED
    elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
        result = mavlink.MAV_MISSION_INVALID_SEQUENCE
    else:
        result = mavlink.MAV_MISSION_UNSUPPORTED
    return [mav.mission_ack_encode(src, comp, result, mtype)]
