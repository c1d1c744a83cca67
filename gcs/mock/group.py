"""Many mock vehicles served by one thread: one selector over their sockets, one loop.

:func:`serve_group` runs what :meth:`MockVehicle.serve <gcs.mock.server.MockVehicle.serve>`
runs for one vehicle, for all of them at once: it sleeps until the earliest deadline of
any vehicle (autopilot timers, telemetry streams, inbox, send queue, see
:meth:`~gcs.mock.server.MockVehicle.next_deadline`) or until a socket is readable, then
steps (:meth:`~gcs.mock.server.MockVehicle.step`) every vehicle that has data or is due;
the others sleep on. Each vehicle's deadline is computed once after its step (nothing
else changes it), so a pass costs one comparison per idle vehicle.

With ``align`` (the default) the vehicles' telemetry streams share one grid
(:meth:`~gcs.mock.server.MockVehicle.align_streams`): streams of the same interval are
due at the same instants in every vehicle, and one wake-up serves them all. Each vehicle
still sends its own messages at its own rates; only their phase is common.

A vehicle whose step raises (a bug, or the ``crash_at_s`` fault) is logged, closed and
left out; the others fly on. A process serving a group (``gcs mock``, a list in
``--config-json``) is what :mod:`gcs.mock.spawn` starts for several vehicles.
"""

from __future__ import annotations

import logging
import os
import selectors
import sys
import threading
import time
from collections.abc import Callable, Sequence

from .server import MockVehicle

log = logging.getLogger("gcs.mock")


def serve_group(
    vehicles: Sequence[MockVehicle],
    stop: threading.Event,
    orphaned: threading.Event | None = None,
    *,
    align: bool = True,
    on_ready: Callable[[MockVehicle], None] | None = None,
) -> list[int]:
    """Serve ``vehicles`` in the calling thread until ``stop`` is set or none is left.

    ``orphaned`` set: every vehicle flies its own failsafe and leaves the loop once
    landed (:meth:`~gcs.mock.server.MockVehicle.exit_when_landed`); the function returns
    when the last one has. Every socket is closed on return. Returns the sysids of the
    vehicles whose step raised (each logged with its traceback), in the order they failed.
    ``on_ready`` is called with each vehicle once it is served (then stdout is flushed),
    e.g. to print its READY line.
    """
    sel = selectors.DefaultSelector()
    failed: list[int] = []
    due: dict[int, float] = {}
    """Index of each vehicle still served -> when it must be stepped next (s, monotonic)."""
    told_orphaned = False
    try:
        epoch = time.monotonic()
        log.info(
            "serving %d vehicle(s) in one loop (sysids %s), pid %d%s",
            len(vehicles),
            ",".join(str(v.cfg.sysid) for v in vehicles),
            os.getpid(),
            ", streams on one grid" if align else "",
        )
        for i, v in enumerate(vehicles):
            if align:
                v.align_streams(epoch)
            v.begin()
            sel.register(v.sock, selectors.EVENT_READ, i)
            due[i] = epoch  # a first step at once, as serve's first pass
            if on_ready is not None:
                on_ready(v)
        if on_ready is not None:
            sys.stdout.flush()
        while due and not stop.is_set():
            if not told_orphaned and orphaned is not None and orphaned.is_set():
                for i in due:
                    vehicles[i].exit_when_landed()
                told_orphaned = True
            now = time.monotonic()
            events = sel.select(max(0.0, min(due.values()) - now))
            readable = {key.data for key, _ in events}
            now = time.monotonic()
            for i, t in list(due.items()):
                has_data = i in readable
                if not has_data and t > now:
                    continue
                v = vehicles[i]
                try:
                    done = v.step(has_data)
                except Exception:  # one vehicle's failure must not take the others down
                    log.exception("sysid %d: mock vehicle failed; the others fly on", v.cfg.sysid)
                    failed.append(v.cfg.sysid)
                    done = True
                if done:
                    sel.unregister(v.sock)
                    v.close()
                    del due[i]
                else:
                    due[i] = v.next_deadline(time.monotonic())
    finally:
        for i in due:
            vehicles[i].close()
        sel.close()
    return failed
