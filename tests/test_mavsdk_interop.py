"""The mock vehicle driven by MAVSDK-Python 4.x (native binding, docs/method.md §10), a ground
station we did not write: discovery over ``udpin://``, telemetry, arm, takeoff,
offboard attitude control (refused before a second of setpoints, as PX4 does), a
pitch-down that must move the vehicle north, and land.

That the mock received MAVSDK's SET_ATTITUDE_TARGET is read over MAVLink too: its
NAMED_VALUE_INT counters SP_OK / SP_REJ / SP_MASK, through MAVSDK's MavlinkDirect.
"""

from __future__ import annotations

import asyncio
import json
import math
import socket
import time
from collections.abc import AsyncIterator, Callable
from typing import Any, TypeVar

import pytest

mavsdk = pytest.importorskip("mavsdk")

from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync, OffboardError  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync  # noqa: E402

from gcs.mock import spawn_mocks, stop_mocks  # noqa: E402
from gcs.mock.config import DEFAULT_ORIGIN  # noqa: E402

T = TypeVar("T")
SYSID = 5


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


async def first(stream: AsyncIterator[T], cond: Callable[[T], bool] = lambda v: True, timeout: float = 5.0) -> T:
    """First item of a MAVSDK subscription satisfying ``cond``, within ``timeout`` s."""

    async def scan() -> T:
        async for item in stream:
            if cond(item):
                return item
        raise AssertionError("stream ended")

    try:
        return await asyncio.wait_for(scan(), timeout)
    finally:
        await stream.aclose()


async def named_values(md: MavlinkDirectAsync, timeout: float = 3.0) -> dict[str, Any]:
    """The mock's debug counters, from its NAMED_VALUE_INT messages."""
    got: dict[str, Any] = {}

    def complete(m: Any) -> bool:
        d = json.loads(m.fields_json)
        got[d["name"]] = d["value"]
        return {"SP_OK", "SP_REJ", "SP_MASK"} <= got.keys()

    await first(md.subscribe_message("NAMED_VALUE_INT"), complete, timeout)
    return got


async def _fly(port: int) -> None:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as drone:
        await drone.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await drone.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK did not discover the mock"
        assert await system.get_system_id() == SYSID
        assert await system.autopilot_type() == Autopilot.PX4
        tel, act = TelemetryAsync(system), ActionAsync(system)
        off, md = OffboardAsync(system), MavlinkDirectAsync(system)

        pos = await first(tel.subscribe_position())
        assert pos.latitude_deg == pytest.approx(DEFAULT_ORIGIN[0], abs=1e-6)
        assert pos.longitude_deg == pytest.approx(DEFAULT_ORIGIN[1], abs=1e-6)
        assert pos.relative_altitude_m == pytest.approx(0.0, abs=0.01)
        att = await first(tel.subscribe_attitude_euler())
        assert abs(att.roll_deg) < 0.1 and abs(att.pitch_deg) < 0.1 and abs(att.yaw_deg) < 0.1  # facing north
        assert await first(tel.subscribe_flight_mode()) == FlightMode.HOLD

        await act.arm()
        await first(tel.subscribe_armed(), bool, 3.0)
        await act.takeoff()  # no altitude: the mock's --takeoff-alt
        await first(tel.subscribe_landed_state(), lambda s: s == LandedState.IN_AIR, 8.0)
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 5.0)
        await first(tel.subscribe_position(), lambda p: abs(p.relative_altitude_m - 1.0) < 0.05, 5.0)

        # offboard: MAVSDK streams the setpoint at ~20 Hz; PX4-like, the mock needs > 1 s of it
        hover = Attitude(0.0, 0.0, 0.0, 0.5)
        await off.set_attitude(hover)
        t0 = time.monotonic()
        with pytest.raises(OffboardError):
            await off.start()
        assert time.monotonic() - t0 < 1.0
        deadline = time.monotonic() + 5.0
        while True:
            try:
                await off.start()
                break
            except OffboardError:
                assert time.monotonic() < deadline, "OFFBOARD never accepted"
                await asyncio.sleep(0.2)
        assert time.monotonic() - t0 >= 1.0
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 3.0)
        assert await off.is_active()

        before = await first(tel.subscribe_position_velocity_ned())
        pitch_deg = -5.0  # nose down, facing north
        await off.set_attitude(Attitude(0.0, pitch_deg, 0.0, 0.5 / math.cos(math.radians(pitch_deg))))
        moved = await first(tel.subscribe_position_velocity_ned(), lambda pv: pv.velocity.north_m_s > 0.5, timeout=3.0)
        assert moved.position.north_m > before.position.north_m + 0.1
        assert abs(moved.velocity.east_m_s) < 0.05 and abs(moved.position.east_m - before.position.east_m) < 0.05
        seen = await first(tel.subscribe_attitude_euler(), lambda a: abs(a.pitch_deg - pitch_deg) < 0.3, 2.0)
        assert abs(seen.roll_deg) < 0.3

        counters = await named_values(md)
        assert counters["SP_OK"] >= 20, counters  # MAVSDK's stream arrived and was accepted
        assert counters["SP_REJ"] == 0
        assert counters["SP_MASK"] == 7  # attitude only, throttle used

        await off.stop()
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 3.0)
        await act.land()
        await first(tel.subscribe_armed(), lambda a: not a, 10.0)
        assert await first(tel.subscribe_landed_state()) == LandedState.ON_GROUND


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_mavsdk_flies_the_mock() -> None:
    port = _free_udp_port()
    procs = spawn_mocks(1, port, sysid_base=SYSID, args=["--takeoff-alt", "1.0"])
    try:
        asyncio.run(_fly(port))
    finally:
        assert stop_mocks(procs) == [0]
