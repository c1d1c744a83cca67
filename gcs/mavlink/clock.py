"""The station's time base: Unix times that advance with ``time.monotonic()``.

The station schedules its command ticks on ``time.monotonic()``, while the flight log
needs Unix times (the tlog format stamps each record with microseconds since the
epoch) and so do the events and ``summary.json``'s mission start. Were those read from
the system's wall clock (``time.time()``), a step of that clock during a flight (an NTP
correction, a virtual machine resynchronized after a pause) would shift every later
record against the ticks, and a replay, which rebuilds the tick grid from the mission
start, would pair commands with the wrong telemetry.

So every time the station logs is :func:`unix_now`: the monotonic clock plus one
offset read when this module is first imported. It differs from the wall clock by the
steps the wall clock took since then (none on a synchronized machine) and advances
exactly with the tick clock. Uses that need the true wall time (MAVLink signing's
timestamps) keep ``time.time()``.
"""

from __future__ import annotations

import time

MONOTONIC_AT_START_S = time.monotonic()
"""``time.monotonic()`` when the station started (this module's import), s."""

UNIX_MINUS_MONOTONIC_S = time.time() - MONOTONIC_AT_START_S
"""Unix time minus ``time.monotonic()`` when the station started, s (fixed from then on)."""


def unix_now() -> float:
    """The station's Unix time now, s since the epoch (see the module docstring)."""
    return time.monotonic() + UNIX_MINUS_MONOTONIC_S


def unix_of(monotonic_s: float) -> float:
    """The station's Unix time of a ``time.monotonic()`` reading, s since the epoch."""
    return monotonic_s + UNIX_MINUS_MONOTONIC_S


def boot_ms() -> int:
    """Milliseconds since the station started, modulo 2**32: the ``time_boot_ms`` of
    every message the station sends, one clock for all its links (as one autopilot
    has one boot time)."""
    return int((time.monotonic() - MONOTONIC_AT_START_S) * 1000) & 0xFFFFFFFF
