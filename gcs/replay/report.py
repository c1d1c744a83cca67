"""The replay report: what a logged flight did, in the figures and plots of ``gcs sim``
plus what only a real flight has.

:func:`open_replay` reads the log and everything beside it (summary.json, the
mission) and rebuilds the measured team at the command ticks;
:func:`build_report` computes the figures; :func:`write_report` writes metrics.json
and the PNG plots; :func:`summary_table` is the text printed by ``gcs replay``.

Figures, all on the flown command ticks, in the mission ENU frame (m) unless said:

* TATD (x-only and 3-D, from ``tatd_start_s``), per-drone TATD, formation deviation,
  final position errors -- as :mod:`gcs.metrics` computes them for ``gcs sim``;
* the model inputs the station applied, recovered from the logged SET_ATTITUDE_TARGETs
  by inverting docs/method.md §7 at the measured heading (theta_d, phi_d rad from roll/pitch;
  dF_d N from thrust; r_d rad/s from the heading demand's step), their control
  effort, team cost and player costs;
* saturation: ticks where a logged command sat at the protection (|roll| or |pitch|
  at max_tilt within 1e-5 rad, thrust at thrust_min/thrust_max within 1e-5);
* re-plans (summary.json: measured and switch ticks, compute time, late flag; and the
  tick the new plan was first seen in the commands when the measurements are identified);
* message rates per vehicle and type: count, mean rate (Hz over the type's own first
  to last record), the largest gap between two records and when it started;
* events: the station's failsafe events (summary.json), STATUSTEXT of WARNING or
  worse from the vehicles, and telemetry silences longer than the link timeout;
* the log itself: records, skipped (damaged) regions with byte offsets, packets from
  unknown systems.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import metrics
from ..errors import GcsError
from ..fileio import write_json_atomic
from ..mavlink.tick_records import TickRecords
from ..mission import STRATEGIES, Mission, Strategy as StrategyName, load_mission
from ..path import desired_states
from ..planning import build_plan, command_grid, mission_path as central_path
from ..strategy import Plan
from . import plots
from .decode import LogData, load_log, name_of
from .plotting import PlotJob, PlotServer, run_jobs
from .records import identification_from_records, station_records
from .rerun import (
    Identification,
    RerunResult,
    command_shape,
    estimate_start_offset,
    flight_mission,
    identify_measurements,
)
from .states import CommandLog, TickStates, command_log, logged_inputs, rebuild_states, vehicle_refs

__all__ = ["Replay", "ReplayError", "build_report", "open_replay", "summary_table", "write_report"]

SAT_TOL = 1e-5
"""Distance from a protection bound (rad; normalized thrust) that counts as saturated."""


class ReplayError(GcsError):
    """The log cannot be replayed as asked (no mission, no commands, ...)."""


@dataclass
class Replay:
    """A log opened for replay: the data, the mission, the flight's parameters and the rebuilt ticks."""

    tlog: Path
    """The log file."""
    log: LogData
    """Scanned and indexed log."""
    mission: Mission
    """The mission with the flight's own parameters (from summary.json when there is one)."""
    summary: dict[str, Any] | None
    """summary.json beside the log, if any."""
    strategy: StrategyName
    """The flight's strategy."""
    Ts: float
    """The flight's semi-open period, s."""
    position_source: str
    """Telemetry the station measured positions from."""
    cmds: CommandLog
    """Logged SET_ATTITUDE_TARGETs to the vehicles."""
    ts: TickStates
    """One entry per mission burst (see :mod:`gcs.replay.states`)."""
    ref_t: np.ndarray
    """Command grid of the mission, s (K+1,)."""
    ref: np.ndarray
    """Desired states on the grid (K+1, N, 10)."""
    notes: list[str] = field(default_factory=list)
    """What was assumed, and why."""
    timings: dict[str, float] = field(default_factory=dict)
    """Seconds spent per stage."""
    plan: Plan | None = None
    """The flight's plan, once built (identification, re-run)."""
    identification: Identification | None = None
    """Measurements resolved from the commands, if done and the commands were this controller's."""
    attempt: Identification | None = None
    """The last identification run, even if abandoned (its samples are the timing rule's where unresolved)."""
    records: TickRecords | None = None
    """The station's tick records, if the log has them (:mod:`gcs.replay.records`)."""

    def flown(self) -> TickStates:
        """One entry per flown tick (identified states when available)."""
        if self.identification is not None:
            return self.ts.merged(self.identification.ticks, self.identification.x)
        return self.ts.merged()


def _auto_source(log: LogData, mission: Mission) -> str:
    """ "local" if every vehicle sent LOCAL_POSITION_NED and GPS_GLOBAL_ORIGIN, else "global"."""
    lp, org = log.series("LOCAL_POSITION_NED"), log.series("GPS_GLOBAL_ORIGIN")
    for v in vehicle_refs(mission):
        if not (np.any(lp.sysid == v.sysid) and np.any(org.sysid == v.sysid)):
            return "global"
    return "local"


def open_replay(
    tlog: str | Path,
    mission_path: str | Path | None = None,
    *,
    position_source: str | None = None,
    strategy: StrategyName | None = None,
    Ts: float | None = None,
) -> Replay:
    """Read ``tlog`` (and summary.json beside it) and rebuild the team at the command ticks.

    Without summary.json the mission file is required; the mission start is then the
    first non-level SET_ATTITUDE_TARGET burst and the flight's strategy and Ts (s) are
    ``strategy``/``Ts`` or else the mission's (with summary.json they are its own).
    """
    tlog = Path(tlog)
    if not tlog.is_file():
        raise ReplayError(f"{tlog}: no such file")
    timings: dict[str, float] = {}
    notes: list[str] = []
    t = time.perf_counter()
    log = load_log(str(tlog))
    timings["read_s"] = time.perf_counter() - t
    summ_path = tlog.with_name("summary.json")
    summary = json.loads(summ_path.read_text()) if summ_path.is_file() else None
    if mission_path is None:
        mf = summary.get("mission_file") if summary else None
        if not mf:
            raise ReplayError(f"{tlog}: no summary.json beside the log: give the mission with --mission")
        if not Path(mf).is_file():
            raise ReplayError(f"{tlog}: the flight's mission file {mf} is gone: give it with --mission")
        mission_path = mf
    mission = flight_mission(load_mission(mission_path), summary)
    c = mission.spec.controller
    p = (summary or {}).get("parameters", {})
    strategy = p.get("strategy") or strategy or c.strategy
    Ts = float(p.get("Ts_s") or Ts or c.Ts)
    if summary is None:
        notes.append(
            "no summary.json: strategy, Ts and weights are the mission file's; no re-plan times or failsafe events"
        )
    src = position_source or (summary or {}).get("position_source") or _auto_source(log, mission)
    t = time.perf_counter()
    cmds = command_log(log, vehicle_refs(mission))
    if len(cmds) == 0:
        raise ReplayError(
            f"{tlog}: no SET_ATTITUDE_TARGET to the mission's vehicles "
            f"(sysids {[v.sysid for v in vehicle_refs(mission)]}): nothing to replay"
        )
    path = central_path(mission)
    grid = command_grid(path.duration, c.command_rate_hz)
    ref = desired_states(path, mission.team().offsets, math.radians(mission.spec.path.heading_deg), grid)
    lateness = ((summary or {}).get("command_ticks") or {}).get("p50_ms")
    records = station_records(log, cmds)
    # with the station's records the tick numbers are its own: keep a last burst that the
    # timing rule would number past the plan (a late wake-up), the records renumber it
    ts = rebuild_states(
        log,
        mission,
        cmds,
        position_source=src,
        t0_unix=(summary or {}).get("mission_start_unix"),
        n_ticks=len(grid) - (records is None),
        lateness_s=(lateness or 0.0) * 1e-3,
        ref0=ref[0],
    )
    timings["states_s"] = time.perf_counter() - t
    if ts.ticks.size == 0:
        raise ReplayError(f"{tlog}: no SET_ATTITUDE_TARGET after the mission start: nothing to replay")
    if summary is None:
        notes.append(f"mission start: {ts.t0_source}")
    return Replay(tlog, log, mission, summary, strategy, Ts, src, cmds, ts, grid, ref, notes, timings, records=records)


def identify(replay: Replay, use_records: bool = True) -> Identification | None:
    """The flight's measurements: from the station's tick records when the log has
    them and ``use_records`` (:mod:`gcs.replay.records`), else resolved from the
    commands with the flight's plan (:func:`gcs.replay.rerun.identify_measurements`);
    keeps the timing rule's states if the commands are not the mission controller's."""
    t = time.perf_counter()
    if use_records and replay.records is not None:
        replays = (replay.summary or {}).get("replans") or []
        idn = identification_from_records(replay.ts, replay.records, replays)
        replay.timings["identify_s"] = time.perf_counter() - t
        replay.attempt = replay.identification = idn
        return idn
    replay.plan = replay.plan or build_plan(replay.mission, replay.strategy)
    replays = (replay.summary or {}).get("replans") or []
    if replay.summary is None and not STRATEGIES[replay.strategy].open_loop:
        # the start was the first command burst, which the station sent after measuring
        d, gain = estimate_start_offset(replay.ts, replay.cmds, replay.plan, replay.mission)
        if d > 0 and gain > 0.05:
            source = replay.ts.t0_source
            replay.ts = rebuild_states(
                replay.log,
                replay.mission,
                replay.cmds,
                position_source=replay.position_source,
                t0_unix=replay.ts.t0_unix - d,
                n_ticks=replay.ref_t.size - 1,
                ref0=replay.ref[0],
            )
            replay.ts.t0_source = f"{source}, moved {d * 1e3:.3f} ms earlier to reproduce the first commands"
    idn = identify_measurements(
        replay.ts, replay.cmds, replay.plan, replay.mission, replay.strategy, replays, replay.Ts
    )
    replay.timings["identify_s"] = time.perf_counter() - t
    replay.attempt = idn
    if idn.abandoned and idn.gave_up_tick is not None:
        replay.notes.append(
            f"identification gave up at tick {idn.gave_up_tick} ({idn.gave_up_tick * replay.ts.h:.2f} s): "
            f"{idn.gave_up_reproduced} of the last {idn.gave_up_searched} ticks searched one at a time reproduced; "
            f"up to there {idn.matched} of {idn.checked} measurement-dependent commands reproduced, "
            f"{idn.checked - idn.matched} not: kept the timing rule's measurements"
        )
        return None
    if idn.abandoned or (idn.checked and idn.matched < 0.5 * idn.checked):
        replay.notes.append(
            f"the mission's controller reproduces only {idn.matched} of {idn.checked} "
            "measurement-dependent commands: kept the timing rule's measurements"
        )
        return None
    replay.identification = idn
    return idn


# -- figures ------------------------------------------------------------------------------------
def applied_inputs(replay: Replay, fl: TickStates) -> np.ndarray:
    """The model inputs (F, N, 4) behind the logged commands at the flown ticks (see
    :func:`gcs.replay.states.logged_inputs`); NaN where a vehicle got no command."""
    return logged_inputs(replay.cmds, fl.rows, fl.x[:, :, 8], fl.psi_center, replay.mission, fl.h)


def saturation(replay: Replay, fl: TickStates) -> dict[str, np.ndarray]:
    """(F, N) masks: tilt at the limit, thrust at its minimum, thrust at its maximum."""
    shape = command_shape(replay.mission)
    cm = replay.cmds
    ok = fl.rows >= 0
    r = np.where(ok, fl.rows, 0)
    tilt = np.maximum(np.abs(cm.roll[r]), np.abs(cm.pitch[r]))
    return {
        "tilt": ok & (tilt >= shape.max_tilt - SAT_TOL),
        "thrust_min": ok & (cm.thrust[r] <= shape.thrust_min + SAT_TOL),
        "thrust_max": ok & (cm.thrust[r] >= shape.thrust_max - SAT_TOL),
    }


def message_rates(replay: Replay) -> list[dict[str, Any]]:
    """Per source (sysid, compid) and message type: count, mean rate, largest gap (see the module docstring)."""
    rec = replay.log.records
    key = (rec.sysid.astype(np.int64) << 32) | (rec.compid.astype(np.int64) << 24) | rec.msgid
    order = np.argsort(key, kind="stable")
    ks, t = key[order], rec.time[order]
    starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    ends = np.r_[starts[1:], ks.size]
    t0 = replay.ts.t0_unix
    drone_of = {v.sysid: v.drone + 1 for v in vehicle_refs(replay.mission)}
    out = []
    for a, b in zip(starts, ends, strict=True):
        k = int(ks[a])
        sysid, compid, mid = k >> 32, (k >> 24) & 0xFF, k & 0xFFFFFF
        tt = np.sort(t[a:b])
        n = b - a
        span = float(tt[-1] - tt[0])
        gaps = np.diff(tt)
        g = int(np.argmax(gaps)) if gaps.size else 0
        out.append(
            {
                "sysid": sysid,
                "compid": compid,
                "drone": drone_of.get(sysid),
                "message": name_of(mid),
                "count": int(n),
                "rate_hz": (n - 1) / span if n > 1 and span > 0 else None,
                "largest_gap_s": float(gaps[g]) if gaps.size else None,
                "largest_gap_at_s": float(tt[g] - t0) if gaps.size else None,
            }
        )
    return out


def _events(replay: Replay, rates: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Failsafe and warning events (see the module docstring), mission time in s."""
    t0 = replay.ts.t0_unix
    out: list[dict[str, Any]] = []
    summ = replay.summary or {}
    start = summ.get("mission_start_unix")
    for e in summ.get("events", []):
        out.append(
            {
                "source": "station",
                "kind": e.get("kind"),
                "detail": e.get("detail"),
                "phase": e.get("phase"),
                "vehicle": e.get("vehicle"),
                "t_s": e.get("t_s") if start else None,
            }
        )
    st = replay.log.series("STATUSTEXT")
    sysids = {v.sysid: v.drone + 1 for v in vehicle_refs(replay.mission)}
    for i in np.nonzero(st["severity"] <= 4)[0]:  # MAV_SEVERITY_WARNING and worse
        out.append(
            {
                "source": "vehicle",
                "kind": "statustext",
                "vehicle": sysids.get(int(st.sysid[i])),
                "detail": st["text"][i].split(b"\0")[0].decode("utf-8", "replace"),
                "severity": int(st["severity"][i]),
                "t_s": float(st.time[i] - t0),
            }
        )
    limit = replay.mission.spec.failsafe.link_timeout_s
    rec = replay.log.records
    for sysid, drone in sysids.items():
        m = (rec.sysid == sysid) & (rec.compid == 1)
        tt = np.sort(rec.time[m])
        if tt.size < 2:
            continue
        gaps = np.diff(tt)
        for j in np.nonzero(gaps > limit)[0]:
            out.append(
                {
                    "source": "log",
                    "kind": "telemetry-silence",
                    "vehicle": drone,
                    "detail": f"no packet from sysid {sysid} for {gaps[j]:.2f} s (link timeout {limit:g} s)",
                    "t_s": float(tt[j] - t0),
                }
            )
    return sorted(out, key=lambda e: (e["t_s"] is None, e["t_s"] or 0.0))


def _unknown_systems(replay: Replay) -> list[dict[str, Any]]:
    """Senders that are neither a mission vehicle nor a sender of the mission's commands."""
    rec = replay.log.records
    known = {v.sysid for v in vehicle_refs(replay.mission)} | set(np.unique(replay.cmds.source).tolist())
    out = []
    for s in np.unique(rec.sysid):
        if int(s) in known:
            continue
        m = rec.sysid == s
        idx = np.nonzero(m)[0]
        out.append(
            {
                "sysid": int(s),
                "count": int(m.sum()),
                "first_message": name_of(int(rec.msgid[idx[0]])),
                "first_offset": int(rec.offset[idx[0]]),
                "last_offset": int(rec.offset[idx[-1]]),
            }
        )
    return out


def build_report(replay: Replay, rerun: RerunResult | None = None) -> dict[str, Any]:
    """Every figure of the report as JSON-ready values (see the module docstring)."""
    t = time.perf_counter()
    m = replay.mission
    team = m.team()
    fl = replay.flown()
    x, ticks = fl.x, fl.ticks
    xd, tt = replay.ref[ticks], ticks * fl.h
    t0 = m.spec.controller.tatd_start_s
    ok = np.all(np.isfinite(x[:, :, [0, 3, 6]]), axis=(1, 2))
    x, xd, tt = x[ok], xd[ok], tt[ok]
    figs: dict[str, Any] = {"ticks_flown": int(ok.sum()), "tatd_start_s": t0, "duration_s": float(replay.ref_t[-1])}
    u = applied_inputs(replay, fl)
    sat = saturation(replay, fl)
    if tt.size and tt[-1] - tt[0] >= t0:
        figs.update(
            {
                "tatd_x_m": metrics.tatd(x, xd, tt, t0, "x"),
                "tatd_3d_m": metrics.tatd(x, xd, tt, t0, "xyz"),
                "tatd_3d_per_drone_m": [metrics.tatd(x[:, [i]], xd[:, [i]], tt, t0) for i in range(team.n)],
                "formation_deviation_m": metrics.formation_deviation(x, xd, tt, t0, team),
                "final_position_error_m": metrics.position_errors(x[-1:], xd[-1:])[0].tolist(),
            }
        )
    uu = np.nan_to_num(u[ok])
    if uu.shape[0] > 1:
        costs = metrics.player_costs(x, xd, uu[:-1], fl.h, team)
        figs.update(
            {
                "control_effort": metrics.control_effort(uu, fl.h).sum(axis=1).tolist(),
                "team_cost": float(np.dot(team.alpha, costs)),
                "player_costs": costs.tolist(),
            }
        )
    figs["saturated_share"] = np.mean(sat["tilt"] | sat["thrust_min"] | sat["thrust_max"], axis=0).tolist()
    summ = replay.summary or {}
    reported = summ.get("figures") or {}
    agreement = {}
    for key in ("tatd_3d_m", "tatd_x_m", "formation_deviation_m"):
        if key in reported and key in figs:
            agreement[key] = {
                "replay": figs[key],
                "summary": reported[key],
                "relative_difference": figs[key] / reported[key] - 1 if reported[key] else None,
            }
    replans = summ.get("replans") or []
    seen = {e["measured_tick"]: e for e in (replay.identification.replans if replay.identification else [])}
    rp = [dict(e, in_force_tick=seen.get(e["measured_tick"], {}).get("in_force_tick")) for e in replans]
    cms = [e["compute_ms"] for e in replans]
    rates = message_rates(replay)
    scan = replay.log.scan
    ts = replay.ts
    report = {
        "log": {
            "path": str(replay.tlog),
            "bytes": len(scan.data),
            "records": scan.n_records,
            "skipped_bytes": scan.skipped_bytes,
            "skipped": [
                {
                    "offset": r.offset,
                    "length": r.length,
                    "reason": r.reason,
                    "after_time_s": (r.after_time - ts.t0_unix) if r.after_time is not None else None,
                }
                for r in scan.skipped
            ],
            "unverified_records": int(scan.unverified.sum()),
            "signed_records": int(replay.log.records.signed.sum()),
            "unknown_systems": _unknown_systems(replay),
        },
        "mission": {
            "name": m.spec.name,
            "strategy": replay.strategy,
            "Ts_s": replay.Ts,
            "position_source": replay.position_source,
            "mission_start_unix": ts.t0_unix,
            "mission_start_source": ts.t0_source,
            "command_rate_hz": 1.0 / fl.h,
            "bursts": int(ts.ticks.size),
            "lead_in_bursts": ts.level_bursts,
            "repeated_ticks": ts.repeated,
            "bursts_after_plan_end": ts.after_bursts,
            "ticks_skipped": int(ticks[-1] + 1 - ticks.size) if ticks.size else 0,
            "held_samples": int(fl.held.sum()),
            "typical_send_delay_ms": ts.compute_s * 1e3,
        },
        "figures": figs,
        "summary_figures": reported,
        "agreement": agreement,
        "saturation": {
            k: {"share_per_drone": np.mean(v, axis=0).tolist(), "ticks": int(np.any(v, axis=1).sum())}
            for k, v in sat.items()
        },
        "replans": {
            "events": rp,
            "count": len(rp),
            "compute_ms_max": max(cms) if cms else None,
            "compute_ms_mean": float(np.mean(cms)) if cms else None,
            "late": int(sum(bool(e.get("late")) for e in replans)),
        },
        "message_rates": rates,
        "events": _events(replay, rates),
        "notes": list(replay.notes),
    }
    if replay.identification is not None:
        idn = replay.identification
        report["identification"] = {
            "source": idn.source,
            "ticks_checked": idn.checked,
            "reproduced": idn.matched,
            "reproduced_by_timing_rule": idn.matched_by_timing,
            "samples_replaced": int(idn.changed.sum()),
            "ticks_renumbered": idn.retimed,
        }
    elif replay.attempt is not None and replay.attempt.abandoned:
        idn = replay.attempt
        report["identification_given_up"] = {
            "ticks_checked": idn.checked,
            "reproduced": idn.matched,
            "not_reproduced": idn.checked - idn.matched,
            "gave_up_tick": idn.gave_up_tick,
            "last_searched": idn.gave_up_searched,
            "last_searched_reproduced": idn.gave_up_reproduced,
        }
    if rerun is not None:
        report["rerun"] = rerun.to_json()
    replay.timings["report_s"] = time.perf_counter() - t
    report["timings_s"] = dict(replay.timings)
    return report


# -- output ---------------------------------------------------------------------------------------
def _saturation_args(replay: Replay, fl: TickStates) -> tuple[Any, ...]:
    """:func:`gcs.replay.plots.saturation`'s arrays: the logged commands at the flown ticks."""
    shape = command_shape(replay.mission)
    cm = replay.cmds
    ok = fl.rows >= 0
    r = np.where(ok, fl.rows, 0)
    tilt = np.where(ok, np.degrees(np.maximum(np.abs(cm.roll[r]), np.abs(cm.pitch[r]))), np.nan)
    thr = np.where(ok, cm.thrust[r], np.nan)
    limits = (float(np.degrees(shape.max_tilt.max())), float(shape.thrust_max.max()), float(shape.thrust_min.min()))
    return fl.t, tilt, thr, limits


def _diverges(first_s: float | None) -> str:
    """When the re-run first diverged ("never": it did not)."""
    return _fmt(first_s, "8.2f") + " s" if first_s is not None else "never"


def plot_jobs(replay: Replay, report: dict[str, Any], out: Path, rerun: RerunResult | None = None) -> list[PlotJob]:
    """The report's plots as jobs for :mod:`gcs.replay.plotting`, ordered so that the
    alternate halves cost about the same (the formation plot's log axis and ten edges
    draw as much as the two x(t) plots together)."""
    fl = replay.flown()
    ok = np.all(np.isfinite(fl.x[:, :, [0, 3, 6]]), axis=(1, 2))
    x, xd, t = fl.x[ok], replay.ref[fl.ticks[ok]], fl.t[ok]
    name = replay.mission.spec.name
    jobs: list[PlotJob] = []
    if t.size:
        title = f"{name}: x-y paths (replay of {replay.tlog.name})"
        window = (0.0, min(10.0, float(t[-1])))
        jobs += [
            ("formation", out / "formation_error.png", plots.formation, (t, x, xd, replay.mission.team())),
            ("saturation", out / "saturation.png", plots.saturation, _saturation_args(replay, fl)),
            ("x_full", out / "drone1_x.png", plots.drone_x, (t, x, xd, None, "drone 1 x(t): whole mission")),
            ("xy", out / "xy_paths.png", plots.xy, (x, xd, title)),
            ("x_start", out / "drone1_x_start.png", plots.drone_x, (t, x, xd, window, "drone 1 x(t): start")),
        ]
    else:
        jobs.append(("saturation", out / "saturation.png", plots.saturation, _saturation_args(replay, fl)))
    ev = report["replans"]["events"]
    if ev:
        jobs.append(("replans", out / "replans.png", plots.replans, (ev, fl.h)))
    if rerun is not None:
        jobs.append(("rerun", out / "rerun_drone1.png", plots.rerun, (rerun,)))
    return jobs


def write_report(
    replay: Replay,
    report: dict[str, Any],
    out: Path,
    rerun: RerunResult | None = None,
    plotter: PlotServer | None = None,
) -> dict[str, Path]:
    """Write metrics.json (the whole report) and the plots into ``out``; return the files.
    The plots are drawn by ``plotter`` (forked at the start, :mod:`gcs.replay.plotting`)
    if it can, else here on two processes."""
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    files["metrics"] = out / "metrics.json"
    write_json_atomic(files["metrics"], report)
    jobs = plot_jobs(replay, report, out, rerun)
    if plotter is not None and plotter.draw(jobs):
        files.update({key: path for key, path, _, _ in jobs})
    else:
        files.update(run_jobs(jobs))
    return files


_TABLE_TYPES = frozenset({"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SET_ATTITUDE_TARGET"})
"""Message types in the printed rate table (metrics.json has every type)."""


def _fmt(v: Any, spec: str = ".4g") -> str:
    return "-" if v is None else format(v, spec)


def summary_table(report: dict[str, Any]) -> str:
    """The text ``gcs replay`` prints."""
    L: list[str] = []
    lg, ms, fg = report["log"], report["mission"], report["figures"]
    L.append(
        f"log {lg['path']}: {lg['records']} records, {lg['bytes']} bytes"
        + (f", {lg['skipped_bytes']} bytes skipped in {len(lg['skipped'])} region(s)" if lg["skipped"] else "")
    )
    for r in lg["skipped"][:10]:
        L.append(
            f"  skipped {r['length']} bytes at offset {r['offset']} ({r['reason']}"
            + (f", after t = {r['after_time_s']:.2f} s)" if r["after_time_s"] is not None else ")")
        )
    for u in lg["unknown_systems"]:
        L.append(
            f"  unknown system {u['sysid']}: {u['count']} packets (first {u['first_message']} "
            f"at offset {u['first_offset']}), not used"
        )
    L.append(
        f"mission {ms['name']}: {ms['strategy']} (Ts {ms['Ts_s']:g} s), positions {ms['position_source']}, "
        f"{fg['ticks_flown']} ticks flown ({ms['ticks_skipped']} skipped, {ms['repeated_ticks']} repeated), "
        f"start from {ms['mission_start_source']}"
    )
    if "tatd_3d_m" in fg:
        L.append(
            f"  TATD (from {fg['tatd_start_s']:g} s)  x-only {fg['tatd_x_m']:.6g} m   3-D {fg['tatd_3d_m']:.6g} m"
            f"   formation deviation {fg['formation_deviation_m']:.4g} m"
        )
    for key, a in report["agreement"].items():
        rel = a["relative_difference"]
        L.append(
            f"  {key}: replay {a['replay']:.6g} vs summary {a['summary']:.6g}"
            + (f" ({rel:+.2e} relative)" if rel is not None else "")
        )
    if "identification" in report:
        i = report["identification"]
        L.append(
            f"  measurements: {i['reproduced']}/{i['ticks_checked']} command-dependent ticks reproduced "
            f"({i['reproduced_by_timing_rule']} by the timing rule alone, {i['samples_replaced']} samples "
            f"re-identified, {i['ticks_renumbered']} ticks renumbered)"
        )
    L.append("")
    L.append(f"{'drone':>5} {'TATD 3-D m':>11} {'saturated':>9} {'tilt':>7} {'T min':>7} {'T max':>7}")
    per = fg.get("tatd_3d_per_drone_m") or [None] * len(fg["saturated_share"])
    sat = report["saturation"]
    for i, s in enumerate(fg["saturated_share"]):
        L.append(
            f"{i + 1:>5} {_fmt(per[i], '11.4g'):>11} {100 * s:8.1f}% "
            f"{100 * sat['tilt']['share_per_drone'][i]:6.1f}% "
            f"{100 * sat['thrust_min']['share_per_drone'][i]:6.1f}% "
            f"{100 * sat['thrust_max']['share_per_drone'][i]:6.1f}%"
        )
    rp = report["replans"]
    if rp["count"]:
        L.append(
            f"re-plans {rp['count']}: compute mean {rp['compute_ms_mean']:.1f} ms, "
            f"max {rp['compute_ms_max']:.1f} ms, late {rp['late']}"
        )
    L.append("")
    L.append("message rates (every type in metrics.json); t from the mission start")
    L.append(f"{'sysid':>5} {'drone':>5} {'message':<22} {'count':>7} {'rate Hz':>8} {'max gap s':>9} {'at t s':>8}")
    for r in report["message_rates"]:
        if r["message"] not in _TABLE_TYPES:
            continue
        L.append(
            f"{r['sysid']:>5} {_fmt(r['drone'], 'd') if r['drone'] else '-':>5} {r['message']:<22} "
            f"{r['count']:>7} {_fmt(r['rate_hz'], '8.2f'):>8} {_fmt(r['largest_gap_s'], '9.3f'):>9} "
            f"{_fmt(r['largest_gap_at_s'], '8.2f'):>8}"
        )
    if report["events"]:
        L.append("")
        L.append("events:")
        for e in report["events"][:40]:
            tt = f"{e['t_s']:8.2f} s" if e.get("t_s") is not None else "       - "
            L.append(f"  {tt}  {e['source']:<7} {e['kind']:<18} {e.get('detail', '')}")
    if "rerun" in report:
        rr = report["rerun"]
        p = rr["parameters"]
        L.append("")
        L.append(
            f"re-run ({p['strategy']}, Ts {p['Ts_s']:g} s{', ' + json.dumps(p['updates']) if p['updates'] else ''}"
            f"{', the flight own parameters' if rr['same_as_flight'] else ''}): re-run minus logged commands"
        )
        L.append(
            f"{'drone':>5} {'RMS roll':>10} {'RMS pitch':>10} {'RMS thr':>10} {'RMS yaw':>10} "
            f"{'max roll':>10} {'max pitch':>10} {'max thr':>10} {'reprod.':>8} {'diverges':>9}"
        )
        for v in rr["vehicles"]:
            L.append(
                f"{v['drone']:>5} {v['rms']['roll']:10.3g} {v['rms']['pitch']:10.3g} {v['rms']['thrust']:10.3g} "
                f"{v['rms']['yaw']:10.3g} {v['max']['roll']:10.3g} {v['max']['pitch']:10.3g} "
                f"{v['max']['thrust']:10.3g} {100 * v['reproduced_share']:7.1f}% "
                + f"{_diverges(v['first_divergence_s']):>9}"
            )
    for n in report["notes"]:
        L.append(f"note: {n}")
    return "\n".join(L)
