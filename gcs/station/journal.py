"""The flight's journal: its phase, its clocks and its events.

One object from the station's start to its summary, shared by the phases and the tick
loop: every event is timed on two clocks (the flight's, from :meth:`FlightJournal.start`,
and the mission's, from its first command tick) and shown once on the status board.
"""

from __future__ import annotations

import logging
from typing import Any

from ..mavlink.clock import unix_now
from .status import Clock, StatusBoard

log = logging.getLogger("gcs.station")


class FlightJournal:
    """The flight's phase, clocks and events (each a dict, as summary.json has them)."""

    def __init__(self, status: StatusBoard) -> None:
        self.status = status
        """Where events are shown."""
        self.phase = "connect"
        """The flight's phase (connect, preflight, arm, takeoff, handover, mission, hold,
        land, failsafe, operator-hold)."""
        self.events: list[dict[str, Any]] = []
        """The events so far, in order."""
        self.flight_start = unix_now()
        """Unix time the flight began, s (events before the mission are timed from it)."""
        self.mission_start = 0.0
        """Unix time of the first mission tick, s (0 before it)."""

    def start(self) -> None:
        """The flight begins now: the flight clock's zero."""
        self.flight_start = unix_now()

    def clock(self, plan_end_s: float | None) -> Clock:
        """The flight clock and the mission time (from the first formation-control tick),
        s; ``plan_end_s`` is the plan's last time, s (None before the plan)."""
        now = unix_now()
        return Clock(
            now - self.flight_start,
            now - self.mission_start if self.mission_start else None,
            plan_end_s,
        )

    def event(self, kind: str, detail: str, vehicle: int | None = None) -> None:
        """Record a failsafe or flight event and show it, once (on the status; in the log
        at INFO, for ``--log-level INFO``). Its ``t_s`` is mission time (s from the first
        mission tick; negative before it once :meth:`final_events` rebases them);
        ``flight_s`` the flight clock (s from the flight's start). ``vehicle`` is the
        drone's number (1-based), None for the team."""
        now = unix_now()
        flight_s = now - self.flight_start
        self.events.append(
            {
                "t_s": round(now - (self.mission_start or self.flight_start), 3),
                "unix": now,
                "flight_s": round(flight_s, 3),
                "phase": self.phase,
                "kind": kind,
                "vehicle": vehicle,
                "detail": detail,
            }
        )
        self.status.message(f"[T+{flight_s:.1f}] gcs: {kind}: {detail}")
        log.info("%s: %s", kind, detail)

    def rebase_on_mission(self) -> None:
        """Time every event from the first mission tick (those before it were timed from
        the flight's start, and become negative); nothing changes before the mission."""
        if self.mission_start:
            for e in self.events:
                e["t_s"] = round(e["unix"] - self.mission_start, 3)
