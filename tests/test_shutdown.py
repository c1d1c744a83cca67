"""A dry run ended from outside: Ctrl-C in the terminal (SIGINT to the station's whole
process group) lands every mock before the station exits; a station killed outright
leaves its mocks to their own failsafe (hold, then land), and they exit only once
landed. Real `gcs fly --dry-run` subprocesses, real mock processes, real UDP."""

from __future__ import annotations

import os
import re
import signal
import time
from pathlib import Path

import pytest
from flights import finish, short_mission, start_gcs, wait_for_line
from pymavlink import mavutil

pytestmark = [pytest.mark.xdist_group("flights-1"), pytest.mark.slow]

HANDOVER = "formation controller in command"
SYSIDS = (1, 2, 3, 4, 5)
_ARMED = mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def _last_vehicle_state(tlog: Path) -> dict[int, tuple[bool, int | None]]:
    """Per vehicle sysid: (armed in its last HEARTBEAT, landed_state of its last EXTENDED_SYS_STATE)."""
    conn = mavutil.mavlink_connection(str(tlog))
    armed: dict[int, bool] = {}
    landed: dict[int, int] = {}
    while True:
        m = conn.recv_msg()
        if m is None:
            break
        t, s = m.get_type(), m.get_srcSystem()
        if t == "HEARTBEAT" and m.type != mavutil.mavlink.MAV_TYPE_GCS:
            armed[s] = bool(m.base_mode & _ARMED)
        elif t == "EXTENDED_SYS_STATE":
            landed[s] = m.landed_state
    return {s: (armed.get(s, True), landed.get(s)) for s in SYSIDS}


def test_ctrl_c_on_the_terminal_lands_every_mock_then_exits_3(tmp_path):
    """SIGINT to the station's process group, as a terminal's Ctrl-C: the mocks (their
    own session) keep flying, acknowledge hold and land, and the tlog's last word from
    each is disarmed on the ground; the station exits 3 well before its 60 s land
    timeout. The mocks' log lines are in the flight folder, not the terminal."""
    mission = short_mission(tmp_path)
    out = tmp_path / "flight"
    p = start_gcs("fly", str(mission), "--dry-run", "--out", str(out), cwd=tmp_path)  # its own session
    try:
        wait_for_line(p, HANDOVER, 120)
        time.sleep(1.0)
        t0 = time.monotonic()
        os.killpg(p.pid, signal.SIGINT)
        code, text = finish(p, 90)
        elapsed = time.monotonic() - t0
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert code == 3, text[-3000:]
    assert elapsed < 30, f"{elapsed:.1f} s from Ctrl-C to exit"
    assert "signal SIGINT" in text and "land-failed" not in text and "hold-failed" not in text, text[-3000:]
    state = _last_vehicle_state(out / "flight.tlog")
    assert all(
        not armed and landed == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND for armed, landed in state.values()
    ), state
    log = (out / "mocks.log").read_text()
    assert all(f"sysid {s}: landed: disarmed" in log for s in SYSIDS), log[-2000:]
    assert "gcs.mock INFO" not in text  # not on the operator's terminal


@pytest.mark.parametrize("mock_args", [(), ("--mock-processes", "1")], ids=["process-each", "one-process"])
def test_killed_station_leaves_mocks_to_hold_land_and_exit_after(tmp_path, mock_args):
    """SIGKILL to the station (its process group: the mocks have their own): each mock
    loses its setpoints (hold), then the ground station's HEARTBEAT (land), lands,
    disarms, and only then exits. Read from the mocks' own log, in its order. The same
    with all five vehicles served by one mock process (gcs.mock.group)."""
    mission = short_mission(tmp_path)
    out = tmp_path / "flight"
    p = start_gcs("fly", str(mission), "--dry-run", *mock_args, "--out", str(out), cwd=tmp_path)
    try:
        wait_for_line(p, HANDOVER, 120)
        time.sleep(1.0)
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(10)
        log_path = out / "mocks.log"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            text = log_path.read_text()
            if all(f"sysid {s}: mock stopped" in text for s in SYSIDS):
                break
            time.sleep(0.5)
    finally:
        if p.poll() is None:
            p.kill()
    lines = log_path.read_text().splitlines()
    one_loop = sum("serving 5 vehicle(s) in one loop (sysids 1,2,3,4,5)" in line for line in lines)
    assert one_loop == (1 if mock_args else 0), lines[:20]

    def first(sysid: int, pattern: str) -> int:
        for i, line in enumerate(lines):
            if re.search(rf"sysid {sysid}: .*{pattern}", line):
                return i
        raise AssertionError(f"sysid {sysid}: no line matching {pattern!r} in mocks.log:\n" + "\n".join(lines[-60:]))

    for s in SYSIDS:
        hold = first(s, r"offboard lost")
        land = first(s, r"GCS link lost .*landing")
        landed = first(s, r"landed: disarmed")
        stopped = first(s, r"mock stopped")
        assert hold < land < landed < stopped, (s, hold, land, landed, stopped)
