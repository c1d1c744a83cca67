"""Real autopilot code in the loop: five ArduCopter SITL instances flown by `gcs fly`.

The binary comes from ``$GCS_ARDUCOPTER`` or ``../shared/sitl/arducopter`` beside the
checkout; without either the module is skipped. One fleet is started for the module
(its EKFs need about 40 s before the first flight) and flown several times, in file
order: the whole sequence, an identification flight, Ctrl-C mid-mission, then one
instance killed mid-flight (which ends the fleet).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from flights import ROOT, finish, start_gcs, summary, wait_for_line, write_mission

from gcs.mavlink.frames import quaternion_to_euler
from gcs.mavlink.profiles.ardupilot import GUIDED_NOGPS
from gcs.mavlink.tlog import read_tlog
from gcs.mission import load_mission
from gcs.station.sitl import SitlFleet, sitl_vehicles, start_sitl

SITL_MISSION = ROOT / "missions" / "sitl-arducopter.yaml"
HANDOVER = "formation controller in command"


def _binary() -> Path | None:
    for p in (os.environ.get("GCS_ARDUCOPTER"), ROOT.parent / "shared" / "sitl" / "arducopter"):
        if p and Path(p).is_file() and os.access(p, os.X_OK):
            return Path(p)
    return None


BINARY = _binary()

pytestmark = [
    pytest.mark.slow,
    pytest.mark.xdist_group("flights-3"),
    pytest.mark.skipif(BINARY is None, reason="no ArduCopter SITL binary ($GCS_ARDUCOPTER or ../shared/sitl)"),
]

TATD_3D_BOUND_M = 0.05
"""Closed-loop TATD 3-D bound on SITL with the shipped mission's model (measured 1.31 cm
at load 6, `python tools/sitl_flights.py`; the 5 cm a real flight must meet leaves room
for a loaded CI)."""


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> SitlFleet:
    folder = tmp_path_factory.mktemp("sitl-fleet")
    f = start_sitl(load_mission(SITL_MISSION), BINARY, folder)
    yield f
    f.stop()


def _mission(tmp: Path, fleet: SitlFleet, **updates) -> Path:
    base = load_mission(SITL_MISSION)
    return write_mission(
        tmp, {"vehicles": sitl_vehicles(base, fleet.connections), **updates}, "sitl.yaml", base=SITL_MISSION
    )


def _protected(tlog: Path, max_tilt_deg: float = 30.0, thrust=(0.05, 0.8)) -> int:
    """Every SET_ATTITUDE_TARGET within the mission's protection; returns the count."""
    n = 0
    for _, m in read_tlog(tlog):
        if m.get_type() != "SET_ATTITUDE_TARGET":
            continue
        roll, pitch, _ = quaternion_to_euler(tuple(m.q))
        assert max(abs(roll), abs(pitch)) <= math.radians(max_tilt_deg) + 1e-6
        assert thrust[0] - 1e-6 <= m.thrust <= thrust[1] + 1e-6
        assert m.type_mask == 7
        n += 1
    return n


def _descent_speeds(tlog: Path, after: float) -> dict[int, float]:
    """Per system id, the fastest descent (m/s, GLOBAL_POSITION_INT.vz) logged after unix time ``after``."""
    out: dict[int, float] = {}
    for t, m in read_tlog(tlog):
        if t > after and m.get_type() == "GLOBAL_POSITION_INT":
            sid = m.get_srcSystem()
            out[sid] = max(out.get(sid, 0.0), m.vz / 100.0)
    return out


def _landed_disarmed(s: dict) -> None:
    kinds = [e["kind"] for e in s["events"]]
    assert "landed" in kinds and "land-timeout" not in kinds, kinds


def test_sitl_whole_flight_closed_loop(tmp_path, fleet):
    """Preflight (waiting for the EKFs), GUIDED, arm, takeoff, hand-over, the mission,
    hold, land: every vehicle lands and disarms, every command is protected."""
    out = tmp_path / "flight"
    p = start_gcs("fly", str(_mission(tmp_path, fleet)), "--out", str(out), cwd=tmp_path)
    try:
        code, text = finish(p, 400)
    finally:
        p.kill()
    assert code == 0, text[-3000:]
    s = summary(out)
    assert s["outcome"] == "completed"
    _landed_disarmed(s)
    assert _protected(out / "flight.tlog") > 1500
    f = s["figures"]
    assert f["tatd_3d_m"] < TATD_3D_BOUND_M, f
    # ArduPilot was asked for EXTENDED_SYS_STATE (landing is seen the way it reports it)
    assert all(v["profile"] == "ardupilot" for v in s["vehicles"])


def test_sitl_identify_gives_a_plausible_arducopter_model(tmp_path, fleet):
    """`gcs identify --fly MISSION` on the fleet (the shipped SITL mission's vehicles):
    the excitation flight stays calm (no command beyond 20 degrees of tilt; the
    protection allows 30), and the block holds an ArduCopter-like model: tilt loops
    4..10 1/s fitted with VAF > 95 %, a dead time of 10..80 ms, hover thrust near
    MOT_THST_HOVER (0.35..0.39) and a slope of 18..32 m/s^2 (SITL's true constants are
    not published; ArduPilot's default quad hovers near 0.365-0.37). The `--sitl`
    option, which starts a fleet like this one, is the only thing not run here."""
    from test_identify import _finished, _identified

    from gcs.replay.decode import load_log

    out = tmp_path / "id"
    p = subprocess.run(
        [sys.executable, "-m", "gcs", "identify", "--fly", str(_mission(tmp_path, fleet)), "--out", str(out)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    _finished(p, weak=("a_r",))
    got = _identified(out)
    assert 4.0 < got["a_theta"] < 10.0 and 4.0 < got["a_phi"] < 10.0, got
    assert 0.01 < got["delay_s"] < 0.08, got
    assert 0.35 < got["hover"] < 0.39 and 18.0 < got["slope"] < 32.0, got
    vafs = [
        float(line.split("VAF")[1].split("%")[0])
        for line in p.stdout.splitlines()
        if line.strip().startswith(("pitch", "roll")) and "VAF" in line
    ]
    assert len(vafs) >= 8 and np.median(vafs) > 95.0, vafs
    sat = load_log(str(out / "flight" / "flight.tlog")).series("SET_ATTITUDE_TARGET")
    roll, pitch, _ = quaternion_to_euler(sat["q"].astype(float).reshape(-1, 4))
    assert np.degrees(np.max(np.abs(np.concatenate([roll, pitch])))) < 20.0


def test_sitl_ctrl_c_holds_and_lands_every_vehicle(tmp_path, fleet):
    """Flown in GUIDED_NOGPS, which accepts NAV_TAKEOFF and ignores it: the vehicles take
    off in GUIDED and are handed over to GUIDED_NOGPS (before, the takeoff timed out while
    they disarmed on the ground). Ctrl-C mid-mission holds and lands every vehicle."""
    out = tmp_path / "flight"
    args = ("fly", str(_mission(tmp_path, fleet)), "--out", str(out), "--ardupilot-mode", "GUIDED_NOGPS")
    p = start_gcs(*args, cwd=tmp_path)
    try:
        wait_for_line(p, HANDOVER, 300)
        time.sleep(3.0)
        p.send_signal(signal.SIGINT)
        code, text = finish(p, 120)
    finally:
        p.kill()
    assert code == 3, text[-3000:]
    s = summary(out)
    assert s["outcome"] == "aborted" and "signal SIGINT" in s["error"]
    _landed_disarmed(s)
    holds = [e for e in s["events"] if e["kind"] == "hold-failed"]
    assert not holds, holds
    _protected(out / "flight.tlog")
    nogps = {m.get_srcSystem() for _, m in read_tlog(out / "flight.tlog") if _heartbeat_in(m, GUIDED_NOGPS)}
    assert nogps == {v.system_id for v in load_mission(SITL_MISSION).spec.vehicles}, nogps


def _heartbeat_in(m, custom_mode: int) -> bool:
    """Whether ``m`` is a vehicle's HEARTBEAT reporting ``custom_mode``."""
    return m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and m.custom_mode == custom_mode


def test_sitl_instance_killed_the_others_hold_and_land_gently(tmp_path, fleet):
    """One SITL process killed mid-mission: within a few ticks its neighbours stop
    reacting to it (no command to the clip), the team brakes and lands, each on its
    own, touching down at a landing speed."""
    out = tmp_path / "flight"
    p = start_gcs("fly", str(_mission(tmp_path, fleet)), "--out", str(out), cwd=tmp_path)
    try:
        wait_for_line(p, HANDOVER, 300)
        time.sleep(4.0)
        killed_at = time.time()
        fleet.kill(2)  # drone 3
        code, text = finish(p, 120)
    finally:
        p.kill()
    assert code == 3, text[-3000:]
    s = summary(out)
    kinds = [e["kind"] for e in s["events"]]
    assert "vehicle-stale" in kinds and "link-lost" in kinds
    _landed_disarmed(s)
    # the commands to the others after the kill stay well inside the 30 deg clip
    worst = 0.0
    for t, m in read_tlog(out / "flight.tlog"):
        if m.get_type() == "SET_ATTITUDE_TARGET" and t > killed_at and m.target_system != 3:
            roll, pitch, _ = quaternion_to_euler(tuple(m.q))
            worst = max(worst, abs(roll), abs(pitch))
            assert m.thrust > 0.1, m
    assert math.degrees(worst) < 25.0
    # each brakes and lands by itself at ArduPilot's landing speed (LAND_SPEED 0.5 m/s)
    descent = _descent_speeds(out / "flight.tlog", killed_at)
    assert all(descent[sid] < 1.0 for sid in (1, 2, 4, 5)), descent
