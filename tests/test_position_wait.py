"""Vehicles that boot without a position: the preflight waits for a real one.

ArduCopter SITL streams GLOBAL_POSITION_INT with lat = lon = 0 from boot, sets its
origin at about 19 s and sends LOCAL_POSITION_NED from about 40 s; the mock's
``position_after_s`` does the same in a few seconds."""

from __future__ import annotations

import pytest
from flights import fly_on_mocks, short_mission

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("flights-2")]


def test_a_zero_global_position_is_no_position(tmp_path):
    """Mocks imitating ArduPilot without a position for their first 6 s, flown from
    GLOBAL_POSITION_INT: the zeros they stream until then (a point 5000 km away) are not
    taken for a position; the station waits and flies the mission."""
    base = short_mission(tmp_path, controller={"strategy": "closed"})
    late = {"autopilot": "ardupilot", "position_after_s": 6.0}
    s = fly_on_mocks(tmp_path, base, "late-fix", {}, late, args=("--position-source", "global"))
    assert s["outcome"] == "completed", s["outcome"]
    assert s["figures"]["tatd_3d_m"] < 0.05, s["figures"]
