"""ArduPilot Copter (docs/method.md §7).

* custom_mode is the Copter mode number: GUIDED = 4 and GUIDED_NOGPS = 20 accept
  SET_ATTITUDE_TARGET; enter with MAV_CMD_DO_SET_MODE (param1 = 1, param2 = mode) at
  any time (no setpoint lead). Without setpoints for GUID_TIMEOUT (3 s) the vehicle
  levels and holds altitude, staying in GUIDED.
* before arming: GUIDED, the mode the takeoff needs, whichever of GUIDED and
  GUIDED_NOGPS flies the mission (armed in STABILIZE, MAV_CMD_NAV_TAKEOFF is refused; in
  GUIDED_NOGPS it is ACCEPTED and ignored, and the vehicle disarms on the ground after
  DISARM_DELAY, 10 s: seen on ArduCopter SITL 4.7; in LAND arming is refused). The
  hand-over then enters the offboard mode (GUIDED_NOGPS when chosen).
* hold: BRAKE (17), which stops and holds position on its own. LOITER (5) is not a
  hold without a pilot: it follows the throttle stick, and with the stick at its
  minimum (no RC, as in SITL) the vehicle descends.
* land: LAND (9), descending at LAND_SPEED (0.5 m/s by default) and disarming on the
  ground; landing shows as EXTENDED_SYS_STATE.landed_state ON_GROUND (requested here:
  ArduPilot sends it only when asked) and the HEARTBEAT's armed flag clearing.
* takeoff: MAV_CMD_NAV_TAKEOFF in GUIDED, armed, param7 = altitude above home in metres.
* refusals: COMMAND_ACK carries only MAV_RESULT_FAILED/DENIED; the reason comes as a
  STATUSTEXT ("Arm: LAND mode not armable", "PreArm: ...").
* thrust: by default ArduPilot reads SET_ATTITUDE_TARGET.thrust as a climb rate
  (0.5 holds altitude). GUID_OPTIONS bit 3 (value 8) makes it thrust; the profile
  verifies the parameter with PARAM_REQUEST_READ / PARAM_VALUE before arming and,
  when allowed, sets it with PARAM_SET (verified by reading it back). With it a
  default quad hovers near 0.37 (MOT_THST_HOVER); the curve is not linear
  (MOT_THST_EXPO): about 22 m/s^2 per unit of thrust near hover. ArduPilot applies its
  own tilt compensation (angle boost): the station must not divide by
  cos(roll) cos(pitch) again.
* SET_ATTITUDE_TARGET must ignore all body rates or none (type_mask 7).
* Until streams are requested it sends little more than HEARTBEAT; LOCAL_POSITION_NED
  appears once the EKF has a position (about 40 s after the simulation starts in
  SITL), so the preflight waits for it (``gcs fly --position-timeout``). Integer
  parameters travel as C casts. TCP ports serve one client each.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

from ...protection import ThrustMap
from ..commands import ParamEncoding, ParamError, read_param, set_param
from ..link import Link, mavlink
from ..telemetry import VehicleTelemetry
from .base import (
    MODE_FLAG_CUSTOM,
    AutopilotProfile,
    CommandSpec,
    HasMode,
    SetpointTimeout,
    StreamRequest,
    ThrustDefaults,
    set_mode_params,
)

__all__ = ["COPTER_MODES", "GUID_OPTIONS_THRUST_BIT", "ArduPilotProfile"]

COPTER_MODES = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    7: "CIRCLE",
    9: "LAND",
    11: "DRIFT",
    13: "SPORT",
    14: "FLIP",
    15: "AUTOTUNE",
    16: "POSHOLD",
    17: "BRAKE",
    18: "THROW",
    19: "AVOID_ADSB",
    20: "GUIDED_NOGPS",
    21: "SMART_RTL",
    22: "FLOWHOLD",
    23: "FOLLOW",
    24: "ZIGZAG",
    25: "SYSTEMID",
    26: "AUTOROTATE",
    27: "AUTO_RTL",
}
"""ArduCopter mode numbers."""

GUIDED = 4
GUIDED_NOGPS = 20
LOITER = 5
LAND = 9
BRAKE = 17

OFFBOARD_MODES: dict[str, int] = {"GUIDED": GUIDED, "GUIDED_NOGPS": GUIDED_NOGPS}
"""The modes that fly SET_ATTITUDE_TARGET, by name (the operator's choice,
``gcs fly --ardupilot-mode``)."""

GUID_OPTIONS_THRUST_BIT = 8
"""GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET.thrust is thrust, not a climb rate."""


def _default_streams() -> tuple[StreamRequest, ...]:
    return (
        StreamRequest("ATTITUDE", 50.0),
        StreamRequest("GLOBAL_POSITION_INT", 50.0),
        StreamRequest("LOCAL_POSITION_NED", 10.0),
        StreamRequest("EXTENDED_SYS_STATE", 2.0),
        StreamRequest("SYS_STATUS", 2.0),
        StreamRequest("HOME_POSITION", 0.5),
    )


@dataclass(frozen=True)
class ArduPilotProfile(AutopilotProfile):
    """ArduCopter facts and defaults."""

    name: ClassVar[str] = "ardupilot"
    autopilot_ids: ClassVar[tuple[int, ...]] = (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,)

    thrust: ThrustDefaults = field(
        default_factory=lambda: ThrustDefaults(
            hover=0.37, slope=22.0, tilt_compensation=False, hover_param="MOT_THST_HOVER"
        )
    )
    """Thrust with GUID_OPTIONS bit 3: hover ~0.37, ~22 m/s^2 per unit, angle boost on board."""
    setpoints: SetpointTimeout = field(
        default_factory=lambda: SetpointTimeout(
            min_rate_hz=1.0,
            lead_time_s=0.0,
            loss_timeout_s=3.0,
            loss_param="GUID_TIMEOUT",
            on_loss="levels and holds altitude, staying in GUIDED",
        )
    )
    """No lead needed; GUID_TIMEOUT = 3 s."""
    param_encoding: ParamEncoding = "c_cast"
    """ArduPilot casts integer parameters to float."""
    streams: tuple[StreamRequest, ...] = field(default_factory=_default_streams)
    """ArduPilot streams little until asked."""
    offboard_custom_mode: int = GUIDED
    """Mode for external control: GUIDED (4) or GUIDED_NOGPS (20)."""
    hold_custom_mode: int = BRAKE
    """Mode that holds position without a pilot: BRAKE (17)."""
    land_custom_mode: int = LAND
    """Mode that lands: LAND (9)."""
    guid_options_param: str = "GUID_OPTIONS"
    """Parameter whose bit 3 must be set."""

    def __post_init__(self) -> None:
        if self.offboard_custom_mode not in (GUIDED, GUIDED_NOGPS):
            raise ValueError(
                f"offboard_custom_mode must be GUIDED (4) or GUIDED_NOGPS (20), got {self.offboard_custom_mode}"
            )

    def offboard_mode(self) -> CommandSpec:
        """DO_SET_MODE param1 = 1, param2 = GUIDED (4) or GUIDED_NOGPS (20)."""
        return CommandSpec(mavlink.MAV_CMD_DO_SET_MODE, set_mode_params(self.offboard_custom_mode))

    def check_thrust_map(self, thrust_map: ThrustMap, explicit: bool, where: str) -> list[str]:
        """ArduPilot tilts its thrust itself (angle boost) and hovers near 0.37: the
        mission must say so (``tilt_compensation: false`` and its own hover thrust)."""
        d = self.thrust
        hint = (
            f"set {where} to ArduPilot's (e.g. hover {d.hover:g}, slope {d.slope:g}, tilt_compensation: false; "
            "gcs identify measures them)"
        )
        if not explicit:
            return [
                f"the mission leaves {where} at the generic default (hover {thrust_map.hover:g}, the station "
                f"tilting the thrust), which is not how ArduPilot reads it: {hint}"
            ]
        if thrust_map.tilt_compensation:
            return [
                f"{where}.tilt_compensation is true, but ArduPilot applies its own angle boost (the tilt "
                f"would be compensated twice): {hint}"
            ]
        return []

    def pre_arm_mode(self) -> CommandSpec:
        """DO_SET_MODE GUIDED (4), the mode MAV_CMD_NAV_TAKEOFF needs, also when the
        mission is flown in GUIDED_NOGPS (which accepts the takeoff and ignores it)."""
        return CommandSpec(mavlink.MAV_CMD_DO_SET_MODE, set_mode_params(GUIDED))

    def hold_mode(self) -> CommandSpec:
        """DO_SET_MODE BRAKE (17)."""
        return CommandSpec(mavlink.MAV_CMD_DO_SET_MODE, set_mode_params(self.hold_custom_mode))

    def land(self) -> CommandSpec:
        """DO_SET_MODE LAND (9)."""
        return CommandSpec(mavlink.MAV_CMD_DO_SET_MODE, set_mode_params(self.land_custom_mode))

    def takeoff(self, alt_m: float, home_amsl_m: float | None = None) -> CommandSpec:
        """MAV_CMD_NAV_TAKEOFF, param7 = ``alt_m`` above home (needs GUIDED and armed)."""
        if not alt_m > 0:
            raise ValueError(f"takeoff altitude must be > 0 m, got {alt_m}")
        return CommandSpec(mavlink.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(alt_m)))

    def is_offboard(self, heartbeat: HasMode) -> bool:
        """custom_mode GUIDED (4) or GUIDED_NOGPS (20) with the custom-mode flag."""
        return bool(heartbeat.base_mode & MODE_FLAG_CUSTOM) and heartbeat.custom_mode in (GUIDED, GUIDED_NOGPS)

    def mode_name(self, heartbeat: HasMode) -> str:
        """E.g. "GUIDED"."""
        return COPTER_MODES.get(heartbeat.custom_mode, f"MODE{heartbeat.custom_mode}")

    async def check_guid_options(self, link: Link, target: int | tuple[int, int], *, allow_set: bool) -> list[str]:
        """Verify GUID_OPTIONS bit 3 with PARAM_REQUEST_READ; set it if ``allow_set``.

        Returns failures (empty when the bit is verified set on the vehicle).
        """
        sysid = target[0] if isinstance(target, tuple) else target
        name = self.guid_options_param
        enc, timeout, retries = self.param_encoding, self.command_timeout_s, self.command_retries
        try:
            pv = await read_param(link, target, name, encoding=enc, timeout=timeout, retries=retries)
        except ParamError as err:
            return [f"cannot verify {name} bit 3 (thrust is thrust): {err}"]
        try:
            value = pv.as_int
        except ValueError as err:  # a NaN or infinite float parameter
            return [f"vehicle {sysid}: cannot verify {name} bit 3 (thrust is thrust): {err}"]
        if value & GUID_OPTIONS_THRUST_BIT:
            return []
        wanted = value | GUID_OPTIONS_THRUST_BIT
        if not allow_set:
            return [
                f"vehicle {sysid}: {name} = {value} lacks bit 3 (8), so ArduPilot would read thrust as a climb "
                f"rate; set {name} = {wanted} (or let the station set it)"
            ]
        ptype = pv.param_type or mavlink.MAV_PARAM_TYPE_INT32
        try:
            await set_param(link, target, name, wanted, ptype, encoding=enc, timeout=timeout, retries=retries)
            check = await read_param(link, target, name, encoding=enc, timeout=timeout, retries=retries)
        except ParamError as err:
            return [f"vehicle {sysid}: could not set {name} = {wanted}: {err}"]
        if not math.isfinite(check.value) or not check.as_int & GUID_OPTIONS_THRUST_BIT:
            return [f"vehicle {sysid}: {name} reads {check.value:g} after setting {wanted}"]
        return []

    async def _extra_checks(
        self, link: Link, telemetry: VehicleTelemetry, *, allow_param_set: bool, max_age_s: float
    ) -> list[str]:
        return await self.check_guid_options(link, (telemetry.sysid, telemetry.compid), allow_set=allow_param_set)
