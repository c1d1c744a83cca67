"""Routing of received messages to vehicles, and the station's own HEARTBEAT.

Each vehicle is registered with the link it flies on and its MAVLink system id (the
autopilot component, normally 1, makes its state). Every received message is routed
by (link, sysid) to that vehicle's :class:`~gcs.mavlink.telemetry.VehicleTelemetry`;
the vehicle then separates its components by compid. Several vehicles may share one
link, or each may have its own. Messages from a system that is not registered on
that link are never adopted: they are counted per (link, sysid, compid) and reported
by :meth:`Router.unknown_sources` / :meth:`Router.unknown_sysids`, with one warning per
new (link, sysid).

The station announces itself on every link with HEARTBEAT (MAV_TYPE_GCS,
MAV_AUTOPILOT_INVALID, MAV_STATE_ACTIVE) at ``heartbeat_hz`` (1 Hz by default) from
an asyncio task; autopilots use it to detect the loss of the ground station.
"""

from __future__ import annotations

import asyncio
import functools
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TypeVar

from .geodesy import MissionOrigin
from .link import Link, Received, Subscription, mavlink
from .telemetry import VehicleTelemetry

__all__ = ["PACE_SLOT_S", "Router", "UnknownSource", "paced_groups", "send_paced"]

T = TypeVar("T")

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class UnknownSource:
    """Traffic from a (sysid, compid) that is not a registered vehicle on that link."""

    link: str
    """Name of the link it arrived on."""
    sysid: int
    """MAVLink system id."""
    compid: int
    """MAVLink component id."""
    count: int
    """Messages received."""
    first_type: str
    """Type of the first message (e.g. HEARTBEAT)."""
    last_type: str
    """Type of the last message."""
    first_seen: float
    """Receive time of the first message, s since epoch."""
    last_seen: float
    """Receive time of the last message, s since epoch."""


class _Unknown:
    __slots__ = ("count", "first_type", "last_type", "first_seen", "last_seen")

    def __init__(self, rx: Received) -> None:
        self.count = 0
        self.first_type = rx.msg.get_type()
        self.first_seen = rx.time
        self.last_type = self.first_type
        self.last_seen = rx.time


PACE_SLOT_S = 0.02
"""Periodic sends to many links (heartbeats, TIMESYNC requests) go out in groups at least
this far apart (s), so that no burst of them, nor of the answers, holds the event loop
when a command tick is due."""


def paced_groups(n: int, period_s: float, slot_s: float = PACE_SLOT_S) -> tuple[int, float]:
    """How to spread ``n`` sends, each due once per ``period_s`` s, over the period:
    ``(group size, gap s)``, groups of at most ``size`` sends ``gap`` apart with
    ``gap >= slot_s`` where the period allows it (one group, gap = period, otherwise)."""
    if n <= 0 or period_s <= 0:
        return 1, max(period_s, 0.0)
    slots = max(1, min(n, int(period_s / slot_s)))
    return -(-n // slots), period_s / slots


async def send_paced(items: Callable[[], Sequence[T]], period_s: float, send: Callable[[Sequence[T]], object]) -> None:
    """Call ``send`` on every one of ``items()`` once per ``period_s`` s, forever (until
    cancelled), in the groups of :func:`paced_groups` spread over the period (``items``
    is read again each period). A group whose time has passed goes out at the next
    wake-up with the others due by then, so a busy loop delays a round but never
    stretches it: each item is sent about once per period whatever the loop's delays."""
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    while True:
        now_items = items()
        size, gap = paced_groups(len(now_items), period_s)
        n_groups = max(1, -(-len(now_items) // size))
        j = 0
        while j < n_groups:
            now = loop.time()
            while j < n_groups and t0 + j * gap <= now:
                send(now_items[j * size : (j + 1) * size])
                j += 1
            if j < n_groups:
                await asyncio.sleep(t0 + j * gap - loop.time())
        t0 += period_s
        if t0 < loop.time():  # a whole period behind (the loop was blocked): restart the clock
            t0 = loop.time()
        await asyncio.sleep(max(0.0, t0 - loop.time()))


class Router:
    """Routes messages of several links to their vehicles and sends the station heartbeat."""

    def __init__(self, *, heartbeat_hz: float = 1.0, origin: MissionOrigin | None = None) -> None:
        """``heartbeat_hz`` (> 0) is the station HEARTBEAT rate on every link;
        ``origin`` becomes the default mission origin of the vehicles' telemetry."""
        if not heartbeat_hz > 0:
            raise ValueError(f"heartbeat_hz must be > 0, got {heartbeat_hz}")
        self.heartbeat_hz = heartbeat_hz
        """Station HEARTBEAT rate, Hz."""
        self.origin = origin
        """Default mission ENU origin given to new vehicles."""
        self._links: list[Link] = []
        self._subs: dict[int, Subscription] = {}
        self._vehicles: dict[tuple[int, int], VehicleTelemetry] = {}
        self._vehicle_link: dict[int, Link] = {}
        self._unknown: dict[tuple[int, int, int], _Unknown] = {}
        self._warned: set[tuple[int, int]] = set()
        self._task: asyncio.Task[None] | None = None
        self.heartbeats_sent = 0
        """Station heartbeats handed to links so far."""

    # -- configuration ----------------------------------------------------------------
    def add_link(self, link: Link) -> Link:
        """Route ``link``'s messages and send the station heartbeat on it."""
        if id(link) in self._subs:
            return link
        self._links.append(link)
        self._subs[id(link)] = link.subscribe(functools.partial(self._route, link))
        return link

    def add_vehicle(
        self,
        link: Link,
        sysid: int,
        compid: int = 1,
        *,
        name: str | None = None,
        origin: MissionOrigin | None = None,
        rate_window_s: float = 1.0,
    ) -> VehicleTelemetry:
        """Register the vehicle ``sysid`` (autopilot ``compid``) flying on ``link``.

        A system id may be registered once per router: two vehicles with one sysid
        cannot be told apart by the autopilots either. Returns its telemetry.
        """
        if sysid in self._vehicle_link:
            raise ValueError(f"sysid {sysid} is already registered (on link {self._vehicle_link[sysid].name})")
        self.add_link(link)
        link.expect_system(sysid)  # only the registered vehicles bind to an address on the link
        tel = VehicleTelemetry(
            sysid, compid, origin=origin or self.origin, rate_window_s=rate_window_s, name=name or f"vehicle {sysid}"
        )
        self._vehicles[(id(link), sysid)] = tel
        self._vehicle_link[sysid] = link
        return tel

    @property
    def links(self) -> list[Link]:
        """The routed links."""
        return list(self._links)

    @property
    def vehicles(self) -> list[VehicleTelemetry]:
        """Registered vehicles' telemetry, ordered by sysid."""
        return sorted(self._vehicles.values(), key=lambda v: v.sysid)

    def vehicle(self, sysid: int) -> VehicleTelemetry:
        """Telemetry of vehicle ``sysid`` (KeyError if not registered)."""
        link = self._vehicle_link.get(sysid)
        if link is None:
            raise KeyError(f"vehicle sysid {sysid} is not registered")
        return self._vehicles[(id(link), sysid)]

    def link_of(self, sysid: int) -> Link:
        """The link vehicle ``sysid`` flies on."""
        link = self._vehicle_link.get(sysid)
        if link is None:
            raise KeyError(f"vehicle sysid {sysid} is not registered")
        return link

    # -- routing ---------------------------------------------------------------------------
    def _route(self, link: Link, rx: Received) -> None:
        msg = rx.msg
        sysid = msg._header.srcSystem  # (msg.get_srcSystem())
        tel = self._vehicles.get((id(link), sysid))
        if tel is not None:
            tel.handle(rx)
            return
        key = (id(link), sysid, msg.get_srcComponent())
        u = self._unknown.get(key)
        if u is None:
            u = self._unknown[key] = _Unknown(rx)
            if (id(link), sysid) not in self._warned:
                self._warned.add((id(link), sysid))
                log.warning(
                    "link %s: messages from unknown system %d (component %d, first %s); not adopted",
                    link.name,
                    sysid,
                    msg.get_srcComponent(),
                    u.first_type,
                )
        u.count += 1
        u.last_type = msg.get_type()
        u.last_seen = rx.time

    def unknown_sources(self) -> list[UnknownSource]:
        """Every unregistered (link, sysid, compid) heard, with counts."""
        names = {id(link): link.name for link in self._links}
        return [
            UnknownSource(names.get(lid, "?"), s, c, u.count, u.first_type, u.last_type, u.first_seen, u.last_seen)
            for (lid, s, c), u in sorted(self._unknown.items(), key=lambda kv: (kv[0][1], kv[0][2]))
        ]

    def unknown_sysids(self) -> list[tuple[int, int]]:
        """``[(sysid, message count), ...]`` of unregistered systems, over all links."""
        totals: dict[int, int] = {}
        for (_, s, _), u in self._unknown.items():
            totals[s] = totals.get(s, 0) + u.count
        return sorted(totals.items())

    # -- station heartbeat ------------------------------------------------------------------
    def send_heartbeat(self, links: Sequence[Link] | None = None) -> int:
        """Send one station HEARTBEAT on every open link (or on each of ``links``) now;
        return how many links took it."""
        n = 0
        for link in self._links if links is None else links:
            if not link.is_open:
                continue
            hb = link.mav.heartbeat_encode(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
            )
            if link.send(hb):
                n += 1
        self.heartbeats_sent += n
        return n

    async def _heartbeat_loop(self) -> None:
        """Every link's heartbeat once per period, the links in paced groups
        (:func:`send_paced`): with many links no burst of sends holds the loop."""
        await send_paced(lambda: list(self._links), 1.0 / self.heartbeat_hz, self.send_heartbeat)

    def start(self) -> Router:
        """Start the heartbeat task in the running loop (idempotent)."""
        if self._task is None or self._task.done():
            self._task = asyncio.get_running_loop().create_task(self._heartbeat_loop(), name="gcs-heartbeat")
        return self

    async def stop(self) -> None:
        """Stop the heartbeat task and stop routing (links stay open; their owner closes them)."""
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            try:
                await task
            except asyncio.CancelledError:
                pass
        for sub in self._subs.values():
            sub.cancel()
        self._subs.clear()
        self._links.clear()

    async def __aenter__(self) -> Router:
        return self.start()

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()
