"""The flight's first steps on each vehicle: hear it and choose its profile (connect),
then wait for its position and check it may fly (preflight).

Every step runs on all vehicles at once (:func:`gcs.station.steps.each_vehicle`) and
ends on an abort (:class:`gcs.station.steps.AbortSignal`).
"""

from __future__ import annotations

import asyncio
import time

import numpy as np

from ..errors import GcsError
from ..mavlink.commands import CommandError, request_message, request_message_interval
from ..mavlink.profiles import profile_for
from ..mission import Mission
from .fleet import FleetVehicle
from .options import FlightOptions
from .status import StatusBoard
from .steps import AbortSignal, each_vehicle, said

STREAMS = ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT")
"""Telemetry the station needs at least at the command rate."""

PREFLIGHT_FRESH_WAIT_S = 6.0
"""Longest wait, before the preflight checks, for every vehicle's HEARTBEAT to be fresh, s."""

POSITION_PROGRESS_S = 5.0
"""How often the preflight says which vehicles it still waits a position from, s."""


async def request_once(v: FleetVehicle, name: str) -> None:
    """MAV_CMD_REQUEST_MESSAGE for message ``name``; a failure becomes a preflight note, not an error."""
    try:
        await request_message(v.link, v.sysid, name)
    except CommandError as err:
        v.notes.append(str(err))


async def connect_vehicle(v: FleetVehicle, mission: Mission, opt: FlightOptions, abort: AbortSignal) -> None:
    """Wait (at most ``opt.connect_timeout_s``) for one vehicle's HEARTBEAT, choose its
    profile, ask for its streams at the command rate and for its origin and home
    (a refused request becomes a preflight note). Its five commands go one after
    the other, each awaiting its ACK."""
    await abort.guard(
        v.telemetry.wait_for("HEARTBEAT", opt.connect_timeout_s),
        f"{v.name} heartbeat",
        opt.connect_timeout_s + 1,
    )
    hb = v.telemetry.heartbeat
    assert hb is not None  # the wait above returns once one has come
    v.chosen_profile = profile_for(hb.autopilot, opt.profile or v.spec.profile, opt.ardupilot_mode)
    rate = mission.spec.controller.command_rate_hz
    # the state's streams at the command rate, then the profile's others (ArduPilot
    # sends EXTENDED_SYS_STATE, which tells landed, only when asked)
    wanted = [(name, rate) for name in STREAMS]
    wanted += [(s.message, s.rate_hz) for s in v.profile.streams if s.message not in STREAMS]
    for name, hz in wanted:
        try:
            await request_message_interval(v.link, v.sysid, name, hz)
        except CommandError as err:
            v.notes.append(str(err))
    for name in ("GPS_GLOBAL_ORIGIN", "HOME_POSITION"):
        await request_once(v, name)


async def preflight(
    vehicles: list[FleetVehicle], mission: Mission, opt: FlightOptions, abort: AbortSignal, status: StatusBoard
) -> None:
    """Wait for every vehicle's position in the mission frame (at most
    ``opt.position_timeout_s``), then check them: the profile's checks, the thrust map,
    within 5 km of the mission origin, at least 0.5 m apart. Raises :class:`GcsError`
    naming every failure."""
    src = opt.position_source
    deadline = time.monotonic() + opt.position_timeout_s
    progress = asyncio.ensure_future(_position_progress(vehicles, src, deadline, status))
    try:
        await each_vehicle(vehicles, lambda v: _wait_position(v, opt, deadline, abort), "preflight")
    finally:
        progress.cancel()
    deadline = time.monotonic() + opt.connect_timeout_s
    # On a lossy link one snapshot can find a 1 Hz HEARTBEAT a few seconds old: wait
    # (at most PREFLIGHT_FRESH_WAIT_S) for every vehicle's to be fresh before judging it.
    fresh_by = min(deadline, time.monotonic() + PREFLIGHT_FRESH_WAIT_S)
    while time.monotonic() < fresh_by and any(
        v.telemetry.heartbeat is None or time.monotonic() - v.telemetry.heartbeat.monotonic > 1.5 for v in vehicles
    ):
        await abort.guard(asyncio.sleep(0.1), "wait")
    checks = await each_vehicle(
        vehicles,
        lambda v: v.profile.preflight_checks(v.link, v.telemetry, allow_param_set=opt.allow_param_set),
        "preflight",
    )
    fails: list[str] = []
    for v, found in zip(vehicles, checks, strict=True):
        fails += found
        explicit, where = mission.thrust_field(v.spec)
        fails += [f"{v.name}: {f}" for f in v.profile.check_thrust_map(v.thrust_map, explicit, where)]
        x = v.state(1.0, src)
        if np.hypot(x[0], x[3]) > 5000:
            fails.append(f"{v.name}: {np.hypot(x[0], x[3]):.0f} m from the mission origin")
    pos = np.array([v.state(1.0, src)[[0, 3, 6]] for v in vehicles])
    for a in range(len(pos)):
        for b in range(a + 1, len(pos)):
            if np.linalg.norm(pos[a] - pos[b]) < 0.5:
                fails.append(
                    f"{vehicles[a].name} and {vehicles[b].name} are "
                    f"{np.linalg.norm(pos[a] - pos[b]):.2f} m apart on the ground"
                )
    if fails:
        raise GcsError("preflight failed:\n  " + "\n  ".join(fails))


async def _position_progress(vehicles: list[FleetVehicle], src: str, deadline: float, status: StatusBoard) -> None:
    """Every :data:`POSITION_PROGRESS_S`, name the vehicles still without a position
    (until monotonic ``deadline``, s, shown as the limit)."""
    start = time.monotonic()
    while True:
        await asyncio.sleep(POSITION_PROGRESS_S)
        waiting = [v for v in vehicles if v.try_state(1.0, src) is None]
        if not waiting:
            return
        texts = [t.text for v in waiting for t in list(v.telemetry.status_texts)[-1:]]
        status.message(
            f"gcs: waiting for a position (EKF) from {len(waiting)} of {len(vehicles)} vehicles: "
            + ", ".join(v.name for v in waiting)
            + f" ({time.monotonic() - start:.0f} s of at most {deadline - start:.0f} s)"
            + (f"; last said: {texts[-1]}" if texts else "")
        )


async def _wait_position(v: FleetVehicle, opt: FlightOptions, deadline: float, abort: AbortSignal) -> None:
    """Wait until ``v`` has a valid position in the mission frame (monotonic
    ``deadline``, s), asking again for its GPS_GLOBAL_ORIGIN every second."""
    src = opt.position_source
    asked = time.monotonic()
    while v.try_state(1.0, src) is None:
        if time.monotonic() > deadline:
            raise GcsError(
                f"preflight: {v.name} has no valid position in the mission frame "
                f"(source {src}) after {opt.position_timeout_s:g} s "
                "(gcs fly --position-timeout S waits longer)" + said(v, 0.0)
            )
        if src == "local" and v.telemetry.gps_origin is None and time.monotonic() - asked > 1.0:
            asked = time.monotonic()  # the one-shot answer may have been lost: ask again
            await request_once(v, "GPS_GLOBAL_ORIGIN")
        await abort.guard(asyncio.sleep(0.1), "wait")
