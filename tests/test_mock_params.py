"""The mock's PARAM_* protocol over real UDP on 127.0.0.1, the mock in its own process and
pymavlink on the ground-station side: list, read by name and by index, set (type checks,
ArduPilot's integer truncation and clamping, PX4's bytewise integers), values used by the
vehicle, the pre-arm check on ANGLE_MAX and the parameter file across restarts.

With an ArduCopter SITL binary (``$GCS_ARDUCOPTER`` or ``../shared/sitl/arducopter``) the
ArduPilot table's types and defaults are compared with the real autopilot's.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_mock_vehicle import SYSID, M, Station, fly, heard, q_of  # noqa: F401 - fly and heard are fixtures

from gcs.mavlink.commands import decode_param_value, encode_param_value
from gcs.mock import spawn_mocks, stop_mocks
from gcs.mock.config import DEFAULT_ORIGIN, MockConfig
from gcs.mock.params import ParamFileError, ParamStore, Settings, table_for
from gcs.mock.params.store import INDEX_UNKNOWN

pytestmark = pytest.mark.slow  # real processes (gcs, mocks, a cluster): not the core loop

PX4 = table_for("px4")
ARDU = table_for("ardupilot")


def _values(st: Station, timeout: float = 3.0) -> dict[int, object]:
    """PARAM_VALUEs by param_index after PARAM_REQUEST_LIST, until every index arrived."""
    st.conn.mav.param_request_list_send(SYSID, 1)
    got: dict[int, object] = {}
    count = None
    deadline = time.monotonic() + timeout
    while count is None or len(got) < count:
        assert time.monotonic() < deadline, f"only {len(got)} of {count} parameters"
        m = st.wait("PARAM_VALUE", timeout=deadline - time.monotonic())
        count = m.param_count
        got[m.param_index] = m
    return got


def _read(st: Station, name: str = "", index: int = -1):
    st.conn.mav.param_request_read_send(SYSID, 1, name.encode(), index)
    return st.wait("PARAM_VALUE", lambda m: index >= 0 or m.param_id == name, timeout=2.0)


def _set(st: Station, name: str, raw: float, ptype: int):
    st.conn.mav.param_set_send(SYSID, 1, name.encode(), raw, ptype)
    return st.wait("PARAM_VALUE", lambda m: m.param_id == name, timeout=2.0)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_list_has_every_parameter_once_with_its_type(heard, autopilot: str) -> None:
    table = table_for(autopilot)
    st = heard("--autopilot", autopilot, "--takeoff-alt", "3.5", "--max-tilt-deg", "30")
    got = _values(st)
    assert sorted(got) == list(range(len(table.params)))
    for i, p in enumerate(table.params):
        m = got[i]
        assert m.param_id == p.name and m.param_type == p.ptype and m.param_count == len(table.params)
    values = {m.param_id: decode_param_value(m.param_value, m.param_type, table.encoding) for m in got.values()}
    if autopilot == "px4":
        assert values["MIS_TAKEOFF_ALT"] == 3.5 and values["MPC_TILTMAX_AIR"] == pytest.approx(30.0)
        assert values["MAV_SYS_ID"] == SYSID and values["COM_OF_LOSS_T"] == 1.0
        # integers travel bytewise: the raw float of 7 is a denormal, not 7.0
        raw = got[table.index("MAV_SYS_ID")].param_value
        assert raw != 7.0 and raw == pytest.approx(encode_param_value(7, M.MAV_PARAM_TYPE_INT32, "bytewise"))
    else:
        assert values["PILOT_TKOFF_ALT"] == 350.0 and values["ANGLE_MAX"] == 3000
        assert values["SYSID_THISMAV"] == SYSID and values["GUID_OPTIONS"] == 8  # thrust is thrust
        assert got[table.index("SYSID_THISMAV")].param_value == 7.0  # a C cast


def test_px4_read_and_set(heard) -> None:
    st = heard()
    m = _read(st, "COM_OF_LOSS_T")
    assert (m.param_value, m.param_type, m.param_index) == (1.0, M.MAV_PARAM_TYPE_REAL32, PX4.index("COM_OF_LOSS_T"))
    i = PX4.index("MAV_SYS_ID")
    m = _read(st, index=i)
    assert m.param_id == "MAV_SYS_ID" and decode_param_value(m.param_value, m.param_type, "bytewise") == SYSID
    st.conn.mav.param_request_read_send(SYSID, 1, b"NO_SUCH_PARAM", -1)
    assert "unknown param: NO_SUCH_PARAM" in st.wait("STATUSTEXT", lambda s: "[pm]" in s.text).text
    # a set is echoed with the new value; an integer sent bytewise
    m = _set(st, "COM_OBL_RC_ACT", encode_param_value(4, M.MAV_PARAM_TYPE_INT32, "bytewise"), M.MAV_PARAM_TYPE_INT32)
    assert decode_param_value(m.param_value, m.param_type, "bytewise") == 4
    assert m.param_index == PX4.index("COM_OBL_RC_ACT") and m.param_count == len(PX4.params)
    # the wrong MAV_PARAM_TYPE is refused with a STATUSTEXT and changes nothing
    st.conn.mav.param_set_send(SYSID, 1, b"MIS_TAKEOFF_ALT", 9.0, M.MAV_PARAM_TYPE_INT32)
    assert "types mismatch" in st.wait("STATUSTEXT", lambda s: "[pm]" in s.text).text
    assert _read(st, "MIS_TAKEOFF_ALT").param_value == 2.5
    # a non-finite float is answered with the current value
    assert _set(st, "MIS_TAKEOFF_ALT", math.nan, M.MAV_PARAM_TYPE_REAL32).param_value == 2.5


def test_ardupilot_read_and_set_as_arducopter(heard) -> None:
    st = heard("--autopilot", "ardupilot")
    m = _read(st, "FS_GCS_TIMEOUT")
    assert (m.param_value, m.param_type, m.param_index) == (5.0, M.MAV_PARAM_TYPE_REAL32, INDEX_UNKNOWN)
    assert _read(st, index=0).param_id == ARDU.params[0].name
    # integers: truncated after adding 0.01, clamped to the type (seen on SITL)
    assert _set(st, "ANGLE_MAX", 2500.7, M.MAV_PARAM_TYPE_REAL32).param_value == 2500.0
    assert _set(st, "FS_GCS_ENABLE", 300.0, M.MAV_PARAM_TYPE_INT8).param_value == 127.0
    # NaN is ignored without an answer
    st.conn.mav.param_set_send(SYSID, 1, b"GUID_TIMEOUT", math.nan, M.MAV_PARAM_TYPE_REAL32)
    with pytest.raises(AssertionError):
        st.wait("PARAM_VALUE", lambda m: m.param_id == "GUID_TIMEOUT", timeout=0.5)
    assert _read(st, "GUID_TIMEOUT").param_value == 3.0


def test_ardupilot_angle_max_limits_setpoints_and_arming(heard) -> None:
    st = heard("--autopilot", "ardupilot")
    assert _set(st, "ANGLE_MAX", 1000, M.MAV_PARAM_TYPE_INT16).param_value == 1000  # 10 deg
    assert st.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED  # GUIDED
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert st.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0) == M.MAV_RESULT_ACCEPTED
    st.wait("LOCAL_POSITION_NED", lambda m: abs(m.z + 1.0) < 0.05 and abs(m.vz) < 0.1, timeout=8.0)
    st.start_stream(q_of(0.0, -0.4, 0.0), 0.37)  # 23 deg nose down asked
    att = st.wait("ATTITUDE", lambda m: m.pitch < -0.15, timeout=3.0)
    time.sleep(0.5)
    att = st.latest("ATTITUDE")
    assert att.pitch == pytest.approx(-math.radians(10.0), abs=0.005)
    st.stop_stream()
    assert st.command(M.MAV_CMD_DO_SET_MODE, 1, 9) == M.MAV_RESULT_ACCEPTED  # LAND
    st.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=10.0)
    # out of its range ArduCopter takes the value but refuses to arm (seen on SITL)
    assert _set(st, "ANGLE_MAX", 9000, M.MAV_PARAM_TYPE_INT16).param_value == 9000
    assert st.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    st.wait("STATUSTEXT", lambda m: m.text == "PreArm: Check ANGLE_MAX")
    prearm = M.MAV_SYS_STATUS_PREARM_CHECK
    ss = st.wait("SYS_STATUS", lambda m: not m.onboard_control_sensors_health & prearm)
    assert ss.onboard_control_sensors_present & prearm and ss.onboard_control_sensors_enabled & prearm
    _set(st, "ANGLE_MAX", 3000, M.MAV_PARAM_TYPE_INT16)
    st.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & prearm)
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


def test_px4_takeoff_altitude_from_mis_takeoff_alt(heard) -> None:
    st = heard()
    _set(st, "MIS_TAKEOFF_ALT", 1.5, M.MAV_PARAM_TYPE_REAL32)
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert st.command(M.MAV_CMD_NAV_TAKEOFF, math.nan, 0, 0, math.nan, math.nan, math.nan, math.nan) == 0
    st.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_IN_AIR, timeout=8.0)
    lp = st.wait("LOCAL_POSITION_NED", lambda m: abs(m.vz) < 0.05 and m.z < -1.0, timeout=8.0)
    assert lp.z == pytest.approx(-1.5, abs=0.05)
    gp = st.wait("GLOBAL_POSITION_INT")
    assert gp.alt * 1e-3 == pytest.approx(DEFAULT_ORIGIN[2] + 1.5, abs=0.05)


def test_parameter_file_keeps_values_across_restarts(tmp_path: Path) -> None:
    path = tmp_path / "mock-{sysid}.json"
    for attempt in range(2):
        st = Station()
        procs = spawn_mocks(1, st.port, sysid_base=SYSID, args=["--params-file", str(path)])
        try:
            st.wait("HEARTBEAT")
            if attempt == 0:
                assert _read(st, "MPC_XY_CRUISE").param_value == 5.0
                _set(st, "MPC_XY_CRUISE", 7.5, M.MAV_PARAM_TYPE_REAL32)
                _set(
                    st, "MAV_SYS_ID", encode_param_value(42, M.MAV_PARAM_TYPE_INT32, "bytewise"), M.MAV_PARAM_TYPE_INT32
                )
            else:
                assert _read(st, "MPC_XY_CRUISE").param_value == 7.5
                m = _read(st, "MAV_SYS_ID")  # the identity comes from --sysid
                assert decode_param_value(m.param_value, m.param_type, "bytewise") == SYSID
        finally:
            st.close()
            assert stop_mocks(procs) == [0]
    saved = json.loads((tmp_path / f"mock-{SYSID}.json").read_text())
    assert saved["autopilot"] == "px4" and saved["params"] == {"MAV_SYS_ID": 42.0, "MPC_XY_CRUISE": 7.5}


def test_parameter_file_of_another_autopilot_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"version": 1, "autopilot": "ardupilot", "params": {"ANGLE_MAX": 2000}}))
    cfg = MockConfig(params_file=str(path))
    with pytest.raises(ParamFileError, match="ardupilot"):
        ParamStore(PX4, Settings.from_config(cfg), cfg.params_file)
    path.write_text("{not json")
    with pytest.raises(ParamFileError):
        ParamStore(PX4, Settings.from_config(cfg), cfg.params_file)
    # the command line reports it without a traceback and exits 2
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", "mock", "--params-file", str(path), "--gcs", "udpout:127.0.0.1:9"],
        check=False,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 2 and "parameter file" in proc.stderr and "Traceback" not in proc.stderr


def _sitl_binary() -> Path | None:
    root = Path(__file__).resolve().parents[1]
    for p in (os.environ.get("GCS_ARDUCOPTER"), root.parent / "shared" / "sitl" / "arducopter"):
        if p and Path(p).is_file() and os.access(p, os.X_OK):
            return Path(p)
    return None


RENAMED_IN_47 = {"SYSID_THISMAV": "MAV_SYSID", "SYSID_MYGCS": "MAV_GCS_SYSID"}
"""ArduPilot 4.7 (the SITL binary) renamed these; the mock reports 4.5 and its names."""


@pytest.mark.slow
@pytest.mark.timeout(90)
@pytest.mark.skipif(_sitl_binary() is None, reason="no ArduCopter SITL binary ($GCS_ARDUCOPTER or ../shared/sitl)")
def test_ardupilot_table_matches_arducopter_sitl(tmp_path: Path) -> None:
    """Types of every row and defaults of the rows the mock does not set itself, as SITL has them."""
    from pymavlink import mavutil

    binary = _sitl_binary()
    instance = 9
    proc = subprocess.Popen(
        [
            str(binary),
            "--model",
            "+",
            "--speedup",
            "1",
            "--instance",
            str(instance),
            "--sysid",
            "3",
            "--home",
            f"{DEFAULT_ORIGIN[0]},{DEFAULT_ORIGIN[1]},{DEFAULT_ORIGIN[2]},0",
            "-w",
        ],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        conn = None
        deadline = time.monotonic() + 20
        while conn is None:
            try:
                conn = mavutil.mavlink_connection(
                    f"tcp:127.0.0.1:{5760 + 10 * instance}", source_system=255, source_component=190, retries=0
                )
            except OSError:
                assert time.monotonic() < deadline, "SITL did not open its TCP port"
                time.sleep(0.5)
        assert conn.wait_heartbeat(timeout=20) is not None
        # the defaults ArduPilot really has (a SITL frame file may change some: none of these)
        skip_default = {"MOT_THST_HOVER"}  # learnt in flight; SITL's is its own
        wrong = []
        for p in ARDU.params:
            name = RENAMED_IN_47.get(p.name, p.name)
            m = None
            for _ in range(3):
                conn.mav.param_request_read_send(3, 1, name.encode(), -1)
                m = conn.recv_match(
                    type="PARAM_VALUE", blocking=True, timeout=2, condition=f"PARAM_VALUE.param_id=='{name}'"
                )
                if m is not None:
                    break
            assert m is not None, f"SITL has no {name}"
            if m.param_type != p.ptype:
                wrong.append(f"{p.name}: SITL type {m.param_type}, table {p.ptype}")
            if p.name not in skip_default and p.setting != "sysid" and m.param_value != pytest.approx(p.default):
                wrong.append(f"{p.name}: SITL default {m.param_value}, table {p.default}")
        assert wrong == []
    finally:
        proc.terminate()
        proc.wait(10)
