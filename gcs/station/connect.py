"""Opening a flight's links: one :class:`gcs.mavlink.link.Link` per connection string,
signed when the mission signs, and a :class:`gcs.station.fleet.FleetVehicle` for every
vehicle on its link (the connect phase of :class:`gcs.station.flight.Station` then waits
for their heartbeats); and the TIMESYNC exchange that keeps their clocks mapped."""

from __future__ import annotations

import functools
import logging
from collections.abc import Sequence
from typing import Any

from ..mavlink.link import Link, LinkConfig, SendSequence, open_link
from ..mavlink.router import Router, send_paced
from ..mavlink.telemetry import VehicleTelemetry, send_timesync
from ..mavlink.tlog import TlogWriter
from ..mission import Mission
from .fleet import FleetVehicle
from .journal import FlightJournal
from .phases import ConnectedFleet

log = logging.getLogger("gcs.station")

TIMESYNC_PERIOD_S = 0.25
"""TIMESYNC requests per link every this many s (the clock estimate's input)."""


async def open_fleet(
    mission: Mission,
    connections: tuple[str, ...],
    router: Router,
    tlog: TlogWriter,
    sequence: SendSequence,
    journal: FlightJournal,
) -> ConnectedFleet:
    """Open the links of ``connections`` (one per vehicle of ``mission``, in order; a
    string named twice is one link), each logging to ``tlog`` and numbering its packets
    from ``sequence``, and add every vehicle to ``router``. A link that ignores a source
    or sees a vehicle move says so in ``journal``. A link that cannot be opened closes
    those already open and raises."""
    specs = mission.vehicles()
    models, limits = mission.vehicle_models(), mission.protection_limits()
    maps, delays = mission.thrust_maps(), mission.vehicle_delays()
    links: dict[str, Link] = {}
    signing: list[Any] = []
    vehicles: list[FleetVehicle] = []

    def sender_event(url: str, ev: Any) -> None:
        """A link ignored a source speaking with a bound system id, or a vehicle moved."""
        drone = next((v.index + 1 for v in vehicles if v.sysid == ev.sysid), None)
        journal.event(ev.kind, f"link {url}: {ev.detail}", drone)

    try:
        for i, (v, url) in enumerate(zip(specs, connections, strict=True)):
            if url not in links:
                cfg = LinkConfig(name=url, allow_address_change=mission.spec.links.allow_address_change)
                links[url] = await open_link(url, cfg, tlog=tlog, sequence=sequence)
                guard = _setup_signing(mission, links[url], len(links) - 1)
                if guard is not None:
                    signing.append(guard)
                links[url].on_sender_event(functools.partial(sender_event, url))
            link = links[url]
            tel = router.add_vehicle(link, v.system_id, name=f"drone {v.id}")
            vehicles.append(FleetVehicle(i, v, link, tel, models[i], limits[i], maps[i], delay_s=delays[i]))
    except BaseException:
        for link in links.values():
            link.close()
        raise
    return ConnectedFleet(vehicles, links, signing)


def _setup_signing(mission: Mission, link: Link, link_id: int) -> Any:
    """Sign what the link sends; drop (and count) unsigned / wrongly signed telemetry.
    Returns the link's :class:`gcs.mavlink.signing.SigningGuard` (None: the mission does not sign)."""
    sg = mission.spec.signing
    if sg is None:
        return None
    from ..mavlink.signing import load_key, setup_link

    key_path = mission.signing_key_path()
    assert key_path is not None  # the mission has a signing section
    key = load_key(key_path)
    guard = setup_link(link, key, require=sg.require, link_id=link_id)
    del key
    return guard


async def timesync(vehicles: list[FleetVehicle], period_s: float = TIMESYNC_PERIOD_S) -> None:
    """Ask every link's vehicles for their time (TIMESYNC) every ``period_s`` s until
    cancelled: the clock offsets that map time_boot_ms to station time
    (:mod:`gcs.mavlink.timesync`). The links are asked in paced groups
    (:func:`gcs.mavlink.router.send_paced`), so that a hundred requests and their
    answers do not arrive as one burst."""
    by_link: dict[int, tuple[Link, list[VehicleTelemetry]]] = {}
    for v in vehicles:
        by_link.setdefault(id(v.link), (v.link, []))[1].append(v.telemetry)
    links = list(by_link.values())

    def ask(group: Sequence[tuple[Link, list[VehicleTelemetry]]]) -> None:
        for link, tels in group:
            try:
                send_timesync(link, tels)
            except Exception:  # timing is an aid: never let it take the flight down
                log.exception("TIMESYNC send failed")

    await send_paced(lambda: links, period_s, ask)
