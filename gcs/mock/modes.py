"""Flight modes of the mock vehicle and how each autopilot it imitates encodes them.

The mock behaves like PX4 by default (docs/method.md §7): HEARTBEAT.custom_mode is PX4's union
``main_mode << 16 | sub_mode << 24`` and MAV_CMD_DO_SET_MODE carries param1 with
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = main mode, param3 = sub mode. With
``autopilot="ardupilot"`` it reports MAV_AUTOPILOT_ARDUPILOTMEGA and ArduCopter's
mode numbers (custom_mode = mode number, DO_SET_MODE param2 = mode number).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from ..protection import ThrustMap


class Behaviour(enum.Enum):
    """What the mock's own controller does in a mode."""

    HOLD = "hold"
    """Hold position (on the ground: idle)."""
    TAKEOFF = "takeoff"
    """Climb to the takeoff altitude, then hold."""
    LAND = "land"
    """Descend, disarm on the ground."""
    OFFBOARD = "offboard"
    """Fly the received SET_ATTITUDE_TARGET setpoints."""
    RTL = "rtl"
    """Climb to the return altitude (PX4 RTL_RETURN_ALT, ArduPilot RTL_ALT above home;
    the current one if higher) over where it began, fly home at it, then land."""


# MAV_MODE_FLAG bits of HEARTBEAT.base_mode
FLAG_CUSTOM = 1
FLAG_AUTO = 4
FLAG_GUIDED = 8
FLAG_STABILIZE = 16
FLAG_MANUAL_INPUT = 64
FLAG_ARMED = 128

PX4_AUTO_FLAGS = FLAG_AUTO | FLAG_GUIDED | FLAG_STABILIZE
"""PX4 (mavlink_messages.cpp, get_mavlink_navigation_mode): every AUTO mode and OFFBOARD."""
PX4_POSCTL_FLAGS = FLAG_MANUAL_INPUT | FLAG_STABILIZE | FLAG_GUIDED
"""PX4 POSCTL."""
APM_FLAGS = FLAG_MANUAL_INPUT | FLAG_STABILIZE
"""ArduCopter (GCS_MAVLINK_Copter::base_mode): every mode; GUIDED is added while the
horizontal position controller runs (checked on SITL: 81 disarmed in STABILIZE, 89 in GUIDED)."""
APM_POS_FLAGS = APM_FLAGS | FLAG_GUIDED
"""ArduCopter in a mode that controls the horizontal position."""


@dataclass(frozen=True)
class Mode:
    """One flight mode: its name, its HEARTBEAT custom_mode, its behaviour and the
    HEARTBEAT.base_mode flags the autopilot sets in it (besides CUSTOM_MODE_ENABLED and
    SAFETY_ARMED, which the telemetry adds)."""

    name: str
    custom_mode: int
    behaviour: Behaviour
    base_flags: int = 0


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's custom_mode for a (main, sub) mode: main << 16 | sub << 24."""
    return (main << 16) | (sub << 24)


def px4_main_sub(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_SUB_TAKEOFF = 2
PX4_SUB_LOITER = 3
PX4_SUB_RTL = 5
PX4_SUB_LAND = 6

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12


@dataclass(frozen=True)
class Personality:
    """Everything in which the imitated autopilots differ."""

    name: str
    """"px4" or "ardupilot"."""
    autopilot: int
    """HEARTBEAT.autopilot (MAV_AUTOPILOT)."""
    modes: tuple[Mode, ...]
    """Modes that DO_SET_MODE accepts."""
    initial_mode: str
    """Mode at boot."""
    hold_mode: str
    """Mode entered after a takeoff completes and after offboard loss (None-like: stay)."""
    takeoff_mode: str
    """Mode the takeoff command switches to."""
    land_mode: str
    """Mode the land command switches to."""
    offboard_needs_stream: bool
    """True (PX4): entering OFFBOARD needs > 1 s of setpoints at > 2 Hz."""
    offboard_loss_leaves_mode: bool
    """True (PX4): offboard loss switches to the hold mode; False (ArduPilot): stays in
    GUIDED and levels, holding position."""
    takeoff_param7_amsl: bool
    """True (PX4): COMMAND_LONG NAV_TAKEOFF param7 is an AMSL altitude; False
    (ArduPilot): relative to home."""
    takeoff_needs_offboard_mode: bool
    """True (ArduPilot): NAV_TAKEOFF only in GUIDED."""
    offboard_timeout_s: float
    """Default setpoint timeout in s (PX4 COM_OF_LOSS_T = 1 s, ArduPilot GUID_TIMEOUT = 3 s)."""
    thrust_map: ThrustMap
    """How the vehicle reads SET_ATTITUDE_TARGET.thrust by default."""
    all_or_no_rates: bool
    """True (ArduPilot): a type_mask that ignores only some body rates is rejected."""
    takeoff_ignored_modes: tuple[str, ...] = ()
    """Modes in which NAV_TAKEOFF is ACCEPTED and nothing happens (ArduPilot:
    GUIDED_NOGPS, seen on ArduCopter SITL 4.7)."""
    zero_global_position_before_fix: bool = False
    """True (ArduPilot): GLOBAL_POSITION_INT streams with lat = lon = 0 until the
    vehicle has a position; False (PX4): it is not sent until then."""
    unarmable_modes: tuple[str, ...] = ()
    """Modes in which arming is refused (ArduPilot: LAND, BRAKE), MAV_RESULT_FAILED with
    the reason in a STATUSTEXT."""
    rtl_mode: str = ""
    """Mode of MAV_CMD_NAV_RETURN_TO_LAUNCH."""
    rtl_speed: float = 5.0
    """Default return speed, m/s (PX4 MPC_XY_CRUISE, ArduPilot WPNAV_SPEED)."""
    rtl_return_alt: float = 0.0
    """Default lowest return altitude above home, m (PX4 RTL_RETURN_ALT 60 m, ArduPilot
    RTL_ALT 1500 cm)."""
    offboard_loss_actions: tuple[tuple[int, str], ...] = ()
    """What offboard loss does for each value of the loss-action parameter (PX4
    COM_OBL_RC_ACT): "hold", "land", "rtl" or "disarm"; a value not listed holds."""
    gcs_loss_actions: tuple[tuple[int, str], ...] = ()
    """What data-link loss does for each value of PX4 NAV_DLL_ACT / ArduPilot
    FS_GCS_ENABLE: "none", "hold", "land", "rtl" or "disarm"; a value not listed lands."""
    gcs_loss_land: int = 0
    """The value of that parameter that lands (what ``gcs_loss_timeout_s`` > 0 sets)."""

    def mode(self, name: str) -> Mode:
        """The mode called ``name``."""
        for m in self.modes:
            if m.name == name:
                return m
        raise KeyError(f"{self.name} has no mode {name!r}")

    def from_set_mode(self, param1: float, param2: float, param3: float) -> Mode | None:
        """The mode a MAV_CMD_DO_SET_MODE asks for, or None if it names no known mode.

        param1 must have MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1) set (MAVSDK also sets the
        armed flag, 129 when armed).
        """
        if not all(math.isfinite(p) for p in (param1, param2)) or not int(param1) & 1:
            return None
        if self.name == "px4":
            sub = int(param3) if math.isfinite(param3) else 0
            cm = px4_custom_mode(int(param2), sub if int(param2) == PX4_MAIN_AUTO else 0)
        else:
            cm = int(param2)
        for m in self.modes:
            if m.custom_mode == cm:
                return m
        return None


PX4 = Personality(
    name="px4",
    autopilot=MAV_AUTOPILOT_PX4,
    modes=(
        Mode("POSCTL", px4_custom_mode(PX4_MAIN_POSCTL), Behaviour.HOLD, PX4_POSCTL_FLAGS),
        Mode("AUTO.LOITER", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_LOITER), Behaviour.HOLD, PX4_AUTO_FLAGS),
        Mode("AUTO.TAKEOFF", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_TAKEOFF), Behaviour.TAKEOFF, PX4_AUTO_FLAGS),
        Mode("AUTO.LAND", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_LAND), Behaviour.LAND, PX4_AUTO_FLAGS),
        Mode("AUTO.RTL", px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_RTL), Behaviour.RTL, PX4_AUTO_FLAGS),
        Mode("OFFBOARD", px4_custom_mode(PX4_MAIN_OFFBOARD), Behaviour.OFFBOARD, PX4_AUTO_FLAGS),
    ),
    initial_mode="AUTO.LOITER",
    hold_mode="AUTO.LOITER",
    takeoff_mode="AUTO.TAKEOFF",
    land_mode="AUTO.LAND",
    offboard_needs_stream=True,
    offboard_loss_leaves_mode=True,
    takeoff_param7_amsl=True,
    takeoff_needs_offboard_mode=False,
    offboard_timeout_s=1.0,
    thrust_map=ThrustMap(hover=0.5, slope=None, tilt_compensation=True),
    all_or_no_rates=False,
    rtl_mode="AUTO.RTL",
    rtl_speed=5.0,
    rtl_return_alt=60.0,
    # COM_OBL_RC_ACT: Position, Altitude and Manual need RC, without it PX4 holds
    offboard_loss_actions=(
        (0, "hold"),
        (1, "hold"),
        (2, "hold"),
        (3, "rtl"),
        (4, "land"),
        (5, "hold"),
        (6, "disarm"),
        (7, "disarm"),
    ),
    gcs_loss_actions=((0, "none"), (1, "hold"), (2, "rtl"), (3, "land"), (5, "disarm"), (6, "disarm")),
    gcs_loss_land=3,
)
"""PX4 multicopter: MPC_THR_HOVER 0.5, linear thrust curve, no angle boost."""

ARDUPILOT = Personality(
    name="ardupilot",
    autopilot=MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes=(
        Mode("STABILIZE", 0, Behaviour.HOLD, APM_FLAGS),
        Mode("ALT_HOLD", 2, Behaviour.HOLD, APM_FLAGS),
        Mode("GUIDED", 4, Behaviour.OFFBOARD, APM_POS_FLAGS),
        # LOITER follows the pilot's throttle stick; with no RC it reads its minimum
        # (as in SITL) and the vehicle comes down: not a hold without a pilot
        Mode("LOITER", 5, Behaviour.LAND, APM_POS_FLAGS),
        Mode("RTL", 6, Behaviour.RTL, APM_POS_FLAGS),
        Mode("LAND", 9, Behaviour.LAND, APM_POS_FLAGS),
        Mode("BRAKE", 17, Behaviour.HOLD, APM_POS_FLAGS),
        Mode("GUIDED_NOGPS", 20, Behaviour.OFFBOARD, APM_FLAGS),
    ),
    initial_mode="STABILIZE",
    hold_mode="GUIDED",
    takeoff_mode="GUIDED",
    land_mode="LAND",
    offboard_needs_stream=False,
    offboard_loss_leaves_mode=False,
    takeoff_param7_amsl=False,
    takeoff_needs_offboard_mode=True,
    offboard_timeout_s=3.0,
    thrust_map=ThrustMap(hover=0.37, slope=22.0, tilt_compensation=False),
    zero_global_position_before_fix=True,
    takeoff_ignored_modes=("GUIDED_NOGPS",),
    all_or_no_rates=True,
    unarmable_modes=("LAND", "BRAKE", "RTL"),
    rtl_mode="RTL",
    rtl_speed=10.0,
    rtl_return_alt=15.0,
    gcs_loss_actions=(
        (0, "none"),
        (1, "rtl"),
        (2, "rtl"),
        (3, "rtl"),
        (4, "land"),
        (5, "land"),
        (6, "rtl"),
        (7, "land"),
    ),
    gcs_loss_land=5,
)
"""ArduCopter with GUID_OPTIONS bit 3 (thrust is thrust): MOT_THST_HOVER 0.37, about
22 m/s^2 per unit thrust near hover, its own angle boost (docs/method.md §7)."""

PERSONALITIES: dict[str, Personality] = {"px4": PX4, "ardupilot": ARDUPILOT}
"""Personalities by name."""
