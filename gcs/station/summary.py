"""What a flight leaves behind besides its .tlog: the per-tick record (npz) and the
summary JSON with the flight's figures, both written from the flight's report
(:class:`gcs.station.report.FlightReport`, plain values the station takes at its end).

Nothing half-written: both files are written by :func:`gcs.fileio.write_atomic` --
the whole content to a temporary file in the same folder, ``fsync``, ``os.replace``
over the final name, then ``fsync`` of the folder -- so a reader (or a crash, SIGKILL,
a full disk) sees either the previous file or the complete new one, never a part. The
JSON is strict (:func:`gcs.fileio.json_safe`: non-finite numbers become ``null``) so
every JSON reader accepts it. A file that cannot be written (disk full, file-size
limit, read-only folder) raises :class:`OSError` from ``write_atomic``; :func:`write_summary` writes the summary
even when the npz fails, and names the failure in the summary's ``files``.
"""

from __future__ import annotations

import datetime as _dt
import io
import json
import time
from typing import Any

import numpy as np

from .. import metrics
from ..fileio import json_safe, write_atomic
from ..mavlink.clock import unix_now
from .report import FlightReport


def figures(report: FlightReport) -> dict[str, Any]:
    """The flight's figures: ticks flown and, once the mission passed
    ``controller.tatd_start_s``, the TATD (m) and the formation deviation (m)."""
    rec = report.record
    if rec is None:
        return {}
    idx = rec.flown()
    t0 = report.mission.spec.controller.tatd_start_s
    if idx.size == 0 or rec.t[idx[-1]] < t0:
        return {"ticks_flown": int(idx.size)}
    x, xd, t = rec.x[idx], rec.ref[idx], rec.t[idx]
    team = report.mission.team()
    return {
        "ticks_flown": int(idx.size),
        "tatd_x_m": metrics.tatd(x, xd, t, t0, "x"),
        "tatd_3d_m": metrics.tatd(x, xd, t, t0, "xyz"),
        "tatd_3d_per_drone_m": [metrics.tatd(x[:, [i]], xd[:, [i]], t, t0) for i in range(x.shape[1])],
        "formation_deviation_m": metrics.formation_deviation(x, xd, t, t0, team),
        "tatd_start_s": t0,
    }


def _lateness(report: FlightReport) -> dict[str, Any]:
    """Command-tick timing: when the streamer woke for each mission tick, against its
    schedule, and (``sent``) when the tick's last command had gone out."""
    out = _late_stats(report.tick_lateness_s)
    if out["ticks"]:
        out["sent"] = _late_stats(report.sent_lateness_s)
    return out


def _late_stats(lat: np.ndarray) -> dict[str, Any]:
    """Share within 5 ms, p50 / p99 / max in ms of lateness values ``lat`` (s)."""
    if lat.size == 0:
        return {"ticks": 0}
    return {
        "ticks": int(lat.size),
        "late_over_5ms": int(np.sum(lat > 0.005)),
        "share_within_5ms": float(np.mean(lat <= 0.005)),
        "p50_ms": float(np.percentile(lat, 50) * 1e3),
        "p99_ms": float(np.percentile(lat, 99) * 1e3),
        "max_ms": float(lat.max() * 1e3),
    }


def summary_bytes(summary: dict[str, Any]) -> bytes:
    """The summary as strict JSON (UTF-8, sorted keys, a final newline)."""
    return (json.dumps(json_safe(summary), indent=2, sort_keys=True, allow_nan=False) + "\n").encode()


def _tlog_status(report: FlightReport) -> dict[str, Any]:
    """The .tlog's health: records and bytes written (all intact), records lost, and the
    station's ``log-degraded`` / ``log-resumed`` periods."""
    t = report.tlog
    return {
        "records": t.records,
        "bytes": t.bytes,
        "lost_records": t.lost_records,
        "outages": t.outages,
        "resumed": t.resumed,
        "degraded_at_end": t.degraded_at_end,
        "last_error": t.last_error,
    }


def _ms(v: float | None) -> float | None:
    return None if v is None else round(v * 1e3, 3)


def measurement_section(report: FlightReport) -> dict[str, Any]:
    """The measurement model the flight ran and, per vehicle, its clock: the TIMESYNC
    offset estimate (vehicle time since boot minus station monotonic time), its round
    trip and error bound, resets (clock jumps, reboots), and the link delay of the
    telemetry samples as the clock saw it (arrival - sample time) on the measured ticks."""
    used = sum(v.clock.ticks_vehicle_time for v in report.vehicles)
    if used:
        model = "vehicle-time (TIMESYNC)"
    elif report.delay_aware:
        model = "arrival (delay-aware on, but no link delay was significant: no tick used vehicle time)"
    else:
        model = "arrival"
    out: dict[str, Any] = {
        "model": model,
        "delay_aware": report.delay_aware,
        "ticks_vehicle_time": used,
        "monotonic_minus_unix_s": report.mono_minus_unix_s,
        # the station logs on its own clock (gcs.mavlink.clock); how far the wall clock
        # has stepped away from it since the station started (0 on a synchronized machine)
        "wall_clock_step_s": round(time.time() - unix_now(), 6),
        "vehicles": [],
    }
    for v in report.vehicles:
        c = v.clock
        d = c.delays_s
        out["vehicles"].append(
            {
                "drone": v.drone,
                "offset_s": c.offset_s,
                "rtt_ms": _ms(c.rtt_s),
                "uncertainty_ms": _ms(c.uncertainty_s),
                "timesync_answers": c.timesync_answers,
                "timesync_ignored": c.timesync_ignored,
                "clock_resets": c.clock_resets,
                "reboots_seen": c.reboots_seen,
                "stamps_refused": c.stamps_refused,
                "ticks_measured": c.ticks_measured,
                "ticks_vehicle_time": c.ticks_vehicle_time,
                "delay_ms": None
                if d.size == 0
                else {
                    "p50": _ms(float(np.percentile(d, 50))),
                    "p95": _ms(float(np.percentile(d, 95))),
                    "max": _ms(float(d.max())),
                    "min": _ms(float(d.min())),
                },
            }
        )
    return out


def short_summary(report: FlightReport, outcome: str) -> dict[str, Any]:
    """What the station returns when summary.json cannot be written: the outcome, the
    figures and where the .tlog is."""
    return {
        "outcome": outcome,
        "figures": figures(report),
        "command_ticks": {},
        "replans": [],
        "replan_compute_ms_max": None,
        "tlog": str(report.out_dir / "flight.tlog"),
    }


def write_summary(report: FlightReport, outcome: str, error: BaseException | None) -> dict[str, Any]:
    """Write flight.npz, then summary.json, atomically, into the flight's folder; return the summary.

    A failing npz is named in ``files`` and does not stop the summary; a failing
    summary raises :class:`OSError` (the station reports it and ends the flight as usual).
    """
    m = report.mission
    c = m.spec.controller
    out = report.out_dir
    replans = [
        {
            "measured_tick": e.measured_tick,
            "switch_tick": e.switch_tick,
            "compute_ms": round(e.compute_s * 1e3, 3),
            "late": e.late,
        }
        for e in report.replans
    ]
    summary: dict[str, Any] = {
        "mission": m.spec.name,
        "mission_file": m.source,
        "outcome": outcome,
        "error": None if error is None else f"{type(error).__name__}: {error}",
        "written_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "mission_start_unix": report.mission_start_unix,
        "position_source": report.position_source,
        "parameters": {
            "strategy": report.strategy,
            "design": c.design,
            "Ts_s": report.Ts,
            "command_rate_hz": c.command_rate_hz,
            "predictor_knows_protection": c.predictor_knows_protection,
            "alpha": m.spec.team.alpha,
            "R": m.spec.team.R,
            "leader": m.spec.team.leader,
            "on_link_loss": m.spec.failsafe.on_link_loss,
            "link_timeout_s": m.spec.failsafe.link_timeout_s,
            "delay_aware": report.delay_aware,
        },
        "measurement": measurement_section(report),
        "vehicles": [
            {
                "drone": v.drone,
                "sysid": v.sysid,
                "profile": v.profile,
                "commands_sent": v.commands_sent,
                "lost": v.lost,
                "stale_periods": v.stale_periods,
                "disturbance_m_s2": [round(a, 4) for a in v.disturbance_m_s2],
                "velocity_bias_m_s": [round(a, 4) for a in v.velocity_bias_m_s],
                "longest_out_of_offboard_s": round(v.longest_out_of_offboard_s, 3),
                "notes": list(v.notes),
            }
            for v in report.vehicles
        ],
        "figures": figures(report),
        "replans": replans,
        "replan_compute_ms_max": max((r["compute_ms"] for r in replans), default=None),
        "command_ticks": _lateness(report),
        "events": report.events,
        "unknown_sysids": report.unknown_sysids,
        "signing": report.signing,
        "senders": report.senders,
        "tlog": str(out / "flight.tlog"),
        "tlog_status": _tlog_status(report),
        "files": {},
    }
    rec = report.record
    if rec is not None:
        try:
            buf = io.BytesIO()
            np.savez_compressed(buf, t=rec.t, x=rec.x, u=rec.u, lost=rec.lost, ref=rec.ref)
            write_atomic(out / "flight.npz", buf.getvalue())
            summary["files"]["flight.npz"] = "written"
        except OSError as err:
            summary["files"]["flight.npz"] = f"not written: {err.strerror or err} (errno {err.errno})"
    summary["files"]["summary.json"] = "written"
    write_atomic(out / "summary.json", summary_bytes(summary))
    return summary
