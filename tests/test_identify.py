"""`gcs identify`: the fits on synthetic data from the exact discretized model (against
scipy's expm and least_squares as independent references), the mission block against
the schema, the CLI's errors, and flights on the mock: its configured constants and an
injected link delay recovered from the log."""

from __future__ import annotations

import math
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from pymavlink.dialects.v20 import common as mavlink2
from scipy.optimize import least_squares

from gcs.identification.excite import excitation_mission, path_duration_s
from gcs.identification.fit import cumulative_hold, fit_heading, fit_lag, fit_thrust, simulate_lag
from gcs.identification.report import identification_block, merge_into_mission
from gcs.identification.vehicle import VehicleIdentification
from gcs.lq import zoh
from gcs.mission import Mission, _validate, load_mission

ROOT = Path(__file__).resolve().parents[1]
WAYPOINTS = ROOT / "missions" / "waypoints.yaml"


def _steps(rng: np.random.Generator, n: int, hold: int, std: float) -> np.ndarray:
    """Random steps of ``hold`` samples each."""
    return np.repeat(rng.normal(0.0, std, n // hold + 1), hold)[:n]


def _synthetic_lag(a: float, delay: float, noise: float, seed: int = 0, T: float = 20.0):
    """Commands at 50 Hz (steps every 0.3 s) and the response at 50 Hz with jittered
    sample times, from the exact ZOH discretization of the lag (state-space expm)."""
    rng = np.random.default_rng(seed)
    tc = np.arange(0.0, T, 0.02)
    u = _steps(rng, tc.size, 15, math.radians(3))
    # fine exact simulation on a 1 ms grid with expm of the lag's state space
    dt = 1e-3
    Ad, Bd = zoh(np.array([[-a]]), np.array([[a]]), dt)
    tf = np.arange(0.0, T, dt)
    uf = u[np.maximum(np.searchsorted(tc + delay, tf + 1e-12, side="right") - 1, 0)]
    x = np.empty(tf.size)
    xk = 0.0
    for k in range(tf.size):
        x[k] = xk
        xk = Ad[0, 0] * xk + Bd[0, 0] * uf[k]
    idx = np.arange(0, tf.size, 20) + rng.integers(0, 5, tf.size // 20 + 1)[: tf[::20].size]
    idx = np.unique(np.minimum(idx, tf.size - 1))
    return tc, u, tf[idx], x[idx] + rng.normal(0.0, noise, idx.size)


def test_simulate_lag_is_the_exact_discretization():
    """simulate_lag on the output grid equals the expm reference on a fine grid whose
    knots include every (delayed) command change: exact, not a finite difference."""
    tc, u, t_out, y = _synthetic_lag(8.0, 0.037, 0.0)
    sim = simulate_lag(tc, u, t_out, 8.0, 0.037, float(y[0]))
    # the reference grid (1 ms) puts command changes on ms knots: 0.037 + 0.02 k is one
    assert np.max(np.abs(sim - y)) < 1e-9


@pytest.mark.parametrize("a,delay", [(8.0, 0.037), (25.0, 0.012), (4.0, 0.15)])
def test_lag_fit_recovers_synthetic_constants(a, delay):
    """With 0.05 deg of noise: a within 2 %, the delay within 2 ms, both inside their 95 % intervals
    (or within 3 standard errors: the interval is a statistical statement)."""
    tc, u, t_out, y = _synthetic_lag(a, delay, math.radians(0.05), seed=3)
    f = fit_lag(tc, u, t_out, y)
    assert f.a.identified and f.delay.identified
    assert abs(f.a.value - a) / a < 0.02
    assert abs(f.delay.value - delay) < 2e-3
    lo, hi = f.a.ci95
    half = (hi - lo) / 2
    assert abs(f.a.value - a) < 1.6 * half  # ~3 sigma
    assert f.vaf > 0.99
    assert f.rms == pytest.approx(math.radians(0.05), rel=0.2)


def test_lag_fit_agrees_with_scipy_least_squares():
    """scipy.optimize.least_squares (trust region, from a start 40 % and 20 ms off) on
    the same exact simulation residual finds the same optimum: a to 0.1 %, the delay to
    0.1 ms, and our SSE is not larger than its."""
    tc, u, t_out, y = _synthetic_lag(12.0, 0.045, math.radians(0.1), seed=7)
    f = fit_lag(tc, u, t_out, y)

    def resid(p):
        return y - simulate_lag(tc, u, t_out, p[0], p[1], float(y[0]))

    ref = least_squares(
        resid,
        x0=[12.0 * 1.4, 0.065],
        bounds=([0.1, 0.0], [200.0, 0.5]),
        diff_step=1e-6,
        x_scale=[10.0, 0.01],
        xtol=1e-12,
        ftol=1e-14,
    )
    assert f.a.value == pytest.approx(ref.x[0], rel=1e-3)
    assert f.delay.value == pytest.approx(ref.x[1], abs=1e-4)
    ours = resid([f.a.value, f.delay.value])
    assert float(ours @ ours) <= 2 * ref.cost * (1 + 1e-6)
    # the interval is at least the covariance one from scipy's Jacobian (the batch-means
    # interval may widen it) and holds the truth
    J = ref.jac
    s2 = 2 * ref.cost / (y.size - 2)
    sd_a = math.sqrt(s2 * np.linalg.inv(J.T @ J)[0, 0])
    half = (f.a.ci95[1] - f.a.ci95[0]) / 2
    assert 0.97 * 1.96 * sd_a <= half < 5 * 1.96 * sd_a
    assert f.a.ci95[0] < 12.0 < f.a.ci95[1]


def test_heading_fit_recovers_rate_loop_and_gain():
    """The yaw-rate loop behind a heading P gain, integrated finely (0.5 ms Euler on the
    heading, exact on the rate): a_r and K within 2 %, the delay within 3 ms."""
    rng = np.random.default_rng(11)
    tc = np.arange(0.0, 20.0, 0.02)
    psi_d = np.cumsum(_steps(rng, tc.size, 50, 0.02)) * 0.3
    a_r, K, delay = 4.0, 3.0, 0.03
    dt = 5e-4
    tf = np.arange(0.0, 20.0, dt)
    j = np.maximum(np.searchsorted(tc + delay, tf, side="right") - 1, 0)
    psi = r = 0.0
    P, R = np.empty(tf.size), np.empty(tf.size)
    E = math.exp(-a_r * dt)
    for k in range(tf.size):
        P[k], R[k] = psi, r
        rd = K * (psi_d[j[k]] - psi)
        r_new = rd + (r - rd) * E
        psi += 0.5 * (r + r_new) * dt
        r = r_new
    idx = np.arange(0, tf.size, 40)
    f = fit_heading(tc, psi_d, tf[idx], P[idx], R[idx])
    assert f.a.value == pytest.approx(a_r, rel=0.02)
    assert f.gain.value == pytest.approx(K, rel=0.02)
    assert abs(f.delay.value - delay) < 3e-3
    assert f.vaf > 0.999


def test_thrust_fit_recovers_map_and_agrees_with_scipy():
    """vz from the exactly integrated thrust map with 2 mm/s of velocity noise: hover
    to 0.002, slope within 3 %, delay within 5 ms; scipy's least_squares over
    (slope, hover, delay) finds the same point."""
    rng = np.random.default_rng(5)
    tc = np.arange(0.0, 20.0, 0.02)
    thrust = 0.37 + _steps(rng, tc.size, 20, 0.01)
    tv = np.arange(0.013, 20.0, 0.02)
    slope, hover, delay = 22.0, 0.37, 0.04
    vz = slope * cumulative_hold(tc + delay, thrust, tv) - slope * hover * (tv - tv[0])
    vz = vz + rng.normal(0.0, 0.002, tv.size)
    f = fit_thrust(tc, thrust, tv, vz)
    assert f.hover.value == pytest.approx(hover, abs=0.002)
    assert f.slope.value == pytest.approx(slope, rel=0.03)
    assert abs(f.delay.value - delay) < 5e-3

    def resid(p):
        F = cumulative_hold(tc + p[2], thrust, tv)
        return np.diff(vz) - (p[0] * np.diff(F) - p[0] * p[1] * np.diff(tv))

    ref = least_squares(
        resid,
        x0=[15.0, 0.4, 0.02],
        bounds=([1.0, 0.05, 0.0], [100.0, 0.95, 0.5]),
        x_scale=[10.0, 0.1, 0.01],
        diff_step=1e-7,
    )
    assert f.slope.value == pytest.approx(ref.x[0], rel=2e-3)
    assert f.hover.value == pytest.approx(ref.x[1], abs=2e-4)
    assert f.delay.value == pytest.approx(ref.x[2], abs=5e-4)


def test_unexcited_parameters_are_reported_not_invented():
    """A constant command gives no value, with the reason; a response that does not
    follow the command (pure noise) fails the fit-quality check."""
    rng = np.random.default_rng(2)
    tc = np.arange(0.0, 10.0, 0.02)
    t_out = tc + 0.007
    f = fit_lag(tc, np.full(tc.size, 0.01), t_out, rng.normal(0, 1e-3, tc.size))
    assert f.a.value is None and "varies by only" in f.a.reason
    assert f.delay.value is None
    u = _steps(rng, tc.size, 15, 0.05)
    g = fit_lag(tc, u, t_out, rng.normal(0, 0.05, tc.size))
    assert g.a.value is None and g.a.reason
    h = fit_thrust(tc, np.full(tc.size, 0.5), t_out, rng.normal(0, 1e-3, tc.size))
    assert h.hover.value is None and h.slope.value is None and "thrust varies by only" in h.hover.reason


def _fake_identification(sysid: int, a_theta: float, slope: float) -> VehicleIdentification:
    tc, u, t_out, y = _synthetic_lag(a_theta, 0.02, 1e-4, seed=sysid)
    pitch = fit_lag(tc, u, t_out, y, names=("a_theta", "delay", "gain"))
    roll = fit_lag(tc, u, t_out, y, names=("a_phi", "delay", "gain"))
    rng = np.random.default_rng(sysid)
    th = 0.4 + _steps(rng, tc.size, 20, 0.01)
    tv = np.arange(0.01, 20.0, 0.02)
    vz = slope * cumulative_hold(tc, th, tv) - slope * 0.4 * (tv - tv[0]) + rng.normal(0, 1e-3, tv.size)
    thrust = fit_thrust(tc, th, tv, vz)
    heading = fit_lag(tc, u * 0.0, t_out, y * 0.0, free_gain=True, names=("a_r", "delay", "yaw_gain"))
    return VehicleIdentification(sysid, pitch, roll, heading, thrust, 0.0, 20.0, "timesync", True)


def test_block_validates_against_the_mission_schema(tmp_path):
    """The YAML block merged into waypoints.yaml loads as a mission; the team median goes
    to vehicle_defaults, the vehicle that differs gets its own entry, a_r (unexcited)
    keeps the mission's value."""
    res = [_fake_identification(1, 8.0, 20.0), _fake_identification(2, 8.2, 20.0), _fake_identification(3, 12.0, 20.0)]
    block = identification_block(
        res, {1: 1, 2: 2, 3: 3}, base={"model": {"a_r": 5.0, "mass": 0.027}}, tilt_compensation=True
    )
    assert block["vehicle_defaults"]["model"]["a_theta"] == pytest.approx(8.2, rel=0.02)
    assert block["vehicle_defaults"]["model"]["a_r"] == 5.0  # not identified: the base's kept
    assert block["vehicle_defaults"]["model"]["delay_s"] == pytest.approx(0.02, abs=2e-3)
    assert [v["id"] for v in block["vehicles"]] == [3]
    assert block["vehicles"][0]["model"]["a_r"] == 5.0 and block["vehicles"][0]["model"]["mass"] == 0.027
    assert block["vehicles"][0]["model"]["a_theta"] == pytest.approx(12.0, rel=0.02)
    text = yaml.safe_dump(block)
    data = yaml.safe_load(WAYPOINTS.read_text())
    merged = merge_into_mission(data, yaml.safe_load(text))
    m = _validate(merged, "merged")
    models = Mission(m).vehicle_models()
    assert models[0].a_theta == pytest.approx(8.2, rel=0.02) and models[2].a_theta == pytest.approx(12.0, rel=0.02)
    assert models[0].a_r == 5.0 and models[2].a_r == 5.0  # the mission's value kept
    assert Mission(m).vehicle_delays()[0] == pytest.approx(0.02, abs=2e-3)
    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump(merged))
    assert load_mission(path).n == 5


def test_excitation_mission_is_short_safe_and_the_same_team():
    """Same vehicles, homes, origin and team; a path under 20 s whose lowest drone stays
    >= 1 m up; the heading turned by 20 degrees."""
    m = load_mission(WAYPOINTS)
    e = excitation_mission(m)
    assert [v.model_dump() for v in e.vehicles()] == [v.model_dump() for v in m.vehicles()]
    assert e.spec.origin == m.spec.origin and e.spec.team.offsets == m.spec.team.offsets
    assert e.spec.team.edges == m.spec.team.edges and e.spec.team.alpha == m.spec.team.alpha
    assert e.spec.path.waypoints[0][:2] == m.spec.path.waypoints[0][:2]  # lifted at most
    assert m.spec.path.waypoints[0][2] <= e.spec.path.waypoints[0][2] <= m.spec.path.waypoints[0][2] + 0.5
    assert path_duration_s(e) < 20.0
    low = min(p[2] for p in e.spec.path.waypoints) + min(o[2] for o in e.spec.team.offsets)
    assert low >= 1.0 - 1e-9
    assert e.spec.path.heading_deg == pytest.approx(m.spec.path.heading_deg + 20.0)


# -- CLI ----------------------------------------------------------------------------------------


def _gcs(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs", *args], cwd=cwd, capture_output=True, text=True, timeout=120)


def _heartbeat_tlog(path: Path) -> Path:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    with path.open("wb") as fh:
        for k in range(20):
            msg = mav.heartbeat_encode(2, 12, 0, 0, 4)
            fh.write(struct.pack(">Q", int((1.8e9 + 0.1 * k) * 1e6)) + msg.pack(mav))
    return path


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["garbage", "missing", "no-commands"])
def test_cli_bad_input_exits_2_with_a_message(tmp_path, kind):
    if kind == "garbage":
        f = tmp_path / "bad.tlog"
        f.write_bytes(b"this is not a tlog at all" * 40)
        needle = "not a tlog"
    elif kind == "missing":
        f = tmp_path / "nope.tlog"
        needle = "no such file"
    else:
        f = _heartbeat_tlog(tmp_path / "hb.tlog")
        needle = "no SET_ATTITUDE_TARGET"
    p = _gcs("identify", str(f), cwd=tmp_path)
    assert p.returncode == 2, p.stdout + p.stderr
    assert needle in p.stderr and str(f.name) in p.stderr
    assert "Traceback" not in p.stderr


# -- flights ---------------------------------------------------------------------------------

MOCK_MODEL = {"a_theta": 7.0, "a_phi": 13.0, "a_r": 4.0, "mass": 0.027}
MOCK_THRUST = {"hover": 0.42, "slope": 20.0}


def _mission(tmp: Path, name: str = "m.yaml") -> Path:
    """waypoints.yaml cut to its first three drones (a leader and its two wing men): fewer
    processes, so the setpoints reach the mocks on time on a loaded 2-core machine (the
    fit sees the station's send times; late arrivals in bursts look like a slower loop)."""
    base = load_mission(WAYPOINTS).spec
    m = load_mission(WAYPOINTS).with_updates(
        {
            "vehicle_defaults": {"model": MOCK_MODEL, "thrust": MOCK_THRUST},
            "vehicles": [v.model_dump(mode="json", exclude_none=True) for v in base.vehicles[:3]],
            "team": {
                "alpha": [0.4, 0.3, 0.3],
                "R": [1, 1, 1],
                "edges": [[1, 2], [1, 3]],
                "offsets": [list(o) for o in base.team.offsets[:3]],
            },
            "initial_states": None,
            # CI shares 2 cores between two flights and their mocks
            "failsafe": {"link_timeout_s": 3.0},
        }
    )
    p = tmp / name
    p.write_text(yaml.safe_dump(m.spec.model_dump(mode="json", exclude_none=True), sort_keys=False))
    return p


def _finished(p: subprocess.CompletedProcess, weak: tuple[str, ...] = ()) -> None:
    """The run flew and identified: exit 0, or 2 naming what one vehicle's log could not
    determine (a flight on a loaded 2-core machine now and then has a vehicle whose
    setpoints arrived late in bursts; the team medians below must still be right).
    Parameters in ``weak`` may be not identifiable on any vehicle (SITL's a_r rests on
    one heading step)."""
    import re

    out = (p.stdout + p.stderr)[-4000:]
    assert p.returncode in (0, 2), out
    assert "Traceback" not in p.stderr, out
    if p.returncode == 2:
        assert "not identifiable" in p.stderr, out
        missing = re.findall(r"\n  vehicle \d+: (\w+) \(", p.stderr)
        assert len([m for m in missing if m not in weak]) <= 2, out


def _identified(out: Path) -> dict:
    block = yaml.safe_load((out / "model.yaml").read_text())
    return {**block["vehicle_defaults"]["model"], **block["vehicle_defaults"]["thrust"]}


@pytest.mark.slow
@pytest.mark.xdist_group("flights-1")
def test_identify_fly_dry_run_recovers_the_mock_constants(tmp_path):
    """`gcs identify --fly MISSION --dry-run` on mocks flying non-default constants
    (a_theta 7, a_phi 13, a_r 4, hover 0.42, slope 20): every team median within 5 %,
    the block and the merged mission valid, a plot per vehicle."""
    mission = _mission(tmp_path)
    out = tmp_path / "id"
    p = _gcs("identify", "--fly", str(mission), "--dry-run", "--out", str(out), cwd=tmp_path)
    _finished(p)
    got = _identified(out)
    print("identified", got)
    for k, v in {**MOCK_MODEL, **MOCK_THRUST}.items():
        assert got[k] == pytest.approx(v, rel=0.05), (k, got[k], p.stdout[-3000:])
    assert load_mission(out / "mission-identified.yaml").vehicle_models()[0].a_phi == pytest.approx(13.0, rel=0.05)
    assert len(list(out.glob("identify-vehicle*.png"))) == 3
    assert (out / "excitation.yaml").is_file() and (out / "flight" / "flight.tlog").is_file()
    # the flight stayed short and well inside the protection (45 degrees)
    summ = yaml.safe_load((out / "flight" / "summary.json").read_text())
    assert summ["command_ticks"]["ticks"] / 50.0 < 40.0
    from gcs.mavlink.frames import quaternion_to_euler
    from gcs.replay.decode import load_log

    sat = load_log(str(out / "flight" / "flight.tlog")).series("SET_ATTITUDE_TARGET")
    roll, pitch, _ = quaternion_to_euler(sat["q"].astype(float).reshape(-1, 4))
    tilt = np.degrees(np.max(np.abs(np.concatenate([roll, pitch]))))
    print(f"largest tilt command {tilt:.1f} deg")
    assert tilt < 25.0


@pytest.mark.slow
@pytest.mark.xdist_group("flights-1")
def test_identify_recovers_an_injected_link_delay(tmp_path):
    """Mocks started here with 40 ms of latency on every packet each way, flown as real
    vehicles through `gcs identify --fly` (no dry run): the command-to-response dead
    time on the TIMESYNC-mapped clock is the uplink's 40 ms within 6 ms, and a_theta is
    still within 5 %."""
    from gcs.station.dryrun import mock_vehicles, start_dry_run

    latency = 40.0
    base = load_mission(_mission(tmp_path, "base.yaml"))
    mocks = start_dry_run(base, extra={"latency_ms": latency})
    try:
        data = base.spec.model_dump(mode="json", exclude_none=True)
        data["vehicles"] = mock_vehicles(base, mocks.connections)
        mission = tmp_path / "real.yaml"
        mission.write_text(yaml.safe_dump(data, sort_keys=False))
        out = tmp_path / "id"
        p = _gcs("identify", "--fly", str(mission), "--out", str(out), cwd=tmp_path)
    finally:
        mocks.stop()
    _finished(p)
    delays = [
        float(line.split("delay")[1].split("[")[0].strip().split()[0])
        for line in p.stdout.splitlines()
        if line.strip().startswith("pitch") and "delay" in line
    ]
    assert len(delays) >= 2, p.stdout[-3000:]
    print(f"injected {latency} ms, fitted pitch delays {delays} ms")
    assert np.median(delays) == pytest.approx(latency, abs=6.0), delays
    assert _identified(out)["a_theta"] == pytest.approx(MOCK_MODEL["a_theta"], rel=0.05)


def test_take_sitl_splits_the_passthrough():
    from gcs.cli.identify import _take_sitl

    assert _take_sitl(("--sitl", "/x/arducopter", "--Ts", "1")) == ("/x/arducopter", ("--Ts", "1"))
    assert _take_sitl(("--sitl=/y", "--no-land")) == ("/y", ("--no-land",))
    assert _take_sitl(("--sitl", "--no-land")) == ("", ("--no-land",))
    assert _take_sitl(("--no-land",)) == (None, ("--no-land",))


def test_clock_map_follows_drift_and_a_jump(tmp_path):
    """A vehicle clock 200 ppm slow that jumps 50 ms back at t = 30 s (a simulator that
    fell behind), TIMESYNC every 0.5 s with 1..9 ms round trips, samples arriving 3 ms
    after they were taken: every sample mapped to its true station time within 3 ms
    (half the best round trip of a stretch, plus time_boot_ms' millisecond), the
    median within 1 ms; one offset for the whole log would be 50 ms off on one side."""
    from gcs.identification.logdata import clock_map
    from gcs.replay.decode import load_log

    rng = np.random.default_rng(4)
    t0 = 1.8e9
    gcs_mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    veh = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)

    def vclock(t: float) -> float:  # vehicle seconds at station time t (s from t0)
        return 10.0 + t * (1 - 2e-4) - (0.05 if t >= 30.0 else 0.0)

    recs: list[tuple[float, bytes]] = []
    for k in range(120):
        t1 = 0.5 * k
        up, down = rng.uniform(0.0005, 0.0045, 2)
        ts1 = int((t0 + t1) * 1e9)
        recs.append((t1, gcs_mav.timesync_encode(0, ts1).pack(gcs_mav)))
        recs.append((t1 + up + down, veh.timesync_encode(int(vclock(t1 + up) * 1e9), ts1).pack(veh)))
    truth = np.arange(0.0, 60.0, 0.02)
    for t in truth:
        recs.append((t + 0.003, veh.attitude_encode(int(vclock(t) * 1000), 0, 0, 0, 0, 0, 0).pack(veh)))
    recs.sort(key=lambda r: r[0])
    path = tmp_path / "clock.tlog"
    with path.open("wb") as fh:
        for t, b in recs:
            fh.write(struct.pack(">Q", int((t0 + t) * 1e6)) + b)
    att = load_log(str(path)).series("ATTITUDE")
    mapped, how = clock_map(load_log(str(path)), 1, att["time_boot_ms"].astype(np.int64), att.time)
    assert how == "timesync"
    err = mapped - (t0 + truth)
    assert np.max(np.abs(err)) < 3e-3
    assert np.median(np.abs(err)) < 1e-3
    assert np.all(mapped <= att.time + 1e-9)
