"""What each phase of a flight hands to the next (frozen values, complete when made):

* :class:`FlightPlan` -- the plan phase (before any vehicle is touched): the solved plan,
  its formation controller and the commands' lead;
* :class:`ConnectedFleet` -- the connect phase: the links, the vehicles on them, the
  signing guards;
* :class:`ArmedFlight` -- arming and takeoff: the team in the air with its plan, what
  the hand-over and the tick loop (:mod:`gcs.station.ticks`) fly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..strategy import Plan
from .controller import FlightController
from .fleet import FleetVehicle

if TYPE_CHECKING:
    from ..mavlink.link import Link
    from ..mavlink.signing import SigningGuard


@dataclass(frozen=True)
class FlightPlan:
    """The mission's solved game and the controller that flies it."""

    plan: Plan
    """The solved plan (its tick ``h``, s, and desired states ``ref``)."""
    controller: FlightController
    """The formation controller under the flight's strategy."""
    lead_ticks: int
    """Ticks the commands are computed ahead of the clock to compensate the vehicles'
    dead time (``model.delay_s``): at tick k the law acts on the state predicted for
    tick k + lead_ticks, when the command will take effect."""
    note: str
    """One line on the solve (ticks, time taken, lead), for the ``plan`` event."""


@dataclass(frozen=True)
class ConnectedFleet:
    """The vehicles on their open links (made before any vehicle is heard: the connect
    phase then waits for each one's HEARTBEAT and chooses its autopilot profile)."""

    vehicles: list[FleetVehicle]
    """In mission order (``FleetVehicle.index``)."""
    links: dict[str, Link]
    """The open links by connection string (several vehicles may share one)."""
    signing: list[SigningGuard]
    """One guard per link when the mission signs (else empty)."""


@dataclass(frozen=True)
class ArmedFlight:
    """The team armed and at its takeoff altitude, with the plan it is to fly."""

    fleet: ConnectedFleet
    planned: FlightPlan

    @property
    def vehicles(self) -> list[FleetVehicle]:
        """The fleet's vehicles, in mission order."""
        return self.fleet.vehicles
