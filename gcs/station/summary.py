"""What a flight leaves behind besides its .tlog: the per-tick record (npz) and the
summary JSON (written atomically) with the flight's figures."""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import metrics
from ..results import write_json_atomic
from ..strategy import Plan

if TYPE_CHECKING:
    from .flight import Station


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
    def empty(cls, plan: Plan, n: int) -> "FlightRecord":
        K = plan.n_ticks
        return cls(plan.t, np.full((K + 1, n, 10), np.nan), np.full((K, n, 4), np.nan),
                   np.zeros((K, n), bool), plan.ref)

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


def _figures(station: "Station") -> dict[str, Any]:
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


def _lateness(station: "Station") -> dict[str, Any]:
    lat = np.array(station._lateness)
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


def write_summary(station: "Station", outcome: str, error: BaseException | None) -> dict[str, Any]:
    """Write summary.json (atomically) and flight.npz into the flight's folder; return the summary."""
    m = station.mission
    c = m.spec.controller
    ctl = station.controller
    out = station.opt.out_dir
    replans = [
        {"measured_tick": e.measured_tick, "switch_tick": e.switch_tick,
         "compute_ms": round(e.compute_s * 1e3, 3), "late": e.late}
        for e in (ctl.events if ctl else [])
    ]
    summary = {
        "mission": m.spec.name,
        "mission_file": m.source,
        "outcome": outcome,
        "error": None if error is None else f"{type(error).__name__}: {error}",
        "written_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "mission_start_unix": station._t0 or None,
        "position_source": station.opt.position_source,
        "parameters": {
            "strategy": station.strategy, "design": c.design, "Ts_s": station.Ts,
            "command_rate_hz": c.command_rate_hz, "predictor_knows_protection": c.predictor_knows_protection,
            "alpha": m.spec.team.alpha, "R": m.spec.team.R, "leader": m.spec.team.leader,
            "on_link_loss": m.spec.failsafe.on_link_loss, "link_timeout_s": m.spec.failsafe.link_timeout_s,
        },
        "vehicles": [
            {"drone": v.index + 1, "sysid": v.sysid, "profile": v.profile.name if v.profile else None,
             "commands_sent": v.commands_sent, "lost": v.lost, "notes": v.notes}
            for v in station.fleet
        ],
        "figures": _figures(station),
        "replans": replans,
        "replan_compute_ms_max": max((r["compute_ms"] for r in replans), default=None),
        "command_ticks": _lateness(station),
        "events": station.events,
        "unknown_sysids": station.router.unknown_sysids(),
        "tlog": str(out / "flight.tlog"),
    }
    rec = station.record
    if rec is not None:
        np.savez_compressed(out / "flight.npz", t=rec.t, x=rec.x, u=rec.u, lost=rec.lost, ref=rec.ref)
    write_json_atomic(out / "summary.json", summary)
    return summary
