"""The web view's JSON: the mission's layout (sent once) and the live frames (sent at
10-20 Hz), built from plain values.

Everything here is pure: :func:`build_layout` and :func:`build_frame` take arrays
and small records and return JSON-ready dicts (floats rounded, non-finite values as
``None``), so a live flight (:mod:`gcs.web.live`) and a replayed log
(:mod:`gcs.web.replay`) give the page the same frames. Positions are in the
mission's ENU frame (x east, y north, z up, metres about the mission origin).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import metrics
from ..model import POSITION_STATES
from ..team import Team
from ..types import FloatArray

EVENTS_PER_FRAME = 30
"""The latest events every frame repeats (a frame the browser misses loses none)."""


def _num(v: Any, digits: int = 4) -> float | None:
    """A JSON number rounded to ``digits`` decimals, or None (missing, NaN, inf)."""
    if v is None:
        return None
    f = float(v)
    return round(f, digits) if math.isfinite(f) else None


def _vec(p: FloatArray | None, digits: int = 3) -> list[float | None] | None:
    """A position as a JSON list (mm resolution), None if missing or not finite."""
    if p is None:
        return None
    a = np.asarray(p, dtype=float)
    if not np.all(np.isfinite(a)):
        return None
    return [round(float(c), digits) for c in a]


def _vecs(p: FloatArray, digits: int = 3) -> list[list[float] | None]:
    """Rows of (M, 3) positions as JSON lists (mm resolution), None for a row not finite."""
    ok = np.all(np.isfinite(p), axis=1)
    rows = np.round(np.where(ok[:, None], p, 0.0), digits).tolist()
    return [r if good else None for r, good in zip(rows, ok.tolist(), strict=True)]


def _nums(a: FloatArray, digits: int) -> list[float | None]:
    """An array as JSON numbers rounded to ``digits`` decimals, None where not finite."""
    ok = np.isfinite(a)
    vals = np.round(np.where(ok, a, 0.0), digits).tolist()
    return [v if good else None for v, good in zip(vals, ok.tolist(), strict=True)]


@dataclass(frozen=True)
class VehicleStatus:
    """What the page shows for one vehicle besides its position (the station's status line)."""

    name: str
    """Readable name, e.g. ``drone 1 (sysid 1)``."""
    mode: str
    """Autopilot mode name (``?`` before its first HEARTBEAT)."""
    armed: bool
    """Armed according to its last HEARTBEAT."""
    rate_hz: float | None = None
    """Messages per second received from its autopilot."""
    loss: float | None = None
    """Lost packets / (received + lost), 0..1, from sequence numbers."""
    lost: bool = False
    """Silent longer than the link timeout (the station predicts it)."""
    battery_pct: float | None = None
    """Battery remaining, percent (SYS_STATUS)."""
    voltage_v: float | None = None
    """Battery voltage, V (SYS_STATUS)."""
    statustext: str | None = None
    """Its last STATUSTEXT."""


@dataclass(frozen=True)
class FrameInput:
    """Everything one frame shows, as plain values."""

    phase: str
    """Station phase (connect, preflight, arm, takeoff, handover, mission, hold, land, failsafe, ...)."""
    flight_s: float
    """Seconds since the station started the flight (counts in every phase)."""
    mission_s: float | None
    """Mission time, s from the first formation-control tick; None before it."""
    x: FloatArray
    """(N, 10) measured team state, mission ENU (NaN rows: no position yet)."""
    xd: FloatArray
    """(N, 10) desired team state at this time (each drone's slot)."""
    vehicles: list[VehicleStatus]
    """Per vehicle, in team order."""
    tatd_m: float | None = None
    """Team 3-D TATD so far, m (None before tatd_start_s of mission time)."""
    formation_dev_m: float | None = None
    """Formation deviation so far (RMS edge error since tatd_start_s), m."""
    events: list[dict[str, Any]] = field(default_factory=list)
    """The flight's events so far (the station's ``events`` list, oldest first)."""
    warnings: list[str] = field(default_factory=list)
    """Standing warnings (a degraded log, ...)."""
    outcome: str | None = None
    """The flight's outcome once it ended (completed, aborted, failed)."""


def build_layout(
    team: Team,
    path_points: FloatArray,
    names: list[str],
    *,
    duration_s: float,
    tatd_start_s: float,
    mode: str,
    commands: bool,
    mission_name: str,
) -> dict[str, Any]:
    """The ``hello`` message: what does not change during the flight.

    ``path_points`` (M, 3) is the central path sampled in ENU m; ``mode`` is "live"
    or "replay"; ``commands`` says whether the page may offer Hold-all / Land-all.
    """
    return {
        "type": "hello",
        "mode": mode,
        "mission": mission_name,
        "commands": commands,
        "n": team.n,
        "names": list(names),
        "edges": [[int(a), int(b)] for a, b in team.edges],
        "path": [_vec(p) for p in np.asarray(path_points, dtype=float)],
        "duration_s": _num(duration_s, 3),
        "tatd_start_s": _num(tatd_start_s, 3),
    }


def edge_errors(x: FloatArray, xd: FloatArray, team: Team) -> FloatArray:
    """(E,) relative position error on each team edge now, m (NaN where a drone has no position)."""
    return metrics.formation_errors(np.asarray(x, float)[None], np.asarray(xd, float)[None], team)[0]


def build_frame(inp: FrameInput, team: Team) -> dict[str, Any]:
    """One live frame: positions, slots, per-vehicle status and errors, edge errors,
    the figures so far and the latest events (see :class:`FrameInput`)."""
    p = list(POSITION_STATES)
    x = np.asarray(inp.x, dtype=float)
    xd = np.asarray(inp.xd, dtype=float)
    err = np.linalg.norm(x[:, p] - xd[:, p], axis=1)
    fe = edge_errors(x, xd, team)
    finite = fe[np.isfinite(fe)]
    pos, slot = _vecs(x[:, p]), _vecs(xd[:, p])  # once for the team: this runs in the station's loop
    errs, fes = _nums(err, 4), _nums(fe, 4)
    vehicles = []
    for i, st in enumerate(inp.vehicles):
        vehicles.append(
            {
                "drone": i + 1,
                "name": st.name,
                "mode": st.mode,
                "armed": bool(st.armed),
                "rate_hz": _num(st.rate_hz, 1),
                "loss": _num(st.loss, 4),
                "lost": bool(st.lost),
                "battery_pct": _num(st.battery_pct, 1),
                "voltage_v": _num(st.voltage_v, 2),
                "statustext": st.statustext,
                "pos": pos[i],
                "slot": slot[i],
                "error_m": errs[i],
            }
        )
    events = []
    start = max(0, len(inp.events) - EVENTS_PER_FRAME)
    for seq in range(start, len(inp.events)):
        e = inp.events[seq]
        events.append(
            {
                "seq": seq,
                "kind": e.get("kind"),
                "detail": e.get("detail"),
                "phase": e.get("phase"),
                "vehicle": e.get("vehicle"),
                "t_s": _num(e.get("t_s"), 2),
                "flight_s": _num(e.get("flight_s"), 2),
            }
        )
    return {
        "type": "frame",
        "phase": inp.phase,
        "flight_s": _num(inp.flight_s, 2),
        "mission_s": _num(inp.mission_s, 3),
        "tatd_m": _num(inp.tatd_m, 5),
        "formation_dev_m": _num(inp.formation_dev_m, 5),
        "formation_now_m": _num(float(np.sqrt(np.mean(finite**2))) if finite.size else None, 5),
        "vehicles": vehicles,
        "edges": [{"a": int(a), "b": int(b), "error_m": fes[k]} for k, (a, b) in enumerate(team.edges)],
        "events": events,
        "warnings": list(inp.warnings),
        "outcome": inp.outcome,
    }


def running_figures(
    x: FloatArray, xd: FloatArray, t: FloatArray, t_start: float, team: Team
) -> tuple[FloatArray, FloatArray]:
    """TATD (3-D) and formation deviation so far at every sample, as the station's
    summary defines them (:func:`gcs.metrics.tatd`, :func:`gcs.metrics.formation_deviation`)
    over the samples up to it; NaN before ``t_start`` s after the first sample.

    ``x``, ``xd`` (F, N, 10) measured and desired states at times ``t`` (F,), s.
    Returns two (F,) arrays in m.
    """
    x, xd, t = np.asarray(x, float), np.asarray(xd, float), np.asarray(t, float)
    if t.size == 0:
        return np.zeros(0), np.zeros(0)
    mask = t >= t[0] + t_start - 1e-9
    p = list(POSITION_STATES)
    pos2 = np.sum((x[:, :, p] - xd[:, :, p]) ** 2, axis=-1)  # (F, N)
    tatd_sum = np.cumsum(np.where(mask, pos2.sum(axis=1), 0.0))
    n = np.cumsum(mask) * x.shape[1]
    fe = metrics.formation_errors(x, xd, team)  # (F, E)
    fe_sum = np.cumsum(np.where(mask, np.sum(fe**2, axis=1), 0.0))
    ne = np.cumsum(mask) * max(fe.shape[1], 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        tatd = np.where(n > 0, np.sqrt(tatd_sum / np.maximum(n, 1)), np.nan)
        fdev = np.where(ne > 0, np.sqrt(fe_sum / np.maximum(ne, 1)), np.nan)
    return tatd, fdev


class RunningFigures:
    """TATD (3-D) and formation deviation so far, as :func:`running_figures` (and the
    summary) define them, updated with each batch of new samples: O(new samples) per
    update, for the live view (the flight's whole record at every frame would cost tens
    of milliseconds in the station's loop)."""

    def __init__(self, team: Team, t_start: float) -> None:
        self.team = team
        self.t_start = t_start
        """s after the first sample from which the figures count."""
        self.t_first: float | None = None
        self._pos_sum = self._edge_sum = 0.0
        self._pos_n = self._edge_n = 0

    def add(self, x: FloatArray, xd: FloatArray, t: FloatArray) -> None:
        """Take samples (M, N, 10) measured / desired at times ``t`` (M,) s, in time order."""
        x, xd, t = np.asarray(x, float), np.asarray(xd, float), np.asarray(t, float)
        if t.size == 0:
            return
        if self.t_first is None:
            self.t_first = float(t[0])
        m = t >= self.t_first + self.t_start - 1e-9
        if not np.any(m):
            return
        p = list(POSITION_STATES)
        x, xd = x[m], xd[m]
        self._pos_sum += float(np.sum((x[:, :, p] - xd[:, :, p]) ** 2))
        self._pos_n += x.shape[0] * x.shape[1]
        fe = metrics.formation_errors(x, xd, self.team)
        self._edge_sum += float(np.sum(fe**2))
        self._edge_n += fe.size

    @property
    def tatd_m(self) -> float | None:
        """TATD so far, m (None before t_start)."""
        return math.sqrt(self._pos_sum / self._pos_n) if self._pos_n else None

    @property
    def formation_dev_m(self) -> float | None:
        """Formation deviation so far, m (None before t_start; 0 for a team without edges)."""
        if not self._pos_n:
            return None
        return math.sqrt(self._edge_sum / self._edge_n) if self._edge_n else 0.0
