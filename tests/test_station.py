"""The ground station end to end, over real UDP on 127.0.0.1 with real processes:
the station (`gcs fly`) in one process, every mock vehicle in its own."""

from __future__ import annotations

import json
import math
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from flights import WAYPOINTS, finish, gcs_cmd, short_mission, start_gcs, summary, wait_for_line, write_mission
from pymavlink import mavutil

from gcs.mission import load_mission
from gcs.station.dryrun import mock_vehicles, start_dry_run

# Flights (a station and five mock processes) run one at a time, on one xdist worker: two
# at once overload a 2-core machine and the timing the tests measure is lost.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("flights-1")]

HANDOVER = "formation controller in command"


def _tlog_messages(path: Path, types: list[str]) -> list:
    conn = mavutil.mavlink_connection(str(path))
    out = []
    while True:
        m = conn.recv_match(type=types)
        if m is None:
            return out
        out.append(m)


def _check_protected(tlog: Path, max_tilt: float = math.pi / 4) -> int:
    """Every SET_ATTITUDE_TARGET in the log: unit quaternion, tilt within the limit, thrust 0..1, mask 7."""
    from gcs.mavlink.frames import quaternion_to_euler

    n = 0
    for m in _tlog_messages(tlog, ["SET_ATTITUDE_TARGET"]):
        q = tuple(m.q)
        assert abs(math.sqrt(sum(c * c for c in q)) - 1) < 1e-3
        roll, pitch, _ = quaternion_to_euler(q)
        assert abs(roll) <= max_tilt + 1e-6 and abs(pitch) <= max_tilt + 1e-6
        assert 0.0 <= m.thrust <= 1.0
        assert m.type_mask == 7
        n += 1
    return n


def test_dry_run_of_the_shipped_mission(tmp_path):
    """The README's quick start: five mocks fly the whole mission, land, exit 0.

    Its TATD agrees with `gcs sim` of the same mission and strategy within 5 mm: the
    semi-open loop flies open loop between re-plans, and each re-plan starts from
    telemetry that is up to one period (20 ms) old at 0.25 m/s -- at most 5 mm of
    initial error that the open loop carries until the next re-plan. On a loaded
    machine late ticks add speed x lateness (p99, from the summary). Measured on an
    idle machine: 1.3-1.5 mm against 1.18 mm offline.
    """
    out = tmp_path / "flight"
    p = subprocess.run(
        gcs_cmd("fly", str(WAYPOINTS), "--dry-run", "--out", str(out)),
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "flight completed" in p.stdout
    s = summary(out)
    assert s["outcome"] == "completed"
    assert any(e["kind"] == "landed" for e in s["events"])
    assert not any(e["kind"] in ("failsafe", "link-lost", "planner-fault") for e in s["events"])
    mission = load_mission(WAYPOINTS)
    # late ticks are skipped, not queued
    assert s["figures"]["ticks_flown"] >= 0.9 * (mission.spec.path.hold_s + 38) * 50
    sim_out = tmp_path / "sim"
    subprocess.run(gcs_cmd("sim", str(WAYPOINTS), "--out", str(sim_out)), check=True, capture_output=True, timeout=120)
    sim = json.loads((sim_out / "metrics.json").read_text())
    # a late tick is flown open loop on the previous command: widen by speed x p99 lateness
    late = max(s["command_ticks"]["p99_ms"], 0.0) * 1e-3
    assert abs(s["figures"]["tatd_3d_m"] - sim["tatd_3d_m"]) <= 5e-3 + mission.spec.path.speed * late
    assert s["figures"]["tatd_3d_m"] < 0.02
    assert len(s["replans"]) >= 15
    # the log: every command protected, readable by mavlogdump too
    n = _check_protected(out / "flight.tlog")
    assert n >= 5 * s["figures"]["ticks_flown"]  # every flown tick commanded every vehicle
    dump = subprocess.run(
        [
            sys.executable,
            "-m",
            "pymavlink.tools.mavlogdump",
            "--types",
            "SET_ATTITUDE_TARGET",
            str(out / "flight.tlog"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    if dump.returncode != 0:  # older pymavlink: the script is installed, not a module
        dump = subprocess.run(
            ["mavlogdump.py", "--types", "SET_ATTITUDE_TARGET", str(out / "flight.tlog")],
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert dump.returncode == 0, dump.stderr
    assert sum("SET_ATTITUDE_TARGET" in ln for ln in dump.stdout.splitlines()) == n


def test_ctrl_c_lands_every_vehicle(tmp_path):
    mission = short_mission(tmp_path)
    out = tmp_path / "flight"
    p = start_gcs("fly", str(mission), "--dry-run", "--out", str(out), cwd=tmp_path)
    try:
        wait_for_line(p, HANDOVER, 90)
        time.sleep(1.0)
        p.send_signal(signal.SIGINT)
        code, text = finish(p, 90)
    finally:
        p.kill()
    assert code == 3, text[-2000:]
    s = summary(out)
    assert s["outcome"] == "aborted"
    kinds = [e["kind"] for e in s["events"]]
    assert "failsafe" in kinds and "landed" in kinds
    assert "signal SIGINT" in s["error"]
    _check_protected(out / "flight.tlog")


def test_planner_fault_keeps_the_plan_and_completes(tmp_path):
    """One failed re-plan: the plan in force (three periods long) carries the flight on."""
    mission = short_mission(tmp_path, controller={"Ts": 1.0})
    out = tmp_path / "flight"
    p = subprocess.run(
        gcs_cmd("fly", str(mission), "--dry-run", "--out", str(out), "--inject-planner-fault", "2"),
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert p.returncode == 0, p.stdout[-2000:]
    s = summary(out)
    faults = [e for e in s["events"] if e["kind"] == "planner-fault"]
    assert len(faults) == 1 and "injected planner fault" in faults[0]["detail"]
    assert s["outcome"] == "completed"
    assert s["figures"]["tatd_3d_m"] < 0.05


def test_planner_that_keeps_failing_runs_out_and_fails_safe(tmp_path):
    mission = short_mission(tmp_path, controller={"Ts": 1.0})
    out = tmp_path / "flight"
    p = subprocess.run(
        gcs_cmd("fly", str(mission), "--dry-run", "--out", str(out), "--inject-planner-fault", "2+"),
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert p.returncode == 3, p.stdout[-2000:]
    s = summary(out)
    kinds = [e["kind"] for e in s["events"]]
    assert kinds.count("planner-fault") >= 2
    assert "controller-crash" in kinds and "failsafe" in kinds and "landed" in kinds
    assert "plan in force ended" in s["error"]


def test_unstable_plan_is_refused_before_any_vehicle(tmp_path):
    mission = write_mission(tmp_path, {"controller": {"design": "continuous", "strategy": "closed"}})
    p = subprocess.run(
        gcs_cmd("fly", str(mission), "--dry-run", "--out", str(tmp_path / "f")),
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2
    assert "unstable" in p.stderr and "Traceback" not in p.stderr
    assert "starting" not in p.stdout  # no mock was started
    assert not (tmp_path / "f" / "flight.tlog").exists()


def _mission_for(tmp_path: Path, connections: tuple[str, ...], **extra) -> Path:
    base = load_mission(short_mission(tmp_path))
    upd = {"vehicles": mock_vehicles(base, connections)}
    upd.update(extra)
    return write_mission(tmp_path, upd, "real.yaml", base=tmp_path / "short.yaml")


def test_vehicle_killed_mid_flight_team_holds_and_lands(tmp_path):
    """A vehicle goes silent (its process is killed): the mission's failsafe (hold) lands the rest."""
    m = load_mission(short_mission(tmp_path))
    mocks = start_dry_run(m)  # mocks in their own processes; the station is a separate `gcs fly`
    try:
        mission = _mission_for(tmp_path, mocks.connections, failsafe={"link_timeout_s": 2.0, "on_link_loss": "hold"})
        out = tmp_path / "flight"
        p = start_gcs("fly", str(mission), "--out", str(out), cwd=tmp_path)
        try:
            wait_for_line(p, HANDOVER, 90)
            time.sleep(1.0)
            killed_at = time.time()
            mocks.procs[2].kill()
            code, text = finish(p, 90)
        finally:
            p.kill()
    finally:
        mocks.stop()
    assert code == 3, text[-2000:]
    s = summary(out)
    lost = [e for e in s["events"] if e["kind"] == "link-lost"]
    assert lost and lost[0]["vehicle"] == 3
    assert any(e["kind"] == "vehicle-stale" and e["vehicle"] == 3 for e in s["events"])
    # the silent vehicle is not extrapolated into its neighbours' laws: their commands
    # between the kill and the failsafe stay small (carried forward for the 2 s link
    # timeout, its old sample drove them to the 45 deg clip)
    from gcs.mavlink.frames import quaternion_to_euler

    tilts = [
        max(abs(a) for a in quaternion_to_euler(tuple(m.q))[:2])
        for m in _tlog_messages(out / "flight.tlog", ["SET_ATTITUDE_TARGET"])
        if m._timestamp > killed_at and m.target_system != 3
    ]
    assert tilts and math.degrees(max(tilts)) < 10.0, math.degrees(max(tilts))
    assert any(e["kind"] == "landed" for e in s["events"])
    assert [v["lost"] for v in s["vehicles"]] == [False, False, True, False, False]
    _check_protected(out / "flight.tlog")


def test_vehicle_lost_with_continue_policy_the_rest_fly_on(tmp_path):
    m = load_mission(short_mission(tmp_path))
    mocks = start_dry_run(m)
    try:
        mission = _mission_for(
            tmp_path, mocks.connections, failsafe={"link_timeout_s": 2.0, "on_link_loss": "continue"}
        )
        out = tmp_path / "flight"
        p = start_gcs("fly", str(mission), "--out", str(out), cwd=tmp_path)
        try:
            wait_for_line(p, HANDOVER, 90)
            mocks.procs[4].kill()
            code, text = finish(p, 120)
        finally:
            p.kill()
    finally:
        mocks.stop()
    assert code == 0, text[-2000:]
    s = summary(out)
    assert s["outcome"] == "completed"
    assert [v["lost"] for v in s["vehicles"]] == [False, False, False, False, True]
    assert not any(e["kind"] == "failsafe" for e in s["events"])


def test_station_sigkill_mocks_hover_then_land_and_tlog_is_complete(tmp_path):
    m = load_mission(short_mission(tmp_path))
    mocks = start_dry_run(m, {"gcs_loss_timeout_s": 3.0})
    ports = [int(c.rsplit(":", 1)[1]) for c in mocks.connections]
    try:
        mission = _mission_for(tmp_path, mocks.connections)
        out = tmp_path / "flight"
        p = start_gcs("fly", str(mission), "--out", str(out), cwd=tmp_path)
        wait_for_line(p, HANDOVER, 90)
        time.sleep(1.0)
        p.send_signal(signal.SIGKILL)
        p.wait(10)
        t_kill = time.time()
        # listen where the station listened: the mocks keep sending there
        conns = [mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250) for port in ports]
        modes_seen = [set() for _ in ports]
        landed = [False] * len(ports)
        deadline = time.monotonic() + 40
        while not all(landed) and time.monotonic() < deadline:
            for i, c in enumerate(conns):
                msg = c.recv_match(type=["HEARTBEAT", "EXTENDED_SYS_STATE"], blocking=True, timeout=0.05)
                if msg is None:
                    continue
                if msg.get_type() == "HEARTBEAT" and msg.type != mavutil.mavlink.MAV_TYPE_GCS:
                    main, sub = (msg.custom_mode >> 16) & 0xFF, msg.custom_mode >> 24  # PX4 encoding
                    modes_seen[i].add((main, sub))
                    armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                    if not armed and (4, 6) in modes_seen[i]:
                        landed[i] = True
        for c in conns:
            c.close()
    finally:
        mocks.stop()
    assert all(landed), modes_seen
    assert all((4, 3) in s for s in modes_seen)  # AUTO.LOITER (hover) after the setpoints stopped, then AUTO.LAND
    # the log reads back to the last packet, no partial record
    data = (out / "flight.tlog").read_bytes()
    conn = mavutil.mavlink_connection(str(out / "flight.tlog"))
    count, last_t = 0, 0.0
    while True:
        msg = conn.recv_msg()
        if msg is None:
            break
        if msg.get_type() != "BAD_DATA":
            count += 1
            last_t = msg._timestamp
    assert count > 1000
    assert t_kill - last_t < 1.0
    assert len(data) > 0


def test_connect_waits_for_all_vehicles_at_once_and_names_every_silent_one(tmp_path):
    """The connect phase runs the vehicles in parallel: with nobody answering, it fails
    after one connect timeout (not one per vehicle), naming each silent vehicle."""
    import asyncio

    from gcs.station.flight import FlightAborted, FlightOptions, Station

    mission = load_mission(short_mission(tmp_path))
    n = len(mission.vehicles())
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    timeout = 1.5
    station = Station(mission, FlightOptions(out_dir=tmp_path / "f", connect_timeout_s=timeout))
    station.make_plan()
    t0 = time.monotonic()
    with pytest.raises(FlightAborted) as exc:
        asyncio.run(station.fly(connections=tuple(f"udpin:127.0.0.1:{p}" for p in ports)))
    elapsed = time.monotonic() - t0
    assert n >= 3 and elapsed < timeout * 2 + 2.0 < timeout * n, elapsed
    text = str(exc.value)
    assert f"{n} of {n} vehicles failed" in text
    for v in mission.vehicles():
        assert f"drone {v.id}: no HEARTBEAT within {timeout:g} s" in text
