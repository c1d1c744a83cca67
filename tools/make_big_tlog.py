#!/usr/bin/env python
"""Synthesize a long, realistic multi-vehicle flight log for ``gcs replay`` (issue 4). Not a test.

    python tools/make_big_tlog.py [--out runs/bigtlog] [--loops 16] [--telemetry-hz 125]
                                  [--bench 3] [--compare-mavutil]

Writes OUT/flight.tlog, OUT/summary.json and OUT/mission.yaml: a 5-vehicle flight of
``--loops`` laps of missions/waypoints.yaml's path (16 laps: 10 minutes) in closed
loop, as the station would have logged it:

* every vehicle streams real pymavlink-encoded MAVLink 2 packets -- ATTITUDE,
  LOCAL_POSITION_NED and GLOBAL_POSITION_INT at ``--telemetry-hz``, ATTITUDE_TARGET at
  50 Hz, EXTENDED_SYS_STATE 5 Hz, NAMED_VALUE_INT 2 Hz, HEARTBEAT (PX4, OFFBOARD,
  armed) and SYS_STATUS 1 Hz, GPS_GLOBAL_ORIGIN once -- each vehicle at its own phase,
  received 0.3-0.8 ms after it was sent;
* the station sends HEARTBEAT at 1 Hz and SET_ATTITUDE_TARGET to every vehicle at the
  command rate: 1.5 s of level lead-in, then the mission. Its commands are the real
  controller's (:func:`gcs.planning.build_plan`, closed loop) computed from what it
  measured: the latest telemetry received before each tick, as float32 on the wire,
  converted by :class:`gcs.mavlink.telemetry.VehicleTelemetry` exactly as in flight
  and advanced from its arrival to the tick time with the last command (the station's
  ``FleetVehicle.state_now``), turned into attitude and thrust by
  :func:`gcs.mavlink.frames.build_attitude_command` with the heading demand
  integrated as the station does, sent 1 ms after the tick;
* the vehicles fly the exact discrete plant (:class:`gcs.plant.DiscretePlant`) under
  those commands; telemetry between ticks interpolates the state linearly.

With the default 125 Hz telemetry a 10-minute log has about 1.45 million messages.

``--bench N`` then times ``gcs replay`` on it N times (median; with and without the
identification of the measurements) and ``--compare-mavutil`` times pymavlink's own
parser on the same file and checks that both parsers give the same records.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import struct
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import pymap3d  # noqa: E402
import yaml  # noqa: E402

from gcs import metrics  # noqa: E402
from gcs.mavlink.frames import build_attitude_command, tilt_to_body  # noqa: E402
from gcs.mavlink.geodesy import MissionOrigin  # noqa: E402
from gcs.mavlink.link import Received, mavlink  # noqa: E402
from gcs.mavlink.telemetry import VehicleTelemetry  # noqa: E402
from gcs.mission import load_mission  # noqa: E402
from gcs.planning import build_plan  # noqa: E402

G = 9.81
STATION_SYSID, STATION_COMPID = 255, 190
PX4_OFFBOARD = 6 << 16


def long_mission(base: Path, loops: int, out: Path) -> Path:
    """missions/waypoints.yaml with its closed path flown ``loops`` times, closed loop; written to ``out``."""
    data = yaml.safe_load(base.read_text())
    wp = data["path"]["waypoints"]
    lap = wp[:-1]
    data["path"]["waypoints"] = lap * loops + [wp[-1]]
    data["controller"]["strategy"] = "closed"
    data["name"] = f"{data['name']}-x{loops}"
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


def wire_values(xs: np.ndarray, home_geo: tuple[float, float, float], origin: MissionOrigin) -> dict[str, np.ndarray]:
    """Telemetry fields (MAVLink units, before float32/int rounding) of states xs (M, 10) in mission ENU.

    ATTITUDE from the world tilts at the heading (:func:`gcs.mavlink.frames.tilt_to_body`),
    LOCAL_POSITION_NED about the vehicle's origin ``home_geo``, GLOBAL_POSITION_INT.
    """
    e, vx, theta, n, vy, phi, u, vz, psi, r = (xs[:, j] for j in range(10))
    roll, pitch = tilt_to_body(theta, phi, psi, G)
    yaw = np.arctan2(np.sin(np.pi / 2 - psi), np.cos(np.pi / 2 - psi))
    lat, lon, hh = pymap3d.enu2geodetic(e, n, u, origin.lat_deg, origin.lon_deg, origin.alt_m)
    ln, le, ld = pymap3d.geodetic2ned(lat, lon, hh, *home_geo)
    return {
        "roll": np.atleast_1d(roll),
        "pitch": np.atleast_1d(pitch),
        "yaw": yaw,
        "yawspeed": -r,
        "x": np.asarray(ln),
        "y": np.asarray(le),
        "z": np.asarray(ld),
        "vx": vy,
        "vy": vx,
        "vz": -vz,
        "lat": np.rint(np.asarray(lat) * 1e7).astype(np.int64),
        "lon": np.rint(np.asarray(lon) * 1e7).astype(np.int64),
        "alt": np.rint(np.asarray(hh) * 1000).astype(np.int64),
        "rel": np.rint(u * 1000).astype(np.int64),
        "gvx": np.rint(vy * 100).astype(np.int64),
        "gvy": np.rint(vx * 100).astype(np.int64),
        "gvz": np.rint(-vz * 100).astype(np.int64),
        "hdg": (np.degrees(yaw) % 360 * 100).astype(np.int64),
    }


def _f32(v: float) -> float:
    return float(np.float32(v))


def _message(cls: type, sysid: int, *fields: object) -> object:
    """A pymavlink message object from (sysid, compid 1), as the station's parser hands it over."""
    msg = cls(*fields)
    msg._header = mavlink.MAVLink_header(msg.id, srcSystem=sysid, srcComponent=1)
    return msg


def generate(out: Path, loops: int, hz: float, seed: int = 1) -> dict:
    """Write the log, mission, summary and the station's record into ``out``; return statistics."""
    rng = np.random.default_rng(seed)
    out.mkdir(parents=True, exist_ok=True)
    mpath = long_mission(ROOT / "missions" / "waypoints.yaml", loops, out / "mission.yaml")
    mission = load_mission(mpath)
    t_plan = time.perf_counter()
    plan = build_plan(mission, "closed")
    t_plan = time.perf_counter() - t_plan
    o = mission.spec.origin
    origin = MissionOrigin(o.lat, o.lon, o.alt)
    models, maps, limits = mission.vehicle_models(), mission.thrust_maps(), mission.protection_limits()
    N, h, K = mission.n, plan.h, plan.n_ticks
    sysids = [v.system_id for v in mission.vehicles()]
    x0 = mission.initial_states().copy()
    lead = 1.5
    t0 = math.floor(time.time()) - (K * h + 60.0)  # the mission start, in the past
    n_pre = int(round((lead + 0.5) / h))
    t_begin = t0 - n_pre * h
    t_end = t0 + K * h + 0.5
    boot0 = t_begin - 30.0
    t_gen = time.perf_counter()
    # each vehicle's origin as it sends it (1e-7 deg, mm): LOCAL_POSITION_NED is about it
    homes = []
    for i in range(N):
        lat, lon, alt = pymap3d.enu2geodetic(x0[i, 0], x0[i, 3], 0.0, o.lat, o.lon, o.alt)
        homes.append((round(float(lat) * 1e7), round(float(lon) * 1e7), round(float(alt) * 1000)))
    home_geo = [(la * 1e-7, lo * 1e-7, al * 1e-3) for la, lo, al in homes]
    # telemetry sample grid: vehicle i at phase (i + 0.37) / (N hz), received 0.3-0.8 ms later
    period = 1.0 / hz
    samples = [t_begin + (i + 0.37) / (N * hz) + np.arange(int((t_end - t_begin) / period)) * period for i in range(N)]
    recv = [s + 0.0003 + 0.0005 * rng.random(s.size) for s in samples]
    # -- the flight: measure, command, step, tick by tick ------------------------------------------
    tels = [VehicleTelemetry(sysids[i], 1, origin=origin, name=f"drone {i + 1}") for i in range(N)]
    for i in range(N):
        tels[i].handle(
            Received(_message(mavlink.MAVLink_gps_global_origin_message, sysids[i], *homes[i], 0), t_begin, t_begin)
        )
    X = np.empty((K + 1, N, 10))
    X[0] = x0
    measured = np.empty((K + 1, N, 10))
    used: dict[tuple[int, int], dict[str, float]] = {}  # (vehicle, sample) -> the wire values the station saw
    cmds: list[tuple[float, int, tuple, float]] = []  # (send time, vehicle, q, thrust)
    yaw_dem = np.zeros(N)

    def state_at(i: int, j: int) -> np.ndarray:
        s = samples[i][j]
        if s < t0:
            return x0[i]
        k = min(int((s - t0) / h), K - 1)
        w = (s - (t0 + k * h)) / h
        return X[k, i] + w * (X[k + 1, i] - X[k, i])

    AB = [m.matrices() for m in models]
    u_last: np.ndarray | None = None
    max_age = mission.spec.failsafe.link_timeout_s

    def measure(tk: float, advance: bool = True) -> np.ndarray:
        """The station's measurement at tick time tk: the latest samples, advanced from
        their arrival to tk through the model with the last command (FleetVehicle.state_now)."""
        xm = np.empty((N, 10))
        for i in range(N):
            j = int(np.searchsorted(recv[i], tk)) - 1  # the latest sample received before the tick
            wv = wire_values(state_at(i, j)[None, :], home_geo[i], origin)
            wv = {k: v[0] for k, v in wv.items()}
            used[(i, j)] = wv
            boot = int((samples[i][j] - boot0) * 1000)
            tels[i].handle(
                Received(
                    _message(
                        mavlink.MAVLink_attitude_message,
                        sysids[i],
                        boot,
                        _f32(wv["roll"]),
                        _f32(wv["pitch"]),
                        _f32(wv["yaw"]),
                        0.0,
                        0.0,
                        _f32(wv["yawspeed"]),
                    ),
                    recv[i][j],
                    recv[i][j],
                )
            )
            tels[i].handle(
                Received(
                    _message(
                        mavlink.MAVLink_local_position_ned_message,
                        sysids[i],
                        boot,
                        *(_f32(wv[c]) for c in ("x", "y", "z", "vx", "vy", "vz")),
                    ),
                    recv[i][j],
                    recv[i][j],
                )
            )
            xi = tels[i].state_enu(source="local", psi_center=yaw_dem[i])
            tau = min(max(tk - recv[i][j], 0.0), max_age)
            if advance and tau > 0:
                A, b = AB[i]
                xi = xi + tau * (A @ xi + (b @ u_last[i] if u_last is not None else 0.0))
            xm[i] = xi
        return xm

    def command(tk: float, u: np.ndarray, xm: np.ndarray, step_h: float) -> None:
        for i in range(N):
            r = float(np.clip(u[i, 3], -limits[i].max_yaw_rate, limits[i].max_yaw_rate))
            yaw_dem[i] += r * step_h
            c = build_attitude_command(u[i], yaw_dem[i], xm[i, 8], models[i], maps[i], limits[i])
            cmds.append((tk + 0.001 + 0.00002 * i, i, c.q, c.thrust))

    for j in range(n_pre - int(round(lead / h)), n_pre):  # lead-in: level setpoints at the measured heading
        tk = t_begin + j * h
        xm = measure(tk, advance=False)
        for i in range(N):
            yaw_dem[i] = math.pi / 2 - tels[i].attitude.yaw
        command(tk, np.zeros((N, 4)), xm, 0.0)
    for k in range(K):
        tk = t0 + k * h
        measured[k] = measure(tk)
        u = plan.command(k, measured[k])
        command(tk, u, measured[k], h)
        u_last = u
        X[k + 1] = plan.plant.step(X[k], u)
    measured[K] = np.nan
    t_sim = time.perf_counter() - t_gen
    # -- the packets ----------------------------------------------------------------------------
    recs: list[tuple[float, bytes]] = []
    station = mavlink.MAVLink(None, srcSystem=STATION_SYSID, srcComponent=STATION_COMPID)
    last_cmd: list[tuple[float, tuple, float]] = [[] for _ in range(N)]  # type: ignore[misc]
    for tt, i, q, thrust in cmds:
        msg = station.set_attitude_target_encode(
            int((tt - boot0) * 1000), sysids[i], 1, 7, list(q), 0.0, 0.0, 0.0, thrust
        )
        recs.append((tt, bytes(msg.pack(station))))
        last_cmd[i].append((tt, q, thrust))
    for tt in np.arange(t_begin, t_end, 1.0):
        recs.append(
            (
                float(tt),
                bytes(
                    station.heartbeat_encode(
                        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
                    ).pack(station)
                ),
            )
        )
    for i in range(N):
        mav = mavlink.MAVLink(None, srcSystem=sysids[i], srcComponent=1)
        recs.append((t_begin + 0.01 * i, bytes(mav.gps_global_origin_encode(*homes[i], 0).pack(mav))))
        xs = np.stack([state_at(i, j) for j in range(samples[i].size)])
        wv = wire_values(xs, home_geo[i], origin)
        for (ii, j), w in used.items():  # what the station measured is what was sent
            if ii == i:
                for key, val in w.items():
                    wv[key][j] = val
        boot = ((samples[i] - boot0) * 1000).astype(np.int64)
        for j in range(samples[i].size):
            rt = float(recv[i][j])
            recs.append(
                (
                    rt,
                    bytes(
                        mav.attitude_encode(
                            int(boot[j]),
                            float(wv["roll"][j]),
                            float(wv["pitch"][j]),
                            float(wv["yaw"][j]),
                            0.0,
                            0.0,
                            float(wv["yawspeed"][j]),
                        ).pack(mav)
                    ),
                )
            )
            recs.append(
                (
                    rt,
                    bytes(
                        mav.local_position_ned_encode(
                            int(boot[j]), *(float(wv[c][j]) for c in ("x", "y", "z", "vx", "vy", "vz"))
                        ).pack(mav)
                    ),
                )
            )
            recs.append(
                (
                    rt,
                    bytes(
                        mav.global_position_int_encode(
                            int(boot[j]),
                            int(wv["lat"][j]),
                            int(wv["lon"][j]),
                            int(wv["alt"][j]),
                            int(wv["rel"][j]),
                            int(wv["gvx"][j]),
                            int(wv["gvy"][j]),
                            int(wv["gvz"][j]),
                            int(wv["hdg"][j]),
                        ).pack(mav)
                    ),
                )
            )
        ct = np.array([c[0] for c in last_cmd[i]])
        for key, per in {"hb": 1.0, "sys": 1.0, "ext": 0.2, "nvi": 0.5, "at": 0.02}.items():
            for tt in np.arange(t_begin + 0.013 * i, t_end, per):
                bt = int((tt - boot0) * 1000)
                if key == "hb":
                    msg = mav.heartbeat_encode(
                        mavlink.MAV_TYPE_QUADROTOR,
                        mavlink.MAV_AUTOPILOT_PX4,
                        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
                        PX4_OFFBOARD,
                        mavlink.MAV_STATE_ACTIVE,
                        3,
                    )
                elif key == "sys":
                    msg = mav.sys_status_encode(0, 0, 0, 250, 12000, 350, 80, 0, 0, 0, 0, 0, 0)
                elif key == "ext":
                    msg = mav.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_IN_AIR)
                elif key == "nvi":
                    msg = mav.named_value_int_encode(bt, b"SP_OK", int(np.searchsorted(ct, tt)))
                else:
                    j = int(np.searchsorted(ct, tt)) - 1
                    q, thrust = (last_cmd[i][j][1], last_cmd[i][j][2]) if j >= 0 else ((1.0, 0.0, 0.0, 0.0), 0.0)
                    msg = mav.attitude_target_encode(bt, 7, list(q), 0.0, 0.0, 0.0, thrust)
                recs.append((float(tt) + 0.0004, bytes(msg.pack(mav))))
    recs.sort(key=lambda r: r[0])
    pack = struct.Struct(">Q").pack
    with open(out / "flight.tlog", "wb") as f:
        f.write(b"".join(pack(int(tt * 1e6) & ~3) + buf for tt, buf in recs))
    t_gen = time.perf_counter() - t_gen
    tt = plan.t[:K]
    c = mission.spec.controller
    figs = {
        "ticks_flown": K,
        "tatd_start_s": c.tatd_start_s,
        "tatd_x_m": metrics.tatd(measured[:K], plan.ref[:K], tt, c.tatd_start_s, "x"),
        "tatd_3d_m": metrics.tatd(measured[:K], plan.ref[:K], tt, c.tatd_start_s, "xyz"),
        "formation_deviation_m": metrics.formation_deviation(
            measured[:K], plan.ref[:K], tt, c.tatd_start_s, mission.team()
        ),
    }
    summary = {
        "mission": mission.spec.name,
        "mission_file": str(mpath.resolve()),
        "outcome": "completed",
        "mission_start_unix": t0,
        "position_source": "local",
        "synthetic": "tools/make_big_tlog.py",
        "parameters": {
            "strategy": "closed",
            "design": c.design,
            "Ts_s": c.Ts,
            "command_rate_hz": c.command_rate_hz,
            "predictor_knows_protection": c.predictor_knows_protection,
            "alpha": mission.spec.team.alpha,
            "R": mission.spec.team.R,
            "leader": mission.spec.team.leader,
            "on_link_loss": mission.spec.failsafe.on_link_loss,
            "link_timeout_s": mission.spec.failsafe.link_timeout_s,
        },
        "figures": figs,
        "replans": [],
        "events": [],
        "command_ticks": {"ticks": K, "p50_ms": 0.0},
        "vehicles": [{"drone": i + 1, "sysid": sysids[i]} for i in range(N)],
        "tlog": str(out / "flight.tlog"),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    np.savez_compressed(out / "flight.npz", t=plan.t, x=measured, ref=plan.ref)
    return {
        "messages": len(recs),
        "bytes": os.path.getsize(out / "flight.tlog"),
        "ticks": K,
        "duration_s": K * h,
        "plan_s": t_plan,
        "simulate_s": t_sim,
        "generate_s": t_gen,
        "tatd_3d_m": figs["tatd_3d_m"],
    }


def bench_replay(out: Path, runs: int, extra: list[str]) -> list[float]:
    """Wall times (s) of ``python -m gcs replay`` on the log, one subprocess per run."""
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "gcs", "replay", str(out / "flight.tlog"), "--out", str(out / "replay"), *extra],
            check=True,
            stdout=subprocess.DEVNULL,
            cwd=ROOT,
        )
        times.append(time.perf_counter() - t)
    return times


def compare_mavutil(path: Path) -> dict:
    """Time pymavlink's parser and the replay's scanner on the same file; check they agree."""
    from gcs.mavlink.link import mavutil
    from gcs.replay.decode import load_log

    t = time.perf_counter()
    conn = mavutil.mavlink_connection(str(path), robust_parsing=True)
    n_mav, stamps, ids = 0, [], []
    while True:
        m = conn.recv_msg()
        if m is None:
            break
        if m.get_type() == "BAD_DATA":
            continue
        n_mav += 1
        stamps.append(m._timestamp)
        ids.append(m.get_msgId())
    conn.close()
    t_mav = time.perf_counter() - t
    t = time.perf_counter()
    log = load_log(str(path))
    for name in ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SET_ATTITUDE_TARGET", "HEARTBEAT"):
        log.series(name)
    t_fast = time.perf_counter() - t
    same = (
        n_mav == len(log.records)
        and np.array_equal(np.array(stamps), log.records.time)
        and np.array_equal(np.array(ids), log.records.msgid)
    )
    return {
        "mavutil_s": t_mav,
        "mavutil_msgs_per_s": n_mav / t_mav,
        "fast_s": t_fast,
        "fast_msgs_per_s": len(log.records) / t_fast,
        "records": len(log.records),
        "same_records": bool(same),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bigtlog")
    ap.add_argument("--loops", type=int, default=16, help="laps of the waypoints path (16: 10 minutes)")
    ap.add_argument("--telemetry-hz", type=float, default=125.0)
    ap.add_argument("--bench", type=int, default=0, help="time gcs replay this many times")
    ap.add_argument("--compare-mavutil", action="store_true")
    ap.add_argument("--skip-generate", action="store_true", help="benchmark an existing OUT")
    args = ap.parse_args()
    if not args.skip_generate:
        st = generate(args.out, args.loops, args.telemetry_hz)
        print(
            f"{args.out / 'flight.tlog'}: {st['messages']} messages, {st['bytes'] / 1e6:.1f} MB, "
            f"{st['duration_s']:.0f} s of flight, {st['ticks']} ticks; plan {st['plan_s']:.1f} s, flight "
            f"{st['simulate_s']:.1f} s, generation {st['generate_s']:.1f} s; TATD 3-D {st['tatd_3d_m']:.6g} m"
        )
    if args.compare_mavutil:
        c = compare_mavutil(args.out / "flight.tlog")
        print(
            f"parsers: mavutil {c['mavutil_s']:.1f} s ({c['mavutil_msgs_per_s'] / 1e3:.0f}k msg/s), "
            f"replay scanner+decode {c['fast_s']:.2f} s ({c['fast_msgs_per_s'] / 1e3:.0f}k msg/s), "
            f"{c['records']} records, same records: {c['same_records']}"
        )
    if args.bench:
        for label, extra in (("report with identification", []), ("report --no-identify", ["--no-identify"])):
            ts = bench_replay(args.out, args.bench, extra)
            print(
                f"gcs replay ({label}): median {statistics.median(ts):.1f} s over {len(ts)} runs "
                f"({', '.join(f'{t:.1f}' for t in ts)})"
            )


if __name__ == "__main__":
    main()
