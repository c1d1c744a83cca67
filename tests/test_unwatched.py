"""No vehicle left unwatched: a vehicle that leaves the offboard mode while its link
stays alive is seen, re-engaged, and the flight is never called "completed" when one
was out of control for longer than ``failsafe.offboard_regain_s``.

The case of the field: the station stalls (here: SIGSTOP) for longer than the vehicles'
setpoint timeout (1 s) but shorter than the link timeout, so the mocks drop to their
hold mode (PX4: AUTO.LOITER) and nothing is silent.
"""

from __future__ import annotations

import signal
import time

import pytest
from flights import finish, short_mission, start_gcs, summary, wait_for_line

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("flights-1")]

HANDOVER = "formation controller in command"


def _pause_station(tmp_path, pause_s: float, **failsafe):
    mission = short_mission(tmp_path, failsafe={"link_timeout_s": 3.0, **failsafe})
    out = tmp_path / "flight"
    p = start_gcs("fly", str(mission), "--dry-run", "--out", str(out), cwd=tmp_path)
    try:
        wait_for_line(p, HANDOVER, 120)
        time.sleep(2.0)
        p.send_signal(signal.SIGSTOP)
        time.sleep(pause_s)
        p.send_signal(signal.SIGCONT)
        code, text = finish(p, 120)
    finally:
        p.kill()
    return code, text, summary(out)


def test_vehicles_dropped_out_of_offboard_are_reengaged(tmp_path):
    code, text, s = _pause_station(tmp_path, 1.25, offboard_regain_s=4.0)
    kinds = [e["kind"] for e in s["events"]]
    lost = {e["vehicle"] for e in s["events"] if e["kind"] == "offboard-lost"}
    back = {e["vehicle"] for e in s["events"] if e["kind"] == "offboard-regained"}
    assert lost and lost == back, s["events"]
    assert code == 0 and s["outcome"] == "completed", text[-2000:]
    assert "failsafe" not in kinds
    out_s = [v["longest_out_of_offboard_s"] for v in s["vehicles"]]
    assert 0 < max(out_s) <= 4.0
    # re-engaged, the team catches up with the path (about 2 s in hold put it 0.5 m
    # behind on this 12 s leg: TATD 0.36 m; left in hold it ends 2.5 m behind)
    assert s["figures"]["tatd_3d_m"] < 1.0


def test_vehicle_out_of_offboard_too_long_fails_safe(tmp_path):
    """A bound of 0.5 s, which the re-engagement cannot meet (the mocks, like PX4, take
    OFFBOARD only after a second of setpoints): the team lands, the flight is aborted."""
    code, text, s = _pause_station(tmp_path, 1.25, offboard_regain_s=0.5)
    assert code == 3, text[-2000:]
    assert s["outcome"] == "aborted" and "out of offboard control" in s["error"]
    kinds = [e["kind"] for e in s["events"]]
    assert "offboard-lost" in kinds and "failsafe" in kinds and "landed" in kinds
