"""How the phases of a flight run their steps: awaits the failsafe can cut short
(:class:`AbortSignal`), one step on every vehicle at once (:func:`each_vehicle`), and a
command that, refused, says why in the autopilot's words (:func:`command`)."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

from ..errors import GcsError
from ..mavlink.commands import CommandError
from ..mavlink.link import mavlink
from .fleet import FleetVehicle

T = TypeVar("T")

STATUSTEXT_WAIT_S = 0.3
"""How long a refused command waits for the vehicle's reason (STATUSTEXT), s."""


class FlightAborted(GcsError):
    """The flight ended in the failsafe; the vehicles were put in a safe state."""


class AbortSignal:
    """The request to end the flight in the failsafe: set once (by a signal, an operator,
    a lost vehicle, a crash), with its reason; every phase's wait (:meth:`guard`) ends on it."""

    def __init__(self) -> None:
        self._event = asyncio.Event()
        self.reason = ""
        """Why the flight is aborted (empty until it is)."""

    def request(self, reason: str) -> None:
        """Ask the flight to end in the failsafe, for ``reason`` (the first one counts)."""
        if not self._event.is_set():
            self.reason = reason
            self._event.set()

    def is_set(self) -> bool:
        """The abort was requested."""
        return self._event.is_set()

    def rearm(self) -> None:
        """Forget a request already acted on (the failsafe itself must not be aborted, but a
        later request, e.g. an operator's land-all during a hold-all, must be heard)."""
        self._event = asyncio.Event()

    async def wait(self) -> None:
        """Return once the abort is requested."""
        await self._event.wait()

    async def guard(self, coro: Awaitable[T], what: str, timeout: float | None = None) -> T:
        """Await ``coro`` unless the flight is aborted first (raise :class:`FlightAborted`
        then), within ``timeout`` s (else raise :class:`GcsError` naming ``what``)."""
        task = asyncio.ensure_future(coro)
        stop = asyncio.ensure_future(self._event.wait())
        done, _ = await asyncio.wait({task, stop}, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
        if task in done:
            stop.cancel()
            return task.result()
        task.cancel()
        stop.cancel()
        if stop in done:
            raise FlightAborted(self.reason)
        raise GcsError(f"{what}: no result within {timeout:g} s")


async def each_vehicle(vehicles: list[FleetVehicle], fn: Callable[[FleetVehicle], Awaitable[T]], what: str) -> list[T]:
    """``fn(v)`` for every one of ``vehicles`` at once; the results in their order.

    Every vehicle's call runs to its end before a failure is raised (none is left
    running behind the failsafe): an abort first, then the only failure as it is,
    several :class:`GcsError` together in one naming each vehicle's."""
    res = await asyncio.gather(*(fn(v) for v in vehicles), return_exceptions=True)
    errors = [r for r in res if isinstance(r, BaseException)]
    if not errors:
        return res  # type: ignore[return-value]
    for err in errors:
        if isinstance(err, (FlightAborted, asyncio.CancelledError)):
            raise err
    if len(errors) == 1 or not all(isinstance(e, GcsError) for e in errors):
        raise errors[0]
    raise GcsError(
        f"{what}: {len(errors)} of {len(vehicles)} vehicles failed:\n  " + "\n  ".join(str(e) for e in errors)
    )


def said(v: FleetVehicle, since: float) -> str:
    """The vehicle's warnings and errors (STATUSTEXT) since monotonic ``since``, s (0: its
    last one), as a suffix for a message; empty if it said nothing."""
    texts = (
        v.telemetry.status_texts_since(since, max_severity=mavlink.MAV_SEVERITY_WARNING)
        if since
        else list(v.telemetry.status_texts)[-1:]
    )
    return ("; the vehicle says: " + " / ".join(dict.fromkeys(t.text for t in texts))) if texts else ""


async def command(v: FleetVehicle, spec: Any, what: str) -> None:
    """Send one command to ``v``; a refusal or timeout raises :class:`GcsError`
    naming the vehicle, with the reason the autopilot gave in STATUSTEXT."""
    sent = time.monotonic() - 0.05  # a reason can come just before the ACK
    try:
        await v.profile.send(spec, v.link, v.sysid)
    except CommandError as err:
        await asyncio.sleep(STATUSTEXT_WAIT_S)
        raise GcsError(f"{what}: {err}{said(v, sent)}") from None
