"""Several mock vehicles served by one process, in one thread and one loop
(gcs.mock.group): the stream grid, the config list a child receives, the dry run's
process rule, and flights over real UDP with real processes (a process of three
vehicles flown by `gcs fly`; one vehicle's crash leaves the others flying; the station
killed: every vehicle of the process holds, lands and the process exits)."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from flights import finish, short_mission, start_gcs, summary, write_mission

from gcs.mission import load_mission
from gcs.mock.config import MockConfig
from gcs.mock.settings import SettingError
from gcs.mock.spawn import spawn_groups, stop_mocks
from gcs.mock.telemetry import Telemetry
from gcs.mock.vehicle import MockAutopilot
from gcs.station.dryrun import (
    ONE_PROCESS_EACH_UP_TO,
    VEHICLES_PER_PROCESS,
    mock_processes,
    mock_vehicles,
    split_groups,
    start_dry_run,
)

ROOT = Path(__file__).resolve().parents[1]
ATTITUDE = 30  # MAVLINK_MSG_ID_ATTITUDE


# --- the stream grid ------------------------------------------------------------------------


def _telemetry(now: float) -> Telemetry:
    from pymavlink.dialects.v20 import common as mavlink

    cfg = MockConfig()
    rng = np.random.default_rng(0)
    ap = MockAutopilot(cfg, now, rng)
    return Telemetry(ap, mavlink.MAVLink(None), cfg, rng, now)


def _sent_at(tel: Telemetry, times: np.ndarray) -> list[float]:
    """The times (of ``times``, the loop's wake-ups) at which ATTITUDE went out."""
    out = []
    for t in times:
        if any((m.message() if hasattr(m, "layout") else m).get_msgId() == ATTITUDE for m in tel.due(float(t))):
            out.append(float(t))
    return out


def test_aligned_streams_share_their_instants_and_keep_their_rate() -> None:
    """Two vehicles whose ATTITUDE streams were asked for 7 ms apart: on one grid their
    messages leave at the same instants (one wake-up serves both), at the asked 50 Hz;
    off the grid they keep the 7 ms between them."""
    epoch, wake = 100.0, np.arange(100.0, 104.0, 0.0005)  # a loop waking every 0.5 ms
    for aligned in (True, False):
        a, b = _telemetry(epoch), _telemetry(epoch)
        if aligned:
            a.epoch = b.epoch = epoch
        a.set_interval(ATTITUDE, 20000.0, 100.0)
        b.set_interval(ATTITUDE, 20000.0, 100.007)
        ta = _sent_at(a, wake)
        tb = _sent_at(b, wake[wake >= 100.007])
        # the rate is kept: 4 s at 50 Hz (the first message as soon as asked for)
        assert len(ta) in (200, 201) and abs(len(tb) - len(ta)) <= 1, (len(ta), len(tb))
        assert np.allclose(np.diff(ta[1:]), 0.02, atol=0.0006) and np.allclose(np.diff(tb[1:]), 0.02, atol=0.0006)
        shared = set(np.round(ta, 4)) & set(np.round(tb, 4))
        if aligned:
            assert len(shared) >= len(tb) - 2, (len(shared), len(tb))
        else:
            assert not shared


def test_a_late_wake_on_the_grid_catches_up_as_off_it() -> None:
    """A loop late by 30 ms (1.5 intervals) still sends the message it missed at once and
    goes back on the grid; late by more than two intervals, it skips to the next instant
    (no burst), on and off the grid alike."""
    for aligned in (True, False):
        tel = _telemetry(100.0)
        if aligned:
            tel.epoch = 100.0
        tel.set_interval(ATTITUDE, 20000.0, 100.0)
        wake = [100.0, 100.02, 100.07, 100.0705, 100.08, 100.2, 100.2005, 100.22]
        sent = _sent_at(tel, np.array(wake))
        assert sent == [100.0, 100.02, 100.07, 100.0705, 100.08, 100.2, 100.22], (aligned, sent)


# --- the config list --------------------------------------------------------------------------


def test_a_config_list_reads_back_equal_and_one_object_stays_accepted() -> None:
    cfgs = [MockConfig(sysid=s, connection=f"udpout:127.0.0.1:{20000 + s}", latency_ms=s) for s in (4, 5, 6)]
    assert MockConfig.many_from_json(MockConfig.many_to_json(cfgs)) == cfgs
    assert MockConfig.many_from_json(cfgs[1].to_json()) == [cfgs[1]]


@pytest.mark.parametrize(
    "text,needle",
    [
        ("[]", "list is empty"),
        ('[{"sysid": 2}, {"sysid": 3, "model": {"mass": -1.0}}]', "vehicle 1 of the list: model.mass must be in"),
        ('[{"sysid": 2}, {"sysid": 2}]', "vehicles 0 and 1 of the list both have sysid 2"),
        ("[1]", "vehicle 0 of the list: the configuration must be a JSON object"),
        ("[", "not valid JSON"),
    ],
)
def test_a_bad_config_list_is_refused_naming_the_vehicle(text: str, needle: str) -> None:
    with pytest.raises(SettingError, match=re.escape(needle)):
        MockConfig.many_from_json(text)


@pytest.mark.slow
def test_a_child_refuses_a_bad_config_list_with_exit_2() -> None:
    p = subprocess.run(
        [sys.executable, "-m", "gcs.cli.mock", "--config-json", '[{"sysid": 2}, {"sysid": 3, "bogus": 1}]'],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert p.returncode == 2, p.stderr
    assert "vehicle 1 of the list: unknown field bogus" in p.stderr, p.stderr
    assert "READY" not in p.stdout and "Traceback" not in p.stderr


# --- the dry run's rule ------------------------------------------------------------------------


def test_dry_runs_keep_one_process_per_vehicle_for_small_teams_then_group_them() -> None:
    assert [mock_processes(n) for n in (1, 5, ONE_PROCESS_EACH_UP_TO)] == [1, 5, ONE_PROCESS_EACH_UP_TO]
    assert mock_processes(ONE_PROCESS_EACH_UP_TO + 1) == 2 and mock_processes(20) == 2
    assert mock_processes(100) == 4 and mock_processes(101) == 5
    assert all(math.ceil(n / mock_processes(n)) <= VEHICLES_PER_PROCESS for n in range(11, 256))
    groups = split_groups(100, 3)
    assert [len(g) for g in groups] == [34, 33, 33]
    assert [i for g in groups for i in g] == list(range(100))
    with pytest.raises(ValueError):
        split_groups(3, 4)


# --- real processes, real UDP --------------------------------------------------------------------


@pytest.mark.slow
def test_one_process_serves_three_vehicles_and_stops_on_sigterm(tmp_path: Path) -> None:
    """A child of three configs prints one READY line per vehicle; every vehicle answers
    on its own port with its own sysid; SIGTERM ends the process with 0."""
    from pymavlink import mavutil

    conns = [mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=250) for _ in range(3)]
    try:
        cfgs = [
            MockConfig(sysid=s, connection=f"udpout:127.0.0.1:{c.port.getsockname()[1]}")
            for s, c in zip((7, 8, 9), conns, strict=True)
        ]
        with open(tmp_path / "mocks.log", "w") as log:
            procs = spawn_groups([cfgs], stderr=log)
        try:
            assert len(procs) == 1
            for s, c in zip((7, 8, 9), conns, strict=True):
                hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
                assert hb is not None and hb.get_srcSystem() == s
        finally:
            codes = stop_mocks(procs)
    finally:
        for c in conns:
            c.close()
    assert codes == [0]
    text = (tmp_path / "mocks.log").read_text()
    assert all(f"sysid {s}: mock stopped" in text for s in (7, 8, 9)), text[-2000:]


def _mission_for(tmp_path: Path, connections: tuple[str, ...], **extra) -> Path:
    base = load_mission(short_mission(tmp_path))
    upd = {"vehicles": mock_vehicles(base, connections)}
    upd.update(extra)
    return write_mission(tmp_path, upd, "real.yaml", base=tmp_path / "short.yaml")


@pytest.mark.slow
@pytest.mark.xdist_group("flights-1")
def test_a_dry_run_of_vehicles_grouped_in_two_processes_flies_every_vehicle_to_the_end(tmp_path: Path) -> None:
    """Five vehicles in two processes (three and two, one loop each): the flight completes
    and no vehicle is lost."""
    m = load_mission(short_mission(tmp_path))
    mocks = start_dry_run(m, processes=2, log_file=tmp_path / "mocks.log")
    try:
        assert mocks.groups == ((0, 1, 2), (3, 4)) and len(mocks.procs) == 2
        assert mocks.process_of(2) is mocks.procs[0] and mocks.process_of(3) is mocks.procs[1]
        mission = _mission_for(tmp_path, mocks.connections)
        out = tmp_path / "flight"
        p = start_gcs("fly", str(mission), "--out", str(out), cwd=tmp_path)
        try:
            code, text = finish(p, 150)
        finally:
            p.kill()
        assert all(q.poll() is None for q in mocks.procs)
    finally:
        codes = mocks.stop()
    assert code == 0, text[-2000:]
    assert codes == [0, 0]
    s = summary(out)
    assert s["outcome"] == "completed"
    assert [v["lost"] for v in s["vehicles"]] == [False] * 5


@pytest.mark.slow
@pytest.mark.xdist_group("flights-1")
def test_a_vehicle_crashing_in_a_shared_process_leaves_the_others_flying(tmp_path: Path) -> None:
    """Vehicle 3's loop fails (the crash_at_s fault) inside the one process serving all
    five: it goes silent, the other four fly the mission to its end (on_link_loss
    continue), and the process runs on until stopped, then reports the failure (exit 1)."""
    m = load_mission(short_mission(tmp_path))
    log = tmp_path / "mocks.log"
    mocks = start_dry_run(m, per_vehicle={3: {"faults": "crash_at_s=1"}}, processes=1, log_file=log)
    try:
        mission = _mission_for(
            tmp_path, mocks.connections, failsafe={"link_timeout_s": 2.0, "on_link_loss": "continue"}
        )
        out = tmp_path / "flight"
        p = start_gcs("fly", str(mission), "--out", str(out), cwd=tmp_path)
        try:
            code, text = finish(p, 150)
        finally:
            p.kill()
        alive = mocks.procs[0].poll() is None
    finally:
        codes = mocks.stop()
    assert code == 0, text[-2000:]
    assert alive and codes == [1]
    s = summary(out)
    assert s["outcome"] == "completed"
    assert [v["lost"] for v in s["vehicles"]] == [False, False, True, False, False]
    mock_log = log.read_text()
    assert "sysid 3: mock vehicle failed; the others fly on" in mock_log and "VehicleCrash" in mock_log
    assert all(f"sysid {v}: landed: disarmed" in mock_log for v in (1, 2, 4, 5)), mock_log[-3000:]


def test_vfr_hud_packs_a_throttle_out_of_its_range() -> None:
    """An armed vehicle whose thrust target is below 0 or above 1 (its vertical command
    before the station's first setpoint) still sends VFR_HUD, the throttle clamped to
    0..100 % (a negative one stopped a mock with a packing error in CI)."""
    tel = _telemetry(100.0)
    ap = tel.ap
    ap.armed = True
    for u_z, want in ((-1e3, 0), (1e3, 100)):
        ap.u = (0.0, 0.0, u_z, 0.0)
        (msg,) = tel.vfr_hud(100.0)
        assert msg.throttle == want, (u_z, msg.throttle)
        msg.pack(tel.mav)
