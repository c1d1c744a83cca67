"""What a flight leaves behind besides its .tlog: the per-tick record (npz) and the
summary JSON with the flight's figures.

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
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from .. import metrics
from ..fileio import json_safe, write_atomic
from ..mavlink.clock import unix_now
from ..strategy import Plan

if TYPE_CHECKING:
    from ..mavlink.link import Link
    from ..mavlink.router import Router
    from ..mavlink.tlog import TlogWriter
    from ..mission import Mission
    from .controller import FlightController
    from .fleet import FleetVehicle


class _Options(Protocol):
    """What the summary reads of a flight's options (:class:`gcs.station.flight.FlightOptions`)."""

    @property
    def out_dir(self) -> Path: ...
    @property
    def position_source(self) -> str: ...


class Station(Protocol):
    """What the summary reads of a flight (:class:`gcs.station.flight.Station` is one):
    a protocol, so that this module does not import the station that calls it."""

    mission: Mission

    @property
    def opt(self) -> _Options: ...
    @property
    def strategy(self) -> str: ...

    Ts: float
    delay_aware: bool
    mono_minus_unix_s: float
    record: FlightRecord | None
    controller: FlightController | None
    fleet: list[FleetVehicle]
    links: dict[str, Link]
    router: Router
    events: list[dict[str, Any]]
    log_outages: int
    log_resumes: int
    log_degraded: bool

    @property
    def mission_start_unix(self) -> float | None: ...
    @property
    def tlog(self) -> TlogWriter | None: ...
    @property
    def tick_lateness(self) -> list[float]: ...
    @property
    def sent_lateness(self) -> list[float]: ...
    @property
    def signing_guards(self) -> list[Any]: ...

    _lateness: list[float]
    _sent_lateness: list[float]
    _signing: list[Any]


@dataclass
class FlightRecord:
    """Per command tick: the measured team state, the commands, which vehicles were lost."""

    t: np.ndarray
    """Tick times from the hand-over, s, (K+1,)."""
    x: np.ndarray
    """Measured states (K+1, N, 10); NaN before the tick was flown."""
    u: np.ndarray
    """Commands (K, N, 4)."""
    lost: np.ndarray
    """(K, N) bool."""
    ref: np.ndarray
    """Desired states (K+1, N, 10)."""
    last: int = -1
    """Last tick stored."""

    @classmethod
    def empty(cls, plan: Plan, n: int) -> FlightRecord:
        K = plan.n_ticks
        return cls(
            plan.t, np.full((K + 1, n, 10), np.nan), np.full((K, n, 4), np.nan), np.zeros((K, n), bool), plan.ref
        )

    def store(self, k: int, x: np.ndarray, u: np.ndarray, lost: list[bool]) -> None:
        """Keep tick k."""
        self.x[k] = x
        self.u[k] = u
        self.lost[k] = lost
        self.last = max(self.last, k)

    def flown(self) -> np.ndarray:
        """Indices of the ticks that were flown."""
        return np.nonzero(np.all(np.isfinite(self.x[:, :, 0]), axis=1))[0]

    def tatd_so_far(self, k: int, t_start: float = 5.0) -> float | None:
        """Team 3-D TATD over the flown ticks up to k, or None before t_start."""
        idx = self.flown()
        idx = idx[idx <= k]
        if idx.size == 0 or self.t[idx[-1]] < t_start:
            return None
        return metrics.tatd(self.x[idx], self.ref[idx], self.t[idx], t_start)


def _figures(station: Station) -> dict[str, Any]:
    rec = station.record
    if rec is None:
        return {}
    idx = rec.flown()
    t0 = station.mission.spec.controller.tatd_start_s
    if idx.size == 0 or rec.t[idx[-1]] < t0:
        return {"ticks_flown": int(idx.size)}
    x, xd, t = rec.x[idx], rec.ref[idx], rec.t[idx]
    team = station.mission.team()
    return {
        "ticks_flown": int(idx.size),
        "tatd_x_m": metrics.tatd(x, xd, t, t0, "x"),
        "tatd_3d_m": metrics.tatd(x, xd, t, t0, "xyz"),
        "tatd_3d_per_drone_m": [metrics.tatd(x[:, [i]], xd[:, [i]], t, t0) for i in range(x.shape[1])],
        "formation_deviation_m": metrics.formation_deviation(x, xd, t, t0, team),
        "tatd_start_s": t0,
    }


def _lateness(station: Station) -> dict[str, Any]:
    """Command-tick timing: when the streamer woke for each mission tick, against its
    schedule, and (``sent``) when the tick's last command had gone out."""
    out = _late_stats(np.array(station.tick_lateness))
    if out["ticks"]:
        out["sent"] = _late_stats(np.array(station.sent_lateness))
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


def signing_section(station: Station) -> dict[str, Any]:
    """The signing section: on or off, and what happened to the telemetry received."""
    sg = station.mission.spec.signing
    guards = station.signing_guards
    if sg is None or not guards:
        return {"enabled": False}
    c = {k: sum(g.counts()[k] for g in guards) for k in guards[0].counts()}
    signed_ok = sum(int(getattr(link.mav.signing, "goodsig_count", 0)) for link in station.links.values())
    return {
        "enabled": True,
        "require": sg.require,
        "accepted": signed_ok + c["unsigned_accepted"],
        "accepted_signed": signed_ok,
        "accepted_unsigned": c["unsigned_accepted"],
        "rejected": c["unsigned_dropped"] + c["bad_signature_dropped"],
        "rejected_unsigned": c["unsigned_dropped"],
        "rejected_bad_signature": c["bad_signature_dropped"],
        "unsigned": c["unsigned_accepted"] + c["unsigned_dropped"],
    }


def _tlog_status(station: Station) -> dict[str, Any] | None:
    """The .tlog's health: records and bytes written (all intact), records lost, and the
    station's ``log-degraded`` / ``log-resumed`` periods."""
    w = station.tlog
    if w is None:
        return None
    st = w.stats
    return {
        "records": st.records,
        "bytes": st.bytes,
        "lost_records": st.errors,
        "outages": station.log_outages,
        "resumed": station.log_resumes,
        "degraded_at_end": station.log_degraded,
        "last_error": st.last_error,
    }


def _ms(v: float | None) -> float | None:
    return None if v is None else round(v * 1e3, 3)


def measurement_section(station: Station) -> dict[str, Any]:
    """The measurement model the flight ran and, per vehicle, its clock: the TIMESYNC
    offset estimate (vehicle time since boot minus station monotonic time), its round
    trip and error bound, resets (clock jumps, reboots), and the link delay of the
    telemetry samples as the clock saw it (arrival - sample time) on the measured ticks."""
    used = sum(v.measured.vehicle_time for v in station.fleet)
    if used:
        model = "vehicle-time (TIMESYNC)"
    elif station.delay_aware:
        model = "arrival (delay-aware on, but no link delay was significant: no tick used vehicle time)"
    else:
        model = "arrival"
    out: dict[str, Any] = {
        "model": model,
        "delay_aware": station.delay_aware,
        "ticks_vehicle_time": used,
        "monotonic_minus_unix_s": station.mono_minus_unix_s,
        # the station logs on its own clock (gcs.mavlink.clock); how far the wall clock
        # has stepped away from it since the station started (0 on a synchronized machine)
        "wall_clock_step_s": round(time.time() - unix_now(), 6),
        "vehicles": [],
    }
    for v in station.fleet:
        clock = v.telemetry.clock
        est = clock.estimator
        d = np.array(v.measured.delays_s, dtype=float)
        out["vehicles"].append(
            {
                "drone": v.index + 1,
                "offset_s": est.offset_s,
                "rtt_ms": _ms(est.rtt_s),
                "uncertainty_ms": _ms(est.uncertainty_s),
                "timesync_answers": est.accepted,
                "timesync_ignored": est.ignored,
                "clock_resets": est.resets,
                "reboots_seen": clock.reboots,
                "stamps_refused": clock.implausible,
                "ticks_measured": v.measured.ticks,
                "ticks_vehicle_time": v.measured.vehicle_time,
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


def write_summary(
    station: Station, outcome: str, error: BaseException | None, signing: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Write flight.npz, then summary.json, atomically, into the flight's folder; return the summary.

    ``signing`` is the :func:`signing_section` snapshot to record (default: taken now).

    A failing npz is named in ``files`` and does not stop the summary; a failing
    summary raises :class:`OSError` (the station reports it and ends the flight as usual).
    """
    m = station.mission
    c = m.spec.controller
    ctl = station.controller
    out = station.opt.out_dir
    replans = [
        {
            "measured_tick": e.measured_tick,
            "switch_tick": e.switch_tick,
            "compute_ms": round(e.compute_s * 1e3, 3),
            "late": e.late,
        }
        for e in (ctl.events if ctl else [])
    ]
    summary: dict[str, Any] = {
        "mission": m.spec.name,
        "mission_file": m.source,
        "outcome": outcome,
        "error": None if error is None else f"{type(error).__name__}: {error}",
        "written_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "mission_start_unix": station.mission_start_unix,
        "position_source": station.opt.position_source,
        "parameters": {
            "strategy": station.strategy,
            "design": c.design,
            "Ts_s": station.Ts,
            "command_rate_hz": c.command_rate_hz,
            "predictor_knows_protection": c.predictor_knows_protection,
            "alpha": m.spec.team.alpha,
            "R": m.spec.team.R,
            "leader": m.spec.team.leader,
            "on_link_loss": m.spec.failsafe.on_link_loss,
            "link_timeout_s": m.spec.failsafe.link_timeout_s,
            "delay_aware": station.delay_aware,
        },
        "measurement": measurement_section(station),
        "vehicles": [
            {
                "drone": v.index + 1,
                "sysid": v.sysid,
                "profile": v.chosen_profile.name if v.chosen_profile else None,
                "commands_sent": v.commands_sent,
                "lost": v.lost,
                "stale_periods": v.stale_periods,
                "disturbance_m_s2": [round(float(a), 4) for a in v.disturbance],
                "velocity_bias_m_s": [round(float(a), 4) for a in v.velocity_bias],
                "longest_out_of_offboard_s": round(v.out_of_offboard_s, 3),
                "notes": v.notes,
            }
            for v in station.fleet
        ],
        "figures": _figures(station),
        "replans": replans,
        "replan_compute_ms_max": max((r["compute_ms"] for r in replans), default=None),
        "command_ticks": _lateness(station),
        "events": station.events,
        "unknown_sysids": station.router.unknown_sysids(),
        "signing": signing if signing is not None else signing_section(station),
        "senders": {url: link.senders.snapshot() for url, link in station.links.items()},
        "tlog": str(out / "flight.tlog"),
        "tlog_status": _tlog_status(station),
        "files": {},
    }
    rec = station.record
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
