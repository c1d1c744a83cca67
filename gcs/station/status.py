"""Live status of a flight: a redrawn table on a terminal, plain log lines otherwise."""

from __future__ import annotations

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


def vehicle_line(v: FleetVehicle, error_m: float | None) -> VehicleLine:
    """Collect one vehicle's status from its telemetry."""
    hb = v.telemetry.heartbeat
    mode = v.profile.mode_name(hb) if (v.profile is not None and hb is not None) else "?"
    st = v.telemetry.stats()
    return VehicleLine(v.name, mode, bool(hb and hb.armed), st.rate_hz, st.loss_fraction, error_m, v.lost)


def format_lines(phase: str, t_s: float, tatd_m: float | None, lines: list[VehicleLine],
                 warnings: list[str] | None = None) -> list[str]:
    """The status block as text lines; ``warnings`` (standing conditions such as a
    degraded log) go on the head line, each after ``!!``."""
    head = f"[{phase}] t = {t_s:6.1f} s" + (f"   team TATD so far {tatd_m * 1e3:.2f} mm" if tatd_m is not None else "")
    for w in warnings or ():
        head += f"   !! {w}"
    out = [head]
    for ln in lines:
        err = f"{ln.error_m * 100:6.1f} cm" if ln.error_m is not None else "     - "
        flag = "  LOST" if ln.lost else ""
        out.append(
            f"  {ln.name:22s} {ln.mode:14s} {'ARMED' if ln.armed else 'disarmed':8s} "
            f"{ln.rate_hz:6.0f} msg/s  loss {100 * ln.loss:4.1f}%  error {err}{flag}"
        )
    return out


class StatusBoard:
    """Shows the status block; on a terminal it redraws in place, else it logs plain lines."""

    def __init__(self, stream: TextIO | None = None, plain_every_s: float = 5.0) -> None:
        self.stream = stream or sys.stdout
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.plain_every_s = plain_every_s
        self._drawn = 0
        self._last_plain = -1e9
        self.lost_writes = 0
        """Status writes that failed (and were dropped)."""

    def show(self, phase: str, t_s: float, tatd_m: float | None, lines: list[VehicleLine], now: float,
             warnings: list[str] | None = None) -> None:
        """Draw (terminal) or log (every ``plain_every_s`` s) the status."""
        text = format_lines(phase, t_s, tatd_m, lines, warnings)
        if self.tty:
            out = ""
            if self._drawn:
                out += f"\x1b[{self._drawn}F\x1b[J"
            self._write(out + "\n".join(text) + "\n")
            self._drawn = len(text)
        elif now - self._last_plain >= self.plain_every_s:
            self._write(" | ".join([text[0]] + [t.strip() for t in text[1:]]) + "\n")
            self._last_plain = now

    def message(self, text: str) -> None:
        """A log line that is not overwritten by the next redraw."""
        out = ""
        if self.tty and self._drawn:
            out = f"\x1b[{self._drawn}F\x1b[J"
            self._drawn = 0
        self._write(out + text + "\n")

    def _write(self, text: str) -> None:
        """Write and flush; an output that fails (a full disk under a redirected stdout, a
        closed pipe) loses the text, never the flight."""
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):
            self.lost_writes += 1
