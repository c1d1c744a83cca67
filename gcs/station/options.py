"""How the station flies a mission: the options of :class:`gcs.station.flight.Station`
(``gcs fly``'s command line, the benchmarks', the tests')."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..mission import Strategy as StrategyName


@dataclass(frozen=True)
class FlightOptions:
    """How the station flies a mission."""

    out_dir: Path
    """Folder for the .tlog and the summary."""
    land: bool = True
    """Land at the end (False: stay in hold)."""
    strategy: StrategyName | None = None
    """Override of controller.strategy."""
    Ts: float | None = None
    """Override of controller.Ts, s."""
    connections: tuple[str, ...] | None = None
    """Override of the vehicles' connection strings (the dry run's)."""
    profile: str | None = None
    """Override of every vehicle's autopilot profile."""
    connect_timeout_s: float = 30.0
    """Time to wait for every vehicle's HEARTBEAT, s."""
    position_timeout_s: float = 120.0
    """Time to wait for every vehicle's first valid position, s (an autopilot's EKF
    can take tens of seconds after boot: ArduCopter SITL about 40 s)."""
    takeoff_timeout_s: float = 60.0
    """Time to wait for every vehicle to reach its takeoff altitude."""
    land_timeout_s: float = 60.0
    """Time to wait for every vehicle to be on the ground and disarmed."""
    position_source: str = "local"
    """"local": LOCAL_POSITION_NED with the vehicle's GPS_GLOBAL_ORIGIN (float metres);
    "global": GLOBAL_POSITION_INT (1e-7 deg, about 1 cm)."""
    ardupilot_mode: str = "GUIDED"
    """The mode ArduPilot vehicles fly the mission in: "GUIDED" or "GUIDED_NOGPS" (both
    take off in GUIDED)."""
    allow_param_set: bool = False
    """Let profiles fix wrong parameters (ArduPilot GUID_OPTIONS) instead of refusing."""
    planner_fault_after: int | None = None
    """Fault injection: the planner worker raises on its n-th re-plan."""
    planner_fault_always: bool = False
    """Fault injection: ... and on every re-plan after it."""
    status_every_s: float = 0.5
    """Status refresh period, s."""
    overwrite: bool = False
    """Replace a flight already in ``out_dir`` (False: its flight.tlog must not exist)."""
    delay_aware: bool | None = None
    """Override of controller.delay_aware (measurements advanced from the vehicle's own
    sample time, mapped by TIMESYNC, instead of their arrival)."""
