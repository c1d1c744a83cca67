#!/usr/bin/env python
"""Station throughput benchmark (issue 5 item 5) and the mock vehicle's CPU cost. Not a test.

    python tools/bench_station.py mock-cpu [--ref REV | --ref-tree DIR] [--tree NAME=DIR ...]
                                           [--window 20] [--repeat 5] [--out DIR]

``mock-cpu``: one mock process per source tree (this checkout, and a reference: a git
revision extracted with ``git archive``, or a folder), all running side by side at
the same time, each driven like the station drives it (1 Hz GCS heartbeat, ATTITUDE,
LOCAL_POSITION_NED and GLOBAL_POSITION_INT requested at 50 Hz, then arm, takeoff to
2 m and an OFFBOARD hover on 50 Hz SET_ATTITUDE_TARGET). The CPU time of every mock
process (user + system, /proc) is read over the same ``--window`` s windows,
``--repeat`` times per phase (on the ground, disarmed; hovering in OFFBOARD); the
table gives the median share of one core, with min and max. Writes
``mock_cpu.json`` and ``mock_cpu.md`` to ``--out`` (default runs/bench-station/).
With ``--group K [--rate HZ]``: K vehicles served by one process of this checkout (one
loop, :mod:`gcs.mock.group`) against K processes of one (this checkout, or ``--ref-tree``),
side by side, the same windows; the CPU per vehicle of each arrangement
(``mock_cpu_groupK.json``, ``.md``).

    python tools/bench_station.py run [--case 20x50 --case 50x20] [--duration 60]
                                      [--strategy closed] [--profile] [--out DIR]

``run``: per case ``NxRATE`` a dry run of the N-drone study mission
(:func:`gcs.studies.scale.team_mission`, chain graph, its final hold stretched so that the
formation controller is in command for ``--duration`` s) at RATE Hz, flown by the
station in its own process with the mocks of the station's own ``start_dry_run`` (its
rule for how many processes serve them, or ``--mock-processes N``). Reported per case, over the mission phase:

* command ticks within 5 ms of schedule and the p50/p99/max lateness, from the
  flight's ``summary.json`` (``command_ticks``: when the streamer woke for the tick);
* the same for the time the tick's *last* SET_ATTITUDE_TARGET went out: from the
  summary (``command_ticks.sent``, taken when the tick's batch of sends returned) where
  the station records it, else from the ``flight.tlog`` (whose outgoing records, since
  the tick's batch is logged before it is sent, carry the time just before the first send:
  the tlog's burst spread is then 0);
* the station process's CPU share (one core = 100 %; its threads, not its mocks),
  the mocks' total and the whole machine's busy share (both cores = 200 %);
* telemetry messages handled per second (valid messages its links delivered, from
  the links' counters; the tlog's vehicle records as a cross-check) and commands/s;
* the flight's outcome, TATD and the plan's compute time.

    python tools/bench_station.py ticks [--ref REV | --ref-tree DIR] [--n 20 --rate 50]

``ticks``: the command tick's per-vehicle work alone, no mocks (the station's own
figure): the measurement's exact advance, the tick records, and the commands built,
protected, packed, logged and sent, CPU per vehicle-tick, this checkout against a
reference in alternating child processes.

``--profile`` samples the station process with py-spy (if installed) during the
mission phase and adds where its time goes, per thread and per function. Writes
``station.json`` and ``station.md`` to ``--out``; each case's flight folder
(summary.json, flight.tlog, logs) is kept below it.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import platform
import select
import socket as socket_mod
import statistics
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":
    mavutil.set_dialect(mavutil.current_dialect)

M = mavutil.mavlink
CLK_TCK = os.sysconf("SC_CLK_TCK")
ORIGIN_ALT = 488.0
"""The mock's default origin altitude (AMSL, m): NAV_TAKEOFF param7 is AMSL on PX4."""


# --- process CPU ---------------------------------------------------------------------------


def proc_cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` (Linux /proc; threads included, children not)."""
    with open(f"/proc/{pid}/stat", "rb") as f:
        fields = f.read().rsplit(b")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def children_cpu_s(pid: int) -> tuple[float, int]:
    """CPU seconds of the live child processes of ``pid`` (one level), and how many there are."""
    total, n = 0.0, 0
    try:
        kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return 0.0, 0
    for k in kids:
        try:
            total += proc_cpu_s(int(k))
            n += 1
        except OSError:
            pass
    return total, n


def machine_busy_s() -> tuple[float, float]:
    """(busy, total) CPU seconds of the whole machine since boot, all cores (/proc/stat)."""
    with open("/proc/stat") as f:
        parts = [int(v) for v in f.readline().split()[1:]]
    idle = parts[3] + (parts[4] if len(parts) > 4 else 0)
    total = sum(parts[:8])
    return (total - idle) / CLK_TCK, total / CLK_TCK


# --- mock-cpu --------------------------------------------------------------------------------


def extract_revision(rev: str, dest: Path) -> Path:
    """``git archive REV`` of this repository into ``dest``; returns the tree's folder."""
    data = subprocess.run(
        ["git", "-C", str(ROOT), "archive", "--format=tar", rev], check=True, capture_output=True
    ).stdout
    with tarfile.open(fileobj=io.BytesIO(data)) as tf:
        tf.extractall(dest, filter="data")
    return dest


class MockDriver:
    """One mock vehicle started from a source ``tree`` in a process of its own (or served by
    ``proc``, a process of several, listening on ``conn``), driven as the station drives it
    (streams at ``rate`` Hz, setpoints at 50 Hz)."""

    def __init__(
        self,
        name: str,
        tree: Path,
        sysid: int,
        home_x: float,
        proc: subprocess.Popen | None = None,
        conn=None,
        rate: float = 50.0,
    ) -> None:
        self.name, self.tree, self.sysid, self.rate = name, tree, sysid, rate
        self.owns_proc = proc is None
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self.received = 0
        self.acks: dict[int, int] = {}
        self._ack_ev = threading.Condition()
        self.custom_mode: int | None = None
        self.lpn = None
        self.streaming = False
        if proc is not None:
            self.conn, self.proc = conn, proc
            self._start_threads()
            return
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
        port = self.conn.port.getsockname()[1]
        env = dict(os.environ, PYTHONPATH=str(tree), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
        cmd = [
            sys.executable,
            "-m",
            "gcs.cli.mock",
            "--sysid",
            str(sysid),
            "--gcs",
            f"udpout:127.0.0.1:{port}",
            "--home",
            f"{home_x},0,0",
            "--parent-pid",
            str(os.getpid()),
            "--log-level",
            "WARNING",
        ]
        self.proc = subprocess.Popen(
            cmd, env=env, cwd=str(tree), stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True
        )
        line = self.proc.stdout.readline()
        if not line.startswith("READY"):
            raise RuntimeError(f"mock {name} did not start: {line!r}")
        self._start_threads()

    def _start_threads(self) -> None:
        self._rx = threading.Thread(target=self._rx_loop, daemon=True)
        self._tx = threading.Thread(target=self._tx_loop, daemon=True)
        self._rx.start()
        self._tx.start()

    def _rx_loop(self) -> None:
        sock = self.conn.port
        while not self._stop.is_set():
            r, _, _ = select.select([sock], [], [], 0.2)
            if not r:
                continue
            while True:
                m = self.conn.recv_msg()
                if m is None:
                    break
                if m.get_srcSystem() != self.sysid:
                    continue
                self.received += 1
                t = m.get_type()
                if t == "COMMAND_ACK":
                    with self._ack_ev:
                        self.acks[m.command] = m.result
                        self._ack_ev.notify_all()
                elif t == "HEARTBEAT":
                    self.custom_mode = m.custom_mode
                elif t == "LOCAL_POSITION_NED":
                    self.lpn = m

    def _tx_loop(self) -> None:
        k = 0
        next_t = time.monotonic()
        while not self._stop.is_set():
            with self._send_lock:
                if k % 50 == 0:
                    self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                if self.streaming:  # level, facing north (the mock's default heading), hover thrust
                    self.conn.mav.set_attitude_target_send(0, self.sysid, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5)
            k += 1
            next_t += 0.02
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def command(self, cmd: int, *params: float, timeout: float = 5.0) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        with self._ack_ev:
            self.acks.pop(cmd, None)
        with self._send_lock:
            self.conn.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
        with self._ack_ev:
            if not self._ack_ev.wait_for(lambda: cmd in self.acks, timeout):
                raise RuntimeError(f"mock {self.name}: no COMMAND_ACK for {cmd}")
            return self.acks[cmd]

    def wait(self, cond, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > deadline:
                raise RuntimeError(f"mock {self.name}: {what} not reached in {timeout} s")
            time.sleep(0.05)

    def prepare(self) -> None:
        """Connected, streams requested at 50 Hz as the station requests them."""
        self.wait(lambda: self.custom_mode is not None, 10, "first HEARTBEAT")
        for name in ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
            mid = getattr(M, f"MAVLINK_MSG_ID_{name}")
            assert self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / self.rate) == 0

    def take_off_and_hover(self) -> None:
        """Arm, take off to 2 m, settle, then OFFBOARD on a 50 Hz level hover setpoint."""
        assert self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, ORIGIN_ALT + 2.0) == 0
        self.wait(
            lambda: self.lpn is not None and abs(self.lpn.z + 2.0) < 0.02 and abs(self.lpn.vz) < 0.01,
            30,
            "hover at 2 m",
        )
        self.streaming = True
        time.sleep(1.5)  # PX4 needs > 1 s of setpoints before OFFBOARD
        offboard = 6 << 16
        deadline = time.monotonic() + 10
        while self.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) != 0:
            if time.monotonic() > deadline:
                raise RuntimeError(f"mock {self.name}: OFFBOARD refused")
            time.sleep(0.2)
        self.wait(lambda: self.custom_mode == offboard, 5, "OFFBOARD")

    def close(self) -> None:
        self._stop.set()
        self._rx.join(2.0)
        self._tx.join(2.0)
        if not self.owns_proc:
            self.conn.close()
            return
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.proc.stdout.close()
        self.conn.close()


def measure_windows(drivers: list[MockDriver], window: float, repeat: int) -> dict[str, list[dict]]:
    """``repeat`` windows of ``window`` s: CPU share (% of one core) and messages/s per driver."""
    out: dict[str, list[dict]] = {d.name: [] for d in drivers}
    for _ in range(repeat):
        t0 = time.monotonic()
        c0 = {d.name: proc_cpu_s(d.proc.pid) for d in drivers}
        n0 = {d.name: d.received for d in drivers}
        time.sleep(window)
        dt = time.monotonic() - t0
        for d in drivers:
            out[d.name].append(
                {
                    "cpu_pct": 100.0 * (proc_cpu_s(d.proc.pid) - c0[d.name]) / dt,
                    "msgs_per_s": (d.received - n0[d.name]) / dt,
                }
            )
    return out


def stats(values: list[float]) -> dict:
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "n": len(values)}


def mock_cpu(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    trees: list[tuple[str, Path]] = [("this checkout", ROOT)]
    tmp = tempfile.TemporaryDirectory(prefix="bench-ref-")
    if args.ref_tree:
        trees.append((f"ref {args.ref_tree}", Path(args.ref_tree).resolve()))
    elif args.ref:
        trees.append((f"ref {args.ref}", extract_revision(args.ref, Path(tmp.name))))
    for spec in args.tree or []:
        name, _, folder = spec.partition("=")
        trees.append((name, Path(folder).resolve()))
    drivers: list[MockDriver] = []
    try:
        for i, (name, tree) in enumerate(trees):
            drivers.append(MockDriver(name, tree, sysid=10 + i, home_x=3.0 * i))
        for d in drivers:
            d.prepare()
        time.sleep(1.0)
        print(f"mock-cpu: {len(drivers)} mocks side by side, {args.repeat} x {args.window:g} s per phase", flush=True)
        phases = {"ground": measure_windows(drivers, args.window, args.repeat)}
        threads = [threading.Thread(target=d.take_off_and_hover) for d in drivers]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        time.sleep(1.0)
        phases["offboard"] = measure_windows(drivers, args.window, args.repeat)
    finally:
        for d in drivers:
            d.close()
        tmp.cleanup()
    result = {
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform()},
        "window_s": args.window,
        "repeat": args.repeat,
        "load_avg_at_end": os.getloadavg(),
        "trees": [{"name": n, "path": str(p)} for n, p in trees],
        "phases": {
            ph: {
                name: {
                    "cpu_pct": stats([w["cpu_pct"] for w in ws]),
                    "msgs_per_s": stats([w["msgs_per_s"] for w in ws]),
                    "windows": ws,
                }
                for name, ws in res.items()
            }
            for ph, res in phases.items()
        },
    }
    (out / "mock_cpu.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        f"One mock process, CPU share of one core (median of {args.repeat} x {args.window:g} s windows, "
        f"min-max), all mocks side by side; telemetry received from it per second.",
        "",
        "| tree | phase | CPU % median | min-max | msgs/s |",
        "|---|---|---|---|---|",
    ]
    for ph, res in result["phases"].items():
        for name, r in res.items():
            c = r["cpu_pct"]
            lines.append(
                f"| {name} | {ph} | {c['median']:.2f} | {c['min']:.2f}-{c['max']:.2f} "
                f"| {r['msgs_per_s']['median']:.0f} |"
            )
    (out / "mock_cpu.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


def start_group(tree: Path, sysids: list[int], rate: float) -> list[MockDriver]:
    """One mock process of this checkout serving the vehicles ``sysids`` in one loop (their
    configs as a JSON list in ``--config-json``), a driver per vehicle."""
    from gcs.mock.config import MockConfig

    conns = [mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190) for _ in sysids]
    cfgs = [
        MockConfig(sysid=s, connection=f"udpout:127.0.0.1:{c.port.getsockname()[1]}", home=(3.0 * s, 0.0, 0.0))
        for s, c in zip(sysids, conns, strict=True)
    ]
    env = dict(os.environ, PYTHONPATH=str(tree), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "gcs.cli.mock", "--parent-pid", str(os.getpid()), "--log-level", "WARNING"]
    cmd += ["--config-json", MockConfig.many_to_json(cfgs)]
    proc = subprocess.Popen(cmd, env=env, cwd=str(tree), stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True)
    for s in sysids:
        line = proc.stdout.readline()
        if not line.startswith(f"READY sysid={s} "):
            raise RuntimeError(f"group mock sysid {s} did not start: {line!r}")
    return [
        MockDriver(f"group sysid {s}", tree, s, 3.0 * s, proc=proc, conn=c, rate=rate)
        for s, c in zip(sysids, conns, strict=True)
    ]


def mock_cpu_group(args: argparse.Namespace) -> int:
    """``mock-cpu --group K``: K vehicles served by one process (one loop) against K vehicles
    in K processes (this checkout, or ``--ref-tree``), side by side, CPU per vehicle."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    k = args.group
    single_tree = Path(args.ref_tree).resolve() if args.ref_tree else ROOT
    drivers: list[MockDriver] = []
    try:
        drivers += start_group(ROOT, list(range(10, 10 + k)), args.rate)
        for s in range(10 + k, 10 + 2 * k):
            drivers.append(MockDriver(f"single sysid {s}", single_tree, s, 3.0 * s, rate=args.rate))
        for d in drivers:
            d.prepare()
        time.sleep(1.0)
        group_pid = drivers[0].proc.pid
        single_pids = [d.proc.pid for d in drivers[k:]]
        print(
            f"mock-cpu --group {k}: 1 process x {k} vehicles and {k} processes side by side, streams at "
            f"{args.rate:g} Hz, {args.repeat} x {args.window:g} s per phase",
            flush=True,
        )

        def windows() -> dict[str, list[dict]]:
            res: dict[str, list[dict]] = {"group": [], "single": []}
            for _ in range(args.repeat):
                t0 = time.monotonic()
                g0, s0 = proc_cpu_s(group_pid), sum(proc_cpu_s(p) for p in single_pids)
                n0 = [d.received for d in drivers]
                time.sleep(args.window)
                dt = time.monotonic() - t0
                n1 = [d.received for d in drivers]
                g1, s1 = proc_cpu_s(group_pid), sum(proc_cpu_s(p) for p in single_pids)
                msgs = [(b - a) / dt for a, b in zip(n0, n1, strict=True)]
                res["group"].append(
                    {"cpu_pct_per_vehicle": 100.0 * (g1 - g0) / dt / k, "msgs_per_s_per_vehicle": sum(msgs[:k]) / k}
                )
                res["single"].append(
                    {"cpu_pct_per_vehicle": 100.0 * (s1 - s0) / dt / k, "msgs_per_s_per_vehicle": sum(msgs[k:]) / k}
                )
            return res

        phases = {"ground": windows()}
        threads = [threading.Thread(target=d.take_off_and_hover) for d in drivers]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        time.sleep(1.0)
        phases["offboard"] = windows()
    finally:
        for d in drivers:
            d.close()
        if drivers:
            drivers[0].proc.terminate()
            drivers[0].proc.wait(10)
    result = {
        "group": k,
        "rate_hz": args.rate,
        "single_tree": str(single_tree),
        "window_s": args.window,
        "repeat": args.repeat,
        "load_avg_at_end": os.getloadavg(),
        "phases": {
            ph: {
                name: {
                    "cpu_pct_per_vehicle": stats([w["cpu_pct_per_vehicle"] for w in ws]),
                    "msgs_per_s_per_vehicle": stats([w["msgs_per_s_per_vehicle"] for w in ws]),
                    "windows": ws,
                }
                for name, ws in res.items()
            }
            for ph, res in phases.items()
        },
    }
    (out / f"mock_cpu_group{k}.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        f"CPU per mock vehicle, % of one core (median of {args.repeat} x {args.window:g} s windows, min-max): "
        f"1 process serving {k} vehicles vs {k} processes of one, side by side; streams at {args.rate:g} Hz. "
        f"Load average at the end {result['load_avg_at_end'][0]:.2f}.",
        "",
        "| arrangement | phase | CPU %/vehicle median | min-max | msgs/s/vehicle |",
        "|---|---|---|---|---|",
    ]
    for ph, res in result["phases"].items():
        for name, r in res.items():
            c = r["cpu_pct_per_vehicle"]
            label = f"1 process x {k}" if name == "group" else f"{k} processes"
            lines.append(
                f"| {label} | {ph} | {c['median']:.2f} | {c['min']:.2f}-{c['max']:.2f} "
                f"| {r['msgs_per_s_per_vehicle']['median']:.0f} |"
            )
    (out / f"mock_cpu_group{k}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


# --- receive: the station's receive path alone ------------------------------------------------

MIX_PER_S = {
    "ATTITUDE": 50,
    "LOCAL_POSITION_NED": 50,
    "GLOBAL_POSITION_INT": 50,
    "ATTITUDE_TARGET": 10,
    "NAMED_VALUE_INT": 5,
    "EXTENDED_SYS_STATE": 5,
    "VFR_HUD": 2,
    "HEARTBEAT": 1,
    "SYS_STATUS": 1,
    "SYSTEM_TIME": 1,
    "GPS_RAW_INT": 1,
    "BATTERY_STATUS": 1,
}
"""Messages per second of one mock vehicle as the station flies it (the flight.tlog of a
20 x 50 Hz run: 177 messages/s per vehicle, 83 % of them the three 50 Hz streams)."""


def vehicle_datagrams(sysid: int, seconds: float, rate: float = 50.0) -> list[list[bytes]]:
    """One mock vehicle's telemetry packets, grouped by 1/rate s tick (MIX_PER_S; the
    mock sends a tick's packets together, :func:`join_datagrams`); values move a little every tick (real truncation of
    zero fields, no repeated payloads)."""
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=1)
    every = {name: max(1, round(rate / n)) for name, n in MIX_PER_S.items()}
    ticks = []
    for k in range(int(seconds * rate)):
        t_ms = 20 * k + sysid
        a = 0.01 * math.sin(0.05 * k + sysid)
        msgs = []
        for name, e in every.items():
            if k % e:
                continue
            if name == "ATTITUDE":
                m = mav.attitude_encode(t_ms, a, -a, 1.5 + a, 0.1 * a, 0.2 * a, 0.0)
            elif name == "LOCAL_POSITION_NED":
                m = mav.local_position_ned_encode(t_ms, 3.0 * sysid + a, 2.0 - a, -10.0 + a, a, -a, 0.0)
            elif name == "GLOBAL_POSITION_INT":
                m = mav.global_position_int_encode(
                    t_ms,
                    473977420 + 27 * sysid + k % 7,
                    85455940 - k % 5,
                    498000,
                    10000,
                    int(100 * a),
                    -int(100 * a),
                    0,
                    9000,
                )
            elif name == "ATTITUDE_TARGET":
                m = mav.attitude_target_encode(t_ms, 7, [1.0, 0.0, a, 0.0], 0.0, 0.0, 0.0, 0.5)
            elif name == "NAMED_VALUE_INT":
                m = mav.named_value_int_encode(t_ms, b"OFFB_AGE", k % 40)
            elif name == "EXTENDED_SYS_STATE":
                m = mav.extended_sys_state_encode(0, 2)
            elif name == "VFR_HUD":
                m = mav.vfr_hud_encode(0.1, 0.1, 90, 50, 498.0, 0.0)
            elif name == "HEARTBEAT":
                m = mav.heartbeat_encode(2, 12, 209, 6 << 16, 4, 3)
            elif name == "SYS_STATUS":
                m = mav.sys_status_encode(1, 1, 1, 250, 12400, 350, 96, 0, 0, 0, 0, 0, 0)
            elif name == "SYSTEM_TIME":
                m = mav.system_time_encode(1_797_920_000_000_000 + 20_000 * k, t_ms)
            elif name == "GPS_RAW_INT":
                m = mav.gps_raw_int_encode(1000 * t_ms, 3, 473977420, 85455940, 498000, 121, 200, 10, 65535, 10)
            else:
                m = mav.battery_status_encode(
                    0, 0, 1, 32767, [12400] + [65535] * 9, 350, 12, -1, 96, 0, 1, [0, 0, 0, 0], 0, 0
                )
            msgs.append(bytes(m.pack(mav)))
            mav.seq = (mav.seq + 1) % 256
        ticks.append(msgs)
    return ticks


def join_datagrams(packets: list[bytes], limit: int) -> list[bytes]:
    """One tick's packets of one vehicle as the mock sends them: joined into datagrams of
    at most ``limit`` bytes (0: one packet per datagram). The rule of
    ``gcs.mock.server.pack_datagrams``, restated here because the reference tree of a
    comparison may not have it."""
    if limit <= 0:
        return list(packets)
    out: list[bytes] = []
    run: list[bytes] = []
    size = 0
    for b in packets:
        if run and size + len(b) > limit:
            out.append(b"".join(run))
            run, size = [], 0
        run.append(b)
        size += len(b)
    if run:
        out.append(b"".join(run))
    return out


def _cpu_us_per_message(fn, datagrams: list[bytes], repeat: int) -> float:
    """Median thread CPU per datagram (one message each) of ``fn(datagram)``, us."""
    runs = []
    for _ in range(repeat):
        t = time.thread_time()
        for d in datagrams:
            fn(d)
        runs.append((time.thread_time() - t) / len(datagrams) * 1e6)
    return statistics.median(runs)


def receive_parsers(datagrams: list[bytes], repeat: int) -> dict:
    """pymavlink's ``parse_buffer`` and the station's ``PacketParser`` on the same datagrams,
    alternating, in this process: CPU per message and the ratio."""
    from gcs.mavlink.receive import PacketParser

    ref = M.MAVLink(None)
    ref.robust_parsing = True
    fast = PacketParser(M.MAVLink(None))
    assert sum(len(fast.parse(d, True)[0]) for d in datagrams) == sum(len(ref.parse_buffer(d)) for d in datagrams)
    pym, own = [], []
    for _ in range(repeat):
        pym.append(_cpu_us_per_message(ref.parse_buffer, datagrams, 1))
        own.append(_cpu_us_per_message(lambda d: fast.parse(d, True), datagrams, 1))
    return {
        "pymavlink_us": statistics.median(pym),
        "receive_us": statistics.median(own),
        "ratio": statistics.median(p / o for p, o in zip(pym, own, strict=True)),
        "messages": len(datagrams),
    }


def receive_child(args: argparse.Namespace) -> int:
    """The station's receive path in this process, with the source tree ``--tree``: one
    ``udpin`` link per vehicle (as a dry run), the router and each vehicle's telemetry,
    a tlog; a sender thread plays every vehicle's telemetry at its real pace (each vehicle
    at its own phase in the tick). Prints the event-loop thread's CPU per message (JSON)."""
    sys.path.insert(0, str(Path(args.tree).resolve()))
    import asyncio

    import gcs
    from gcs.mavlink.link import open_link
    from gcs.mavlink.router import Router
    from gcs.mavlink.tlog import TlogWriter

    n, rate, seconds = args.n, args.rate, args.seconds
    plan = [
        [join_datagrams(tick, args.datagram_bytes) for tick in vehicle_datagrams(i + 1, seconds + 1.0, rate)]
        for i in range(n)
    ]
    h = 1.0 / rate
    out = Path(tempfile.mkdtemp(prefix="bench-receive-"))

    async def main() -> dict:
        tlog = TlogWriter(out / "rx.tlog")
        links = [await open_link("udpin:127.0.0.1:0", tlog=tlog) for _ in range(n)]
        router = Router()
        tels = [router.add_vehicle(link, i + 1) for i, link in enumerate(links)]
        socks = []
        for link in links:
            s = socket_mod.socket(socket_mod.AF_INET, socket_mod.SOCK_DGRAM)
            s.connect(link.local_address)
            socks.append(s)
        phases = [(i * h / n) for i in range(n)]
        done = threading.Event()
        t_start = time.monotonic() + 0.2

        def sender() -> None:
            ticks = len(plan[0])
            events = sorted((t_start + k * h + phases[i], i, k) for i in range(n) for k in range(ticks))
            for t, i, k in events:
                delay = t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                for d in plan[i][k]:
                    socks[i].send(d)
            done.set()

        th = threading.Thread(target=sender, daemon=True)
        th.start()
        await asyncio.sleep(max(0.0, t_start - time.monotonic()) + 1.0)  # 1 s warm-up
        rx0 = sum(link.counters.messages_received for link in links)
        c0, w0 = time.thread_time(), time.monotonic()
        await asyncio.sleep(seconds)
        c1, w1 = time.thread_time(), time.monotonic()
        rx1 = sum(link.counters.messages_received for link in links)
        while not done.is_set():
            await asyncio.sleep(0.05)
        await asyncio.sleep(0.2)
        bad = sum(link.counters.bad_packets + link.counters.parse_errors for link in links)
        await router.stop()
        for link in links:
            await link.aclose()
        for s in socks:
            s.close()
        tlog.close()
        sent = sum(len(m) for p in plan for ms in p for m in ms)
        return {
            "tree": str(Path(gcs.__file__).resolve().parents[1]),
            "n": n,
            "rate_hz": rate,
            "seconds": w1 - w0,
            "messages": rx1 - rx0,
            "messages_per_s": (rx1 - rx0) / (w1 - w0),
            "loop_cpu_pct": 100.0 * (c1 - c0) / (w1 - w0),
            "us_per_message": (c1 - c0) / max(1, rx1 - rx0) * 1e6,
            "sent": sent,
            "delivered": sum(link.counters.messages_received for link in links),
            "bad": bad,
            "logged": tlog.stats.records,
            "vehicles_with_state": sum(t.attitude is not None for t in tels),
            "datagram_bytes": args.datagram_bytes,
            "datagrams_per_s": sum(len(ms) for p in plan for ms in p) / len(plan[0]) * rate,
        }

    res = asyncio.run(main())
    import shutil

    shutil.rmtree(out, ignore_errors=True)
    print(json.dumps(res))
    return 0


def receive(args: argparse.Namespace) -> int:
    """``receive``: the parsers side by side, then the whole receive path of this checkout
    and of ``--ref`` (alternating child processes, medians)."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    datagrams = [d for i in range(args.n) for tick in vehicle_datagrams(i + 1, 2.0, args.rate) for d in tick]
    parsers = receive_parsers(datagrams, args.repeat)
    print(
        f"receive: parse only, {parsers['messages']} messages: pymavlink {parsers['pymavlink_us']:.2f} us, "
        f"PacketParser {parsers['receive_us']:.2f} us per message ({parsers['ratio']:.1f}x)",
        flush=True,
    )
    ref_bytes = args.datagram_bytes if args.ref_datagram_bytes is None else args.ref_datagram_bytes
    trees = [(f"this checkout, datagrams <= {args.datagram_bytes} B", ROOT, args.datagram_bytes)]
    tmp = tempfile.TemporaryDirectory(prefix="bench-ref-")
    if args.ref_tree:
        trees.append((f"ref {args.ref_tree}, datagrams <= {ref_bytes} B", Path(args.ref_tree).resolve(), ref_bytes))
    elif args.ref:
        trees.append(
            (f"ref {args.ref}, datagrams <= {ref_bytes} B", extract_revision(args.ref, Path(tmp.name)), ref_bytes)
        )
    runs: dict[str, list[dict]] = {name: [] for name, _, _ in trees}
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    try:
        for _ in range(args.repeat):
            for name, tree, limit in trees:
                r = _tree_child("_receive", name, tree, args, env, ["--datagram-bytes", str(limit)])
                runs[name].append(r)
                print(
                    f"receive: {name}: {r['us_per_message']:.1f} us per message, loop {r['loop_cpu_pct']:.1f} % "
                    f"of a core at {r['messages_per_s']:.0f} msg/s, {r['datagrams_per_s']:.0f} datagrams/s "
                    f"(load {r['load_avg']:.1f})",
                    flush=True,
                )
    finally:
        tmp.cleanup()
    summary = {
        name: {
            "us_per_message": stats([r["us_per_message"] for r in rs]),
            "loop_cpu_pct": stats([r["loop_cpu_pct"] for r in rs]),
            "messages_per_s": statistics.median(r["messages_per_s"] for r in rs),
            "datagrams_per_s": statistics.median(r["datagrams_per_s"] for r in rs),
            "load_avg": stats([r["load_avg"] for r in rs]),
        }
        for name, rs in runs.items()
    }
    result = {
        "n": args.n,
        "rate_hz": args.rate,
        "seconds": args.seconds,
        "parsers": parsers,
        "runs": runs,
        "summary": summary,
    }
    (out / "receive.json").write_text(json.dumps(result, indent=2) + "\n")
    per_vehicle = len(datagrams) / 2.0 / args.n
    lines = [
        f"Receive path, {args.n} vehicles ({per_vehicle:.0f} messages/s each), "
        f"median of {args.repeat} x {args.seconds:g} s, event-loop thread CPU:",
        "",
        "| tree | us per message | min-max | loop CPU % of a core | messages/s | datagrams/s | load |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, sm in summary.items():
        u = sm["us_per_message"]
        lines.append(
            f"| {name} | {u['median']:.1f} | {u['min']:.1f}-{u['max']:.1f} | "
            f"{sm['loop_cpu_pct']['median']:.1f} | {sm['messages_per_s']:.0f} | {sm['datagrams_per_s']:.0f} | "
            f"{sm['load_avg']['min']:.1f}-{sm['load_avg']['max']:.1f} |"
        )
    lines += [
        "",
        "Parse only (same datagrams, this process): pymavlink `parse_buffer` "
        f"{parsers['pymavlink_us']:.2f} us, `PacketParser.parse` {parsers['receive_us']:.2f} us per message "
        f"({parsers['ratio']:.1f}x).",
    ]
    (out / "receive.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


# --- ticks: the command tick's per-vehicle work alone ----------------------------------------


def ticks_child(args: argparse.Namespace) -> int:
    """The command tick's per-vehicle work in this process, with the source tree
    ``--tree``: ``--n`` FleetVehicles of the study mission on real ``udpout`` links to one
    UDP sink (drained by a thread), a tlog; at ``--rate`` Hz for ``--seconds`` s, each tick
    (1) the delay-aware measurement's exact advance of every vehicle over 60 ms through its
    remembered commands (``fleet.advance_team`` for the team where the tree has it, else
    ``advance`` per vehicle), (2) the tick records encoded and logged, (3) the commands built,
    protected, packed, logged and sent as one SendBatch (the tree's team path,
    ``fleet.send_inputs``, where it has one, else ``send_input`` per vehicle). Prints the
    main thread's CPU per vehicle-tick of each part (JSON)."""
    sys.path.insert(0, str(Path(args.tree).resolve()))
    import numpy as np

    import gcs
    from gcs.mavlink import tick_records
    from gcs.mavlink.link import Link, LinkConfig, SendBatch, mavlink
    from gcs.mavlink.telemetry import VehicleTelemetry
    from gcs.mavlink.tlog import TlogWriter
    from gcs.station import fleet

    n, rate, seconds = args.n, args.rate, args.seconds
    h = 1.0 / rate
    m = _team_mission(n, rate, 10.0)
    out = Path(tempfile.mkdtemp(prefix="bench-ticks-"))
    sink = socket_mod.socket(socket_mod.AF_INET, socket_mod.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(0.2)
    stop = threading.Event()

    def drain() -> None:
        while not stop.is_set():
            try:
                sink.recv(2048)
            except OSError:
                pass

    th = threading.Thread(target=drain, daemon=True)
    th.start()
    tlog = TlogWriter(out / "ticks.tlog")
    port = sink.getsockname()[1]
    specs, models, limits, maps = m.vehicles(), m.vehicle_models(), m.protection_limits(), m.thrust_maps()
    vs = [
        fleet.FleetVehicle(
            i,
            specs[i],
            Link(f"udpout:127.0.0.1:{port}", tlog=tlog),
            VehicleTelemetry(specs[i].system_id),
            models[i],
            limits[i],
            maps[i],
        )
        for i in range(n)
    ]
    mav = mavlink.MAVLink(None, srcSystem=LinkConfig().source_system, srcComponent=tick_records.TICK_COMPONENT)
    rng = np.random.default_rng(1)
    team = hasattr(fleet, "send_inputs")
    team_advance = hasattr(fleet, "advance_team")
    parts = {"advance": 0.0, "records": 0.0, "commands": 0.0}
    ticks = int(seconds * rate)
    warm = int(rate)
    x = rng.normal(size=(n, 10)) * 0.01
    t_next = time.monotonic()
    for k in range(warm + ticks):
        t_next += h
        time.sleep(max(0.0, t_next - time.monotonic()))
        now = time.monotonic()
        u = rng.normal(size=(n, 4)) * [0.05, 0.05, 0.1, 0.1]
        yaw = x[:, 8]
        c0 = time.thread_time()
        if team_advance:
            fleet.advance_team(vs, x, [now - 0.06] * n, now, [0.01] * n)
        else:
            for v in vs:
                v.advance(x[v.index], now - 0.06, now, uplink_s=0.01)
        c1 = time.thread_time()
        flags = [0] * n
        tlog.write_many([(pk, now) for pk in tick_records.encode(mav, tick_records.TICK_NAME, k, x, x, u, flags, 0)])
        c2 = time.thread_time()
        with SendBatch() as batch:
            if team:
                fleet.send_inputs(vs, u, h, yaw, batch)
            else:
                for v in vs:
                    v.send_input(u[v.index], h, yaw[v.index], batch)
        c3 = time.thread_time()
        if k >= warm:
            parts["advance"] += c1 - c0
            parts["records"] += c2 - c1
            parts["commands"] += c3 - c2
    stop.set()
    th.join()
    sent = sum(v.commands_sent for v in vs)
    for v in vs:
        v.link.close()
    sink.close()
    tlog.close()
    import shutil

    shutil.rmtree(out, ignore_errors=True)
    vt = ticks * n
    res = {f"{key}_us": 1e6 * val / vt for key, val in parts.items()}
    res.update(
        tree=str(Path(gcs.__file__).resolve().parents[1]),
        team_path=team,
        team_advance=team_advance,
        n=n,
        rate_hz=rate,
        vehicle_ticks=vt,
        commands_sent=sent,
        total_us=sum(res.values()),
    )
    print(json.dumps(res))
    return 0


def _tree_child(
    subcommand: str, name: str, tree: Path, args: argparse.Namespace, env: dict[str, str], extra: Sequence[str] = ()
) -> dict:
    """Run this script's internal ``subcommand`` (``_receive``, ``_ticks``) in a child
    process with gcs imported from ``tree`` (``extra``: more arguments); its JSON result
    (last stdout line) with the load average after it."""
    cmd = [sys.executable, str(Path(__file__).resolve()), subcommand, "--tree", str(tree)]
    cmd += ["--n", str(args.n), "--rate", str(args.rate), "--seconds", str(args.seconds), *extra]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=str(tree), timeout=600)
    if p.returncode != 0:
        raise RuntimeError(f"{name}: {p.stderr[-2000:]}")
    r = json.loads(p.stdout.strip().splitlines()[-1])
    r["load_avg"] = os.getloadavg()[0]
    return r


def ticks_bench(args: argparse.Namespace) -> int:
    """``ticks``: the command tick's per-vehicle work of this checkout and of ``--ref`` /
    ``--ref-tree`` (alternating child processes, medians; no mocks)."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    trees = [("this checkout", ROOT)]
    tmp = tempfile.TemporaryDirectory(prefix="bench-ref-")
    if args.ref_tree:
        trees.append((f"ref {args.ref_tree}", Path(args.ref_tree)))
    elif args.ref:
        trees.append((f"ref {args.ref}", extract_revision(args.ref, Path(tmp.name))))
    runs: dict[str, list[dict]] = {name: [] for name, _ in trees}
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    keys = ("advance_us", "records_us", "commands_us", "total_us")
    try:
        for _ in range(args.repeat):
            for name, tree in trees:
                r = _tree_child("_ticks", name, tree, args, env)
                runs[name].append(r)
                print(
                    f"ticks: {name}: "
                    + ", ".join(f"{key} {r[key]:.1f}" for key in keys)
                    + f" (load {r['load_avg']:.1f})",
                    flush=True,
                )
    finally:
        tmp.cleanup()
    summary = {name: {key: stats([r[key] for r in rs]) for key in keys} for name, rs in runs.items()}
    (out / "ticks.json").write_text(
        json.dumps({"n": args.n, "rate_hz": args.rate, "runs": runs, "summary": summary}, indent=2) + "\n"
    )
    lines = [
        f"Command tick, {args.n} vehicles at {args.rate:g} Hz, median of {args.repeat} x {args.seconds:g} s, "
        "main-thread CPU per vehicle-tick, us (min-max):",
        "",
        "| tree | advance (measurement) | tick records | commands (build, protect, pack, log, send) | total |",
        "|---|---|---|---|---|",
    ]
    for name, sm in summary.items():
        lines.append(
            f"| {name} | "
            + " | ".join(f"{sm[k]['median']:.1f} ({sm[k]['min']:.1f}-{sm[k]['max']:.1f})" for k in keys)
            + " |"
        )
    (out / "ticks.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


# --- run: the station under N mocks -------------------------------------------------------

SAMPLE_S = 0.5
"""Period of the in-process sampler (phase, CPU, link counters), s."""


def renice_all_threads(pid: int, nice: int) -> None:
    """Set the nice value of every thread of ``pid`` (Linux applies it per thread)."""
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            os.setpriority(os.PRIO_PROCESS, int(tid), nice)
        except OSError:
            pass


def _team_mission(
    n: int, rate: float, duration: float, link_timeout_s: float | None = None, on_link_loss: str | None = None
):
    """The study mission with its final hold stretched to a ``duration`` s mission phase,
    optionally with another link timeout / link-loss policy."""
    from gcs.mission import Mission, MissionFile
    from gcs.planning import mission_path
    from gcs.studies.scale import team_mission

    base = team_mission(n, rate_hz=rate, hold_s=3.0)
    hold = max(0.0, 3.0 + duration - mission_path(base).duration)
    m = team_mission(n, rate_hz=rate, hold_s=hold)
    if link_timeout_s is None and on_link_loss is None:
        return m
    data = m.spec.model_dump(mode="json", exclude_unset=True)
    fs = data.setdefault("failsafe", {})
    if link_timeout_s is not None:
        fs["link_timeout_s"] = link_timeout_s
    if on_link_loss is not None:
        fs["on_link_loss"] = on_link_loss
    return Mission(MissionFile.model_validate(data), source=m.source)


class _Sampler(threading.Thread):
    """Samples the flying station every SAMPLE_S s: phase, own and children's CPU, the
    machine's busy time, the links' message counters. Starts py-spy at the mission."""

    def __init__(self, station, out: Path, profile_s: float | None) -> None:
        super().__init__(name="bench-sampler", daemon=True)
        self.station, self.out, self.profile_s = station, out, profile_s
        self.rows: list[dict] = []
        self.stop = threading.Event()
        self.pyspy: list[subprocess.Popen] = []

    def run(self) -> None:
        pid = os.getpid()
        while not self.stop.is_set():
            st = self.station
            rx = tx = 0
            for link in list(st.links.values()):
                c = link.counters
                rx += c.messages_received
                tx += c.messages_sent
            busy, total = machine_busy_s()
            kids, nkids = children_cpu_s(pid)
            self.rows.append(
                {
                    "t": time.monotonic(),
                    "wall": time.time(),
                    "phase": st.phase,
                    "cpu_s": proc_cpu_s(pid),
                    "children_cpu_s": kids,
                    "children": nkids,
                    "busy_s": busy,
                    "total_s": total,
                    "rx": rx,
                    "tx": tx,
                    "tick": st.tick,
                }
            )
            if st.phase == "mission" and not self.pyspy and self.profile_s:
                # all active threads (Python and the system calls they wait in), and the GIL holder only
                for name, extra in (("pyspy.raw", []), ("pyspy_gil.raw", ["--gil"])):
                    self.pyspy.append(
                        subprocess.Popen(
                            [
                                "py-spy",
                                "record",
                                "--pid",
                                str(pid),
                                "--duration",
                                str(int(self.profile_s)),
                                "--rate",
                                "100",
                                "--format",
                                "raw",
                                "--threads",
                                "--nonblocking",
                                "--output",
                                str(self.out / name),
                                *extra,
                            ],
                            stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL,
                        )
                    )
            self.stop.wait(SAMPLE_S)


def _window(rows: list[dict], phase: str) -> dict | None:
    """Rates over the samples in ``phase`` (first to last sample of it)."""
    sel = [r for r in rows if r["phase"] == phase]
    if len(sel) < 2:
        return None
    a, b = sel[0], sel[-1]
    dt = b["t"] - a["t"]
    if b["children"] != a["children"]:  # a mock exited inside the window: its CPU left the sum
        kids = None
    else:
        kids = 100.0 * (b["children_cpu_s"] - a["children_cpu_s"]) / dt
    return {
        "duration_s": dt,
        "wall_start": a["wall"],
        "wall_end": b["wall"],
        "station_cpu_pct": 100.0 * (b["cpu_s"] - a["cpu_s"]) / dt,
        "mocks_cpu_pct": kids,
        "mocks": b["children"],
        "machine_busy_pct": 100.0
        * (b["busy_s"] - a["busy_s"])
        / dt
        * (os.cpu_count() or 1)
        / max(1e-9, (b["total_s"] - a["total_s"]) / dt),
        "telemetry_msgs_per_s": (b["rx"] - a["rx"]) / dt,
        "sent_msgs_per_s": (b["tx"] - a["tx"]) / dt,
    }


def fly_child(args: argparse.Namespace) -> int:
    """One case, in this process: plan, start the mocks, fly, write bench_case.json."""
    import asyncio

    from gcs.station.dryrun import start_dry_run
    from gcs.station.flight import FlightAborted, FlightOptions, Station

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()
    mission = _team_mission(args.n, args.rate, args.duration, args.link_timeout, args.on_link_loss)
    station = Station(mission, FlightOptions(out_dir=out / "flight", strategy=args.strategy, profile="mock"))
    t = time.perf_counter()
    station.make_plan()
    plan_s = time.perf_counter() - t
    print(
        f"bench: {mission.spec.name} at {args.rate:g} Hz, {args.strategy}: plan {plan_s:.2f} s, "
        f"{station.plan.n_ticks} ticks",
        flush=True,
    )
    mocks = start_dry_run(mission, processes=args.mock_processes)
    if args.mock_nice:
        for p in mocks.procs:
            renice_all_threads(p.pid, args.mock_nice)
    sampler = _Sampler(station, out, args.duration - 4.0 if args.profile else None)
    sampler.start()
    outcome, error = "completed", None
    try:
        asyncio.run(station.fly(connections=mocks.connections))
    except FlightAborted as err:
        outcome, error = "aborted", str(err)
    finally:
        sampler.stop.set()
        sampler.join(2.0)
        mocks.stop()
        for spy in sampler.pyspy:
            try:
                spy.wait(30)
            except subprocess.TimeoutExpired:
                spy.kill()
    fs = mission.spec.failsafe
    result = {
        "n": args.n,
        "rate_hz": args.rate,
        "strategy": args.strategy,
        "plan_s": plan_s,
        "mock_nice": args.mock_nice,
        "mock_processes": len(mocks.procs),
        "failsafe": {"link_timeout_s": fs.link_timeout_s, "on_link_loss": fs.on_link_loss},
        "load_avg_before": load_before,
        "load_avg_after": os.getloadavg(),
        "mission_ticks": station.plan.n_ticks,
        "outcome": outcome,
        "error": error,
        "phases": {ph: _window(sampler.rows, ph) for ph in ("preflight", "takeoff", "handover", "mission", "land")},
    }
    (out / "bench_case.json").write_text(json.dumps(result, indent=2) + "\n")
    return 0


def tlog_ticks(tlog: Path, t0: float, h: float, n_streamed: int, vehicle_sysids: set[int]) -> dict:
    """Send-side timing of the mission ticks from the tlog, where every packet is logged with
    its send time (wall clock, the clock of ``t0``, the summary's tick-0 time); since the
    batched tlog, a tick's records all carry the time just before its first send (burst 0;
    the summary's ``command_ticks.sent`` has when the sends were done).

    The streamer sends one SET_ATTITUDE_TARGET per vehicle per tick, so the i-th command
    to each vehicle after ``t0`` belongs to the i-th streamed tick; its number is the
    station's own, round((first send - t0) / h), so lateness lies in (-h/2, h/2] as in the
    summary's. Lateness of a tick = its last command's send time - (t0 + k h). Also the
    telemetry records (from the vehicles) per second over the mission."""
    import numpy as np

    from gcs.replay.decode import load_log

    log = load_log(str(tlog))
    sat = log.series("SET_ATTITUDE_TARGET")
    mine = ~np.isin(sat.sysid, list(vehicle_sysids)) & (sat.time >= t0 - 0.5 * h)
    per_vehicle = []
    for sysid in sorted(vehicle_sysids):
        t = sat.time[mine & (sat["target_system"] == sysid)][:n_streamed]
        per_vehicle.append(t)
    n = min(len(t) for t in per_vehicle) if per_vehicle else 0
    if n == 0:
        return {"ticks": 0}
    T = np.stack([t[:n] for t in per_vehicle])  # (vehicles, ticks)
    first, last = T.min(axis=0), T.max(axis=0)
    k = np.rint((first - t0) / h).astype(int)
    late = last - (t0 + k * h)
    spread = last - first
    # The summary's grid starts at the first mission tick's *wake* time, so a late first
    # tick shifts every later one early (negative lateness), and a resynchronization after
    # a stall moves the streamer to another phase. An estimate of where the streamer's
    # own schedule lies on the grid (lowest first-send lateness, 0.5 % quantile; it also
    # contains the compute before the first send): kept in the JSON, not in the table.
    offset = float(np.percentile(first - (t0 + k * h), 0.5))
    adj = late - offset
    t_end = t0 + (k[-1] + 1) * h
    rec = log.records
    from_vehicles = np.isin(rec.sysid, list(vehicle_sysids)) & (rec.time >= t0) & (rec.time < t_end)
    return {
        "ticks": int(n),
        "share_last_sent_within_5ms": float(np.mean(late <= 0.005)),
        "p50_ms": float(np.percentile(late, 50) * 1e3),
        "p99_ms": float(np.percentile(late, 99) * 1e3),
        "max_ms": float(late.max() * 1e3),
        "burst_p50_ms": float(np.percentile(spread, 50) * 1e3),
        "burst_p99_ms": float(np.percentile(spread, 99) * 1e3),
        "schedule_offset_ms": offset * 1e3,
        "vs_schedule_share_within_5ms": float(np.mean(adj <= 0.005)),
        "vs_schedule_p50_ms": float(np.percentile(adj, 50) * 1e3),
        "vs_schedule_p99_ms": float(np.percentile(adj, 99) * 1e3),
        "telemetry_records_per_s": float(from_vehicles.sum() / (t_end - t0)),
    }


def pyspy_table(raw: Path, top: int = 25) -> dict:
    """Where the station's time went: py-spy raw samples per thread and per function."""
    import re
    from collections import Counter

    by_thread: Counter[str] = Counter()
    self_t: Counter[str] = Counter()
    incl_main: Counter[str] = Counter()
    total = 0
    for line in raw.read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        if not n.isdigit():
            continue
        n_i = int(n)
        frames = stack.split(";")
        thread = re.sub(r"^thread \(\d+\):\s*", "", frames[0]).strip()
        thread = re.sub(r"mavlink-rx .*", "mavlink-rx (all links)", thread)
        total += n_i
        by_thread[thread] += n_i
        self_t[frames[-1]] += n_i
        if "MainThread" in frames[0]:
            for f in set(frames[1:]):
                incl_main[f] += n_i
    return {
        "samples": total,
        "threads": [{"thread": k, "share": v / total} for k, v in by_thread.most_common()],
        "self": [{"frame": k, "share": v / total} for k, v in self_t.most_common(top)],
        "main_thread_inclusive": [{"frame": k, "share": v / total} for k, v in incl_main.most_common(top)],
    }


RECEIVE_FRAMES = ("Link._on_readable", "Link._dispatch ")
"""py-spy frames of the receive path (UDP read in the loop; stream links' batches)."""
TICK_FRAMES = ("TickLoop.run",)
"""py-spy frames of the command ticks (measure, law, protection, send)."""


def cpu_split(raw: Path) -> dict:
    """Shares of the station's busy main-thread samples (py-spy raw, of the GIL holder:
    ``run`` uses ``--gil``; samples waiting in ``epoll`` left out) in the receive path, in
    the command ticks and elsewhere."""
    busy = receive = tick = 0
    for line in raw.read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        if not n.isdigit() or "MainThread" not in stack.split(";")[0]:
            continue
        leaf = stack.rsplit(";", 1)[-1]
        if "select (selectors.py" in leaf or "poll (selectors.py" in leaf:  # waiting for the next event
            continue
        k = int(n)
        busy += k
        if any(f in stack for f in RECEIVE_FRAMES):
            receive += k
        elif any(f in stack for f in TICK_FRAMES):
            tick += k
    if not busy:
        return {}
    return {
        "busy_samples": busy,
        "receive": receive / busy,
        "ticks": tick / busy,
        "other": (busy - receive - tick) / busy,
    }


def per_unit_costs(res: dict) -> dict | None:
    """Station CPU per received message and per vehicle-tick (us of one core): the mission
    phase's CPU shared out by the profile's split."""
    split, m = res.get("cpu_split"), ((res.get("phases") or {}).get("mission") or {})
    ticks = (res.get("command_ticks") or {}).get("ticks")
    if not split or not m.get("station_cpu_pct") or not m.get("telemetry_msgs_per_s") or not ticks:
        return None
    cpu_s = m["station_cpu_pct"] / 100.0  # core-seconds per second
    vehicle_ticks_per_s = res["n"] * min(res["rate_hz"], ticks / max(1e-9, m["duration_s"]))
    return {
        "us_per_message": 1e6 * cpu_s * split["receive"] / m["telemetry_msgs_per_s"],
        "us_per_vehicle_tick": 1e6 * cpu_s * split["ticks"] / vehicle_ticks_per_s,
        "receive_cpu_pct": 100 * cpu_s * split["receive"],
        "ticks_cpu_pct": 100 * cpu_s * split["ticks"],
        "other_cpu_pct": 100 * cpu_s * split["other"],
    }


def run_cases(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # cases of earlier invocations into the same folder stay in the table (a re-run replaces its own)
    prev = out / "station.json"
    results = json.loads(prev.read_text()).get("cases", []) if prev.exists() else []
    for case in args.case or ["20x50", "50x20"]:
        n_s, _, rate_s = case.partition("x")
        n, rate = int(n_s), float(rate_s)
        folder = out / (
            f"n{n}-{rate:g}hz-{args.strategy}"
            + (f"-nice{args.mock_nice}" if args.mock_nice else "")
            + (f"-procs{args.mock_processes}" if args.mock_processes else "")
            + ("-profile" if args.profile else "")
        )
        folder.mkdir(parents=True, exist_ok=True)
        cmd = [
            sys.executable,
            str(Path(__file__).resolve()),
            "_fly",
            "--n",
            str(n),
            "--rate",
            str(rate),
            "--duration",
            str(args.duration),
            "--strategy",
            args.strategy,
            "--out",
            str(folder),
        ]
        if args.profile:
            cmd.append("--profile")
        if args.mock_nice:
            cmd += ["--mock-nice", str(args.mock_nice)]
        if args.mock_processes:
            cmd += ["--mock-processes", str(args.mock_processes)]
        cmd += ["--link-timeout", str(args.link_timeout), "--on-link-loss", args.on_link_loss]
        print(f"bench: case {n} vehicles at {rate:g} Hz ({args.strategy}), folder {folder}", flush=True)
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
        with open(folder / "station.log", "w") as log:
            t = time.monotonic()
            code = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=str(ROOT))
        wall = time.monotonic() - t
        case_file = folder / "bench_case.json"
        results = [r for r in results if r.get("folder") != folder.name]
        if not case_file.exists():
            results.append(
                {
                    "n": n,
                    "rate_hz": rate,
                    "strategy": args.strategy,
                    "folder": folder.name,
                    "outcome": f"bench child exit {code}",
                    "wall_s": wall,
                }
            )
            _save(out, results, args.duration)
            continue
        res = json.loads(case_file.read_text())
        res["wall_s"] = wall
        res["folder"] = folder.name
        res["command"] = "python tools/bench_station.py run --case {}x{:g} --duration {:g} --strategy {}{}{}{}".format(
            n,
            rate,
            args.duration,
            args.strategy,
            " --profile" if args.profile else "",
            f" --mock-nice {args.mock_nice}" if args.mock_nice else "",
            f" --mock-processes {args.mock_processes}" if args.mock_processes else "",
        )
        res["link_events"] = [
            e for e in (summ_events(folder) or []) if e.get("kind") in ("link-lost", "link-back", "failsafe", "stall")
        ]
        summary_file = folder / "flight" / "summary.json"
        if summary_file.exists():
            summ = json.loads(summary_file.read_text())
            res["command_ticks"] = summ.get("command_ticks")
            res["figures"] = {k: summ.get("figures", {}).get(k) for k in ("tatd_3d_m", "ticks_flown")}
            res["replans"] = len(summ.get("replans") or [])
            res["replan_compute_ms_max"] = summ.get("replan_compute_ms_max")
            res["summary_outcome"] = summ.get("outcome")
            sysids = {v["sysid"] for v in summ.get("vehicles", [])}
            if summ.get("mission_start_unix"):
                res["tlog_ticks"] = tlog_ticks(
                    folder / "flight" / "flight.tlog",
                    summ["mission_start_unix"],
                    1.0 / rate,
                    (summ.get("command_ticks") or {}).get("ticks", 0),
                    sysids,
                )
        if (folder / "pyspy.raw").exists():
            res["profile"] = pyspy_table(folder / "pyspy.raw")
        if (folder / "pyspy_gil.raw").exists():
            res["profile_gil"] = pyspy_table(folder / "pyspy_gil.raw")
            # the GIL holder's samples: a thread preempted in a system call (sendto waking a
            # mock) has released the GIL, so these are nearer the CPU than all active samples
            res["cpu_split"] = cpu_split(folder / "pyspy_gil.raw")
            res["per_unit"] = per_unit_costs(res)
        results.append(res)
        _save(out, results, args.duration)
    md = station_table(results)
    (out / "station.md").write_text(md)
    print(md)
    return 0


def _save(out: Path, results: list[dict], duration: float) -> None:
    (out / "station.json").write_text(
        json.dumps(
            {
                "cases": results,
                "duration_s": duration,
                "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
            },
            indent=2,
        )
        + "\n"
    )


def retable(out: Path) -> int:
    """Recompute each case's tlog figures and rewrite station.md from station.json."""
    doc = json.loads((out / "station.json").read_text())
    for r in doc["cases"]:
        folder = out / r.get("folder", "")
        summary_file = folder / "flight" / "summary.json"
        if not summary_file.exists():
            continue
        summ = json.loads(summary_file.read_text())
        if summ.get("mission_start_unix"):
            r["tlog_ticks"] = tlog_ticks(
                folder / "flight" / "flight.tlog",
                summ["mission_start_unix"],
                1.0 / r["rate_hz"],
                (summ.get("command_ticks") or {}).get("ticks", 0),
                {v["sysid"] for v in summ.get("vehicles", [])},
            )
    (out / "station.json").write_text(json.dumps(doc, indent=2) + "\n")
    md = station_table(doc["cases"])
    (out / "station.md").write_text(md)
    print(md)
    return 0


def summ_events(folder: Path) -> list[dict] | None:
    f = folder / "flight" / "summary.json"
    return json.loads(f.read_text()).get("events") if f.exists() else None


def _f(v, spec: str = ".1f", none: str = "-") -> str:
    return none if v is None else format(v, spec)


def _sent_figures(ct: dict, tt: dict) -> tuple[dict, float | None]:
    """When each tick's last command went out: the station's own measure (summary.json
    ``command_ticks.sent``, after the tick's batch was sent) where the flight has it, else
    the tlog's send stamps (before the batched tlog they were per packet; now all of a
    tick's records carry the time just before its first send). Returns (figures, share %)."""
    sent = ct.get("sent")
    if sent and sent.get("ticks"):
        return sent, 100 * sent["share_within_5ms"]
    return tt, (100 * tt["share_last_sent_within_5ms"] if tt.get("ticks") else None)


def station_table(results: list[dict]) -> str:
    lines = [
        "| run | vehicles x rate | strategy | outcome | ticks | within 5 ms (wake) | p99 / max wake lateness ms "
        "| last command sent within 5 ms | p50 / p99 send lateness ms | p50 / p99 send burst ms "
        "| station CPU % | mocks CPU % (sum) | machine busy % (of 200) | telemetry msgs/s | commands/s "
        "| TATD 3-D m | plan s | link-lost events | load avg before/after |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        ct = r.get("command_ticks") or {}
        tt = r.get("tlog_ticks") or {}
        m = (r.get("phases") or {}).get("mission") or {}
        share = ct.get("share_within_5ms")
        sent, sent_share = _sent_figures(ct, tt)
        nice = f" (mocks nice {r['mock_nice']})" if r.get("mock_nice") else ""
        if r.get("mock_processes"):
            nice += f" ({r['mock_processes']} mock processes)"
        figures = r.get("figures") or {}
        load_before = (r.get("load_avg_before") or [None])[0]
        load_after = (r.get("load_avg_after") or [None])[0]
        lost = sum(e.get("kind") == "link-lost" for e in r.get("link_events") or [])
        lines.append(
            f"| {r.get('folder', '-')} | {r['n']} x {r['rate_hz']:g} Hz | {r['strategy']}{nice} "
            f"| {r.get('summary_outcome') or r.get('outcome')} "
            f"| {ct.get('ticks', '-')} | {_f(None if share is None else 100 * share, '.2f')} % "
            f"| {_f(ct.get('p99_ms'), '.2f')} / {_f(ct.get('max_ms'), '.1f')} "
            f"| {_f(sent_share, '.2f')} % "
            f"| {_f(sent.get('p50_ms'), '.1f')} / {_f(sent.get('p99_ms'), '.1f')} "
            f"| {_f(tt.get('burst_p50_ms'), '.1f')} / {_f(tt.get('burst_p99_ms'), '.1f')} "
            f"| {_f(m.get('station_cpu_pct'))} | {_f(m.get('mocks_cpu_pct'))} "
            f"| {_f(m.get('machine_busy_pct'))} | {_f(m.get('telemetry_msgs_per_s'), '.0f')} "
            f"| {_f(m.get('sent_msgs_per_s'), '.0f')} | {_f(figures.get('tatd_3d_m'), '.3g')} "
            f"| {_f(r.get('plan_s'), '.2f')} | {lost} | {_f(load_before, '.1f')} / {_f(load_after, '.1f')} |"
        )
    for r in results:
        pu = r.get("per_unit")
        if pu:
            lines += [
                "",
                f"{r.get('folder')}: station CPU shared out by the profile: receive path "
                f"{pu['receive_cpu_pct']:.1f} % ({pu['us_per_message']:.1f} us per received message), "
                f"command ticks {pu['ticks_cpu_pct']:.1f} % ({pu['us_per_vehicle_tick']:.1f} us per "
                f"vehicle-tick), other {pu['other_cpu_pct']:.1f} % (one core = 100 %).",
            ]
    for r in results:
        for key, what in (("profile", "active threads, system calls included"), ("profile_gil", "the GIL holder")):
            p = r.get(key)
            if not p or not p["samples"]:
                continue
            lines += [
                "",
                f"Where the station's time goes, {r['n']} x {r['rate_hz']:g} Hz (py-spy at 100 Hz, "
                f"{p['samples']} samples of {what}):",
                "",
                "| thread | share |",
                "|---|---|",
            ]
            lines += [f"| {t['thread']} | {100 * t['share']:.1f} % |" for t in p["threads"][:8]]
            lines += ["", "| innermost frame (self time) | share |", "|---|---|"]
            lines += [f"| `{t['frame']}` | {100 * t['share']:.1f} % |" for t in p["self"][:15]]
            lines += ["", "| main thread, inclusive | share |", "|---|---|"]
            lines += [f"| `{t['frame']}` | {100 * t['share']:.1f} % |" for t in p["main_thread_inclusive"][:15]]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    mc = sub.add_parser("mock-cpu", help="CPU share of one mock process, this checkout against a reference")
    mc.add_argument("--ref", help="git revision to compare against (extracted with git archive)")
    mc.add_argument("--ref-tree", help="a source folder to compare against instead of --ref")
    mc.add_argument("--tree", action="append", metavar="NAME=DIR", help="more source folders to run side by side")
    mc.add_argument("--window", type=float, default=20.0, help="measurement window, s")
    mc.add_argument("--repeat", type=int, default=5, help="windows per phase")
    mc.add_argument(
        "--group",
        type=int,
        default=0,
        metavar="K",
        help="instead: K vehicles in one process (one loop) against K processes of one (this checkout, "
        "or --ref-tree), CPU per vehicle",
    )
    mc.add_argument("--rate", type=float, default=50.0, help="with --group: stream rate asked of each vehicle, Hz")
    mc.add_argument("--out", default=str(ROOT / "runs" / "bench-station"))
    rt = sub.add_parser("table", help="recompute the tlog figures and the table of an existing --out folder")
    rt.add_argument("--out", default=str(ROOT / "runs" / "bench-station"))
    rn = sub.add_parser("run", help="dry runs with many mocks: tick timing, CPU, telemetry rate")
    rn.add_argument("--case", action="append", metavar="NxRATE", help="vehicles x command rate (default 20x50, 50x20)")
    rn.add_argument("--duration", type=float, default=60.0, help="mission phase length, s")
    rn.add_argument("--strategy", default="closed", choices=["closed", "semi-open", "open", "lqr"])
    rn.add_argument("--profile", action="store_true", help="sample the station with py-spy during the mission")
    rn.add_argument(
        "--mock-nice",
        type=int,
        default=0,
        help="run the mocks at this nice value (e.g. 10), so that they yield the CPU to the station",
    )
    rn.add_argument(
        "--mock-processes",
        type=int,
        default=None,
        help="serve the mocks from this many processes (start_dry_run's processes; default its own rule)",
    )
    rn.add_argument(
        "--link-timeout",
        type=float,
        default=5.0,
        help="mission failsafe.link_timeout_s (the study mission's own is 1.5 s)",
    )
    rn.add_argument(
        "--on-link-loss",
        default="continue",
        choices=["hold", "continue"],
        help="mission failsafe.on_link_loss: continue (default) keeps the flight going and "
        "reports the link-lost events, so that one starved mock does not end the measurement",
    )
    rn.add_argument("--out", default=str(ROOT / "runs" / "bench-station"))
    rc = sub.add_parser("receive", help="CPU per received message of the station's receive path (and of --ref)")
    rc.add_argument("--n", type=int, default=20, help="vehicles (one udpin link each)")
    rc.add_argument("--rate", type=float, default=50.0, help="telemetry stream rate, Hz")
    rc.add_argument("--seconds", type=float, default=10.0, help="measured seconds per run")
    rc.add_argument("--repeat", type=int, default=3, help="runs per tree")
    rc.add_argument("--ref", help="git revision to compare against (extracted with git archive)")
    rc.add_argument("--ref-tree", help="a source folder to compare against instead of --ref")
    rc.add_argument(
        "--datagram-bytes",
        type=int,
        default=0,
        help="each vehicle's packets of one tick joined into datagrams of at most this many bytes, "
        "as a mock with --datagram-bytes sends them (0, the mock's default: one packet per datagram)",
    )
    rc.add_argument("--ref-datagram-bytes", type=int, help="the same for the reference (default: --datagram-bytes)")
    rc.add_argument("--out", default=str(ROOT / "runs" / "bench-station"))
    rcc = sub.add_parser("_receive")  # internal: one receive-path run, gcs imported from --tree
    rcc.add_argument("--tree", required=True)
    rcc.add_argument("--n", type=int, required=True)
    rcc.add_argument("--rate", type=float, required=True)
    rcc.add_argument("--seconds", type=float, required=True)
    rcc.add_argument("--datagram-bytes", type=int, default=0)
    tk = sub.add_parser("ticks", help="CPU per vehicle-tick of the command tick's work (and of --ref), no mocks")
    tk.add_argument("--n", type=int, default=20, help="vehicles")
    tk.add_argument("--rate", type=float, default=50.0, help="command rate, Hz")
    tk.add_argument("--seconds", type=float, default=10.0, help="measured seconds per run")
    tk.add_argument("--repeat", type=int, default=3, help="runs per tree")
    tk.add_argument("--ref", help="git revision to compare against (extracted with git archive)")
    tk.add_argument("--ref-tree", help="a source folder to compare against instead of --ref")
    tk.add_argument("--out", default=str(ROOT / "runs" / "bench-station"))
    tkc = sub.add_parser("_ticks")  # internal: one tick run, gcs imported from --tree
    tkc.add_argument("--tree", required=True)
    tkc.add_argument("--n", type=int, required=True)
    tkc.add_argument("--rate", type=float, required=True)
    tkc.add_argument("--seconds", type=float, required=True)
    fc = sub.add_parser("_fly")  # internal: one case in its own process
    fc.add_argument("--n", type=int, required=True)
    fc.add_argument("--rate", type=float, required=True)
    fc.add_argument("--duration", type=float, required=True)
    fc.add_argument("--strategy", required=True)
    fc.add_argument("--profile", action="store_true")
    fc.add_argument("--mock-nice", type=int, default=0)
    fc.add_argument("--mock-processes", type=int, default=None)
    fc.add_argument("--link-timeout", type=float, default=None)
    fc.add_argument("--on-link-loss", default=None)
    fc.add_argument("--out", required=True)
    args = ap.parse_args()
    if args.cmd == "mock-cpu":
        return mock_cpu_group(args) if args.group else mock_cpu(args)
    if args.cmd == "run":
        return run_cases(args)
    if args.cmd == "table":
        return retable(Path(args.out))
    if args.cmd == "_fly":
        return fly_child(args)
    if args.cmd == "receive":
        return receive(args)
    if args.cmd == "_receive":
        return receive_child(args)
    if args.cmd == "ticks":
        return ticks_bench(args)
    if args.cmd == "_ticks":
        return ticks_child(args)
    return 2


if __name__ == "__main__":
    sys.exit(main())
