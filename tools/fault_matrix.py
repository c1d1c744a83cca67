"""The fault matrix of docs/reliability.md, and the soak run, in one command.

    python tools/fault_matrix.py                  # every fault of FAULTS -> docs/reliability.md
    python tools/fault_matrix.py --only jitter    # one row (printed, file not written)
    python tools/fault_matrix.py --soak           # 10-min soak: 5 vehicles, 20 % loss, 100 ms jitter, + clean run

Each row is one real flight: the mocks in their own processes (with the fault injected,
see gcs.mock.faults), the station as `gcs fly` in another, over UDP on 127.0.0.1. The
verdict checks what the station must do for that fault (keep flying, or fail safe as
the mission's failsafe says) and that every SET_ATTITUDE_TARGET in the .tlog is
protected (unit quaternion, |roll|, |pitch| <= max tilt, thrust in [0, 1], mask 7).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs.mission import load_mission  # noqa: E402
from gcs.station.dryrun import mock_vehicles, start_dry_run  # noqa: E402

WAYPOINTS = ROOT / "missions" / "waypoints.yaml"
HANDOVER = "formation controller in command"


def write_mission(path: Path, base: Path, updates: dict) -> Path:
    """A mission file derived from ``base`` with nested ``updates``."""
    m = load_mission(base).with_updates(updates)
    path.write_text(yaml.safe_dump(m.spec.model_dump(mode="json"), sort_keys=False))
    return path


def short_mission(tmp: Path, **extra: Any) -> Path:
    """waypoints.yaml on a 3 m straight leg with a 1 s hold (as tests/flights.py)."""
    upd: dict[str, Any] = {"path": {"waypoints": [[0.0, 0.0, 1.8], [3.0, 0.0, 1.8]], "hold_s": 1.0}}
    upd.update(extra)
    return write_mission(tmp / "short.yaml", WAYPOINTS, upd)


def soak_mission(tmp: Path, loops: int = 15) -> Path:
    """waypoints.yaml's closed loop flown ``loops`` times: 562 s of path at 0.25 m/s."""
    wp = [list(p) for p in load_mission(WAYPOINTS).spec.path.waypoints]
    pts = wp[:]
    for _ in range(loops - 1):
        pts += wp[1:]
    return write_mission(tmp / "soak.yaml", WAYPOINTS, {"name": "soak", "path": {"waypoints": pts}})


def protected_commands(tlog: Path) -> tuple[int, list[str]]:
    """Check every SET_ATTITUDE_TARGET the station sent; return (count, violations)."""
    from gcs.mavlink.frames import quaternion_to_euler
    from gcs.mavlink.link import mavutil

    conn = mavutil.mavlink_connection(str(tlog))
    n, bad = 0, []
    max_tilt = math.pi / 4
    while True:
        m = conn.recv_match(type=["SET_ATTITUDE_TARGET"])
        if m is None:
            break
        n += 1
        q = tuple(m.q)
        norm = math.sqrt(sum(c * c for c in q))
        if not all(math.isfinite(c) for c in q) or abs(norm - 1) >= 1e-3:
            bad.append(f"#{n}: |q| = {norm}")
            continue
        roll, pitch, _ = quaternion_to_euler(q)
        if abs(roll) > max_tilt + 1e-6 or abs(pitch) > max_tilt + 1e-6:
            bad.append(f"#{n}: roll {roll:.3f} pitch {pitch:.3f}")
        if not (0.0 <= m.thrust <= 1.0):
            bad.append(f"#{n}: thrust {m.thrust}")
        if m.type_mask != 7:
            bad.append(f"#{n}: type_mask {m.type_mask}")
    conn.close()
    return n, bad


def sample_tatd(out_dir: Path, t_start: float = 5.0) -> float | None:
    """TATD 3-D (m) of the vehicles' own position samples, not of the station's measurement.

    Each vehicle's LOCAL_POSITION_NED samples in the .tlog are put on its own clock
    (``time_boot_ms``); every command tick's station time is carried to that clock with
    the flight's TIMESYNC offset (``summary.json`` ``measurement``), the position is
    interpolated there and compared with the tick's desired position (flight.npz). So
    the figure does not depend on how the station advanced its measurements (delay-aware
    or not), only on where the vehicles were: the honest comparison of the two. Needs
    a clock offset for every vehicle (the station always runs TIMESYNC); None without.
    """
    import numpy as np

    from gcs.mavlink.geodesy import MissionOrigin, local_ned_to_enu
    from gcs.mavlink.tlog import read_tlog

    s = json.loads((out_dir / "summary.json").read_text())
    meas = s.get("measurement") or {}
    offsets = {v["drone"]: v["offset_s"] for v in meas.get("vehicles", [])}
    if not offsets or any(o is None for o in offsets.values()) or not s.get("mission_start_unix"):
        return None
    mf = Path(s["mission_file"])
    mf = mf if mf.exists() else out_dir / mf.name
    if not mf.exists():
        return None
    m = load_mission(mf)
    o = m.spec.origin
    origin = MissionOrigin(o.lat, o.lon, o.alt)
    sysid_of = {v["sysid"]: v["drone"] for v in s["vehicles"]}
    pos: dict[int, list] = {}
    vorigin: dict[int, tuple[float, float, float]] = {}
    for _, msg in read_tlog(out_dir / "flight.tlog"):
        sid = msg.get_srcSystem()
        if sid not in sysid_of or msg.get_srcComponent() != 1:
            continue
        if msg.get_type() == "GPS_GLOBAL_ORIGIN":
            vorigin[sid] = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        elif msg.get_type() == "LOCAL_POSITION_NED" and sid in vorigin:
            pos.setdefault(sid, []).append(
                ((msg.time_boot_ms + 0.5) * 1e-3, *local_ned_to_enu(msg.x, msg.y, msg.z, vorigin[sid], origin))
            )
    rec = np.load(out_dir / "flight.npz")
    t, ref = rec["t"], rec["ref"]
    ok = np.all(np.isfinite(rec["x"][:, :, 0]), axis=1) & (t >= t_start)
    if not ok.any():
        return None
    mono = s["mission_start_unix"] + t + meas["monotonic_minus_unix_s"]
    err2 = []
    for sid, drone in sorted(sysid_of.items()):
        a = np.array(pos.get(sid, []))
        if a.size == 0:
            return None
        order = np.argsort(a[:, 0], kind="stable")
        a = a[order]
        tv = mono + offsets[drone]
        p = np.stack([np.interp(tv, a[:, 0], a[:, c]) for c in (1, 2, 3)], axis=1)
        err2.append(np.sum((p - ref[:, drone - 1][:, [0, 3, 6]]) ** 2, axis=1)[ok])
    return float(np.sqrt(np.mean(np.concatenate(err2))))


@dataclass
class Flight:
    """One flight's outcome."""

    code: int
    output: str
    summary: dict
    out_dir: Path
    commands: int = 0
    violations: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    sample_tatd: float | None = None
    """TATD of the vehicles' own position samples (:func:`sample_tatd`), m."""

    @property
    def tatd(self) -> float | None:
        return self.summary.get("figures", {}).get("tatd_3d_m")

    def events(self, kind: str) -> list[dict]:
        return [e for e in self.summary.get("events", []) if e["kind"] == kind]


def start_mocks(mission: Any, extra: dict | None = None, per_vehicle: dict[int, dict] | None = None):
    """gcs.station.dryrun.start_dry_run: mocks in their own processes (``per_vehicle``: drone -> MockConfig fields)."""
    return start_dry_run(mission, extra, per_vehicle)


def fly(
    mission: Path,
    out_dir: Path,
    mock_extra: dict | None = None,
    mission_updates: dict | None = None,
    timeout: float = 240.0,
    gcs_args: tuple[str, ...] = (),
    check_tlog: bool = True,
    per_vehicle: dict[int, dict] | None = None,
) -> Flight:
    """Fly ``mission`` with mocks started here (``mock_extra``: MockConfig overrides, e.g.
    ``{"loss": 0.2, "faults": "jitter_ms=100"}``; ``per_vehicle``: drone -> overrides) and
    the station as a `gcs fly` process (run in ``out_dir``, so every path is made absolute)."""
    out_dir = Path(out_dir).resolve()
    mission = Path(mission).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    m = load_mission(mission)
    t0 = time.monotonic()
    mocks = start_mocks(m, mock_extra, per_vehicle)
    try:
        upd: dict[str, Any] = {"vehicles": mock_vehicles(m, mocks.connections)}
        upd.update(mission_updates or {})
        real = write_mission(out_dir / "mission.yaml", mission, upd)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        p = subprocess.run(
            [sys.executable, "-m", "gcs", "fly", str(real), "--out", str(out_dir), *gcs_args],
            cwd=out_dir,
            capture_output=True,
            text=True,
            timeout=timeout,
            env=env,
        )
    finally:
        mocks.stop()
    summ_path = out_dir / "summary.json"
    summary = json.loads(summ_path.read_text()) if summ_path.exists() else {}
    f = Flight(p.returncode, p.stdout + p.stderr, summary, out_dir, wall_s=time.monotonic() - t0)
    if check_tlog and (out_dir / "flight.tlog").exists():
        f.commands, f.violations = protected_commands(out_dir / "flight.tlog")
        if summary:
            try:
                f.sample_tatd = sample_tatd(out_dir)
            except (OSError, ValueError, KeyError):
                f.sample_tatd = None
    return f


# -- the matrix ------------------------------------------------------------------------


@dataclass(frozen=True)
class Case:
    """One fault: its injection, what the station must do, and the check."""

    name: str
    params: str
    mock_extra: dict
    expect: str
    check: Callable[[Flight], str | None]
    """None if the flight did what it must, else why not."""
    mission_updates: dict = field(default_factory=dict)


def _completed(max_tatd: float) -> Callable[[Flight], str | None]:
    def check(f: Flight) -> str | None:
        if f.code != 0 or f.summary.get("outcome") != "completed":
            return f"exit {f.code}, outcome {f.summary.get('outcome')}"
        if f.tatd is None or f.tatd > max_tatd:
            return f"TATD {f.tatd} m > {max_tatd} m"
        if f.events("failsafe"):
            return "unexpected failsafe"
        return None

    return check


def _failsafe(kind: str, vehicle: int) -> Callable[[Flight], str | None]:
    def check(f: Flight) -> str | None:
        if f.code != 3 or f.summary.get("outcome") != "aborted":
            return f"exit {f.code}, outcome {f.summary.get('outcome')} (want 3, aborted)"
        ev = f.events(kind)
        if not ev or ev[0]["vehicle"] != vehicle:
            return f"no {kind} event for drone {vehicle}"
        if not f.events("failsafe") or not f.events("landed"):
            return "no failsafe landing"
        return None

    return check


CLEAN_TATD = 0.1
"""TATD bound of a clean short flight: ~2 mm on an idle machine, up to ~20 mm with the
CPU shared by many flights (late command ticks); the bounds below leave room for that."""
DEGRADED_TATD = 0.3
"""TATD bound of a flight that must keep going under a fault (degraded, not lost)."""

FAULTS: list[Case] = [
    Case("none", "-", {}, "completes", _completed(CLEAN_TATD)),
    Case("loss", "20 % of telemetry", {"loss": 0.2}, "completes, TATD degraded", _completed(DEGRADED_TATD)),
    Case(
        "loss bursts",
        "all packets lost 0.5 s every 2 s",
        {"faults": "burst_every_s=2,burst_s=0.5"},
        "completes (bursts < link timeout 1.5 s)",
        _completed(DEGRADED_TATD),
    ),
    Case(
        "delay + jitter",
        "50 ms + 0..100 ms",
        {"latency_ms": 50.0, "faults": "jitter_ms=100"},
        "completes, TATD degraded",
        _completed(DEGRADED_TATD),
    ),
    Case("duplication", "30 % of packets twice", {"faults": "dup=0.3"}, "completes", _completed(DEGRADED_TATD)),
    Case(
        "reordering",
        "20 % held back 30 ms",
        {"faults": "reorder=0.2,reorder_ms=30"},
        "completes",
        _completed(DEGRADED_TATD),
    ),
    Case(
        "corruption",
        "5 % of packets, 1-3 bytes flipped",
        {"faults": "corrupt=0.05"},
        "completes; garbage counted",
        _completed(DEGRADED_TATD),
    ),
    Case(
        "short freeze",
        "drone 3 silent 0.6 s (timeout 1.5 s)",
        {"faults": "freeze_at_s=3,freeze_s=0.6"},
        "completes, TATD degraded",
        _completed(DEGRADED_TATD),
    ),
    Case(
        "freeze",
        "drone 3 silent 3 s (timeout 1.5 s, hold)",
        {"faults": "freeze_at_s=3,freeze_s=3"},
        "link-lost drone 3, team holds and lands (exit 3)",
        _failsafe("link-lost", 3),
        {"failsafe": {"link_timeout_s": 1.5, "on_link_loss": "hold"}},
    ),
    Case(
        "reboot",
        "drone 2 reboots 3 s after hand-over",
        {"faults": "reboot_at_s=3"},
        "vehicle-reset drone 2, team holds and lands (exit 3)",
        _failsafe("vehicle-reset", 2),
    ),
    Case(
        "delay, delay-aware",
        "100 ms each way",
        {"latency_ms": 100.0},
        "completes, TATD below the row without delay awareness",
        _completed(DEGRADED_TATD),
        {"controller": {"delay_aware": True}},
    ),
    Case(
        "delay, not delay-aware",
        "100 ms each way",
        {"latency_ms": 100.0},
        "completes, TATD degraded",
        _completed(DEGRADED_TATD),
        {"controller": {"delay_aware": False}},
    ),
    Case(
        "delay + jitter, delay-aware",
        "100 ms each way + 0..100 ms down",
        {"latency_ms": 100.0, "faults": "jitter_ms=100"},
        "completes, TATD below the row without delay awareness",
        _completed(DEGRADED_TATD),
        {"controller": {"delay_aware": True}},
    ),
    Case(
        "delay + jitter, not delay-aware",
        "100 ms each way + 0..100 ms down",
        {"latency_ms": 100.0, "faults": "jitter_ms=100"},
        "completes, TATD degraded",
        _completed(DEGRADED_TATD),
        {"controller": {"delay_aware": False}},
    ),
]
"""The matrix. Vehicle-only faults (freeze, reboot) are applied to one drone: see
:func:`per_vehicle_extra`."""

_ONE_VEHICLE = {"short freeze": 3, "freeze": 3, "reboot": 2}

DELAY_PAIRS = (
    ("delay, delay-aware", "delay, not delay-aware"),
    ("delay + jitter, delay-aware", "delay + jitter, not delay-aware"),
)
"""(delay-aware row, the same fault without it): the first must have the lower TATD,
both the station's (summary) and the vehicles' own (:func:`sample_tatd`)."""


def compare_pairs(rows: list[tuple[Case, Flight, str | None]]) -> list[tuple[Case, Flight, str | None]]:
    """Fail a delay-aware row whose TATD is not below its counterpart's (when both flew)."""
    by = {c.name: (c, f, why) for c, f, why in rows}
    out = []
    for c, f, why in rows:
        for aware, plain in DELAY_PAIRS:
            if c.name == aware and why is None and plain in by and by[plain][2] is None:
                g = by[plain][1]
                if not (f.tatd < g.tatd):
                    why = f"TATD {f.tatd:.4f} m not below {g.tatd:.4f} m without delay awareness"
                elif f.sample_tatd is not None and g.sample_tatd is not None and not f.sample_tatd < g.sample_tatd:
                    why = f"vehicles' TATD {f.sample_tatd:.4f} m not below {g.sample_tatd:.4f} m"
        out.append((c, f, why))
    return out


def run_case(case: Case, tmp: Path) -> tuple[Case, Flight, str | None]:
    """Fly one case; return it, the flight and the failure reason (None: pass)."""
    base = short_mission(tmp)
    drone = _ONE_VEHICLE.get(case.name)
    if drone is not None:
        f = fly(base, tmp / "flight", {}, case.mission_updates, per_vehicle={drone: case.mock_extra})
    else:
        f = fly(base, tmp / "flight", case.mock_extra, case.mission_updates)
    why = case.check(f)
    if why is None and f.violations:
        why = f"{len(f.violations)} unprotected commands, e.g. {f.violations[0]}"
    if why is None and f.commands == 0:
        why = "no command in the tlog"
    return case, f, why


def matrix_markdown(rows: list[tuple[Case, Flight, str | None]], clean_tatd: float | None) -> str:
    lines = [
        "# Reliability: the fault matrix",
        "",
        "Generated by `python tools/fault_matrix.py` (one real flight per row: five mock",
        "vehicles in their own processes with the fault injected by `gcs.mock.faults`, the",
        "station as `gcs fly`, UDP on 127.0.0.1; the short mission of tests/flights.py, a 3 m",
        "leg at 0.25 m/s). *Commands* counts the SET_ATTITUDE_TARGET in the flight's .tlog;",
        "every one is checked against the protection limits (unit quaternion, |roll|, |pitch|",
        "<= 45 deg, thrust in [0, 1], type_mask 7). Timed faults count from the hand-over.",
        "",
        "*TATD 3-D* is the summary's (the station's measured states against the plan);",
        "*vehicles' TATD* is that of the vehicles' own position samples, put on the station's",
        "clock with the flight's TIMESYNC offset (`sample_tatd`): where the vehicles really were.",
        "",
        "| fault | parameters | the station must | what it did | TATD 3-D (m) | vs clean | vehicles' TATD (m) | p99 tick lateness (ms) | commands | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for case, f, why in rows:
        kinds = [e["kind"] for e in f.summary.get("events", [])]
        did = f"{f.summary.get('outcome', 'no summary')} (exit {f.code})"
        notable = [k for k in ("link-lost", "vehicle-reset", "failsafe", "landed") if k in kinds]
        if notable:
            did += ": " + ", ".join(dict.fromkeys(notable))
        tatd = f.tatd
        ratio = f"x{tatd / clean_tatd:.1f}" if tatd is not None and clean_tatd else "-"
        st = f.sample_tatd
        lines.append(
            f"| {case.name} | {case.params} | {case.expect} | {did} | "
            f"{'-' if tatd is None else f'{tatd:.4f}'} | {ratio} | {'-' if st is None else f'{st:.4f}'} | "
            f"{f.summary.get('command_ticks', {}).get('p99_ms', float('nan')):.1f} | {f.commands} | "
            f"{'PASS' if why is None else 'FAIL: ' + why} |"
        )
    lines += [
        "",
        f"Machine load while generating: {os.getloadavg()[0]:.1f} (1-min load average, "
        f"{os.cpu_count()} CPUs); TATD grows with late command ticks on a loaded machine.",
        "",
    ]
    return "\n".join(lines) + "\n"


NOTES = """
## What the station does, fault by fault

- Loss, bursts shorter than the link timeout, duplication, reordering and corruption:
  the station keeps flying. Duplicates and late (reordered) samples are dropped by
  their time_boot_ms; corrupt packets fail the CRC and are counted by the link, never
  routed. Each re-plan starts from the last good sample advanced to the tick time.
- Delay and jitter: flies on. Delay-aware (`controller.delay_aware`, the default): the
  station asks every vehicle for its time 4 times a second (TIMESYNC; the mock answers
  like PX4, through its faulty link), keeps the minimum-round-trip answer of the last 16
  (`gcs/mavlink/timesync.py`), puts each sample's time_boot_ms on its own clock and, when
  the link's median delay exceeds 5 ms, advances the measurement from when the sample
  was taken, exactly, through the commands the vehicle executed meanwhile (each acting
  half a round trip after it was sent); the advance is clamped to 0.6 s, a mapped time
  more than 0.5 s before its arrival (or after it) is refused, and a reboot (time_boot_ms
  back by more than 1 s, or three TIMESYNC answers from another clock) resets the clock
  until it re-converges. Without it the sample counts from its arrival: the re-plans
  start from a state 100 ms and more old. The *delay* rows compare the two: see the
  vehicles' TATD column (the not-delay-aware station's own TATD understates its error,
  its measurements lag). Not compensated: the uplink delay (a command acts 100 ms after
  it is sent; the controller plans as if at once), which is most of what remains.
- Telemetry freeze past `failsafe.link_timeout_s`: link-lost, then the mission's
  `on_link_loss` (hold: every vehicle holds, then lands; exit 3). Shorter: flies on.
- Reboot in flight (same sysid, time_boot_ms from 0, disarmed, on the ground): the
  station sees the vehicle disarmed during the mission, records `vehicle-reset`, treats
  it as lost and applies `on_link_loss`.
- Disk full or an unwritable log in flight (tests/test_nothing_lost.py: `gcs fly --dry-run`
  under a real file-size limit, write() failing with EFBIG, raised from outside with
  prlimit to make space come back): the station prints a `log-degraded` event, shows
  `!! LOG DEGRADED: N records lost` on its status line, keeps flying and lands; when
  writes succeed again (50 records in a row) it prints `log-resumed`, and degrades again
  explicitly if they fail again. The .tlog keeps only whole records (a record straddling
  the limit is cut back), every one the writer counted; `summary.json` (strict JSON,
  written atomically: temp file in the folder, fsync, rename, fsync of the folder; never
  a half file) records `tlog_status` (records, bytes, lost records, outages, resumes,
  degraded at the end) and whether `flight.npz` could be written. A log that cannot be
  opened at all refuses the flight before any vehicle is touched.
- Signing (tests/test_signing.py): unsigned, wrong-key and replayed packets are dropped
  by the mock (commands) and by the station (telemetry; counted in the summary's
  `signing` section: accepted signed / unsigned, rejected unsigned / bad signature,
  and in its `signing` event); a spoofing intruder does not move the station's state.

## Intruders, bad input and shutdown

Not rows of the matrix (they need intruder processes or signals, not mock faults);
each is a test with real UDP on 127.0.0.1 and real processes or asyncio tasks.

| attack | what happens | test |
|---|---|---|
| packets with a vehicle's sysid from another address, no signing | the vehicle stays bound to the address of its first HEARTBEAT (`gcs/mavlink/peers.py`); the stranger's packets are dropped (not delivered, not logged), counted (`summary.json` `senders`: `dropped_foreign`, top sources) and reported once per source (`spoof-ignored`, at most 8 per link, then one `spoof-sources`); commands and heartbeats for the vehicle go to its bound address only. The station warns at start that the flight is unsigned (`unsigned` event). A stranger that speaks *before* the vehicle does takes its place: only signing prevents that. | `tests/test_intruders.py::test_unsigned_intruder_with_a_vehicles_sysid_takes_nothing_over`; a whole flight with an intruder speaking for drone 3 at 400 packets/s from the hand-over on completes with a clean TATD: `test_unsigned_flight_ignores_an_intruder_speaking_for_drone_3` |
| the vehicle's address changes | refused (the new address is a stranger) unless the packet from the new address has a valid signature, or the mission sets `links.allow_address_change` and the old address was silent 2 s (then an `address-change` event) | `test_unsigned_vehicle_moves_only_when_the_operator_allows_it`, `test_signed_vehicle_binds_by_signature_and_moves_only_with_one` |
| signing on: 1-byte datagrams and unsigned HEARTBEATs from 400 source ports | only a validly signed packet binds a vehicle; senders that proved nothing sit in a separate table of 64 (least recently heard evicted) and never receive anything: the vehicle stays the link's only peer and keeps the station's HEARTBEAT (it used to be evicted from the 64-entry peer table, lose the heartbeat and land) | `test_a_flood_of_400_senders_never_displaces_the_vehicle` |
| unsigned or wrongly signed commands (ARM, LAND) and setpoints to a mock that requires signing | dropped by its parser (unsigned, wrong key, replayed): no answer, no effect; its udpin peers are senders of valid (signed) packets only, at most 8 | `tests/test_signing.py::test_mock_ignores_unsigned_wrong_key_and_replayed_setpoints`, `test_mock_requiring_signing_ignores_unsigned_and_wrongly_signed_commands` |
| NaN, inf, huge, negative fields in every message the mock handles (COMMAND_LONG / COMMAND_INT with each command it knows and random ids, SET_ATTITUDE_TARGET, SET_POSITION_TARGET_*, PARAM_*, TIMESYNC, HEARTBEAT) | the mock answers every command addressed to it (ARM_DISARM with param1 not 0/1: DENIED; a NaN param2, as MAVSDK's in-air disarm sends, does not force: DENIED in the air, as PX4), a handler that still fails is logged once and answered FAILED, and the next TIMESYNC is answered; `gcs mock --count N` keeps the other vehicles running when one process dies | `tests/test_fuzz.py::test_mock_survives_any_field_values_and_answers_every_command` (hypothesis, 400 examples), `test_mock_denies_nan_arm_and_in_air_nan_disarm`, `test_one_mock_of_count_n_dying_leaves_the_others_flying` |
| the same into the station, from each vehicle's own (bound) address: 150 fuzzed messages/s per vehicle of every type it handles during the formation flight | no crash, its HEARTBEAT never pauses more than 2.5 s, every SET_ATTITUDE_TARGET in the .tlog is protected | `test_station_survives_fuzzed_telemetry_from_the_vehicles_own_address` |
| Ctrl-C in the terminal (SIGINT to the station's whole process group) during a dry run | the mocks run in their own session and do not see it; the station holds and lands them and exits 3 (5.3 and 6.1 s after the signal in two runs of the test's flight on the shared 2-core machine; the test bounds it at 30 s; it used to take 70 s, waiting for mocks that had vanished mid-air); the mocks' log is the flight folder's `mocks.log` | `tests/test_shutdown.py::test_ctrl_c_on_the_terminal_lands_every_mock_then_exits_3` |
| the station killed (SIGKILL) during a dry run | each mock loses its setpoints (hold), then the station's HEARTBEAT (land after 5 s, PX4's data-link-loss action), lands, disarms, and only then exits (`--parent-pid`: orphaned mocks exit once disarmed on the ground, after at most 180 s in any case) | `tests/test_shutdown.py::test_killed_station_leaves_mocks_to_hold_land_and_exit_after` |

## Known limits found by the soak

- The semi-open loop re-predicts the whole remaining path at every re-plan: 0.33 s per
  re-plan with 28k ticks left, 3.1-3.6 s after a few re-plans (GIL-bound), which starves
  the station's event loop until every link looks silent (link-lost on all five at
  once). A 10-minute semi-open mission cannot fly until the predictor works on a
  window (Ts plus a margin) instead of the whole horizon.
- A station stall (its own event loop late by more than the link timeout) is reported
  as every vehicle lost at the same tick. On a machine at load ~10 on 2 CPUs this also
  happened in the closed-loop soak. The station should tell its own stall (tick
  lateness) from vehicle silence before declaring links lost.
- The soak's 10-minute runs use `--strategy closed` (no re-planning, so the point above
  does not apply). Clean, it completed: TATD 0.7 mm per minute when the station kept
  time, but 0.25-0.88 m (up to 7.3 m off) in minutes 3-5 while the shared machine
  starved the station (710 skipped ticks in all): state feedback on stale telemetry.
  With 20 % loss and 0..100 ms jitter the closed loop tracked at 0.3-1.1 m RMS from the
  first seconds (0.81 m over the first 55 s against 0.0008 m clean): the sampled closed
  loop has no margin for 100 ms of unmodelled delay. All three such attempts ended in
  the failsafe (one at preflight: a 3.4 s old HEARTBEAT after lost ones; two on
  simultaneous five-vehicle link-lost, i.e. a station stall) before 10 minutes.
  Every command of every run was within the protection limits, and no run crashed.
## Bad input

Every input the operator gives (mission file, command-line option, `--set` value,
summary.json beside a log, output folder) is checked before anything heavy runs; a bad
one gives one message naming the file or option, the field and what is allowed, exit
code 2, never a traceback (tests/test_bad_input.py: hypothesis fuzzing in-process of the
mission text and structure, every float option of every command, `--set` and
summary.json, plus a sample of real `gcs` subprocesses under a 2 GiB RLIMIT_AS and a
timeout).

- Mission files: read only up to 4 MiB; YAML that PyYAML cannot construct (impossible
  dates, integers over 4300 digits, unknown tags, bad base64), nesting deeper than 40
  levels, aliases that refer to themselves or expand beyond 500 000 values, duplicate
  keys and non-mapping documents are refused with the line where known. Every number of
  the schema has a finite range (coordinates within 10 km of the origin, offsets 1 km,
  R 1e-4..1e9, alpha >= 0.001, weights <= 1e6, mass 1 g..100 kg, loop constants
  0.01..1000 1/s, hover 0.01..0.99, speed 0.01..20 m/s, Ts 0.0005..3600 s, rate 1..2000 Hz).
  `vehicles[i].connection` must be `mock`, `udpin|udpout|udpbcast|udp|tcp|tcpin:HOST:PORT`
  (port 1..65535) or a serial device. A mission no longer than `controller.tatd_start_s`
  is refused. Before any allocation, the plan's size is estimated (1 kB per drone and
  command tick, 0.1 ms of CPU per drone-tick, from `gcs sim` runs at 50-2000 Hz, 5-50
  drones) and refused above 4 GiB (or 80 % of the memory available) or 1 h, naming
  `controller.command_rate_hz` with the figures; the planner checks the same for
  command-line overrides (`--rate`).
- Command line: every float option has a finite range (`gcs.cli.params.FiniteRange`;
  options that override a mission field take the schema's range), so NaN, infinities,
  zero and negative values are refused by click, naming the option. Study grids
  (`--values`), `--sizes`, `--graphs`, `--r-range` (LO < HI), `--alpha-min` (below 1/N),
  `--broadcast` URLs and `--set` keys are checked the same way.
- Output folders (`--out`, `--cache`) are created and a probe file written and removed
  before the run; a file in the way or an unwritable folder is refused up front.
- `gcs fly --out DIR` refuses a folder that already holds a flight (flight.tlog,
  summary.json or flight.npz) unless `--overwrite`, which removes the old files once the
  plan is accepted and starts an empty log; the log is opened with O_EXCL otherwise, so a
  flight never appends to another flight's log. The default folder gets a `-2`, `-3`
  suffix if its name is taken.
- `failsafe.min_height_m` (default 0.5 m): `gcs fly` refuses a path on which any drone's
  desired altitude falls below that height above its home (`vehicles[i].home` z, default
  0) before any vehicle is touched; `gcs sim` and the studies still fly it
  (`missions/paper.yaml`, whose drone 5 flies 3 m below the ground, is the paper's study
  file).
- `gcs replay`: a corrupt or hand-edited summary.json beside the log is refused naming
  the file and field (`parameters.Ts_s`, `replans[0].measured_tick`, ...). Replaying
  against a mission whose vehicles' system ids, command rate or name differ from the log
  and its summary prints one warning per difference.
- `gcs tune` exits 2 when every run of the search failed.
"""


def soak_markdown(res: dict) -> str:
    """The soak section from a soak.json (or several merged)."""
    lines = [
        "## Soak",
        "",
        "`python tools/fault_matrix.py --soak DIR [--strategy S]`: the waypoints loop flown 15",
        "times (562 s of path, ~10 min with takeoff and landing), five vehicles.",
        "",
        "| run | strategy | exit | outcome | ticks flown | TATD 3-D (m) | formation dev. (m) | commands | unprotected | p99 tick lateness (ms) | events |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in res.items():
        ct = r.get("command_ticks") or {}
        tatd = r.get("tatd_3d_m")
        fd = r.get("formation_deviation_m")
        lines.append(
            f"| {name} | {r.get('strategy', '-')} | {r['exit']} | {r['outcome']} | {r['ticks_flown']} | "
            f"{'-' if tatd is None else f'{tatd:.4f}'} | {'-' if fd is None else f'{fd:.4f}'} | "
            f"{r['commands']} | {r['unprotected']} | {ct.get('p99_ms', float('nan')):.1f} | "
            f"{', '.join(r['events'])} |"
        )
    return "\n".join(lines) + "\n"


def soak(out: Path, clean: bool = True, faulty: bool = True, strategy: str | None = None) -> dict:
    """The soak: 5 vehicles, ~10 min, 20 % telemetry loss and 0..100 ms jitter; and the same clean.

    ``strategy`` overrides the mission's (the semi-open loop re-predicts the whole remaining
    path every Ts: on a 10-min path that takes seconds and starves the station, see
    docs/reliability.md)."""
    out.mkdir(parents=True, exist_ok=True)
    mission = soak_mission(out)
    if strategy:
        mission = write_mission(out / "soak.yaml", mission, {"controller": {"strategy": strategy}})
    runs = {}
    if faulty:
        runs["faulty"] = {"loss": 0.2, "faults": "jitter_ms=100"}
    if clean:
        runs["clean"] = {}
    res: dict[str, Any] = {}
    for name, extra in runs.items():
        f = fly(mission, out / name, extra, timeout=1200)
        res[name] = {
            "exit": f.code,
            "outcome": f.summary.get("outcome"),
            "tatd_3d_m": f.tatd,
            "ticks_flown": f.summary.get("figures", {}).get("ticks_flown"),
            "formation_deviation_m": f.summary.get("figures", {}).get("formation_deviation_m"),
            "commands": f.commands,
            "unprotected": len(f.violations),
            "wall_s": round(f.wall_s, 1),
            "events": sorted({e["kind"] for e in f.summary.get("events", [])}),
            "command_ticks": f.summary.get("command_ticks"),
            "traceback": "Traceback" in f.output,
            "strategy": strategy or "semi-open",
        }
        (out / "soak.json").write_text(json.dumps(res, indent=2))
        print(name, json.dumps(res[name]), flush=True)
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", action="append", default=None, help="run only this fault (repeatable)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "reliability.md"))
    ap.add_argument("--jobs", type=int, default=2, help="flights at once")
    ap.add_argument("--soak", metavar="DIR", default=None, help="run the soak into DIR instead")
    ap.add_argument("--no-clean", action="store_true", help="soak: skip the clean comparison run")
    ap.add_argument("--no-faulty", action="store_true", help="soak: only the clean comparison run")
    ap.add_argument("--strategy", default=None, help="soak: override controller.strategy")
    ap.add_argument("--soak-json", action="append", default=[], help="add this soak.json's runs to the page")
    a = ap.parse_args()
    if a.soak:
        soak(Path(a.soak), clean=not a.no_clean, faulty=not a.no_faulty, strategy=a.strategy)
        return 0
    cases = [c for c in FAULTS if a.only is None or c.name in a.only]
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)

        def one(ic: tuple[int, Case]):
            i, c = ic
            d = tmp / f"case{i}"
            d.mkdir()
            r = run_case(c, d)
            print(f"{c.name}: {'PASS' if r[2] is None else 'FAIL: ' + r[2]} (TATD {r[1].tatd})", flush=True)
            return r

        with ThreadPoolExecutor(max_workers=a.jobs) as ex:
            rows = compare_pairs(list(ex.map(one, enumerate(cases))))
    clean = next((f.tatd for c, f, _ in rows if c.name == "none"), None)
    text = matrix_markdown(rows, clean)
    merged: dict = {}
    for sj in a.soak_json:
        merged.update(json.loads(Path(sj).read_text()))
    text += NOTES
    if merged:
        text += "\n" + soak_markdown(merged)
    elif Path(a.out).exists() and "\n## Soak\n" in Path(a.out).read_text():
        text += "\n## Soak\n" + Path(a.out).read_text().split("\n## Soak\n", 1)[1]  # from its own run
    if a.only is None:
        Path(a.out).write_text(text)
    print(text)
    return 0 if all(why is None for _, _, why in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
