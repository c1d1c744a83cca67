"""The failsafe's eyes during the formation flight: every command tick, each vehicle's
link (silent, rebooted, heard again) and its flight mode (left the offboard mode)."""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable
from typing import Any

from ..mavlink.commands import CommandError
from ..mission import FailsafeSettings
from .fleet import FleetVehicle
from .journal import FlightJournal

log = logging.getLogger("gcs.station")


class LinkWatch:
    """Checks the vehicles' links and modes (:meth:`check`, once per mission tick), and
    acts: a lost vehicle is flagged (``failsafe.on_link_loss: hold`` aborts the flight),
    one heard again is landed on its own, one out of the offboard mode is re-engaged
    once a second until ``failsafe.offboard_regain_s``, then the flight aborts."""

    def __init__(
        self,
        vehicles: list[FleetVehicle],
        failsafe: FailsafeSettings,
        journal: FlightJournal,
        abort: Callable[[str], None],
    ) -> None:
        self._vehicles = vehicles
        self._fs = failsafe
        self._journal = journal
        self._abort = abort
        self._background: set[asyncio.Future[None]] = set()
        """Fire-and-forget tasks (a re-engage, a lone landing), held here until done so that
        the loop's weak reference is not their only one."""

    def _spawn(self, coro: Awaitable[None]) -> None:
        """Run ``coro`` as a task of its own, kept referenced until it ends."""
        task = asyncio.ensure_future(coro)
        self._background.add(task)
        task.add_done_callback(self._background.discard)

    def check(self) -> None:
        """One look at every vehicle's link and mode, at monotonic time now."""
        fs = self._fs
        event = self._journal.event
        now = time.monotonic()
        for v in self._vehicles:
            age = v.telemetry.last_heard_age()
            hb = v.telemetry.heartbeat
            if not v.lost and not v.landing and hb is not None and hb.armed:
                self._watch_mode(v, hb, now)
            if not v.lost and hb is not None and not hb.armed:  # rebooted or disarmed in flight
                v.lost = v.landing = True
                event("vehicle-reset", f"{v.name} reports disarmed in flight (rebooted?)", v.index + 1)
                if fs.on_link_loss == "hold":
                    self._abort(f"{v.name} disarmed in flight; team holds")
            elif not v.lost and age > fs.link_timeout_s:
                v.lost = True
                event("link-lost", f"{v.name} silent for {age:.1f} s (limit {fs.link_timeout_s:g} s)", v.index + 1)
                if fs.on_link_loss == "hold":
                    self._abort(f"{v.name} lost; team holds")
            elif v.lost and age < 0.5 and not v.landing:
                v.landing = True
                event("link-back", f"{v.name} heard again; landing it", v.index + 1)
                self._spawn(self._land_one(v))

    def _watch_mode(self, v: FleetVehicle, hb: Any, now: float) -> None:
        """A vehicle that left the offboard mode while its link is alive (a setpoint
        timeout, a pilot, its own failsafe) is re-engaged once a second; out of it
        longer than ``failsafe.offboard_regain_s`` the team goes to the failsafe.
        ``now`` is station monotonic time, s."""
        fs = self._fs
        if v.profile.is_offboard(hb):
            if v.out_of_offboard_since is not None:
                gap = now - v.out_of_offboard_since
                v.out_of_offboard_s = max(v.out_of_offboard_s, gap)
                self._journal.event(
                    "offboard-regained", f"{v.name} back in {v.profile.mode_name(hb)} after {gap:.2f} s", v.index + 1
                )
                v.out_of_offboard_since = None
            return
        if v.out_of_offboard_since is None:
            v.out_of_offboard_since = now
            self._journal.event(
                "offboard-lost",
                f"{v.name} left offboard control: now {v.profile.mode_name(hb)}; "
                f"re-engaging (at most {fs.offboard_regain_s:g} s)",
                v.index + 1,
            )
        gap = now - v.out_of_offboard_since
        v.out_of_offboard_s = max(v.out_of_offboard_s, gap)
        if gap > fs.offboard_regain_s:
            self._abort(
                f"{v.name} out of offboard control for {gap:.1f} s "
                f"(limit failsafe.offboard_regain_s = {fs.offboard_regain_s:g} s)"
            )
        elif now - v.regain_sent >= 1.0:
            v.regain_sent = now
            self._spawn(self._regain(v))

    async def _regain(self, v: FleetVehicle) -> None:
        """Ask ``v`` for its offboard mode again; a refusal is only logged (retried in a second)."""
        try:
            await v.profile.send(v.profile.offboard_mode(), v.link, v.sysid)
        except CommandError as err:
            log.info("re-engaging %s: %s", v.name, err)

    async def _land_one(self, v: FleetVehicle) -> None:
        """Land ``v`` on its own (its link came back); a failure is an event."""
        try:
            await v.profile.send(v.profile.land(), v.link, v.sysid)
        except CommandError as err:
            self._journal.event("land-failed", str(err), v.index + 1)
