"""Autopilot profiles: one module per autopilot family behind
:class:`~gcs.mavlink.profiles.base.AutopilotProfile`, chosen by :func:`profile_for`
from HEARTBEAT.autopilot or by the mission's per-vehicle ``profile`` override."""

from __future__ import annotations

from ...errors import GcsError
from ..link import mavlink
from .ardupilot import OFFBOARD_MODES, ArduPilotProfile
from .base import AutopilotProfile, CommandSpec, SetpointTimeout, StreamRequest, ThrustDefaults
from .mock import Imitation, MockProfile
from .px4 import Px4Profile

__all__ = [
    "PROFILE_NAMES",
    "ArduPilotProfile",
    "AutopilotProfile",
    "CommandSpec",
    "MockProfile",
    "ProfileError",
    "Px4Profile",
    "SetpointTimeout",
    "StreamRequest",
    "ThrustDefaults",
    "profile_for",
]

PROFILE_NAMES = ("auto", "px4", "ardupilot", "mock")
"""Values of the mission's ``profile`` field."""


class ProfileError(GcsError):
    """No profile fits the vehicle, or the override names no profile."""


def _autopilot_label(autopilot: int | None) -> str:
    if autopilot is None:
        return "no HEARTBEAT yet"
    entry = mavlink.enums["MAV_AUTOPILOT"].get(autopilot)
    return f"{entry.name} ({autopilot})" if entry is not None else f"autopilot {autopilot}"


def profile_for(
    heartbeat_autopilot: int | None, override: str | None = None, ardupilot_mode: str = "GUIDED"
) -> AutopilotProfile:
    """The profile of a vehicle.

    ``override`` "px4", "ardupilot" or "mock" wins; None or "auto" picks from
    ``heartbeat_autopilot`` (HEARTBEAT.autopilot): MAV_AUTOPILOT_PX4 (12) -> PX4,
    MAV_AUTOPILOT_ARDUPILOTMEGA (3) -> ArduPilot. The mock imitates ArduPilot when it
    reports 3, PX4 otherwise. ``ardupilot_mode`` (a key of
    :data:`gcs.mavlink.profiles.ardupilot.OFFBOARD_MODES`) is the mode an ArduPilot
    vehicle flies the mission in. Raises :class:`ProfileError` for anything else.
    """
    if ardupilot_mode not in OFFBOARD_MODES:
        raise ProfileError(f"unknown ArduPilot mode {ardupilot_mode!r}; allowed: {', '.join(OFFBOARD_MODES)}")
    mode = OFFBOARD_MODES[ardupilot_mode]
    choice = "auto" if override is None else override.strip().lower()
    if choice == "px4":
        return Px4Profile()
    if choice == "ardupilot":
        return ArduPilotProfile(offboard_custom_mode=mode)
    if choice == "mock":
        imitates: Imitation = "ardupilot" if heartbeat_autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA else "px4"
        return MockProfile(imitates=imitates, ardupilot_mode=mode)
    if choice != "auto":
        raise ProfileError(f"unknown autopilot profile {override!r}; allowed: {', '.join(PROFILE_NAMES)}")
    if heartbeat_autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return Px4Profile()
    if heartbeat_autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ArduPilotProfile(offboard_custom_mode=mode)
    raise ProfileError(
        f"no autopilot profile for {_autopilot_label(heartbeat_autopilot)}; "
        "set the vehicle's profile to px4, ardupilot or mock in the mission"
    )
