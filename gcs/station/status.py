"""Live status of a flight: one table redrawn in place on a terminal, with the events
as single lines above it; plain periodic lines otherwise (a pipe, a file, CI).

Two clocks are shown: ``T+`` is the flight clock (seconds since the station started
the flight, counting through connect, takeoff and hand-over) and ``mission`` the
mission time (seconds since the formation controller's first tick; ``-`` before it).
"""

from __future__ import annotations

import shutil
import sys
from dataclasses import dataclass
from typing import TextIO

from .fleet import FleetVehicle


@dataclass
class VehicleLine:
    """What the status shows for one vehicle."""

    name: str
    mode: str
    armed: bool
    rate_hz: float
    loss: float
    error_m: float | None
    lost: bool


@dataclass(frozen=True)
class Clock:
    """The flight's clocks at one status refresh."""

    flight_s: float
    """Seconds since the station started the flight."""
    mission_s: float | None = None
    """Mission time, s from the first formation-control tick (None before it)."""
    duration_s: float | None = None
    """The mission's planned duration, s."""

    def text(self) -> str:
        """``T+  42.1 s  mission  12.3 / 41.1 s`` (mission ``-`` before its start)."""
        out = f"T+{self.flight_s:6.1f} s  mission "
        if self.mission_s is None:
            out += "    - "
        else:
            out += f"{self.mission_s:5.1f}"
            if self.duration_s is not None:
                out += f" / {self.duration_s:.1f}"
        return out + " s"


def vehicle_line(v: FleetVehicle, error_m: float | None) -> VehicleLine:
    """Collect one vehicle's status from its telemetry."""
    hb = v.telemetry.heartbeat
    mode = v.profile.mode_name(hb) if (v.chosen_profile is not None and hb is not None) else "?"
    st = v.telemetry.stats()
    return VehicleLine(v.name, mode, bool(hb and hb.armed), st.rate_hz, st.loss_fraction, error_m, v.lost)


def _err(e: float | None) -> str:
    return f"{e * 100:6.1f} cm" if e is not None else "     - "


def _head(phase: str, clock: Clock, tatd_m: float | None, warnings: list[str] | None) -> str:
    head = f"[{phase}] {clock.text()}" + (f"   team TATD {tatd_m * 1e3:.2f} mm" if tatd_m is not None else "")
    for w in warnings or ():
        head += f"   !! {w}"
    return head


def format_table(
    phase: str, clock: Clock, tatd_m: float | None, lines: list[VehicleLine], warnings: list[str] | None = None
) -> list[str]:
    """The terminal table: a head line (phase, clocks, team TATD, ``!!`` warnings), a
    column header and one row per vehicle."""
    out = [
        _head(phase, clock, tatd_m, warnings),
        f"  {'vehicle':22s} {'mode':14s} {'armed':8s} {'link':>9s}  {'loss':>5s}  {'error':>9s}",
    ]
    for ln in lines:
        out.append(
            f"  {ln.name:22s} {ln.mode:14s} {'ARMED' if ln.armed else 'disarmed':8s} "
            f"{ln.rate_hz:5.0f} /s  {100 * ln.loss:4.1f}%  {_err(ln.error_m)}" + ("  LOST" if ln.lost else "")
        )
    return out


def format_plain(
    phase: str, clock: Clock, tatd_m: float | None, lines: list[VehicleLine], warnings: list[str] | None = None
) -> str:
    """One plain line: the head, then ``|`` and each vehicle's short status."""
    parts = [_head(phase, clock, tatd_m, warnings)]
    for i, ln in enumerate(lines):
        parts.append(
            f"{i + 1}: {ln.mode} {'armed' if ln.armed else 'disarmed'} {ln.rate_hz:.0f}/s "
            f"{100 * ln.loss:.1f}% err {_err(ln.error_m).strip()}" + (" LOST" if ln.lost else "")
        )
    return " | ".join(parts)


class StatusBoard:
    """Shows the status; on a terminal one table redrawn in place with messages printed
    above it, else a plain line every ``plain_every_s`` s."""

    def __init__(self, stream: TextIO | None = None, plain_every_s: float = 5.0) -> None:
        self.stream = stream or sys.stdout
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.plain_every_s = plain_every_s
        self._drawn = 0
        self._table: list[str] = []
        self._last_plain = -1e9
        self.lost_writes = 0
        """Status writes that failed (and were dropped)."""

    def show(
        self,
        phase: str,
        clock: Clock,
        tatd_m: float | None,
        lines: list[VehicleLine],
        now: float,
        warnings: list[str] | None = None,
    ) -> None:
        """Redraw the table (terminal) or log a plain line (every ``plain_every_s`` s of
        monotonic ``now``)."""
        if self.tty:
            self._table = self._fit(format_table(phase, clock, tatd_m, lines, warnings))
            self._write(self._erase() + self._render())
        elif now - self._last_plain >= self.plain_every_s:
            self._write(format_plain(phase, clock, tatd_m, lines, warnings) + "\n")
            self._last_plain = now

    def message(self, text: str) -> None:
        """A line printed once, above the table (which is redrawn under it)."""
        if self.tty:
            self._write(self._erase() + text + "\n" + self._render())
        else:
            self._write(text + "\n")

    def _erase(self) -> str:
        """Cursor to the table's first line and clear to the end of the screen."""
        out = f"\x1b[{self._drawn}F\x1b[J" if self._drawn else ""
        self._drawn = 0
        return out

    def _render(self) -> str:
        self._drawn = len(self._table)
        return "".join(ln + "\n" for ln in self._table)

    @staticmethod
    def _fit(table: list[str]) -> list[str]:
        """Lines cut to the terminal's width: a wrapped line would break the redraw."""
        width = shutil.get_terminal_size((120, 24)).columns
        return [ln if len(ln) < width else ln[: max(width - 2, 10)] + "~" for ln in table]

    def _write(self, text: str) -> None:
        """Write and flush; an output that fails (a full disk under a redirected stdout, a
        closed pipe) loses the text, never the flight."""
        if not text:
            return
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):
            self.lost_writes += 1
