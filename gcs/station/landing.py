"""Bringing the team down, at the end of the mission and in the failsafe: which
vehicles to act on, hold then land each one on its own, wait until all are down."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

from ..errors import GcsError
from ..mavlink.link import mavlink
from .fleet import FleetVehicle
from .journal import FlightJournal
from .steps import command

_LANDED = mavlink.MAV_LANDED_STATE_ON_GROUND


def flying(vehicles: list[FleetVehicle], journal: FlightJournal) -> list[FleetVehicle]:
    """The vehicles the failsafe acts on: armed (by the station, or reporting armed)
    and reachable. A lost vehicle is left to its own failsafe (commands to it would
    only delay the others; said in ``journal``); one that never armed is not touched."""
    out = []
    for v in vehicles:
        hb = v.telemetry.heartbeat
        if v.chosen_profile is None or not (v.armed_by_station or (hb is not None and hb.armed)):
            continue
        if v.lost:
            journal.event(
                "left-to-own-failsafe", f"{v.name} is lost: no command sent, its own failsafe acts", v.index + 1
            )
            continue
        out.append(v)
    return out


async def hold_then_land(v: FleetVehicle, journal: FlightJournal, land: bool = True) -> None:
    """Hold, then (``land``) land ``v`` on its own: no vehicle waits for another's
    answers. A refused hold goes straight to land; a failure is an event. A vehicle
    already landing (sent LAND when its link came back) is left to land."""
    if v.landing:
        return
    for spec, what in ((v.profile.hold_mode(), "hold"), (v.profile.land(), "land"))[: 2 if land else 1]:
        try:
            await command(v, spec, f"{v.name}: {what}")
        except GcsError as err:
            journal.event(f"{what}-failed", str(err), v.index + 1)
    v.landing = v.landing or land


async def wait_landed(
    vehicles: list[FleetVehicle],
    team: list[FleetVehicle],
    timeout_s: float,
    journal: FlightJournal,
    show: Callable[[], None],
) -> None:
    """Wait (at most ``timeout_s``, s; ``show()`` every 0.2 s) until every one of
    ``vehicles`` is disarmed on the ground (HEARTBEAT not armed; EXTENDED_SYS_STATE on
    ground where the vehicle sends it), or lost; the ``landed`` event names the lost of ``team``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        done = []
        for v in vehicles:
            hb, es = v.telemetry.heartbeat, v.telemetry.extended_sys_state
            on_ground = es is None or es.landed_state == _LANDED
            done.append(v.lost or (hb is not None and not hb.armed and on_ground))
        if all(done):
            lost = [v.name for v in team if v.lost]
            journal.event(
                "landed",
                "every vehicle landed and disarmed" + (f" (not counting lost {', '.join(lost)})" if lost else ""),
            )
            return
        show()
        await asyncio.sleep(0.2)
    journal.event("land-timeout", f"not every vehicle reported landed within {timeout_s:g} s")
