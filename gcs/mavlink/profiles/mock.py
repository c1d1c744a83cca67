"""The built-in mock vehicle (:mod:`gcs.mock`, docs/method.md §7).

It imitates PX4 unless told to imitate ArduPilot: modes, commands and thrust
conventions are those of the imitated autopilot (the mock reads thrust with
MPC_THR_HOVER 0.5 and a linear curve as PX4, or 0.37 / 22 m/s^2 with its own tilt
compensation as ArduPilot with GUID_OPTIONS bit 3). It serves the imitated autopilot's
parameters (:mod:`gcs.mock.params`, for third-party ground stations), but this profile
reads and verifies none of them: its thrust reading and setpoint timeouts are the
mock's defaults below. It is accepted whatever HEARTBEAT.autopilot it reports.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Literal

from .ardupilot import GUIDED, ArduPilotProfile
from .base import AutopilotProfile, CommandSpec, HasMode, SetpointTimeout, StreamRequest, ThrustDefaults
from .px4 import Px4Profile

__all__ = ["MockProfile"]

Imitation = Literal["px4", "ardupilot"]


_THRUST = {
    "px4": ThrustDefaults(hover=0.5, slope=None, tilt_compensation=True, hover_param=None),
    "ardupilot": ThrustDefaults(hover=0.37, slope=22.0, tilt_compensation=False, hover_param=None),
}
"""The mock's default thrust reading per imitated autopilot (gcs.mock.modes)."""

_SETPOINTS = {
    "px4": SetpointTimeout(2.0, 1.0, 1.0, None, "leaves OFFBOARD for AUTO.LOITER"),
    "ardupilot": SetpointTimeout(1.0, 0.0, 3.0, None, "levels and holds position, staying in GUIDED"),
}
"""The mock's setpoint requirements per imitated autopilot."""


def _inner(imitates: str, ardupilot_mode: int) -> AutopilotProfile:
    if imitates == "px4":
        return Px4Profile()
    if imitates == "ardupilot":
        return ArduPilotProfile(offboard_custom_mode=ardupilot_mode)
    raise ValueError(f"the mock imitates 'px4' or 'ardupilot', got {imitates!r}")


@dataclass(frozen=True)
class MockProfile(AutopilotProfile):
    """The mock vehicle: the imitated autopilot's commands, no parameters read.

    ``thrust`` and ``setpoints`` left at None take the imitated autopilot's values.
    """

    name: ClassVar[str] = "mock"
    autopilot_ids: ClassVar[tuple[int, ...]] = ()

    imitates: Imitation = "px4"
    """Which autopilot the mock behaves like."""
    thrust: ThrustDefaults = None  # type: ignore[assignment]
    """The mock's thrust reading (None: the imitated autopilot's default)."""
    setpoints: SetpointTimeout = None  # type: ignore[assignment]
    """Setpoint requirements (None: the imitated autopilot's)."""
    streams: tuple[StreamRequest, ...] = ()
    """The mock streams everything by default."""
    reads_params: bool = False
    """The station reads no parameter from the mock (it serves them for other ground stations)."""
    ardupilot_mode: int = GUIDED
    """Imitating ArduPilot: the mode that flies the mission, GUIDED (4) or GUIDED_NOGPS (20)."""
    _inner_profile: AutopilotProfile = field(init=False, repr=False, compare=False)
    """The imitated autopilot's profile (set in ``__post_init__``)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "_inner_profile", _inner(self.imitates, self.ardupilot_mode))
        if self.thrust is None:
            object.__setattr__(self, "thrust", _THRUST[self.imitates])
        if self.setpoints is None:
            object.__setattr__(self, "setpoints", _SETPOINTS[self.imitates])

    @property
    def inner(self) -> AutopilotProfile:
        """The imitated autopilot's profile."""
        return self._inner_profile

    def offboard_mode(self) -> CommandSpec:
        """As the imitated autopilot."""
        return self.inner.offboard_mode()

    def pre_arm_mode(self) -> CommandSpec | None:
        """As the imitated autopilot."""
        return self.inner.pre_arm_mode()

    def hold_mode(self) -> CommandSpec:
        """As the imitated autopilot."""
        return self.inner.hold_mode()

    def land(self) -> CommandSpec:
        """As the imitated autopilot."""
        return self.inner.land()

    def takeoff(self, alt_m: float, home_amsl_m: float | None = None) -> CommandSpec:
        """As the imitated autopilot (PX4: param7 AMSL; ArduPilot: above home)."""
        return self.inner.takeoff(alt_m, home_amsl_m)

    def is_offboard(self, heartbeat: HasMode) -> bool:
        """As the imitated autopilot."""
        return self.inner.is_offboard(heartbeat)

    def mode_name(self, heartbeat: HasMode) -> str:
        """As the imitated autopilot."""
        return self.inner.mode_name(heartbeat)
