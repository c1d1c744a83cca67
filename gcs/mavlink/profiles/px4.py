"""PX4 multicopter (docs/method.md §7).

* custom_mode is PX4's union ``main_mode << 16 | sub_mode << 24``; OFFBOARD is main
  mode 6 (custom_mode 0x60000), entered with MAV_CMD_DO_SET_MODE (param1 = 1,
  param2 = 6) only after more than 1 s of setpoints above 2 Hz; PX4 leaves OFFBOARD
  when setpoints stop for COM_OF_LOSS_T (1 s by default) and runs COM_OBL_RC_ACT.
* hold: AUTO.LOITER (main 4, sub 3); land: MAV_CMD_NAV_LAND at the current position;
  takeoff: MAV_CMD_NAV_TAKEOFF whose param7 is an AMSL altitude (NaN: MIS_TAKEOFF_ALT).
* thrust: raw collective thrust, hover MPC_THR_HOVER (0.5 by default), linear curve,
  no tilt compensation by PX4 in attitude offboard: the station divides by
  cos(roll) cos(pitch).
* integer parameters travel bytewise in PARAM_VALUE.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

from ..commands import ParamEncoding
from ..link import mavlink
from .base import (
    MODE_FLAG_CUSTOM,
    AutopilotProfile,
    CommandSpec,
    HasMode,
    SetpointTimeout,
    ThrustDefaults,
    set_mode_params,
)

__all__ = ["PX4_MAIN_MODES", "PX4_AUTO_SUB_MODES", "Px4Profile", "px4_custom_mode", "px4_main_sub"]

PX4_MAIN_MODES = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
}
"""PX4 main modes (px4_custom_mode.h)."""
PX4_AUTO_SUB_MODES = {
    1: "READY",
    2: "TAKEOFF",
    3: "LOITER",
    4: "MISSION",
    5: "RTL",
    6: "LAND",
    8: "FOLLOW_TARGET",
    9: "PRECLAND",
}
"""PX4 AUTO sub modes."""

MAIN_AUTO = 4
MAIN_OFFBOARD = 6
SUB_LOITER = 3


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of a PX4 (main, sub) mode: ``main << 16 | sub << 24``."""
    return ((main & 0xFF) << 16) | ((sub & 0xFF) << 24)


def px4_main_sub(custom_mode: int) -> tuple[int, int]:
    """(main, sub) mode of a PX4 custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


@dataclass(frozen=True)
class Px4Profile(AutopilotProfile):
    """PX4 facts and defaults."""

    name: ClassVar[str] = "px4"
    autopilot_ids: ClassVar[tuple[int, ...]] = (mavlink.MAV_AUTOPILOT_PX4,)

    thrust: ThrustDefaults = field(
        default_factory=lambda: ThrustDefaults(
            hover=0.5, slope=None, tilt_compensation=True, hover_param="MPC_THR_HOVER"
        )
    )
    """Raw collective thrust; hover from MPC_THR_HOVER; the station compensates tilt."""
    setpoints: SetpointTimeout = field(
        default_factory=lambda: SetpointTimeout(
            min_rate_hz=2.0,
            lead_time_s=1.0,
            loss_timeout_s=1.0,
            loss_param="COM_OF_LOSS_T",
            on_loss="leaves OFFBOARD and runs the COM_OBL_RC_ACT failsafe (hold / land / RTL)",
        )
    )
    """> 1 s of setpoints above 2 Hz before OFFBOARD; COM_OF_LOSS_T = 1 s."""
    param_encoding: ParamEncoding = "bytewise"
    """PX4 copies integer parameters' bytes into PARAM_VALUE's float."""
    takeoff_param7_amsl: bool = True
    """NAV_TAKEOFF param7 is an AMSL altitude (PX4); NaN if the home altitude is unknown."""

    def offboard_mode(self) -> CommandSpec:
        """DO_SET_MODE param1 = 1 (custom), param2 = 6 (OFFBOARD)."""
        return CommandSpec(mavlink.MAV_CMD_DO_SET_MODE, set_mode_params(MAIN_OFFBOARD))

    def hold_mode(self) -> CommandSpec:
        """DO_SET_MODE AUTO.LOITER (main 4, sub 3)."""
        return CommandSpec(mavlink.MAV_CMD_DO_SET_MODE, set_mode_params(MAIN_AUTO, SUB_LOITER))

    def land(self) -> CommandSpec:
        """MAV_CMD_NAV_LAND where the vehicle is (yaw, lat, lon, alt NaN: current)."""
        return CommandSpec(mavlink.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan))

    def takeoff(self, alt_m: float, home_amsl_m: float | None = None) -> CommandSpec:
        """MAV_CMD_NAV_TAKEOFF to ``alt_m`` above home: param7 = home AMSL + alt_m.

        Without ``home_amsl_m`` param7 is NaN and PX4 climbs to MIS_TAKEOFF_ALT.
        """
        if not (math.isfinite(alt_m) and alt_m > 0):
            raise ValueError(f"takeoff altitude must be > 0 m, got {alt_m}")
        if self.takeoff_param7_amsl:
            p7 = math.nan if home_amsl_m is None else float(home_amsl_m) + float(alt_m)
        else:
            p7 = float(alt_m)
        return CommandSpec(mavlink.MAV_CMD_NAV_TAKEOFF, (math.nan, 0.0, 0.0, math.nan, math.nan, math.nan, p7))

    def is_offboard(self, heartbeat: HasMode) -> bool:
        """custom_mode main mode 6 with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED."""
        main, _ = px4_main_sub(heartbeat.custom_mode)
        return bool(heartbeat.base_mode & MODE_FLAG_CUSTOM) and main == MAIN_OFFBOARD

    def mode_name(self, heartbeat: HasMode) -> str:
        """E.g. "OFFBOARD", "AUTO.LOITER"."""
        main, sub = px4_main_sub(heartbeat.custom_mode)
        name = PX4_MAIN_MODES.get(main, f"MAIN{main}")
        if main == MAIN_AUTO:
            name += "." + PX4_AUTO_SUB_MODES.get(sub, f"SUB{sub}")
        return name
