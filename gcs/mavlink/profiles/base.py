"""What every autopilot profile provides (docs/method.md §7).

An :class:`AutopilotProfile` is a frozen dataclass: its fields are the facts and
defaults of one autopilot family (documented attribute by attribute), its methods
turn them into MAVLink: the commands that enter the offboard mode, hold, land and
take off (:class:`CommandSpec`, sent with
:func:`gcs.mavlink.commands.send_command_long`), the decoding of HEARTBEAT modes,
the thrust conventions (:class:`ThrustDefaults`), the setpoint-stream requirements
(:class:`SetpointTimeout`) and the checks before arming (:meth:`preflight_checks`,
failures as readable strings naming the vehicle).
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

from ...protection import ThrustMap
from ..commands import (
    CommandError,
    CommandResult,
    ParamEncoding,
    ParamError,
    Target,
    command_name,
    read_param,
    request_message_interval,
    send_command_long,
)
from ..link import Link, mavlink
from ..telemetry import VehicleTelemetry

__all__ = [
    "AutopilotProfile",
    "CommandSpec",
    "HasMode",
    "SetpointTimeout",
    "StreamRequest",
    "ThrustDefaults",
]

MODE_FLAG_CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
"""DO_SET_MODE param1 / HEARTBEAT.base_mode bit: custom_mode is valid (1)."""

_PREARM_BIT = getattr(mavlink, "MAV_SYS_STATUS_PREARM_CHECK", 0x10000000)
_LANDED_IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR


class HasMode(Protocol):
    """A HEARTBEAT: a pymavlink message or a :class:`gcs.mavlink.telemetry.Heartbeat`."""

    @property
    def base_mode(self) -> int: ...

    @property
    def custom_mode(self) -> int: ...


@dataclass(frozen=True)
class CommandSpec:
    """One COMMAND_LONG to send: its id and its 7 params."""

    command: int
    """MAV_CMD id."""
    params: tuple[float, ...]
    """param1..param7 (missing ones are 0)."""

    @property
    def name(self) -> str:
        """MAV_CMD name."""
        return command_name(self.command)

    async def send(self, link: Link, target: Target, **kw: Any) -> CommandResult:
        """Send it and check its COMMAND_ACK (see :func:`send_command_long`)."""
        return await send_command_long(link, target, self.command, self.params, **kw)


@dataclass(frozen=True)
class ThrustDefaults:
    """How the autopilot reads SET_ATTITUDE_TARGET.thrust (docs/method.md §7)."""

    hover: float
    """Normalized thrust that holds altitude (until read from :attr:`hover_param`)."""
    slope: float | None
    """m/s^2 per unit of normalized thrust near hover; None: g / hover (linear curve)."""
    tilt_compensation: bool
    """True: the station divides thrust by cos(roll) cos(pitch); False: the autopilot
    compensates tilt itself and the station must not do it again."""
    hover_param: str | None
    """Parameter holding the vehicle's hover thrust (read before flight), or None."""

    def thrust_map(self) -> ThrustMap:
        """As the :class:`gcs.protection.ThrustMap` the controller uses."""
        return ThrustMap(hover=self.hover, slope=self.slope, tilt_compensation=self.tilt_compensation)


@dataclass(frozen=True)
class SetpointTimeout:
    """What the setpoint stream must do to keep the autopilot in offboard control."""

    min_rate_hz: float
    """Setpoints must arrive faster than this."""
    lead_time_s: float
    """Seconds of setpoints needed BEFORE asking for the offboard mode (0: none)."""
    loss_timeout_s: float
    """Default time without setpoints after which the autopilot takes over, s."""
    loss_param: str | None
    """Parameter holding that timeout."""
    on_loss: str
    """What the autopilot does then."""


@dataclass(frozen=True)
class StreamRequest:
    """A message stream to request with MAV_CMD_SET_MESSAGE_INTERVAL."""

    message: str
    """MAVLink message name."""
    rate_hz: float
    """Requested rate, Hz."""


@dataclass(frozen=True)
class AutopilotProfile(ABC):
    """Common interface and shared behaviour of autopilot families."""

    name: ClassVar[str] = "base"
    """Profile name as in the mission file: "px4", "ardupilot", "mock"."""
    autopilot_ids: ClassVar[tuple[int, ...]] = ()
    """HEARTBEAT.autopilot values this profile is chosen for."""

    thrust: ThrustDefaults = field(default_factory=lambda: ThrustDefaults(0.5, None, True, None))
    """Thrust conventions and defaults."""
    setpoints: SetpointTimeout = field(default_factory=lambda: SetpointTimeout(2.0, 0.0, 1.0, None, "unspecified"))
    """Setpoint-stream requirements."""
    param_encoding: ParamEncoding = "c_cast"
    """How integer parameters travel in PARAM_VALUE."""
    streams: tuple[StreamRequest, ...] = ()
    """Streams the station requests before flight (empty: the autopilot's defaults)."""
    reads_params: bool = True
    """False for vehicles without a parameter protocol (the mock)."""
    command_timeout_s: float = 1.0
    """Seconds to wait for each COMMAND_ACK."""
    command_retries: int = 3
    """Re-sends of a command without ACK."""

    # -- modes and commands --------------------------------------------------------
    @abstractmethod
    def offboard_mode(self) -> CommandSpec:
        """The command that enters external attitude control."""

    @abstractmethod
    def hold_mode(self) -> CommandSpec:
        """The command that makes the vehicle hold position on its own."""

    @abstractmethod
    def land(self) -> CommandSpec:
        """The command that lands where the vehicle is."""

    @abstractmethod
    def takeoff(self, alt_m: float, home_amsl_m: float | None = None) -> CommandSpec:
        """The command that takes off to ``alt_m`` metres above home (``home_amsl_m``
        is the home altitude AMSL, needed by autopilots that take AMSL)."""

    @abstractmethod
    def is_offboard(self, heartbeat: HasMode) -> bool:
        """True if the HEARTBEAT shows the offboard (external control) mode."""

    @abstractmethod
    def mode_name(self, heartbeat: HasMode) -> str:
        """Readable name of the HEARTBEAT's mode."""

    def check_thrust_map(self, thrust_map: ThrustMap, explicit: bool, where: str) -> list[str]:
        """Failures (readable) of a mission thrust map that this autopilot would read
        otherwise; ``explicit``: the mission file sets it, ``where`` names its field.
        None by default (the mock reads thrust the mission's way)."""
        return []

    def pre_arm_mode(self) -> CommandSpec | None:
        """The mode to enter before arming and taking off (None: arm in the current mode)."""
        return None

    def arm(self, force: bool = False) -> CommandSpec:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 1 (param2 21196 forces)."""
        return CommandSpec(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 21196.0 if force else 0.0))

    def disarm(self, force: bool = False) -> CommandSpec:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 0."""
        return CommandSpec(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 21196.0 if force else 0.0))

    @property
    def needs_setpoints_before_offboard(self) -> bool:
        """True if setpoints must stream for :attr:`SetpointTimeout.lead_time_s` before
        :meth:`offboard_mode` is sent (PX4)."""
        return self.setpoints.lead_time_s > 0

    def thrust_map(self) -> ThrustMap:
        """The default thrust map of this profile."""
        return self.thrust.thrust_map()

    # -- talking to the vehicle ------------------------------------------------------
    async def send(self, spec: CommandSpec, link: Link, target: Target) -> CommandResult:
        """Send ``spec`` with this profile's timeout and retries."""
        return await spec.send(link, target, timeout=self.command_timeout_s, retries=self.command_retries)

    async def request_streams(self, link: Link, target: Target) -> list[str]:
        """Request :attr:`streams`; return the failures as readable strings."""
        failures = []
        for s in self.streams:
            try:
                await request_message_interval(
                    link, target, s.message, s.rate_hz, timeout=self.command_timeout_s, retries=self.command_retries
                )
            except CommandError as err:
                failures.append(str(err))
        return failures

    async def read_thrust_defaults(self, link: Link, target: Target) -> tuple[ThrustDefaults, list[str]]:
        """Thrust defaults with the hover thrust read from :attr:`ThrustDefaults.hover_param`.

        Returns the defaults and notes (readable strings) about values that could
        not be read, in which case the profile default is kept.
        """
        t = self.thrust
        if not self.reads_params or t.hover_param is None:
            return t, []
        try:
            pv = await read_param(
                link,
                target,
                t.hover_param,
                encoding=self.param_encoding,
                timeout=self.command_timeout_s,
                retries=self.command_retries,
            )
        except ParamError as err:
            return t, [f"{err}; keeping hover thrust {t.hover:g}"]
        if not (math.isfinite(pv.value) and 0.05 <= pv.value <= 0.95):
            sysid = target[0] if isinstance(target, tuple) else target
            return t, [f"vehicle {sysid}: {t.hover_param} = {pv.value:g} is implausible; keeping {t.hover:g}"]
        return ThrustDefaults(float(pv.value), t.slope, t.tilt_compensation, t.hover_param), []

    async def preflight_checks(
        self,
        link: Link,
        telemetry: VehicleTelemetry,
        *,
        allow_param_set: bool = False,
        max_age_s: float = 3.0,
    ) -> list[str]:
        """Everything that must hold before arming, as failure strings (empty: go).

        Common checks: a fresh HEARTBEAT from an autopilot this profile is for, not
        armed yet, not in the air, fresh ATTITUDE and GLOBAL_POSITION_INT, and no failing
        pre-arm check in SYS_STATUS. Profiles add their own (:meth:`_extra_checks`).
        ``allow_param_set`` lets a profile fix a wrong parameter instead of reporting it.
        """
        who = telemetry.name
        now = time.monotonic()
        fails: list[str] = []
        hb = telemetry.heartbeat
        if hb is None:
            fails.append(f"{who}: no HEARTBEAT received")
        else:
            if now - hb.monotonic > max_age_s:
                fails.append(f"{who}: last HEARTBEAT is {now - hb.monotonic:.1f} s old")
            if self.autopilot_ids and hb.autopilot not in self.autopilot_ids:
                fails.append(
                    f"{who}: HEARTBEAT reports {_autopilot_name(hb.autopilot)} but the profile is {self.name!r}"
                )
            if hb.armed:
                fails.append(f"{who}: already armed")
        for rec, label in ((telemetry.attitude, "ATTITUDE"), (telemetry.global_position, "GLOBAL_POSITION_INT")):
            if rec is None:
                fails.append(f"{who}: no {label} received (position/attitude unknown)")
            elif now - rec.monotonic > max_age_s:
                fails.append(f"{who}: {label} is {now - rec.monotonic:.1f} s old")
        ss = telemetry.sys_status
        if ss is not None and ss.sensors_present & _PREARM_BIT and ss.sensors_enabled & _PREARM_BIT:
            if not ss.sensors_health & _PREARM_BIT:
                fails.append(f"{who}: the autopilot reports failing pre-arm checks (SYS_STATUS)")
        es = telemetry.extended_sys_state
        if es is not None and es.landed_state == _LANDED_IN_AIR:
            fails.append(f"{who}: EXTENDED_SYS_STATE says the vehicle is in the air")
        fails.extend(await self._extra_checks(link, telemetry, allow_param_set=allow_param_set, max_age_s=max_age_s))
        return fails

    async def _extra_checks(
        self, link: Link, telemetry: VehicleTelemetry, *, allow_param_set: bool, max_age_s: float
    ) -> list[str]:
        """Profile-specific pre-arm checks (none by default)."""
        return []


def _autopilot_name(autopilot: int) -> str:
    entry = mavlink.enums["MAV_AUTOPILOT"].get(autopilot)
    return f"{entry.name} ({autopilot})" if entry is not None else f"autopilot {autopilot}"


def set_mode_params(main: float, sub: float = 0.0) -> tuple[float, ...]:
    """DO_SET_MODE params: param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2, param3."""
    return (float(MODE_FLAG_CUSTOM), float(main), float(sub))


def nan_params(n: int) -> Sequence[float]:
    """``n`` NaN params ("use the autopilot's default / current value")."""
    return (math.nan,) * n
