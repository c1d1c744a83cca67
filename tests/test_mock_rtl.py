"""The mock's return to launch (PX4 AUTO.RTL, ArduPilot RTL) climbs to the return
altitude of its parameter table (PX4 RTL_RETURN_ALT in m, ArduPilot RTL_ALT in cm, above
home) over where it began, then flies home at it and lands, as the real autopilots do;
a vehicle already higher returns at its own altitude. The autopilot logic runs in
process on simulated time (the same MockAutopilot the mock process runs); the
conformance tests (tests/test_mock_conformance.py) fly it over UDP."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.mock import vehicle as mv
from gcs.mock.config import MockConfig
from gcs.mock.params import ParamStore, Settings, table_for

T0 = 1000.0
POSITION = 0b100111111000
"""SET_POSITION_TARGET_LOCAL_NED type_mask: position and yaw used."""
AWAY_NED = (3.0, 4.0, -1.0)
"""Where the vehicle is sent before the return: 5 m from home, 1 m up (NED about home)."""


def _vehicle(autopilot: str, param: str, value: float) -> tuple[mv.MockAutopilot, ParamStore]:
    cfg = MockConfig(sysid=1, autopilot=autopilot, home=(2.0, -1.0, 0.0), seed=0)
    store = ParamStore(table_for(autopilot), Settings.from_config(cfg))
    store.set(param, value)
    return mv.MockAutopilot(cfg, T0, settings=store.settings), store


def _fly(
    ap: mv.MockAutopilot,
    t: float,
    until: float,
    target: tuple[float, float, float] | None = None,
    trace: list | None = None,
) -> float:
    """Advance from ``t`` to ``until`` s: the station's heartbeat at 1 Hz, a position
    target at 10 Hz if given, the state sampled at 20 Hz into ``trace``."""
    k = 0
    while t < until:
        t += 0.05
        if k % 20 == 0:
            ap.gcs_heartbeat(t)
        if target is not None and k % 2 == 0:
            assert ap.local_setpoint(POSITION, mv.FRAME_LOCAL_NED, target, (0.0, 0.0, 0.0), 0.0, 0.0, t) is None
        ap.advance(t)
        if trace is not None:
            x = ap.plant.x
            trace.append((t, float(x[0]), float(x[3]), float(x[6]), ap.behaviour, ap.armed))
        k += 1
    return t


def _away(ap: mv.MockAutopilot) -> float:
    """Take off, fly to AWAY_NED in the personality's guided mode; the time then."""
    t = T0
    ap.gcs_heartbeat(t)
    if ap.p.name == "ardupilot":
        assert ap.set_mode(1, 4, 0, t) == mv.ACCEPTED  # GUIDED
    assert ap.arm_disarm(1, 0, t) == mv.ACCEPTED
    assert ap.takeoff(1.0, True, t) == mv.ACCEPTED
    t = _fly(ap, t, t + 4.0)
    t = _fly(ap, t, t + 1.5, AWAY_NED)
    if ap.p.name == "px4":
        assert ap.set_mode(1, 6, 0, t) == mv.ACCEPTED  # OFFBOARD, after > 1 s of targets
    t = _fly(ap, t, t + 8.0, AWAY_NED)
    n, e, d = AWAY_NED
    assert math.dist(ap.plant.position, ap.home + (e, n, -d)) < 0.05
    return t


@pytest.mark.parametrize(
    ("autopilot", "param", "value", "alt_m"),
    [
        ("px4", "RTL_RETURN_ALT", 3.0, 3.0),
        ("ardupilot", "RTL_ALT", 300, 3.0),
    ],
)
def test_return_climbs_to_the_return_altitude_then_flies_home(autopilot, param, value, alt_m) -> None:
    ap, _ = _vehicle(autopilot, param, value)
    t = _away(ap)
    start = ap.plant.position.copy()
    assert ap.return_to_launch(t) == mv.ACCEPTED
    assert ap.mode.name == ap.p.rtl_mode
    trace: list = []
    _fly(ap, t, t + 40.0, trace=trace)
    tr = np.array([row[:4] for row in trace])
    home_z = float(ap.home[2])
    top = tr[:, 3].max()
    assert top == pytest.approx(home_z + alt_m, abs=0.1)
    # straight up over where the return began until the return altitude is reached
    reached = int(np.argmax(tr[:, 3] > home_z + alt_m - 0.1))
    drift = np.hypot(tr[:reached, 1] - start[0], tr[:reached, 2] - start[1])
    assert reached > 0 and drift.max() < 0.1
    # then home at that altitude: over home before any descent
    d_home = np.hypot(tr[:, 1] - ap.home[0], tr[:, 2] - ap.home[1])
    over_home = int(np.argmax(d_home < 0.3))
    assert over_home > reached and tr[over_home, 3] == pytest.approx(home_z + alt_m, abs=0.1)
    assert np.all(tr[reached:over_home, 3] > home_z + alt_m - 0.15)
    # lands at home and disarms
    assert not trace[-1][5] and d_home[-1] < 0.35 and tr[-1, 3] == pytest.approx(home_z, abs=0.02)
    texts = [text for _, text in ap.events]
    assert any("climbing to 3.0 m above home" in s for s in texts)
    assert texts.index("return altitude reached: returning") < texts.index("home reached: landing")


@pytest.mark.parametrize(
    ("autopilot", "param", "value"),
    [
        ("px4", "RTL_RETURN_ALT", 0.5),
        ("ardupilot", "RTL_ALT", 50),
    ],
)
def test_a_vehicle_above_the_return_altitude_returns_at_its_own(autopilot, param, value) -> None:
    ap, _ = _vehicle(autopilot, param, value)
    t = _away(ap)
    z0 = float(ap.plant.position[2])
    assert ap.return_to_launch(t) == mv.ACCEPTED
    trace: list = []
    _fly(ap, t, t + 8.0, trace=trace)
    tr = np.array([row[:4] for row in trace])
    zs = tr[:, 3]
    d_home = np.hypot(tr[:, 1] - ap.home[0], tr[:, 2] - ap.home[1])
    assert zs.max() < z0 + 0.05
    over_home = int(np.argmax(d_home < 0.3))
    assert over_home > 0 and zs[over_home] == pytest.approx(z0, abs=0.05)
    assert not any("climbing" in text for _, text in ap.events)


def test_defaults_are_the_autopilots_and_a_set_takes_effect_at_the_next_return() -> None:
    """PX4 returns at 60 m, ArduCopter at 15 m by default; the parameter read back is the
    table's (PX4 m, ArduPilot cm) and drives the next return."""
    for autopilot, param, default, m in (("px4", "RTL_RETURN_ALT", 60.0, 60.0), ("ardupilot", "RTL_ALT", 1500, 15.0)):
        cfg = MockConfig(sysid=1, autopilot=autopilot)
        store = ParamStore(table_for(autopilot), Settings.from_config(cfg))
        assert store.get(param) == default and store.settings.rtl_return_alt_m == pytest.approx(m)
    ap, store = _vehicle("px4", "RTL_RETURN_ALT", 60.0)
    t = _away(ap)
    store.set("RTL_RETURN_ALT", 2.0)  # a PARAM_SET in flight
    assert ap.return_to_launch(t) == mv.ACCEPTED
    assert ap.rtl_z == pytest.approx(float(ap.home[2]) + 2.0)
