"""Autopilot profiles: selection, mode encodings, and the parameter checks against a
real pymavlink peer that answers PARAM_REQUEST_READ / PARAM_SET with PARAM_VALUE."""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path

import pytest
from mavpeer import Peer

from gcs.mavlink.commands import decode_param_value, encode_param_value
from gcs.mavlink.link import mavlink, open_link
from gcs.mavlink.profiles import (
    ArduPilotProfile,
    MockProfile,
    ProfileError,
    Px4Profile,
    profile_for,
)
from gcs.mavlink.profiles.base import CommandSpec
from gcs.mavlink.profiles.px4 import px4_custom_mode
from gcs.mavlink.router import Router
from gcs.mavlink.telemetry import Heartbeat

PX4, APM = mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
INT32, REAL32 = mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_REAL32
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def hb(custom_mode: int, base_mode: int = CUSTOM, autopilot: int = PX4) -> Heartbeat:
    return Heartbeat(autopilot, 2, base_mode, custom_mode, 3, bool(base_mode & 128), 0.0, 0.0)


def run(coro, timeout: float = 15.0):
    async def bounded():
        async with asyncio.timeout(timeout):
            return await coro

    return asyncio.run(bounded())


async def until(pred, timeout: float = 3.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.005)


# -- selection ------------------------------------------------------------------------
def test_profile_selected_from_heartbeat_autopilot():
    assert type(profile_for(12)) is Px4Profile
    assert type(profile_for(3, "auto")) is ArduPilotProfile
    assert type(profile_for(PX4, None)) is Px4Profile
    with pytest.raises(ProfileError, match=r"MAV_AUTOPILOT_GENERIC \(0\).*px4, ardupilot or mock"):
        profile_for(0)
    with pytest.raises(ProfileError, match="no HEARTBEAT yet"):
        profile_for(None, "auto")


def test_profile_override_wins():
    assert type(profile_for(3, "px4")) is Px4Profile
    assert type(profile_for(12, "ArduPilot")) is ArduPilotProfile
    m = profile_for(12, "mock")
    assert isinstance(m, MockProfile) and m.imitates == "px4"
    m = profile_for(3, "mock")
    assert isinstance(m, MockProfile) and m.imitates == "ardupilot"
    assert type(profile_for(None, "px4")) is Px4Profile
    with pytest.raises(ProfileError, match="allowed: auto, px4, ardupilot, mock"):
        profile_for(12, "betaflight")


# -- PX4 ---------------------------------------------------------------------------------
def test_px4_offboard_encoding():
    p = Px4Profile()
    assert p.offboard_mode() == CommandSpec(mavlink.MAV_CMD_DO_SET_MODE, (1.0, 6.0, 0.0))
    assert p.offboard_mode().name == "MAV_CMD_DO_SET_MODE"
    assert px4_custom_mode(6) == 6 << 16 == 0x60000
    assert p.is_offboard(hb(6 << 16))
    assert p.is_offboard(hb(6 << 16, CUSTOM | mavlink.MAV_MODE_FLAG_SAFETY_ARMED))
    assert not p.is_offboard(hb(6 << 16, base_mode=0))  # custom_mode not valid
    loiter = (4 << 16) | (3 << 24)
    assert not p.is_offboard(hb(loiter)) and p.mode_name(hb(loiter)) == "AUTO.LOITER"
    assert p.mode_name(hb(6 << 16)) == "OFFBOARD"
    assert p.hold_mode().params == (1.0, 4.0, 3.0)
    assert p.needs_setpoints_before_offboard
    assert (p.setpoints.lead_time_s, p.setpoints.min_rate_hz, p.setpoints.loss_param) == (1.0, 2.0, "COM_OF_LOSS_T")
    t = p.thrust
    assert (t.hover, t.slope, t.tilt_compensation, t.hover_param) == (0.5, None, True, "MPC_THR_HOVER")
    assert p.thrust_map().slope_value(9.81) == pytest.approx(9.81 / 0.5)
    assert p.param_encoding == "bytewise"


def test_px4_takeoff_altitude_is_amsl_and_land_is_nav_land():
    p = Px4Profile()
    tk = p.takeoff(2.0, home_amsl_m=488.0)
    assert tk.command == mavlink.MAV_CMD_NAV_TAKEOFF and tk.params[6] == 490.0
    assert math.isnan(p.takeoff(2.0).params[6])  # unknown home: MIS_TAKEOFF_ALT
    assert p.land().command == mavlink.MAV_CMD_NAV_LAND
    with pytest.raises(ValueError):
        p.takeoff(-1.0)


def test_px4_offboard_round_trip_and_hover_thrust_from_peer():
    async def main():
        link = await open_link("udpin:127.0.0.1:0")
        router = Router()
        tel = router.add_vehicle(link, 1)
        peer = Peer(
            f"udpout:127.0.0.1:{link.local_address[1]}",
            sysid=1,
            autopilot=PX4,
            params={"MPC_THR_HOVER": (0.42, REAL32)},
        )
        try:
            peer.heartbeat(custom_mode=(4 << 16) | (3 << 24))
            await until(lambda: tel.heartbeat is not None, what="heartbeat")
            prof = profile_for(tel.heartbeat.autopilot, "auto")
            assert isinstance(prof, Px4Profile) and not prof.is_offboard(tel.heartbeat)
            res = await prof.send(prof.offboard_mode(), link, 1)
            assert res.accepted
            (cmd,) = peer.of_type("COMMAND_LONG")
            assert (cmd.command, cmd.param1, cmd.param2) == (176, 1.0, 6.0)
            peer.heartbeat(custom_mode=6 << 16)
            await until(lambda: tel.heartbeat.custom_mode == 6 << 16, what="OFFBOARD heartbeat")
            assert prof.is_offboard(tel.heartbeat)
            thrust, notes = await prof.read_thrust_defaults(link, 1)
            assert notes == [] and thrust.hover == pytest.approx(0.42) and thrust.tilt_compensation
        finally:
            await router.stop()
            await link.aclose()
            peer.close()

    run(main())


# -- ArduPilot ------------------------------------------------------------------------------
def test_ardupilot_modes_and_thrust_defaults():
    p = ArduPilotProfile()
    assert p.offboard_mode() == CommandSpec(mavlink.MAV_CMD_DO_SET_MODE, (1.0, 4.0, 0.0))
    assert ArduPilotProfile(offboard_custom_mode=20).offboard_mode().params[:2] == (1.0, 20.0)
    with pytest.raises(ValueError, match="GUIDED"):
        ArduPilotProfile(offboard_custom_mode=5)
    assert p.is_offboard(hb(4, autopilot=APM)) and p.is_offboard(hb(20, autopilot=APM))
    assert not p.is_offboard(hb(5, autopilot=APM)) and p.mode_name(hb(5)) == "LOITER"
    assert p.land().params[:2] == (1.0, 9.0) and p.hold_mode().params[:2] == (1.0, 17.0)
    assert p.takeoff(3.0, home_amsl_m=500.0).params[6] == 3.0  # relative to home
    assert not p.needs_setpoints_before_offboard
    assert (p.setpoints.loss_timeout_s, p.setpoints.loss_param) == (3.0, "GUID_TIMEOUT")
    t = p.thrust
    assert (t.hover, t.slope, t.tilt_compensation, t.hover_param) == (0.37, 22.0, False, "MOT_THST_HOVER")
    assert {s.message for s in p.streams} >= {"ATTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"}


def _guid_case(value: float | None, *, allow_set: bool, set_allowed: bool = True, ptype: int = INT32):
    """Run check_guid_options against a peer holding GUID_OPTIONS = value (None: absent)."""

    async def main():
        link = await open_link("udpin:127.0.0.1:0")
        params = {} if value is None else {"GUID_OPTIONS": (value, ptype)}
        peer = Peer(
            f"udpout:127.0.0.1:{link.local_address[1]}",
            sysid=1,
            autopilot=APM,
            params=params,
            param_set_allowed=set_allowed,
        )
        try:
            peer.heartbeat()
            await until(lambda: link.udp_peers, what="peer address")
            prof = ArduPilotProfile(command_timeout_s=0.2, command_retries=1)
            fails = await prof.check_guid_options(link, 1, allow_set=allow_set)
            return fails, dict(peer.params), [m.get_type() for _, m in peer.received]
        finally:
            await link.aclose()
            peer.close()

    return run(main())


def test_guid_options_bit3_missing_is_a_failure_when_not_allowed_to_set():
    fails, params, seen = _guid_case(0.0, allow_set=False)
    assert len(fails) == 1 and "GUID_OPTIONS = 0 lacks bit 3" in fails[0] and "vehicle 1" in fails[0]
    assert params["GUID_OPTIONS"][0] == 0.0
    assert "PARAM_REQUEST_READ" in seen and "PARAM_SET" not in seen


def test_guid_options_set_and_verified_when_allowed():
    fails, params, seen = _guid_case(1.0, allow_set=True)
    assert fails == []
    assert params["GUID_OPTIONS"] == (9.0, INT32)  # 1 | 8, other bits kept
    # read, set, read back
    relevant = [t for t in seen if t.startswith("PARAM")]
    assert relevant == ["PARAM_REQUEST_READ", "PARAM_SET", "PARAM_REQUEST_READ"]


@pytest.mark.parametrize("ptype", [INT32, REAL32], ids=["int32", "real32"])
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_guid_options_not_finite_is_a_failure_naming_it_not_a_crash(value, ptype):
    """A vehicle answering GUID_OPTIONS = NaN or inf (as an integer or a float parameter):
    a preflight failure that names the parameter and the value, never an exception."""
    fails, _, seen = _guid_case(value, allow_set=True, ptype=ptype)
    assert len(fails) == 1 and "GUID_OPTIONS" in fails[0] and str(value) in fails[0], fails
    assert "PARAM_SET" not in seen


def test_guid_options_already_set_passes_without_writing():
    fails, _, seen = _guid_case(8.0, allow_set=True)
    assert fails == [] and "PARAM_SET" not in seen


def test_guid_options_refused_by_vehicle_is_reported():
    fails, params, _ = _guid_case(0.0, allow_set=True, set_allowed=False)
    assert len(fails) == 1 and "could not set GUID_OPTIONS = 8" in fails[0]
    assert params["GUID_OPTIONS"][0] == 0.0


def test_guid_options_unreadable_is_reported():
    fails, _, _ = _guid_case(None, allow_set=True)
    assert len(fails) == 1 and "cannot verify GUID_OPTIONS" in fails[0] and "vehicle 1" in fails[0]


def test_ardupilot_preflight_against_peer():
    async def main():
        link = await open_link("udpin:127.0.0.1:0")
        router = Router()
        tel = router.add_vehicle(link, 1)
        peer = Peer(
            f"udpout:127.0.0.1:{link.local_address[1]}",
            sysid=1,
            autopilot=APM,
            params={"GUID_OPTIONS": (8.0, INT32)},
        )
        try:
            peer.heartbeat(custom_mode=0)
            peer.attitude(0.0, t_ms=1)
            peer.send(peer.mav.global_position_int_encode(2, 473977420, 85455940, 488000, 0, 0, 0, 0, 0))
            await until(lambda: tel.global_position is not None and tel.heartbeat is not None, what="telemetry")
            prof = ArduPilotProfile(command_timeout_s=0.2, command_retries=1)
            fails = await prof.preflight_checks(link, tel)  # (the station waits for the position itself)
            assert fails == []
            assert prof.pre_arm_mode() == prof.offboard_mode()  # GUIDED before arming: takeoff needs it
            # a PX4 profile on this vehicle is refused
            fails = await Px4Profile().preflight_checks(link, tel)
            assert any("MAV_AUTOPILOT_ARDUPILOTMEGA (3)" in f and "'px4'" in f for f in fails)
            # an armed vehicle is refused
            peer.heartbeat(base_mode=CUSTOM | mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            await until(lambda: tel.heartbeat.armed, what="armed heartbeat")
            fails = await prof.preflight_checks(link, tel)
            assert fails == ["vehicle 1: already armed"]
        finally:
            await router.stop()
            await link.aclose()
            peer.close()

    run(main())


# -- mock ------------------------------------------------------------------------------------
def test_mock_profile_behaves_like_px4_without_parameters():
    m = MockProfile()
    p = Px4Profile()
    assert m.offboard_mode() == p.offboard_mode() and m.land() == p.land()
    assert m.takeoff(2.0, 488.0) == p.takeoff(2.0, 488.0)
    assert m.is_offboard(hb(6 << 16)) and m.needs_setpoints_before_offboard
    assert m.thrust.hover == 0.5 and m.thrust.tilt_compensation and not m.reads_params
    a = MockProfile(imitates="ardupilot")
    assert a.offboard_mode().params[:2] == (1.0, 4.0)
    assert (a.thrust.hover, a.thrust.slope, a.thrust.tilt_compensation) == (0.37, 22.0, False)
    assert not a.needs_setpoints_before_offboard
    with pytest.raises(ValueError):
        MockProfile(imitates="betaflight")  # type: ignore[arg-type]


def test_mock_preflight_reads_no_parameters():
    async def main():
        link = await open_link("udpin:127.0.0.1:0")
        router = Router()
        tel = router.add_vehicle(link, 1)
        peer = Peer(f"udpout:127.0.0.1:{link.local_address[1]}", sysid=1, autopilot=PX4)
        try:
            peer.heartbeat()
            peer.attitude(0.0, t_ms=1)
            peer.send(peer.mav.global_position_int_encode(2, 473977420, 85455940, 488000, 0, 0, 0, 0, 0))
            await until(lambda: tel.global_position is not None and tel.heartbeat is not None, what="telemetry")
            prof = profile_for(tel.heartbeat.autopilot, "mock")
            assert await prof.preflight_checks(link, tel) == []
            thrust, notes = await prof.read_thrust_defaults(link, 1)
            assert notes == [] and thrust.hover == 0.5
            assert not [m for _, m in peer.received if m.get_type().startswith("PARAM")]
        finally:
            await router.stop()
            await link.aclose()
            peer.close()

    run(main())


def test_integer_parameter_encodings():
    # ArduPilot casts, PX4 copies bytes
    assert encode_param_value(8, INT32, "c_cast") == 8.0
    raw = encode_param_value(8, INT32, "bytewise")
    assert raw != 8.0 and decode_param_value(raw, INT32, "bytewise") == 8.0
    assert decode_param_value(-3.0, mavlink.MAV_PARAM_TYPE_INT8, "c_cast") == -3.0
    raw = encode_param_value(-3, mavlink.MAV_PARAM_TYPE_INT8, "bytewise")
    assert decode_param_value(raw, mavlink.MAV_PARAM_TYPE_INT8, "bytewise") == -3.0
    assert decode_param_value(0.42, REAL32, "bytewise") == 0.42


def test_ardupilot_refuses_a_thrust_map_it_would_read_otherwise():
    """ArduPilot hovers near 0.37 and applies its own angle boost: a mission that leaves
    the generic thrust default, or asks the station to tilt the thrust too, is refused
    before arming, naming the field; the mock reads thrust the mission's way."""
    from gcs.mission import load_mission
    from gcs.protection import ThrustMap

    p = ArduPilotProfile()
    generic = ThrustMap(hover=0.5, slope=None, tilt_compensation=True)
    (f,) = p.check_thrust_map(generic, False, "vehicle_defaults.thrust")
    assert "vehicle_defaults.thrust" in f and "generic default" in f
    (f,) = p.check_thrust_map(generic, True, "vehicles[2].thrust")
    assert "vehicles[2].thrust.tilt_compensation" in f and "angle boost" in f
    assert p.check_thrust_map(ThrustMap(hover=0.37, slope=22.0, tilt_compensation=False), True, "x") == []
    assert MockProfile(imitates="ardupilot").check_thrust_map(generic, False, "x") == []
    root = Path(__file__).resolve().parents[1]
    sitl = load_mission(root / "missions" / "sitl-arducopter.yaml")
    assert sitl.thrust_field(sitl.vehicles()[0]) == (True, "vehicle_defaults.thrust")
    bare = sitl.with_updates(
        {
            "vehicles": [
                dict(v.model_dump(mode="json"), thrust={"hover": 0.4, "slope": 20, "tilt_compensation": False})
                for v in sitl.vehicles()
            ]
        }
    )
    assert bare.thrust_field(bare.vehicles()[1]) == (True, "vehicles[1].thrust")


def test_ardupilot_takes_off_in_guided_and_flies_the_chosen_mode():
    """GUIDED_NOGPS accepts MAV_CMD_NAV_TAKEOFF and ignores it (ArduCopter SITL 4.7): the
    profile enters GUIDED before arming whichever mode flies the mission, and hands over
    to the chosen one; `gcs fly --ardupilot-mode` offers exactly the profile's modes."""
    from gcs.cli.fly import ARDUPILOT_MODES
    from gcs.mavlink.profiles.ardupilot import GUIDED, GUIDED_NOGPS, OFFBOARD_MODES

    assert tuple(OFFBOARD_MODES) == ARDUPILOT_MODES
    for name, mode in OFFBOARD_MODES.items():
        for p in (profile_for(3, "ardupilot", name), profile_for(3, "mock", name)):
            assert p.pre_arm_mode().params[:2] == (1.0, float(GUIDED)), (name, p)
            assert p.offboard_mode().params[:2] == (1.0, float(mode)), (name, p)
    assert OFFBOARD_MODES["GUIDED_NOGPS"] == GUIDED_NOGPS
    with pytest.raises(ProfileError, match="allowed: GUIDED, GUIDED_NOGPS"):
        profile_for(3, "ardupilot", "LOITER")
