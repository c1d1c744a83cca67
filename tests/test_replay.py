"""gcs replay against real dry-run flights: report, re-run, broadcast, damaged logs.

Two short flights (missions/waypoints.yaml on a 3-waypoint 2 m path: one closed loop,
one semi-open with Ts 2 s) are flown once per test session by real ``gcs fly
--dry-run`` subprocesses (mock vehicles in their own processes, real UDP), one after
the other (two at once overload a 2-core machine until the station's streamer falls
behind), shared by the pytest-xdist workers through a lock file. Everything else
reads their real files.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from gcs.mavlink.frames import build_attitude_command
from gcs.mavlink.geodesy import MissionOrigin
from gcs.mavlink.link import Received, mavlink, mavutil
from gcs.mavlink.telemetry import VehicleTelemetry
from gcs.mission import load_mission
from gcs.replay.decode import load_log
from gcs.replay.framing import scan_bytes, scan_tlog
from gcs.replay.plotting import PlotServer, draw_on_two_processes, run_jobs
from gcs.replay.rerun import _wire, attitude_commands, command_shape
from gcs.replay.states import VehicleRef, VehicleTrack

# Flights (a station and five mock processes) run one at a time, on one xdist worker: two
# at once overload a 2-core machine and the timing the tests measure is lost.
pytestmark = pytest.mark.xdist_group("flights-2")

ROOT = Path(__file__).resolve().parents[1]
FLIGHT_TIMEOUT_S = 180


def _run(args: list[str], timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "gcs", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT
    )


def _short_mission(path: Path) -> Path:
    """missions/waypoints.yaml on a 3-waypoint, 2 m path (8 s of travel + 2 s hold)."""
    data = yaml.safe_load((ROOT / "missions" / "waypoints.yaml").read_text())
    data["name"] = "replay-short"
    data["path"]["waypoints"] = [[0.0, 0.0, 1.5], [1.0, 0.0, 1.5], [1.0, 1.0, 1.75]]
    data["path"]["hold_s"] = 2
    # The identification fallback (--ignore-tick-records, logs of other stations) rebuilds
    # only the arrival-time measurement model; the tick records carry whatever the station
    # did. On a loaded machine the local links' median delay can pass the 5 ms at which
    # the station switches to the vehicles' own clocks, which the fallback does not
    # reproduce (see gcs.replay.states), so these flights pin the model it tests.
    data.setdefault("controller", {})["delay_aware"] = False
    # Nor does it rebuild a stale vehicle (seen on its slot by the laws): a loaded machine
    # can hold a mock's telemetry back past the 0.5 s default (a CI flight had 13 ticks of
    # it), so these flights keep the stale limit just under the 1.5 s link timeout.
    data.setdefault("failsafe", {})["stale_after_s"] = 1.4
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.fixture(scope="session")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """{"closed": dir, "semi-open": dir} of two dry-run flights, flown once for all workers."""
    base = tmp_path_factory.getbasetemp()
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")  # set by pytest-xdist, the same for all its workers
    shared = base.parent / f"replay-flights-{run}" if run else base / "replay-flights"
    shared.mkdir(exist_ok=True)
    done = shared / "done.json"
    with open(shared / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if not done.exists():
                mission = _short_mission(shared / "mission.yaml")
                strategies = ("closed", "semi-open")
                for strat in strategies:
                    out = shared / strat
                    for _attempt in (1, 2):  # a loaded machine can make the mock refuse OFFBOARD: fly again once
                        shutil.rmtree(out, ignore_errors=True)
                        r = subprocess.run(
                            [
                                sys.executable,
                                "-m",
                                "gcs",
                                "fly",
                                str(mission),
                                "--dry-run",
                                "--strategy",
                                strat,
                                "--out",
                                str(out),
                            ],
                            capture_output=True,
                            text=True,
                            timeout=FLIGHT_TIMEOUT_S,
                            cwd=ROOT,
                        )
                        if r.returncode == 0:
                            break
                    assert r.returncode == 0, f"{strat} dry run failed twice:\n{r.stdout[-2000:]}{r.stderr[-2000:]}"
                done.write_text(json.dumps({s: str(shared / s) for s in strategies}))
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return {k: Path(v) for k, v in json.loads(done.read_text()).items()}


def _replay(tlog: Path, out: Path, *extra: str) -> dict:
    r = _run(["replay", str(tlog), "--out", str(out), *extra])
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    report = json.loads((out / "metrics.json").read_text())
    report["_stdout"] = r.stdout
    return report


# -- tests that need no flight (first, so that a worker runs them while the other flies) ------------
def test_make_big_tlog_writes_a_log_that_replays_exactly(tmp_path: Path) -> None:
    """tools/make_big_tlog.py (one lap, 50 Hz telemetry): pymavlink reads it, and the replay
    gives the TATD of the commands' own measurements exactly, every command reproduced."""
    out = tmp_path / "big"
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "tools" / "make_big_tlog.py"),
            "--out",
            str(out),
            "--loops",
            "1",
            "--telemetry-hz",
            "50",
        ],
        capture_output=True,
        text=True,
        timeout=200,
        cwd=ROOT,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    log = load_log(str(out / "flight.tlog"))
    assert not log.scan.skipped and len(log.records) > 50000
    rep = _replay(out / "flight.tlog", tmp_path / "r", "--rerun")
    summ = json.loads((out / "summary.json").read_text())
    assert rep["figures"]["tatd_3d_m"] == pytest.approx(summ["figures"]["tatd_3d_m"], rel=1e-4)
    assert all(v["reproduced_share"] == 1.0 for v in rep["rerun"]["vehicles"])
    assert math.isfinite(rep["figures"]["team_cost"])
    assert os.path.getsize(out / "flight.tlog") == rep["log"]["bytes"]


def test_batched_law_is_the_laws_own_bit_for_bit() -> None:
    """The identification's batched law (many candidate teams at one tick, or a tick per
    row, the terminal transient's own gains included) gives each team exactly
    TeamLaw.inputs' value: a modal basis' vector-matrix product rounds otherwise than a
    matrix product of many rows, and the identification's choices and its commands must
    be those of the one-team evaluation."""
    from gcs.planning import build_plan
    from gcs.replay.rerun import LawAt, law_inputs

    m = load_mission(ROOT / "missions" / "waypoints.yaml")
    plan = build_plan(m, "closed")
    law = plan.law
    rng = np.random.default_rng(7)
    k_tail = law.laws["x"].k_steady
    ks = np.concatenate([rng.integers(0, k_tail, 40), np.arange(k_tail - 3, law.n_ticks + 2)])  # past the end too
    X = plan.ref[np.clip(ks, 0, plan.n_ticks)] + rng.normal(scale=0.5, size=(ks.size, law.n, 10))
    one = np.stack([law.inputs(int(k), x) for k, x in zip(ks, X, strict=True)])
    assert np.array_equal(LawAt(law, ks)(X), one)
    cands = np.stack([X, X[::-1] + 0.1], axis=1)  # (W, 2, N, 10): a tick per row, two teams each
    many = LawAt(law, ks)(cands)
    assert np.array_equal(many[:, 0], one)
    assert np.array_equal(many[:, 1], np.stack([law.inputs(int(k), x) for k, x in zip(ks, cands[:, 1], strict=True)]))
    sub = np.flatnonzero(rng.random(ks.size) < 0.4)  # some rows only, tail rows among them
    assert np.any(ks[sub] >= k_tail) and np.any(ks[sub] < k_tail)
    assert np.array_equal(LawAt(law, ks)(X[sub], sub), one[sub])
    k = int(ks[0])
    assert np.array_equal(law_inputs(law, k, X), np.stack([law.inputs(k, x) for x in X]))


def test_identification_by_windows_equals_tick_by_tick(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """On a log of another station (tools/make_big_tlog.py: no tick records, the timing
    rule wrong on many ticks), the closed-loop identification by windows of ticks gives
    the tick-by-tick identification bit for bit: samples, measured states, commands,
    tick numbers, counts."""
    from gcs.planning import build_plan
    from gcs.replay import rerun
    from gcs.replay.report import open_replay

    out = tmp_path / "big"
    r = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "make_big_tlog.py"), "--out", str(out), "--loops", "1"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    rp = open_replay(out / "flight.tlog")
    assert rp.records is None
    plan = build_plan(rp.mission, rp.strategy)

    def run() -> rerun.Identification:
        return rerun.identify_measurements(rp.ts, rp.cmds, plan, rp.mission, rp.strategy, None, rp.Ts)

    fast = run()
    monkeypatch.setattr(rerun, "_GIVE_UP_AFTER", 10**9)  # windows start after it: none
    slow = run()
    assert fast.matched == fast.checked == slow.matched == slow.checked == rp.ts.ticks.size
    assert 0 < fast.matched_by_timing == slow.matched_by_timing < fast.checked  # the search was needed
    assert fast.changed.sum() == slow.changed.sum() > 0
    for name in ("raw", "x", "u", "ticks", "changed"):
        assert np.array_equal(getattr(fast, name), getattr(slow, name), equal_nan=True), name


def test_attitude_commands_equal_the_station_builder() -> None:
    """The vectorized command builder is bit-for-bit the station's, clipping and tilt compensation included."""
    m = load_mission(ROOT / "missions" / "waypoints.yaml")
    shape = command_shape(m)
    models, maps, lims = m.vehicle_models(), m.thrust_maps(), m.protection_limits()
    rng = np.random.default_rng(4)
    u = rng.normal(0, [0.4, 0.4, 0.2, 1.0], (200, 5, 4))
    u[::17, :, 0] = 2.0  # beyond the tilt limit
    u[::13, :, 2] = -5.0  # thrust at its minimum
    dem, cur = rng.uniform(-4, 4, (200, 5)), rng.uniform(-4, 4, (200, 5))
    q, T, _ = attitude_commands(u, dem, cur, shape)
    for k in range(200):
        for i in range(5):
            c = build_attitude_command(u[k, i], dem[k, i], cur[k, i], models[i], maps[i], lims[i])
            assert np.array_equal(np.array(c.q), q[k, i]) and c.thrust == T[k, i]
    assert np.all(_wire(q, T)[..., 3] <= 1.0)


def test_unknown_message_id_kept_unverified_and_garbage_magic_not_trusted() -> None:
    """A packet of an id the dialect lacks is kept (unverified) only when a good record
    follows; a lone 0xFD in garbage does not shift the framing."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    ts = (int(1.8e15) & ~3).to_bytes(8, "big")
    good = [ts + bytes(mav.attitude_encode(k, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav)) for k in range(3)]
    mid = next(i for i in range(9990, 20000) if i not in mavlink.mavlink_map)  # an id the dialect lacks
    # a packet of that id with a plausible header and any CRC
    unk = ts + bytes([0xFD, 2, 0, 0, 9, 1, 1, mid & 0xFF, (mid >> 8) & 0xFF, mid >> 16, 1, 2, 0x34, 0x12])
    garbage = b"\x11\xfd\x05\x00\x00\x01\x02\x03"
    sc = scan_bytes(good[0] + unk + good[1] + garbage + good[2])
    assert sc.n_records == 4 and list(sc.unverified) == [False, True, False, False]
    assert [(r.offset, r.length, r.reason) for r in sc.skipped] == [
        (len(good[0]) + len(unk) + len(good[1]), len(garbage), "corrupt")
    ]
    sc2 = scan_bytes(good[0] + unk + garbage + good[1])  # not followed by a good record: dropped
    assert sc2.n_records == 2 and not sc2.unverified.any()
    assert sc2.skipped[0].offset == len(good[0])


# -- the fast path against pymavlink ----------------------------------------------------------------
def test_scanner_and_decoder_match_mavutil(flights: dict[str, Path], tmp_path: Path) -> None:
    """Every record, its time and the decoded fields of the types replay uses equal pymavlink's."""
    data = (flights["semi-open"] / "flight.tlog").read_bytes()
    full = scan_bytes(data)
    cut = int(full.offsets[min(15000, full.n_records - 1)])  # keep pymavlink's part of the test short
    part = tmp_path / "part.tlog"
    part.write_bytes(data[:cut])
    log = load_log(str(part))
    assert not log.scan.skipped
    conn = mavutil.mavlink_connection(str(part), robust_parsing=True)
    ref = []
    while (m := conn.recv_msg()) is not None:
        if m.get_type() != "BAD_DATA":
            ref.append(m)
    conn.close()
    rec = log.records
    assert len(ref) == len(rec) > 10000
    assert np.array_equal(rec.time, [m._timestamp for m in ref])
    assert np.array_equal(rec.msgid, [m.get_msgId() for m in ref])
    assert np.array_equal(rec.sysid, [m.get_srcSystem() for m in ref])
    for name in (
        "ATTITUDE",
        "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT",
        "SET_ATTITUDE_TARGET",
        "HEARTBEAT",
        "GPS_GLOBAL_ORIGIN",
        "STATUSTEXT",
    ):
        s = log.series(name)
        mine = [m for m in ref if m.get_type() == name]
        assert len(s) == len(mine) > 0, name
        for f in s.fields.dtype.names:
            got = s[f]
            for i in range(0, len(mine), max(len(mine) // 200, 1)):
                want = getattr(mine[i], f)
                if isinstance(want, (bytes, str)):
                    w = want if isinstance(want, bytes) else want.encode()
                    assert got[i].rstrip(b"\0") == w, (name, f, i)
                else:
                    assert np.array_equal(np.asarray(got[i], float), np.asarray(want, float), equal_nan=True), (name, f)


def test_vehicle_track_equals_station_telemetry(flights: dict[str, Path]) -> None:
    """The vectorized state rebuild gives exactly VehicleTelemetry.state_enu on the same packets."""
    path = flights["closed"]
    m = load_mission(path.parent / "mission.yaml")
    log = load_log(str(path / "flight.tlog"))
    o = m.spec.origin
    origin = MissionOrigin(o.lat, o.lon, o.alt)
    dec = mavlink.MAVLink(None)
    rec = log.records
    cuts = np.linspace(len(rec) // 4, len(rec) - 1, 25).astype(int)
    for sysid in (1, 4):
        track = VehicleTrack(log, VehicleRef(sysid - 1, sysid), "local", (o.lat, o.lon, o.alt), 1.5)
        xs, ok = track.state(cuts, rec.time[cuts], np.zeros(cuts.size))
        assert ok.all()
        for j, c in enumerate(cuts):
            tel = VehicleTelemetry(sysid, 1, origin=origin)
            for s in (track.org, track.att, track.pos):
                # the latest before record c in the file that was also received by its time
                i = int(np.nonzero((s.index < c) & (s.time <= rec.time[c]))[0][-1])
                msg = dec.decode(bytearray(rec.packet(int(s.index[i]))))
                tel.handle(Received(msg, float(s.time[i]), float(s.time[i])))
            assert np.array_equal(tel.state_enu(source="local"), xs[j]), (sysid, c)


# -- report ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("strategy", ["closed", "semi-open"])
def test_report_reproduces_the_flights_tatd(flights: dict[str, Path], tmp_path: Path, strategy: str) -> None:
    """TATD, x-only TATD and formation deviation as summary.json reported them, to
    rounding: the measurements come from the station's tick records (float64 values
    logged as float32 pairs, ~1e-14), whatever the load did to the station's timing."""
    rep = _replay(flights[strategy] / "flight.tlog", tmp_path / "r")
    summ = json.loads((flights[strategy] / "summary.json").read_text())
    assert rep["identification"]["source"] == "station tick records"
    assert rep["identification"]["reproduced"] == rep["identification"]["ticks_checked"] == rep["mission"]["bursts"]
    for key in ("tatd_3d_m", "tatd_x_m", "formation_deviation_m"):
        assert rep["figures"][key] == pytest.approx(summ["figures"][key], rel=1e-9), key
    assert rep["figures"]["ticks_flown"] == summ["figures"]["ticks_flown"]
    sim_keys = {
        "tatd_x_m",
        "tatd_3d_m",
        "tatd_start_s",
        "tatd_3d_per_drone_m",
        "formation_deviation_m",
        "control_effort",
        "saturated_share",
        "team_cost",
        "player_costs",
        "final_position_error_m",
    }
    assert sim_keys <= set(rep["figures"])
    for png in ("xy_paths.png", "drone1_x.png", "formation_error.png", "saturation.png"):
        assert (tmp_path / "r" / png).stat().st_size > 5000
    rates = {(r["sysid"], r["message"]): r for r in rep["message_rates"]}
    for sysid in range(1, 6):
        assert rates[(sysid, "ATTITUDE")]["rate_hz"] == pytest.approx(50, rel=0.05)
        assert rates[(sysid, "ATTITUDE")]["largest_gap_s"] < 0.5
    assert rates[(255, "SET_ATTITUDE_TARGET")]["rate_hz"] == pytest.approx(250, rel=0.05)
    assert any(e["kind"] == "handover" for e in rep["events"])
    if strategy == "semi-open":
        assert rep["replans"]["count"] == len(summ["replans"]) > 0
        assert rep["replans"]["compute_ms_max"] == pytest.approx(summ["replan_compute_ms_max"])
        assert (tmp_path / "r" / "replans.png").exists()
    assert "TATD" in rep["_stdout"] and "message rates" in rep["_stdout"]


def test_identification_without_the_tick_records_reproduces_the_tatd(flights: dict[str, Path], tmp_path: Path) -> None:
    """As for a log of another station (--ignore-tick-records): the closed-loop flight's
    measurements identified from the commands and the telemetry. Every command depends on
    the measurement, so the telemetry the station used is identified at every tick; what
    remains is the tlog's 4 us time resolution in the station's advance of each sample to
    the tick time (5e-6 relative measured on a quiet machine; 1.2e-4, 29 nm on the 0.25 mm
    formation deviation, in a CI run whose log clock stepped by -2 us): 1e-4 or 1 um when every
    tick is reproduced (a wrong sample moves a figure by millimetres). On a loaded
    machine the odd tick where the station's loop stalled has no sample that reproduces its
    command (2 of 464 ticks: 4e-4 on the 0.3 mm formation deviation; 2 of 460: 1.7e-3 on the
    0.3 mm x-only TATD, CI with three test lanes on 2 cores): at most 3 such ticks, 5e-3.

    A semi-open flight's commands between re-plans do not depend on the measurement and
    cannot confirm the samples: the timing rule's figures came within 3e-6 to 2e-3 on
    quiet CI runs but 6e-3 to 7.5e-2 with three test lanes on this 2-core machine, so
    only its commands are checked (test_rerun_..._reproduces_its_commands)."""
    rep = _replay(flights["closed"] / "flight.tlog", tmp_path / "r", "--ignore-tick-records")
    summ = json.loads((flights["closed"] / "summary.json").read_text())
    assert all(v["ticks_vehicle_time"] == 0 for v in summ["measurement"]["vehicles"])
    assert rep["identification"]["source"] == "identified from the commands"
    step = summ["measurement"]["wall_clock_step_s"]  # the log's clock is the station's, whatever the wall clock did
    ident = rep["identification"]
    missed = ident["ticks_checked"] - ident["reproduced"]
    assert missed <= 3, ident
    rel, abs_m = (1e-4, 1e-6) if missed == 0 else (5e-3, 0.0)
    for key in ("tatd_3d_m", "tatd_x_m", "formation_deviation_m"):
        expected = summ["figures"][key]
        assert rep["figures"][key] == pytest.approx(expected, rel=rel, abs=abs_m), (key, step, ident)


def test_identification_gives_up_where_the_commands_stop_being_reproducible(flights: dict[str, Path]) -> None:
    """Commands that stop being reproducible part way through a closed-loop flight (here
    the logged roll of every command from the 200th burst on moved by 0.05 rad; in a loaded
    station's log, the vehicles' own clocks, which the identification does not rebuild)
    leave every later tick to the full search, one at a time (more than 6 min of CPU on a
    10-min log): the identification gives up where fewer than half of the last 50 ticks
    it searched one at a time were reproduced, and the report tells where and how many."""
    import dataclasses

    from gcs.replay.report import build_report, identify, open_replay

    rp = open_replay(flights["closed"] / "flight.tlog")
    f_bad, F = 200, rp.ts.ticks.size
    assert F > f_bad + 100
    rows = rp.ts.rows[f_bad:]
    roll = rp.cmds.roll.copy()
    roll[rows[rows >= 0]] += 0.05
    rp.cmds = dataclasses.replace(rp.cmds, roll=roll)
    assert identify(rp, use_records=False) is None
    idn = rp.attempt
    assert idn is not None and idn.abandoned
    # 26 failures in a row fill half of the last 50 (up to 3 earlier misses on a loaded machine: sooner)
    missed = idn.checked - idn.matched
    assert 26 <= missed <= 29, (idn.checked, idn.matched)
    assert idn.gave_up_searched == 50 and idn.gave_up_reproduced < 25
    assert rp.ts.ticks[f_bad + 22] <= idn.gave_up_tick <= rp.ts.ticks[f_bad + 25] + 1
    assert any(f"gave up at tick {idn.gave_up_tick}" in n and f"{missed} not" in n for n in rp.notes), rp.notes
    rep = build_report(rp)
    assert "identification" not in rep
    assert rep["identification_given_up"]["not_reproduced"] == missed
    assert rep["identification_given_up"]["gave_up_tick"] == idn.gave_up_tick


def test_report_without_identification_is_within_the_timing_tolerance(flights: dict[str, Path], tmp_path: Path) -> None:
    """With the timing rule alone (no plan): 5 % on the closed-loop flight's millimetre-size TATD."""
    rep = _replay(flights["closed"] / "flight.tlog", tmp_path / "r", "--no-identify")
    summ = json.loads((flights["closed"] / "summary.json").read_text())
    assert "identification" not in rep
    assert rep["figures"]["tatd_3d_m"] == pytest.approx(summ["figures"]["tatd_3d_m"], rel=0.05)


def test_log_without_summary_needs_the_mission(flights: dict[str, Path], tmp_path: Path) -> None:
    """A bare tlog replays with --mission (and --flight-strategy: the mission file says
    semi-open). This station's own log keeps its tick records, so the figures are the
    flight's to rounding. As another station's log (--ignore-tick-records; MAVProxy and
    QGroundControl write bare tlogs) the mission start is the first non-level command
    burst, moved back by the station's compute time when the first commands tell it
    (within 0.1 ms of summary.json's); on a loaded machine the estimate can fail (CI
    saw it), and the start is then the burst itself, 1-9 ms late (within a tick): the figures within 5 %."""
    bare = tmp_path / "bare" / "flight.tlog"
    bare.parent.mkdir()
    shutil.copy(flights["closed"] / "flight.tlog", bare)
    r = _run(["replay", str(bare), "--out", str(tmp_path / "x")])
    assert r.returncode == 2 and "--mission" in r.stderr
    summ = json.loads((flights["closed"] / "summary.json").read_text())
    mission = ("--mission", str(flights["closed"].parent / "mission.yaml"), "--flight-strategy", "closed")
    own = _replay(bare, tmp_path / "own", *mission)
    assert own["identification"]["source"] == "station tick records"
    assert own["figures"]["tatd_3d_m"] == pytest.approx(summ["figures"]["tatd_3d_m"], rel=1e-9)
    assert any("no summary.json" in n for n in own["notes"])
    rep = _replay(bare, tmp_path / "r", *mission, "--ignore-tick-records")
    src = rep["mission"]["mission_start_source"]
    assert src.startswith("first SET_ATTITUDE_TARGET burst after the level lead-in"), src
    if ", moved" in src:
        assert rep["mission"]["mission_start_unix"] == pytest.approx(summ["mission_start_unix"], abs=1e-4)
    else:
        assert 0 <= rep["mission"]["mission_start_unix"] - summ["mission_start_unix"] < 0.02  # h
    assert rep["figures"]["tatd_3d_m"] == pytest.approx(summ["figures"]["tatd_3d_m"], rel=0.05)


# -- re-run -----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "strategy,records", [("closed", True), ("semi-open", True), ("closed", False), ("semi-open", False)]
)
def test_rerun_with_the_flights_parameters_reproduces_its_commands(
    flights: dict[str, Path], tmp_path: Path, strategy: str, records: bool
) -> None:
    """The logged commands reproduced to 5e-5 rad / 5e-5 of thrust (rerun.MATCH_TOL: float32
    rounding is 1e-7, the tlog's 4 us times through the measurement advance 2e-5).

    From the station's tick records: every tick, RMS differences of 1e-7 (the wire's
    float32). Identified from the commands (--ignore-tick-records): on an unloaded
    machine every tick is too (RMS 1e-6); on this 2-core machine shared with other test
    processes the station's loop stalls now and then, and a stalled tick's measurement
    cannot always be found among the recent samples (up to 10 % of ticks seen): 90 % of
    the ticks, and an RMS difference below 2e-3 (one 20 ms sample off moves a command
    by 1e-3 to 1e-2)."""
    rep = _replay(
        flights[strategy] / "flight.tlog", tmp_path / "r", "--rerun", *(() if records else ("--ignore-tick-records",))
    )
    rr = rep["rerun"]
    assert rr["same_as_flight"] and rr["match_tol"] == 5e-5
    idn = rr["identification"]
    share, rms = (1.0, 1e-6) if records else (0.9, 2e-3)
    assert idn["reproduced"] >= share * idn["ticks_checked"] > 0
    for v in rr["vehicles"]:
        assert v["reproduced_share"] >= share, v
        assert max(v["rms"].values()) < rms, v
    if strategy == "semi-open":
        summ = json.loads((flights[strategy] / "summary.json").read_text())
        assert [(e["measured_tick"], e["switch_tick"]) for e in rr["replans"]] == [
            (e["measured_tick"], e["switch_tick"]) for e in summ["replans"]
        ]
    assert (tmp_path / "r" / "rerun_drone1.png").exists()


def test_rerun_with_another_Ts_gives_other_commands(flights: dict[str, Path], tmp_path: Path) -> None:
    """Ts 1 s instead of 2 s: identical until the first re-plan the flight did not make
    (measured at 1 s), different after it (by more than 1e-3). The mock flies the
    planner's own model exactly, so a drone whose prediction error stays small may never
    move by 1e-3 (None): most drones must, and none before 1 s."""
    rep = _replay(flights["semi-open"] / "flight.tlog", tmp_path / "r", "--rerun", "--Ts", "1.0")
    rr = rep["rerun"]
    assert not rr["same_as_flight"] and rr["parameters"]["Ts_s"] == 1.0
    assert rr["replans"][0]["measured_tick"] == pytest.approx(50, abs=1)
    first = [v["first_divergence_s"] for v in rr["vehicles"]]
    assert all(t is None or t > 1.0 for t in first), first  # the same commands until then
    diverged = [t for t in first if t is not None]
    assert len(diverged) >= 3 and min(diverged) < 1.3, first  # the new re-plan at 1 s changes them at once
    for v in rr["vehicles"]:
        if v["first_divergence_s"] is not None:
            assert max(v["max"]["roll"], v["max"]["pitch"], v["max"]["thrust"]) > 1e-3, v
            assert v["reproduced_share"] < 0.99
    assert "re-run (semi-open, Ts 1 s)" in rep["_stdout"]


def test_rerun_with_other_weights_diverges_at_once(flights: dict[str, Path], tmp_path: Path) -> None:
    """Closed loop with R = 50 for every drone: the commands differ from the first tick."""
    rep = _replay(flights["closed"] / "flight.tlog", tmp_path / "r", "--rerun", "--set", "team.R=[50,50,50,50,50]")
    rr = rep["rerun"]
    assert rr["parameters"]["updates"] == {"team": {"R": [50, 50, 50, 50, 50]}}
    for v in rr["vehicles"]:
        assert v["first_divergence_s"] is not None and v["first_divergence_s"] < 0.1
        assert max(v["max"].values()) > 1e-3


# -- broadcast --------------------------------------------------------------------------------------
def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_broadcast_streams_the_vehicles_at_ten_times_speed(flights: dict[str, Path]) -> None:
    """A pymavlink listener receives the vehicles' HEARTBEAT and ATTITUDE (sysids 1-5, not
    the station's 255) and 4 s of log arrive in about 0.4 s."""
    tlog = flights["closed"] / "flight.tlog"
    port = _free_udp_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "gcs",
            "replay",
            str(tlog),
            "--broadcast",
            f"udpout:127.0.0.1:{port}",
            "--speed",
            "10",
            "--start",
            "12",
            "--duration",
            "4",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    got: dict[tuple[int, str], list[float]] = {}
    deadline = time.monotonic() + 30
    last = None
    try:
        while time.monotonic() < deadline:
            m = conn.recv_match(blocking=True, timeout=0.5)
            if m is None:
                if last is not None and time.monotonic() - last > 1.5:
                    break
                continue
            last = time.monotonic()
            got.setdefault((m.get_srcSystem(), m.get_type()), []).append(last)
    finally:
        _out, err = proc.communicate(timeout=30)
        conn.close()
    assert proc.returncode == 0, err
    sysids = {s for s, _ in got}
    assert sysids == {1, 2, 3, 4, 5}
    for s in range(1, 6):
        assert len(got[(s, "HEARTBEAT")]) >= 3
        att = got[(s, "ATTITUDE")]
        assert len(att) == pytest.approx(200, rel=0.1)  # 4 s at 50 Hz
        assert att[-1] - att[0] == pytest.approx(0.4, abs=0.2)
    assert "SET_ATTITUDE_TARGET" not in {t for _, t in got}


# -- damaged logs -------------------------------------------------------------------------------------
def _records(scan) -> list[tuple[bytes, bytes]]:
    """(8-byte time, packet) of every valid record."""
    d, off = scan.data, np.append(scan.offsets, len(scan.data))
    out = []
    tab = scan.table()
    for i in range(scan.n_records):
        out.append((d[off[i] : off[i] + 8], tab.packet(i)))
    return out


def test_log_cut_mid_packet(flights: dict[str, Path], tmp_path: Path) -> None:
    """Everything before the cut is replayed; the cut record is reported with its offset."""
    src = flights["closed"] / "flight.tlog"
    data = src.read_bytes()
    full = scan_bytes(data)
    i = int(full.n_records * 0.6)
    cut = int(full.offsets[i]) + 8 + 7  # inside the packet's header
    d = tmp_path / "cut"
    d.mkdir()
    (d / "flight.tlog").write_bytes(data[:cut])
    shutil.copy(flights["closed"] / "summary.json", d / "summary.json")
    sc = scan_tlog(d / "flight.tlog")
    assert sc.n_records == i
    assert [(r.offset, r.length, r.reason) for r in sc.skipped] == [(int(full.offsets[i]), 15, "truncated")]
    assert _records(sc) == _records(full)[:i]
    rep = _replay(d / "flight.tlog", tmp_path / "r", "--no-identify")
    assert rep["log"]["skipped"] == [
        {
            "offset": int(full.offsets[i]),
            "length": 15,
            "reason": "truncated",
            "after_time_s": pytest.approx(rep["log"]["skipped"][0]["after_time_s"]),
        }
    ]
    assert 0 < rep["figures"]["ticks_flown"] < json.loads((d / "summary.json").read_text())["figures"]["ticks_flown"]
    assert "15 bytes at offset" in rep["_stdout"]


def test_log_with_random_bytes_inserted(flights: dict[str, Path], tmp_path: Path) -> None:
    """Random bytes inserted between records and inside records: every intact record is
    recovered, exactly the hit records are lost, and each damaged region is reported at
    its offset in the damaged file."""
    src = flights["closed"] / "flight.tlog"
    data = src.read_bytes()
    full = scan_bytes(data)
    recs = _records(full)
    rng = np.random.default_rng(7)
    picks = sorted(rng.choice(np.arange(100, full.n_records - 100), 12, replace=False))
    out, pos, expected_regions, lost = [], 0, [], set()
    shift = 0
    for n, i in enumerate(picks):
        start = int(full.offsets[i])
        inside = n % 2 == 1
        at = start + (8 + 5 if inside else 0)  # odd picks: inside the record's packet
        junk = rng.integers(0, 256, int(rng.integers(5, 60)), dtype=np.uint8).tobytes()
        junk = junk.replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00")
        out.append(data[pos:at])
        out.append(junk)
        pos = at
        if inside:
            lost.add(i)
            expected_regions.append((start + shift, len(junk) + (int(full.offsets[i + 1]) - start)))
        else:
            expected_regions.append((start + shift, len(junk)))
        shift += len(junk)
    out.append(data[pos:])
    damaged = b"".join(out)
    sc = scan_bytes(damaged)
    assert _records(sc) == [r for j, r in enumerate(recs) if j not in lost]
    assert [(r.offset, r.length) for r in sc.skipped] == expected_regions
    assert all(r.reason == "corrupt" for r in sc.skipped)
    d = tmp_path / "junk"
    d.mkdir()
    (d / "flight.tlog").write_bytes(damaged)
    shutil.copy(flights["closed"] / "summary.json", d / "summary.json")
    rep = _replay(d / "flight.tlog", tmp_path / "r")
    assert len(rep["log"]["skipped"]) == 12 and rep["log"]["records"] == full.n_records - len(lost)
    summ = json.loads((d / "summary.json").read_text())
    assert rep["figures"]["tatd_3d_m"] == pytest.approx(summ["figures"]["tatd_3d_m"], rel=1e-3)


def test_flipped_byte_and_unknown_system(flights: dict[str, Path], tmp_path: Path) -> None:
    """A corrupted byte loses only its record; packets from an unknown system are counted
    and reported, and change nothing in the figures."""
    src = flights["closed"] / "flight.tlog"
    data = bytearray(src.read_bytes())
    full = scan_bytes(bytes(data))
    i = full.n_records // 2
    data[int(full.offsets[i]) + 8 + 11] ^= 0x5A  # a payload byte: the CRC no longer matches
    mav = mavlink.MAVLink(None, srcSystem=77, srcComponent=1)
    t_ins = full.table().time[i + 10]
    extra = b""
    for k in range(30):
        msg = mav.heartbeat_encode(2, 12, 0, 0, 4) if k % 3 == 0 else mav.attitude_encode(k, 0.5, 0.5, 1.0, 0, 0, 0)
        extra += (int((t_ins + 1e-4 * k) * 1e6) & ~3).to_bytes(8, "big") + bytes(msg.pack(mav))
    at = int(full.offsets[i + 10])
    damaged = bytes(data[:at]) + extra + bytes(data[at:])
    sc = scan_bytes(damaged)
    assert sc.n_records == full.n_records - 1 + 30
    assert [(r.offset, r.reason) for r in sc.skipped] == [(int(full.offsets[i]), "corrupt")]
    d = tmp_path / "other"
    d.mkdir()
    (d / "flight.tlog").write_bytes(damaged)
    shutil.copy(flights["closed"] / "summary.json", d / "summary.json")
    rep = _replay(d / "flight.tlog", tmp_path / "r")
    assert rep["log"]["unknown_systems"] == [
        {
            "sysid": 77,
            "count": 30,
            "first_message": "HEARTBEAT",
            "first_offset": at,
            "last_offset": pytest.approx(at, abs=2000),
        }
    ]
    assert "unknown system 77: 30 packets" in rep["_stdout"]
    summ = json.loads((d / "summary.json").read_text())
    assert rep["figures"]["tatd_3d_m"] == pytest.approx(summ["figures"]["tatd_3d_m"], rel=1e-3)


def test_report_plots_on_two_processes_and_the_parent_redraws_a_failed_child(tmp_path: Path) -> None:
    """write_report's plots: the child's files are written by the child; a drawing that fails
    in the child (here: one that refuses to run outside the parent) is drawn by the parent."""
    parent_pid = os.getpid()

    def write(p: Path) -> Path:
        p.write_text(str(os.getpid()))
        return p

    def parent_only(p: Path) -> Path:
        if os.getpid() != parent_pid:
            raise RuntimeError("not in the parent")
        return write(p)

    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    files = draw_on_two_processes([("a", a, write)], [("b", b, write)])
    assert files == {"a": a, "b": b}
    assert a.read_text() == str(parent_pid) and b.read_text() != str(parent_pid)  # b drawn by the child
    c = tmp_path / "c.txt"
    files = draw_on_two_processes([], [("b", b, write), ("c", c, parent_only)])
    assert files["c"] == c and c.read_text() == str(parent_pid)  # the child failed on c: redrawn here


def _write_pid(tag: str, p: Path) -> Path:
    """A picklable drawing for the plot server: writes its process id and ``tag``."""
    p.write_text(f"{os.getpid()} {tag}")
    return p


def _fail_outside(parent_pid: int, p: Path) -> Path:
    """A drawing that only works in the process ``parent_pid``."""
    if os.getpid() != parent_pid:
        raise RuntimeError("not in the parent")
    return _write_pid("parent", p)


def test_plot_server_forked_early_draws_the_jobs_on_two_processes(tmp_path: Path) -> None:
    """The plot server of gcs replay (forked before the log is read, matplotlib imported
    there): the jobs it is sent are drawn by two processes other than this one; a server
    that fails a job, or that gets a job it cannot unpickle, leaves every plot to the caller."""
    me = os.getpid()
    srv = PlotServer.start(preload=("gcs.sim.plots",))
    assert srv is not None
    jobs = [(k, tmp_path / f"{k}.txt", _write_pid, (k,)) for k in "abcd"]
    assert srv.draw(jobs)
    pids = {int((tmp_path / f"{k}.txt").read_text().split()[0]) for k in "abcd"}
    assert len(pids) == 2 and me not in pids  # the server and its own child
    assert srv.pid in pids
    srv = PlotServer.start(preload=())
    assert srv is not None
    bad = [("e", tmp_path / "e.txt", _fail_outside, (me,))]
    assert not srv.draw(bad)  # the server failed it: the caller draws
    assert run_jobs(bad) == {"e": tmp_path / "e.txt"} and (tmp_path / "e.txt").read_text() == f"{me} parent"
    srv = PlotServer.start(preload=())
    assert srv is not None
    assert not srv.draw([("f", tmp_path / "f.txt", lambda p: p, ())])  # a lambda does not pickle
    srv.close()  # closing twice is harmless


def test_replay_report_parent_does_not_import_matplotlib(flights: dict[str, Path], tmp_path: Path) -> None:
    """gcs replay's report is drawn by its plot server: the command's own process never
    imports matplotlib (half a second off its critical path), and every plot is there."""
    code = (
        "import sys, runpy\n"
        "sys.argv = ['gcs', 'replay', sys.argv[1], '--out', sys.argv[2]]\n"
        "try:\n"
        "    runpy.run_module('gcs', run_name='__main__')\n"
        "except SystemExit:\n"
        "    pass\n"
        "print('MPL', 'matplotlib' in sys.modules)\n"
    )
    out = tmp_path / "r"
    r = subprocess.run(
        [sys.executable, "-c", code, str(flights["closed"] / "flight.tlog"), str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "MPL False" in r.stdout, r.stdout[-2000:]
    for f in ("saturation.png", "xy_paths.png", "drone1_x.png", "drone1_x_start.png", "formation_error.png"):
        assert (out / f).stat().st_size > 10_000, f
