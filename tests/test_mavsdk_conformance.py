"""MAVSDK (a ground-station library we did not write) takes the PX4-personality mock as
it takes PX4: parameters (read, set, the whole list), version, home, GPS, battery,
health (is_armable, positions), an empty mission download, arming, offboard velocity
and position control. The mock runs in
its own process, MAVSDK listens on ``udpin://127.0.0.1:PORT`` as with PX4 SITL.
"""

from __future__ import annotations

import asyncio
import math

import pytest

mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK-Python is not installed")

from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.info import InfoAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw, VelocityNedYaw  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FixType, TelemetryAsync  # noqa: E402
from test_mavsdk_interop import _free_udp_port, first  # noqa: E402

from gcs.mock import spawn_mocks, stop_mocks  # noqa: E402
from gcs.mock.config import DEFAULT_ORIGIN  # noqa: E402
from gcs.mock.params import table_for  # noqa: E402

SYSID = 6


async def _check(port: int) -> None:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as drone:
        await drone.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await drone.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK did not discover the mock"
        assert await system.autopilot_type() == Autopilot.PX4
        tel, act, param = TelemetryAsync(system), ActionAsync(system), ParamAsync(system)
        info, mission = InfoAsync(system), MissionRawAsync(system)

        # parameters, bytewise integers included
        assert await param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(1.2)
        assert await param.get_param_int("MAV_SYS_ID") == SYSID
        assert await param.get_param_int("NAV_DLL_ACT") == 3  # the mock lands on data-link loss
        await param.set_param_float("MPC_XY_CRUISE", 7.5)
        await param.set_param_int("COM_OBL_RC_ACT", 4)
        assert await param.get_param_int("COM_OBL_RC_ACT") == 4
        every = await param.get_all_params()
        names = {p.name for p in every.int_params} | {p.name for p in every.float_params}
        assert names == {p.name for p in table_for("px4").params}
        assert {p.name: p.value for p in every.float_params}["MPC_XY_CRUISE"] == pytest.approx(7.5)

        version = await info.get_version()
        assert (version.flight_sw_major, version.flight_sw_minor, version.flight_sw_patch) == (1, 15, 0)

        home = await first(tel.subscribe_home(), timeout=5.0)
        assert home.latitude_deg == pytest.approx(DEFAULT_ORIGIN[0], abs=1e-6)
        assert home.absolute_altitude_m == pytest.approx(DEFAULT_ORIGIN[2], abs=0.01)
        gps = await first(tel.subscribe_gps_info(), timeout=3.0)
        assert gps.fix_type == FixType.FIX_3D and gps.num_satellites >= 6
        bat = await first(tel.subscribe_battery(), timeout=3.0)
        assert bat.remaining_percent == pytest.approx(100.0, abs=1.0) and bat.voltage_v == pytest.approx(12.6, abs=0.01)
        health = await first(tel.subscribe_health(), lambda h: h.is_armable and h.is_home_position_ok, 5.0)
        assert health.is_global_position_ok and health.is_local_position_ok

        # an empty mission comes down at once (no timeout)
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        assert await mission.download_mission() == []
        assert loop.time() - t0 < 2.0

        await act.arm()
        await first(tel.subscribe_armed(), bool, 3.0)
        await act.disarm()
        await first(tel.subscribe_armed(), lambda a: not a, 3.0)
        assert not math.isnan(bat.voltage_v)

        # offboard velocity, then position control, as with PX4
        off = OffboardAsync(system)
        await act.arm()
        await act.takeoff()
        await first(tel.subscribe_position(), lambda p: abs(p.relative_altitude_m - 1.2) < 0.05, 10.0)
        await off.set_velocity_ned(VelocityNedYaw(0.0, 1.0, 0.0, 90.0))  # east, facing east
        await asyncio.sleep(1.2)  # PX4 needs > 1 s of setpoints first
        await off.start()
        pv = await first(tel.subscribe_position_velocity_ned(), lambda p: p.velocity.east_m_s > 0.9, 5.0)
        assert abs(pv.velocity.north_m_s) < 0.1
        await off.set_position_ned(PositionNedYaw(2.0, 1.0, -2.0, 0.0))
        await first(
            tel.subscribe_position_velocity_ned(),
            lambda p: math.dist((p.position.north_m, p.position.east_m, p.position.down_m), (2.0, 1.0, -2.0)) < 0.1,
            15.0,
        )
        await off.stop()
        await act.land()
        await first(tel.subscribe_armed(), lambda a: not a, 15.0)


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_mavsdk_takes_the_mock_as_px4() -> None:
    port = _free_udp_port()
    procs = spawn_mocks(1, port, sysid_base=SYSID, args=["--takeoff-alt", "1.2"])
    try:
        asyncio.run(_check(port))
    finally:
        assert stop_mocks(procs) == [0]


async def _check_ardupilot(port: int) -> None:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as drone:
        await drone.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await drone.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK did not discover the mock"
        assert await system.autopilot_type() == Autopilot.ARDUPILOT
        tel, param, info = TelemetryAsync(system), ParamAsync(system), InfoAsync(system)
        # ArduPilot's INT8 / INT16 / INT32 parameters as C casts, lengths in cm
        assert await param.get_param_int("ANGLE_MAX") == 4500  # --max-tilt-deg 45
        assert await param.get_param_int("GUID_OPTIONS") == 8
        assert await param.get_param_int("FS_GCS_ENABLE") == 5  # land on data-link loss
        assert await param.get_param_float("PILOT_TKOFF_ALT") == pytest.approx(120.0)
        await param.set_param_int("ANGLE_MAX", 3000)
        assert await param.get_param_int("ANGLE_MAX") == 3000
        version = await info.get_version()
        assert (version.flight_sw_major, version.flight_sw_minor) == (4, 5)
        health = await first(tel.subscribe_health(), lambda h: h.is_armable and h.is_home_position_ok, 5.0)
        assert health.is_global_position_ok


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_mavsdk_takes_the_ardupilot_mock_as_ardupilot() -> None:
    port = _free_udp_port()
    procs = spawn_mocks(1, port, sysid_base=SYSID, args=["--autopilot", "ardupilot", "--takeoff-alt", "1.2"])
    try:
        asyncio.run(_check_ardupilot(port))
    finally:
        assert stop_mocks(procs) == [0]
