"""Re-running a logged flight through the formation controller.

The logged telemetry, rebuilt into the measured team state at every command tick
(:mod:`gcs.replay.states`), goes through :class:`gcs.station.controller.FlightController`
with the flight's own parameters or changed ones (strategy, Ts, any mission field),
and the commands it would have sent are built exactly as the station builds them
(:func:`attitude_commands`: the station's own team pass,
:func:`gcs.mavlink.frames.build_attitude_commands`, with the heading demand integrated
from r_d as :func:`gcs.station.fleet.send_inputs` does). They are compared
with the logged SET_ATTITUDE_TARGETs in the same representation: the quaternion is
rounded to float32 as on the wire, then turned into (roll, pitch, yaw) with
:func:`gcs.mavlink.frames.quaternion_to_euler`; thrust is rounded to float32.

Which telemetry did the station use? The log cannot say exactly (see
:mod:`gcs.replay.states`: a packet can be written to the tlog by the link's reader
thread before the event loop has delivered it). Where the commands depend on the
measurement -- every tick in closed loop, the first tick of each re-plan and of the
open-loop start -- :func:`identify_measurements` resolves it: among the last few
telemetry samples of each vehicle (newest first, up to 6 per vehicle, 120 ms at 50 Hz;
then, where the station's event loop was blocked, the whole team at each of the last 24
arrival instants, half a second) it picks those with which the flight's own controller
reproduces the logged commands
(to MATCH_TOL = 5e-5 rad and 5e-5 of thrust). Ticks where no choice does
are counted and keep the timing rule's choice; where fewer than half of the last 50
ticks searched one at a time are reproduced (not this controller's commands, or a
measurement model not rebuilt here, such as the vehicles' own clocks), the identification
gives up there (``Identification.abandoned``, with the tick and the counts). The same
comparison tells which measurement model the station ran (samples advanced to the tick
time, or not) and the tick number of a burst next to a skipped or repeated tick. With changed
parameters the identified samples are what the controller is fed (advanced with the
re-run's own last command, as the station would have), so the comparison isolates
the effect of the parameters.

Angles in rad (FRD / NED as in MAVLink), thrust normalized 0..1, times in s.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..law import TeamLaw
from ..mavlink.frames import CommandShape, build_attitude_commands, quaternion_to_euler, wrap_pi
from ..mission import STRATEGIES, Mission, Strategy as StrategyName
from ..modal import ModalBasis
from ..model import AXES, AXIS_INPUT, N_INPUTS, axis_slice
from ..planning import build_plan
from ..station.controller import FlightController
from ..strategy import Plan, predict
from .states import Advance, CommandLog, TickStates, logged_inputs

__all__ = [
    "CommandShape",
    "command_shape",
    "RerunResult",
    "VehicleDiff",
    "attitude_commands",
    "identify_measurements",
    "logged_commands",
    "rerun",
]

MATCH_TOL = 5e-5
"""Largest |difference| (rad; normalized thrust) for a command to count as reproduced: float32
rounding on the wire is 1e-7; the 4 us resolution of tlog times, through the station's
measurement advance, up to about 2e-5; one telemetry sample (20 ms of motion) 1e-3 and more."""
DIVERGE_TOL = 1e-3
"""|difference| (rad; normalized thrust) from which a re-run counts as diverged."""
N_CANDIDATES = 6
"""Telemetry samples per vehicle tried first by the identification (newest first)."""
_DEPTHS = (N_CANDIDATES, 24)
"""Candidate depths tried in turn: 6 samples (120 ms at 50 Hz), then 24 (0.5 s) for a
station whose event loop was blocked."""
_WINDOW = 2048
"""Most entries the closed-loop identification takes at once where the timing rule or the
team's common instants reproduce the commands (``identify_measurements``' window)."""
_WINDOW_MIN = 16
"""Fewest: a window starts this long and doubles while it runs to its end."""
_CHUNKS = ((0, 4), (4, 12), (12, 1 << 30))
"""Columns of a window's common instants generated and tried in turn (newest first)."""
_FIXED_POINT_ITERATIONS = 60
"""Most iterations of a window's commands to their fixed point (else one by one)."""
_GIVE_UP_AFTER = 50
"""The identification stops where, of the last this many ticks it searched one at a time (the
first ticks; in closed loop also those the windows leave), fewer than half were reproduced."""
_SPAN = 10
"""Commands compared when identifying the measurement of a prediction (start, re-plan)."""


def command_shape(mission: Mission) -> CommandShape:
    """The mission's per-drone constants that shape its attitude commands."""
    return CommandShape.of(mission.vehicle_models(), mission.thrust_maps(), mission.protection_limits())


def attitude_commands(
    u: np.ndarray, yaw_demand: np.ndarray, current_yaw: np.ndarray, shape: CommandShape
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The station's attitude commands (:func:`gcs.mavlink.frames.build_attitude_commands`)
    for many candidate teams at once: ``u`` (..., N, 4), ``yaw_demand`` and ``current_yaw``
    (..., N) rad ENU. Returns the quaternion (..., N, 4) (w, x, y, z) LOCAL_NED -> BODY_FRD,
    the normalized thrust (..., N) and the clipped (roll, pitch) stacked as (..., N, 2), rad FRD.
    """
    q, thrust, roll, pitch, _ = build_attitude_commands(u, yaw_demand, current_yaw, shape)
    return q, thrust, np.stack([roll, pitch], axis=-1)


def _wire(q: np.ndarray, thrust: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw_ned, thrust) as a receiver of the float32 message sees them, (..., 4)."""
    q32 = np.asarray(q, dtype=np.float32).astype(np.float64)
    r, p, y = (np.asarray(a, dtype=float) for a in quaternion_to_euler(q32))
    return np.stack([r, p, y, np.asarray(thrust, dtype=np.float32).astype(np.float64)], axis=-1)


def logged_commands(cmds: CommandLog, rows: np.ndarray) -> np.ndarray:
    """The logged (roll, pitch, yaw_ned, thrust) at CommandLog rows (any shape; -1 gives NaN)."""
    out = np.full(rows.shape + (4,), np.nan)
    ok = rows >= 0
    r = rows[ok]
    out[ok] = np.stack([cmds.roll[r], cmds.pitch[r], cmds.yaw_ned[r], cmds.thrust[r]], axis=-1)
    return out


def _diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a - b for (roll, pitch, yaw, thrust) stacks, yaw wrapped to (-pi, pi]."""
    d = a - b
    d[..., 2] = wrap_pi(d[..., 2])
    return d


def _yaw_step(u: np.ndarray, shape: CommandShape, h: float) -> np.ndarray:
    """The heading-demand increment r_d h of FleetVehicle.send_input (rad), (..., N)."""
    r = np.where(np.isfinite(u[..., 3]), u[..., 3], 0.0)
    return np.clip(r, -shape.max_yaw_rate, shape.max_yaw_rate) * h


# -- identification of the measurements ------------------------------------------------------
@dataclass
class Identification:
    """Which telemetry the station used, as far as the commands tell."""

    raw: np.ndarray
    """(F, N, 11) the samples used (state and position arrival time, see TickStates.raw)."""
    x: np.ndarray
    """(F, N, 10) measured states after identification (advanced as the station did)."""
    u: np.ndarray
    """(F, N, 4) the model inputs the flight's controller computed from them."""
    ticks: np.ndarray
    """(F,) tick numbers after identification."""
    changed: np.ndarray
    """(F, N) the timing rule's sample was replaced."""
    retimed: int
    """Ticks whose number was corrected by one."""
    checked: int
    """Ticks whose commands depend on the measurement (closed-loop ticks, re-plan switches, the start)."""
    matched: int
    """Of those, ticks whose commands are reproduced after identification."""
    matched_by_timing: int
    """Of those, ticks reproduced with the timing rule's samples alone."""
    advanced: bool = True
    """Measurement model found: samples advanced to the tick time (True) or used as they are."""
    x0: np.ndarray | None = None
    """Hand-over measurement of the open-loop start (N, 10), if identified."""
    x0_time: float | None = None
    """Its estimated wall time, s since the epoch."""
    replans: list[dict] = field(default_factory=list)
    """Semi-open re-plans seen in the commands: measured_tick, switch_tick and
    in_force_tick, the first tick commanded from the new plan (later than the switch
    tick for a late plan; None if it never took over)."""
    replan_x: dict[int, np.ndarray] = field(default_factory=dict)
    """The team state each re-plan started from, by measured tick (N, 10): the planner
    worker's snapshot (stations before the measurement advance could hand it the next
    tick's measurement)."""
    abandoned: bool = False
    """The commands of the ticks searched one at a time were mostly not reproducible (not
    this controller's, or a measurement model not rebuilt here): stopped early."""
    gave_up_tick: int | None = None
    """Tick number of the entry at which it stopped (abandoned), else None."""
    gave_up_searched: int = 0
    """The last ticks searched one at a time before it stopped (abandoned), counted."""
    gave_up_reproduced: int = 0
    """Of those, the ticks reproduced (fewer than half)."""
    lead: int = 0
    """Ticks the station's laws ran ahead of the measurement (dead-time lead): tick k's
    commands are the plan's at k + lead (known from the tick records; 0 otherwise)."""
    source: str = "identified from the commands"
    """Where the measurements came from: identified, or the station's tick records
    (:mod:`gcs.replay.records`)."""


def _tick_before(switch_tick: int) -> Callable[[], int]:
    """A re-plan's ``now_tick`` that tells it is computed in time for ``switch_tick``."""
    return lambda: switch_tick - 1


def _mismatch(pred: np.ndarray, logged: np.ndarray) -> np.ndarray:
    """Per vehicle largest |difference| of (roll, pitch, yaw, thrust); 0 where nothing was logged."""
    d = np.abs(_diff(pred, logged))
    return np.nan_to_num(d.max(axis=-1), nan=0.0)


def _inputs_from_blocks(basis: Any, w: np.ndarray) -> np.ndarray:
    """``basis.inputs_from_blocks(w)`` for block inputs (..., b, pb) of many teams, each row
    bit-equal to the one-team call: a modal basis' ``w @ T.T`` of one team is a
    vector-matrix product, which rounds otherwise than a matrix product of many rows,
    so many teams go through numpy's stacked vector-matrix product."""
    if isinstance(basis, ModalBasis) and not basis.identity and w.ndim > 2:
        return np.matmul(w[..., None, :, 0], basis.T.T)[..., 0, :]
    return basis.inputs_from_blocks(w)


def law_inputs(law: TeamLaw, k: int, X: np.ndarray) -> np.ndarray:
    """:meth:`gcs.law.TeamLaw.inputs` for many team states at once: unclipped inputs
    (..., N, 4) at tick k for the states X (..., N, 10), each row bit-equal to the law's
    own (the same products, summed in the same order; checked by the tests)."""
    lead = X.shape[:-2]
    flat = X.reshape(lead + (-1,))
    u = np.empty(lead + (law.n, N_INPUTS))
    for axis in AXES:
        a = law.laws[axis]
        kk = min(max(k, 0), a.n_ticks - 1)
        z = a.basis.to_blocks(flat[..., axis_slice(axis, law.n)])
        w = -(np.einsum("bpk,...bk->...bp", a.block_gain(kk), z) + a.g[kk])
        u[..., AXIS_INPUT[axis]] = _inputs_from_blocks(a.basis, w)
    return u


class LawAt:
    """:func:`law_inputs` with a tick per leading row: ``LawAt(law, ks)(X)`` gives the
    unclipped inputs (W, ..., N, 4) for the states X (W, ..., N, 10), row w at tick
    ``ks[w]``, each bit-equal to the law's own (the rows that share a gain go through one
    product, as in :func:`law_inputs`: a per-row gain through einsum rounds otherwise).
    The ticks' gains and feed-forwards are gathered once, for repeated calls."""

    def __init__(self, law: TeamLaw, ks: np.ndarray) -> None:
        self.law = law
        self.axes = []
        for axis in AXES:
            a = law.laws[axis]
            kk = np.clip(ks, 0, a.n_ticks - 1)
            rows = np.flatnonzero(kk >= a.k_steady)  # some block in its terminal transient: a gain per tick
            pos = np.full(ks.shape[0], -1, dtype=np.int64)
            pos[rows] = np.arange(rows.size)
            self.axes.append(
                (AXIS_INPUT[axis], axis_slice(axis, law.n), a, rows, a.block_gains_at(kk[rows]), a.g[kk], pos)
            )

    def __call__(self, X: np.ndarray, sub: np.ndarray | None = None) -> np.ndarray:
        """The inputs for X (W, ..., N, 10); with ``sub`` (increasing row numbers), X holds
        those rows only (len(sub), ..., N, 10), each row the same bits as in the full call."""
        lead = X.shape[:-2]
        mid = (1,) * (len(lead) - 1)
        flat = X.reshape(lead + (-1,))
        u = np.empty(lead + (self.law.n, N_INPUTS))
        for j, sl, a, rows, G, g, pos in self.axes:
            if sub is not None:
                p = pos[sub]
                rows = np.flatnonzero(p >= 0)
                G, g = G[p[rows]], g[sub]
            z = a.basis.to_blocks(flat[..., sl])
            Gz = np.einsum("bpk,...bk->...bp", a.G_steady, z)
            if rows.size:  # each row's own gain, gathered (not broadcast: that rounds otherwise)
                zt = z[rows]
                c = int(np.prod(zt.shape[1:-2], dtype=np.int64))
                zf = zt.reshape((-1,) + zt.shape[-2:])
                Gz[rows] = np.einsum("wbpk,wbk->wbp", np.repeat(G, c, axis=0), zf).reshape(zt.shape[:-1] + G.shape[2:3])
            w = -(Gz + g.reshape(g.shape[:1] + mid + g.shape[1:]))
            u[..., j] = _inputs_from_blocks(a.basis, w)
        return u


def _advance_sensitivity(law: TeamLaw, ks: np.ndarray, b: np.ndarray) -> np.ndarray:
    """How the unclipped inputs at ticks ``ks`` (W,) move with the measured states moved
    along the input columns ``b`` (N, 10, 4) (:class:`gcs.replay.states.Advance`'s):
    (W, N 4, N 4), row (drone m, input i), column (drone n, input j): the change of u[m, i]
    per unit of drone n's state moved by b[n, :, j]. The law is linear in the state, so
    each column is the law at that state minus the law at zero; the ticks before every
    axis' terminal transient share the held gains and one evaluation."""
    n = law.n
    V = np.zeros((n * N_INPUTS, n, 10))
    for i in range(n):
        V[i * N_INPUTS : (i + 1) * N_INPUTS, i] = b[i].T
    tail = np.zeros(ks.size, dtype=bool)
    for axis in AXES:
        a = law.laws[axis]
        tail |= np.clip(ks, 0, a.n_ticks - 1) >= a.k_steady
    out = np.empty((ks.size, n * N_INPUTS, n * N_INPUTS))
    held = np.flatnonzero(~tail)
    if held.size:
        k = int(ks[held[0]])
        P = law_inputs(law, k, V) - law_inputs(law, k, np.zeros((1, n, 10)))
        out[held] = P.reshape(n * N_INPUTS, n * N_INPUTS).T
    rows = np.flatnonzero(tail)
    if rows.size:
        at = LawAt(law, ks[rows])
        P = at(np.broadcast_to(V, (rows.size,) + V.shape).copy()) - at(np.zeros((rows.size, 1, n, 10)))
        out[rows] = P.reshape(rows.size, n * N_INPUTS, n * N_INPUTS).transpose(0, 2, 1)
    return out


def _newton_correction(M: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The correction c of a fixed-point iterate U of u_f = g_f(u_{f-1}) (u_{-1} known):
    with r = g(U) - U (W, m) and M (W, m, m) the Jacobians of the g_f, the fixed point of
    the linearized map is g(U) + c, c_f = M_f d_{f-1}, d = r + c (forward substitution)."""
    c = np.zeros_like(r)
    d = r[0]
    for f in range(1, r.shape[0]):
        c[f] = M[f] @ d
        d = r[f] + c[f]
    return c


class _TickModel:
    """Commands of one tick as a function of the measured team state, for the identification."""

    def __init__(self, plan: Plan, shape: CommandShape, h: float, knows_protection: bool = True) -> None:
        self.plan, self.shape, self.h, self.knows = plan, shape, h, knows_protection

    def closed(self, k: int, X: np.ndarray, psi_prev: np.ndarray) -> np.ndarray:
        """The wire command (..., N, 4) of the closed loop at tick k for the team states X
        (..., N, 10): one team, or many candidates at once."""
        u = self.plan.command(k, X) if X.ndim == 2 else self.plan.bounds.clip(law_inputs(self.plan.law, k, X))
        q, T, _ = attitude_commands(u, psi_prev + _yaw_step(u, self.shape, self.h), X[..., 8], self.shape)
        return _wire(q, T)

    def closed_at(self, ks: np.ndarray, X: np.ndarray, psi_prev: np.ndarray) -> np.ndarray:
        """:meth:`closed` with a tick per leading row: X (W, ..., N, 10) at ticks ``ks``
        (W,), ``psi_prev`` broadcasting against X[..., 8]; returns (W, ..., N, 4)."""
        u = self.plan.bounds.clip(LawAt(self.plan.law, ks)(X))
        q, T, _ = attitude_commands(u, psi_prev + _yaw_step(u, self.shape, self.h), X[..., 8], self.shape)
        return _wire(q, T)

    def open_command(self, pred: Any, k: int, X: np.ndarray, psi_prev: np.ndarray) -> np.ndarray:
        """Command of a prediction at tick k (the measured heading X[:, 8] turns the tilt)."""
        u = pred.command(k)
        q, T, _ = attitude_commands(u, psi_prev + _yaw_step(u, self.shape, self.h), X[:, 8], self.shape)
        return _wire(q, T)

    def after_replan(
        self, k_meas: int, k_switch: int, X: np.ndarray, old: Any, ks: list[int], Xk: np.ndarray, psi_prev: np.ndarray
    ) -> np.ndarray:
        """Commands at ticks ``ks`` (increasing, >= k_switch) of the plan re-predicted from
        the state X measured at k_meas, as FlightController.replan and predict compute
        them; ``Xk`` (len(ks), N, 10) are the states measured at those ticks (their
        headings turn the tilt), ``psi_prev`` (len(ks), N) the heading demands before them.
        Returns (len(ks), N, 4)."""
        plan = self.plan
        x = np.array(X, dtype=float)
        for j in range(k_meas, k_switch):
            x = plan.plant.step(x, old.command(j) if old is not None else plan.command(j, x))
        out = []
        j = k_switch
        for k, xk, pp in zip(ks, Xk, psi_prev, strict=True):
            while j < k:
                raw = plan.law.inputs(j, x)
                x = plan.plant.step(x, plan.bounds.clip(raw) if self.knows else raw)
                j += 1
            u = plan.bounds.clip(plan.law.inputs(k, x))
            q, T, _ = attitude_commands(u, pp + _yaw_step(u, self.shape, self.h), xk[:, 8], self.shape)
            out.append(_wire(q, T))
        return np.stack(out)


_NEAR = 1e-13
"""A batched error or score this close to a decision's threshold (MATCH_TOL, a running
best, an improvement) is evaluated again one team at a time and decided on that. The
batched evaluation is bit-equal row by row (:func:`law_inputs`), so this never changes a
decision here; it keeps the search's choices the one-at-a-time search's with a numpy
whose batched products round otherwise (scores are sums of five mismatches below 1:
their rounding is some 1e-15)."""


class _Many:
    """An evaluator (team samples (N, 11) -> wire commands (N, 4)) that also takes a stack
    of candidate teams (C, N, 11) -> (C, N, 4) in one call."""

    __slots__ = ("fn",)

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray]) -> None:
        self.fn = fn

    def __call__(self, Y: np.ndarray) -> np.ndarray:
        return self.fn(Y)


class _Scores:
    """Mismatches of candidate teams against ``logged``, batched where the evaluator can,
    with the exact one-at-a-time values near every threshold (see :data:`_NEAR`)."""

    def __init__(self, evaluate: Any, logged: np.ndarray, Ys: list[np.ndarray]) -> None:
        self.evaluate, self.logged, self.Ys = evaluate, logged, Ys
        self.E = _mismatch(evaluate(np.stack(Ys)), logged) if isinstance(evaluate, _Many) and Ys else None
        self._exact: dict[int, np.ndarray] = {}

    def exact(self, j: int) -> np.ndarray:
        e = self._exact.get(j)
        if e is None:
            e = self._exact[j] = _mismatch(self.evaluate(self.Ys[j]), self.logged)
        return e

    def err(self, j: int) -> np.ndarray:
        """Per-vehicle mismatch of candidate j, exact wherever it is near MATCH_TOL."""
        if self.E is None:
            return self.exact(j)
        e = self.E[j]
        return self.exact(j) if np.any(np.abs(e - MATCH_TOL) < _NEAR) else e

    def uncertain_tie(self, i: int, j: int) -> bool:
        """Whether candidates i and j, whose batched scores (nearly) tie, could be ordered
        otherwise one at a time: not if they are the same team (the same rows, the same
        bits) or if every mismatch of both is capped (each counts 1 exactly)."""
        if self.E is None or np.array_equal(self.Ys[i], self.Ys[j]):
            return False
        return not (np.all(self.E[i] >= 1.0 + _NEAR) and np.all(self.E[j] >= 1.0 + _NEAR))

    def near(self, j: int, sc: float, threshold: float) -> tuple[np.ndarray, float]:
        """(err, score) of candidate j, exact if its score ``sc`` is near ``threshold``."""
        if self.E is not None and abs(sc - threshold) < _NEAR:
            e = self.exact(j)
            return e, _score(e)
        return self.err(j), sc


def _score(e: np.ndarray) -> float:
    """A candidate's score: the sum of its per-vehicle mismatches, each capped at 1."""
    return float(np.sum(np.minimum(e, 1.0)))


def _greedy(
    X: np.ndarray, cands: list[np.ndarray], evaluate: Any, logged: np.ndarray, passes: int = 3
) -> tuple[np.ndarray, bool]:
    """Coordinate search over each vehicle's candidate states to reproduce ``logged``:
    each vehicle's candidates in turn, the first that improves the score taken. A
    vehicle's candidates are evaluated in one batch (changing that vehicle leaves every
    other candidate of it the same team), the decisions taken in order as one at a time."""
    X = X.copy()
    err = _mismatch(evaluate(X), logged)
    if np.all(err < MATCH_TOL):
        return X, True
    score = _score(err)
    for _ in range(passes):
        improved = False
        for i, ci in enumerate(cands):
            ok = [c for c in ci if np.all(np.isfinite(c))]
            if not ok:
                continue
            Ys = np.repeat(X[None], len(ok), axis=0)
            Ys[:, i] = np.stack(ok)
            sc_of = _Scores(evaluate, logged, list(Ys))
            for j in range(len(ok)):
                e = sc_of.err(j)
                e, sc = sc_of.near(j, _score(e), score - 1e-12)
                if sc < score - 1e-12:
                    X, score, err, improved = Ys[j].copy(), sc, e, True
                    if np.all(err < MATCH_TOL):
                        return X, True
        if not improved:
            break
    return X, bool(np.all(err < MATCH_TOL))


def _search(
    X: np.ndarray,
    common: np.ndarray,
    cands: list[np.ndarray],
    evaluate: Any,
    logged: np.ndarray,
    extra: tuple[np.ndarray, ...] = (),
    rank: Any = None,
    greedy: bool = True,
) -> tuple[np.ndarray, bool]:
    """Team state that reproduces ``logged``: the given X, then ``extra`` states, then
    the whole team measured at one common instant (``common``, (T, N, 10), newest
    first; the station measures every vehicle at once); if none reproduces the
    commands, a per-vehicle coordinate search from the closest. Among several that do,
    ``rank`` (state -> float, lower is better) chooses, else the first. An evaluator
    that takes many teams at once (:class:`_Many`) gets them in one batch."""
    Ys = [Y for Y in (X, *extra, *common) if np.all(np.isfinite(Y))]
    sc_of = _Scores(evaluate, logged, Ys)
    matched: list[np.ndarray] = []
    best, best_sc, best_j = X, np.inf, -1
    for j, Y in enumerate(Ys):
        e = sc_of.err(j)
        sc = _score(e)
        if np.all(e < MATCH_TOL):
            if rank is None:
                return Y.copy(), True
            matched.append(Y)
        if best_j >= 0 and abs(sc - best_sc) < _NEAR and sc_of.uncertain_tie(j, best_j):
            sc, best_sc = _score(sc_of.exact(j)), _score(sc_of.exact(best_j))
        if sc < best_sc:
            best, best_sc, best_j = Y, sc, j
    if matched:
        return min(matched, key=rank).copy(), True
    if not greedy:
        return best.copy(), False
    Y, ok = _greedy(best, cands, evaluate, logged)
    if ok and rank is not None:
        return min([Y], key=rank), True
    return Y, ok


def _common_time_states(
    ts: TickStates, f: int, extra_time: float | None = None, upto: int | None = None, depth: int = N_CANDIDATES
) -> np.ndarray:
    """(T, N, 11) team samples at each recent telemetry arrival instant before the burst
    of entry ``upto`` (default f), newest first; headings wrapped as at entry f."""
    g = f if upto is None else upto
    times: set[float] = set()
    for tr in ts.tracks:
        times.update(tr.arrivals(int(ts.cut[g]), float(ts.burst_time[g]), depth * (1 + g - f)))
    if extra_time is not None:
        times.add(extra_time)
    if not times:
        return np.zeros((0,) + ts.raw.shape[1:])
    tt = np.array(sorted(times, reverse=True))
    return np.stack(
        [
            tr.state(np.full(tt.size, ts.cut[g]), tt, np.full(tt.size, ts.psi_center[f, i]), True)[0]
            for i, tr in enumerate(ts.tracks)
        ],
        axis=1,
    )


def _distinct_newest(t: np.ndarray) -> np.ndarray:
    """Each row's distinct values, newest (largest) first, NaN padded at the end (W, M)."""
    s = -np.sort(-t, axis=1)  # descending; NaN last (negation is exact)
    if s.shape[1] > 1:
        dup = np.zeros(s.shape, dtype=bool)
        dup[:, 1:] = s[:, 1:] == s[:, :-1]
        s = -np.sort(-np.where(dup, np.nan, s), axis=1)
    return s


def _arrivals_many(tr: Any, cut: np.ndarray, t_max: np.ndarray, n: int) -> np.ndarray:
    """:meth:`gcs.replay.states.VehicleTrack.arrivals` for many cuts at once: (W, n)
    receive times, newest first, NaN padded."""
    j = np.searchsorted(tr._tel_index, cut, side="left")
    L = 6 * n
    idx = j[:, None] - L + np.arange(L)[None, :]
    ok = idx >= 0
    t = np.where(ok, tr._tel_time[np.maximum(idx, 0)] if tr._tel_time.size else np.nan, np.nan)
    t = np.where(t <= t_max[:, None], t, np.nan)
    return _distinct_newest(t)[:, :n]


def _common_times_many(ts: TickStates, fs: np.ndarray, extra_time: np.ndarray, depth: int) -> np.ndarray:
    """The instants of :func:`_common_time_states` (``upto`` None) for the entries ``fs``
    (W,) at once, with their ``extra_time`` (W,): (W, M) s since the epoch, newest first,
    NaN where an entry has fewer."""
    cut, t_max = ts.cut[fs], ts.burst_time[fs]
    times = _distinct_newest(
        np.concatenate([_arrivals_many(tr, cut, t_max, depth) for tr in ts.tracks] + [extra_time[:, None]], axis=1)
    )
    return times[:, : int(np.isfinite(times).sum(axis=1).max(initial=0))]


def _common_states_at(ts: TickStates, fs: np.ndarray, times: np.ndarray) -> np.ndarray:
    """The team's samples at the instants ``times`` (W, M) of the entries ``fs`` (W,), as
    :func:`_common_time_states` samples them: (W, M, N, 11), NaN where a time is NaN."""
    rows, cols = np.nonzero(np.isfinite(times))
    out = np.full(times.shape + (len(ts.tracks), 11), np.nan)
    cut = ts.cut[fs]
    for i, tr in enumerate(ts.tracks):
        out[rows, cols, i] = tr.state(cut[rows], times[rows, cols], ts.psi_center[fs[rows], i], True)[0]
    return out


def _candidates(
    ts: TickStates, f: int, extra_time: float | None = None, upto: int | None = None, depth: int = N_CANDIDATES
) -> list[np.ndarray]:
    """Each vehicle's candidate samples (M, 11) at entry f: its last ones before the
    burst of entry ``upto`` (default f), newest first."""
    g = f if upto is None else upto
    out = []
    for i, tr in enumerate(ts.tracks):
        times = tr.arrivals(int(ts.cut[g]), float(ts.burst_time[g]), depth * (1 + g - f))
        if extra_time is not None:
            times.append(extra_time)
        if not times:
            out.append(np.zeros((0, 11)))
            continue
        xs, ok = tr.state(
            np.full(len(times), ts.cut[g]), np.array(times), np.full(len(times), ts.psi_center[f, i]), True
        )
        out.append(xs[ok])
    return out


def identify_measurements(
    ts: TickStates,
    cmds: CommandLog,
    plan: Plan,
    mission: Mission,
    strategy: StrategyName,
    replans: list[dict] | None,
    Ts: float,
) -> Identification:
    """Resolve which telemetry samples the station used, how it turned them into its
    measurement (advanced to the tick time or not, :class:`gcs.replay.states.Advance`)
    and which tick number it gave each burst (see the module docstring), with the
    flight's own ``plan``, ``strategy``, re-plans (summary.json) and Ts (s). ``ts`` has
    one entry per burst."""
    shape = command_shape(mission)
    h = ts.h
    knows = mission.spec.controller.predictor_knows_protection
    model = _TickModel(plan, shape, h, knows)
    adv = Advance(mission, ts.advance.enabled)
    R = ts.raw.copy()
    ticks = ts.ticks.copy()
    F, N = R.shape[:2]
    U = np.zeros((F, N, 4))
    n_ticks = plan.n_ticks
    period = max(int(round(Ts / h)), 1)
    changed = np.zeros((F, N), dtype=bool)
    logged = logged_commands(cmds, ts.rows)
    counts = {"checked": 0, "matched": 0, "timing": 0, "retimed": 0}

    def meas(Y: np.ndarray, k: int, f: int) -> np.ndarray:
        """The station's measurement at tick k from samples Y (N, 11) of entry f."""
        return adv(Y, ts.t0_unix + k * h, U[f - 1] if f > 0 else None)

    def bounds(f: int) -> tuple[int, int]:
        return (int(ticks[f - 1]) if f else 0), (int(ts.ticks[f + 1]) if f + 1 < F else n_ticks - 1)

    def resolve(
        f: int,
        make_eval: Any,
        cands_time: float | None = None,
        tick_free: bool = True,
        target: int | None = None,
        upto: int | None = None,
        span: np.ndarray | None = None,
        rank: Any = None,
    ) -> bool:
        """Identify the samples of entry ``target`` (default f) from the commands of entry
        f (or of the entries ``span``), among the telemetry received before the burst of
        entry ``upto`` (default target). ``make_eval(k)`` gives samples -> commands at tick k.
        Returns whether the commands were reproduced."""
        tgt = f if target is None else target
        lg = logged[f] if span is None else logged[span]
        k = int(ticks[f])
        counts["checked"] += 1
        lo, hi = bounds(f)
        doubtful = tick_free and (
            (f > 0 and k - int(ticks[f - 1]) != 1) or (f + 1 < F and int(ts.ticks[f + 1]) - k != 1)
        )
        if doubtful:  # next to a skipped or repeated tick the number itself is uncertain: take the best
            # of the numbers (k, k - 1, k + 1) whose timing rule's samples or team's common
            # instants reproduce the commands; only where none does, each number's
            # coordinate search (which mixes instants per vehicle), then the deeper instants
            best = None
            common = _common_time_states(ts, tgt, cands_time, None, N_CANDIDATES)
            for k2 in (k, k - 1, k + 1):  # first the timing rule's samples and the team's common instants
                if lo <= k2 <= hi:
                    Y2, ok2 = _search(R[tgt], common, [], make_eval(k2), lg, greedy=False)
                    err = float(np.max(_mismatch(make_eval(k2)(Y2), lg))) if ok2 else np.inf
                    if ok2 and (best is None or err < best[0] - 1e-12):
                        best = (err, k2, Y2)
            for depth in _DEPTHS if best is None else ():  # none reproduces: the coordinate search, deeper
                cands = _candidates(ts, tgt, cands_time, None, depth)
                common = _common_time_states(ts, tgt, cands_time, None, depth)
                for k2 in (k, k - 1, k + 1):
                    if not lo <= k2 <= hi:
                        continue
                    Y2, _ = _search(R[tgt], common, cands, make_eval(k2), lg, greedy=depth == N_CANDIDATES)
                    err = float(np.max(_mismatch(make_eval(k2)(Y2), lg)))
                    if best is None or err < best[0] - 1e-12:
                        best = (err, k2, Y2)
                if best is not None and best[0] < MATCH_TOL:
                    break
            if best is not None and best[0] < MATCH_TOL:
                _, k2, Y2 = best
                counts["matched"] += 1
                counts["timing"] += int(k2 == k and np.array_equal(Y2, R[tgt]))
                counts["retimed"] += int(k2 != k)
                ticks[f] = k2
                changed[tgt] = np.any(Y2 != R[tgt], axis=1)
                R[tgt] = Y2
                return True
        ev = make_eval(k)
        if np.all(_mismatch(ev(R[tgt]), lg) < MATCH_TOL):
            counts["matched"] += 1
            counts["timing"] += 1
            return True
        extra = (R[upto],) if upto is not None and upto != tgt else ()
        ok, Y = False, R[tgt]
        for depth in _DEPTHS:  # deeper only when needed: a blocked event loop measures older samples
            cands = _candidates(ts, tgt, cands_time, upto, depth)
            common = _common_time_states(ts, tgt, cands_time, upto, depth)
            deep = depth > N_CANDIDATES  # deep: the common instants only (a blocked loop blocks every link)
            Y, ok = _search(R[tgt], common, cands, ev, lg, extra, rank, greedy=not deep)
            if not ok and tick_free:  # the tick number may be off by one (a stalled tick)
                for k2 in (k - 1, k + 1):
                    if lo <= k2 <= hi and k2 != k:
                        Y2, ok2 = _search(R[tgt], common, cands, make_eval(k2), lg, greedy=not deep)
                        if ok2:
                            Y, ok, ticks[f] = Y2, True, k2
                            counts["retimed"] += 1
                            break
            if ok:
                break
        if ok:
            counts["matched"] += 1
            changed[tgt] = np.any(Y != R[tgt], axis=1)
            R[tgt] = Y
        return ok

    def window(f0: int, guess: np.ndarray, size: int) -> int:
        """Closed loop: identify the entries from ``f0`` on as :func:`resolve` does, many at
        once (see the module docstring); returns how many were done (0: resolve ``f0``).

        An entry is taken here only where resolve's answer is simple -- its tick number
        not doubtful, and the timing rule's samples or, else, the first of the team's
        common instants reproducing its commands -- and the window ends before the first
        entry that is not. The measurement of entry f depends on the command U[f - 1],
        computed from entry f - 1's samples: the window's commands are iterated from the
        logged commands' inputs (``guess``) to a fixed point, U[f] = law(samples[f],
        U[f - 1]) for every entry bit for bit, which is the sequential result; the
        choices are then checked again with those exact commands."""
        f1 = min(F, f0 + size)
        fs = np.arange(f0, f1)
        ks = ticks[fs].astype(np.int64)
        prev = np.concatenate([ticks[f0 - 1 : f0], ts.ticks[f0 : f1 - 1]])
        doubt = ks - prev != 1
        nxt = ts.ticks[f0 + 1 : f1 + 1]
        doubt[: nxt.size] |= nxt - ks[: nxt.size] != 1
        if doubt.any():
            fs, ks = fs[: int(np.argmax(doubt))], ks[: int(np.argmax(doubt))]
        if fs.size == 0:
            return 0
        tt, lg, psi, u0 = ts.t0_unix + ks * h, logged[fs], ts.psi_center[fs], U[f0 - 1]

        def last(Uw: np.ndarray) -> np.ndarray:
            return np.concatenate([u0[None], Uw[:-1]])

        Yt = R[fs]
        Uw = guess[fs].copy()
        e0 = _mismatch(model.closed_at(ks, adv(Yt, tt, last(Uw)), psi), lg)
        timing = np.all(e0 < MATCH_TOL, axis=1)
        sel = np.flatnonzero(~timing)
        times = _common_times_many(ts, fs[sel], ts.measured_time[fs[sel] - 1], N_CANDIDATES)
        S, M = times.shape
        C = np.full((S, M, N, 11), np.nan)
        ec = np.full((S, M, N), np.inf)  # inf: not generated (the later instants of an entry already found)
        parts: list[tuple[np.ndarray, int, int]] = []

        def cand_errors(Uw: np.ndarray, rows: np.ndarray, a: int, b: int) -> np.ndarray:
            """Mismatches (len(rows), b - a, N) of the instants a..b-1 of the entries sel[rows]."""
            ul, g = last(Uw), sel[rows]
            Xc = adv(C[rows, a:b], tt[g][:, None], ul[g][:, None])
            return _mismatch(model.closed_at(ks[g], Xc, psi[g][:, None]), lg[g][:, None])

        for a, b in _CHUNKS:  # newest instants first: most entries match among the first few
            b = min(b, M)
            rows = np.flatnonzero(~np.any(np.all(ec < MATCH_TOL, axis=2), axis=1))
            if a >= b or rows.size == 0:
                break
            C[rows, a:b] = _common_states_at(ts, fs[sel[rows]], times[rows, a:b])
            ec[rows, a:b] = cand_errors(Uw, rows, a, b)
            parts.append((rows, a, b))
        finite = np.all(np.isfinite(C), axis=(2, 3))

        def choose(e0: np.ndarray, ec: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
            """(timing, chosen candidate per entry of sel (-1: none), found, uncertain per entry)."""
            tm = np.all(e0 < MATCH_TOL, axis=1)
            m = finite & np.all(ec < MATCH_TOL, axis=2)
            c = np.where(m.any(axis=1), np.argmax(m, axis=1), -1) if m.size else np.full(m.shape[0], -1)
            unc = np.any(np.abs(e0 - MATCH_TOL) < _NEAR, axis=1)
            upto = np.arange(ec.shape[1])[None, :] <= np.where(c >= 0, c, ec.shape[1])[:, None]
            unc[sel] |= np.any(finite & upto & np.any(np.abs(ec - MATCH_TOL) < _NEAR, axis=2), axis=1)
            return tm, c, c >= 0, unc

        _, c, found, _ = choose(e0, ec)
        n = fs.size
        if (~found).any():
            n = min(n, int(sel[np.argmax(~found)]))
        if n == 0:
            return 0
        Y = Yt.copy()
        ok_sel = sel < n
        Y[sel[ok_sel & found]] = C[np.flatnonzero(ok_sel & found), c[ok_sel & found]]
        Y, ks_n, tt_n = Y[:n], ks[:n], tt[:n]
        Uw = Uw[:n]
        law_n, meas_n = LawAt(plan.law, ks_n), adv.prepared(Y, tt_n)
        # U[f] = law(meas(samples[f], U[f - 1])), clipped, for every f: the first full pass
        # from the logged inputs (good to the float32 wire, 1e-7), one Newton step (the map
        # is affine in the last command where no input clips: it leaves some 1e-16), then
        # plain passes over the entries whose last command changed in the pass before
        # (the others would give the same bits) until none changes: the fixed point
        raw = law_n(meas_n(last(Uw)))
        Un = plan.bounds.clip(raw)
        if adv.enabled and n > 1 and not np.array_equal(Un, Uw):
            M = _advance_sensitivity(plan.law, ks_n, adv.b)
            M *= ((raw > plan.bounds.lower) & (raw < plan.bounds.upper)).reshape(n, -1, 1)  # clipped: fixed
            M *= np.repeat(adv.tau(tt_n, Y[..., 10]), N_INPUTS, axis=1)[:, None, :]
            Uw = Un + _newton_correction(M, (Un - Uw).reshape(n, -1)).reshape(Un.shape)
            todo = np.arange(n)
        else:
            moved = np.any(Un != Uw, axis=(1, 2))
            Uw = Un
            todo = np.flatnonzero(moved[:-1]) + 1
        for _ in range(_FIXED_POINT_ITERATIONS):
            if todo.size == 0:
                break
            ul = last(Uw)[todo]
            Un = plan.bounds.clip(law_n(meas_n(ul, todo), todo))
            moved = np.any(Un != Uw[todo], axis=(1, 2))
            Uw[todo] = Un
            todo = todo[moved] + 1
            todo = todo[todo < n]
        else:
            return 0
        Uf = np.concatenate([Uw, guess[fs[n:]]]) if n < fs.size else Uw
        e0 = _mismatch(model.closed_at(ks, adv(Yt, tt, last(Uf)), psi), lg)
        for rows, a, b in parts:
            ec[rows, a:b] = cand_errors(Uf, rows, a, b)
        tm2, c2, _, unc = choose(e0, ec)
        same = (tm2 == timing) & ~unc
        same[sel] &= c2 == c
        bad = np.flatnonzero(~same[:n])
        if bad.size:
            n = int(bad[0])
        if n == 0:
            return 0
        fw = fs[:n]
        counts["checked"] += n
        counts["matched"] += n
        counts["timing"] += int(timing[:n].sum())
        moved = ~timing[:n]
        changed[fw[moved]] = np.any(Y[:n][moved] != R[fw[moved]], axis=2)
        R[fw] = Y[:n]
        U[fw] = Uw[:n]
        return n

    closed = not STRATEGIES[strategy].open_loop
    x0 = x0_time = None
    abandoned = False
    gave_up: tuple[int | None, int, int] = (None, 0, 0)  # (tick, last searched one at a time, reproduced of them)
    installed: list[dict] = []
    replan_x: dict[int, np.ndarray] = {}
    if closed:
        adv.enabled = _closed_loop_model(ts, plan, model, adv, logged)
        guess = np.nan_to_num(logged_inputs(cmds, ts.rows, ts.raw[:, :, 8], ts.psi_center, mission, h))
        f, size = 0, _WINDOW_MIN
        recent: deque[bool] = deque(maxlen=_GIVE_UP_AFTER)  # outcomes of the ticks searched one at a time
        while f < F:
            if f >= _GIVE_UP_AFTER:  # (the first ticks one by one: they decide whether to give up)
                done = window(f, guess, size)
                # a window that ran to its end doubles; one cut short starts again small (its
                # work past the cut is lost: a fixed size would make a log of many cuts quadratic)
                size = min(2 * size, _WINDOW) if done == size else max(_WINDOW_MIN, 2 * done)
                if done:
                    f += done
                    continue
            ok = resolve(
                f,
                lambda k, f=f: _Many(lambda Y: model.closed(k, meas(Y, k, f), ts.psi_center[f])),
                float(ts.measured_time[f - 1]) if f else None,
            )
            U[f] = plan.command(int(ticks[f]), meas(R[f], int(ticks[f]), f))
            recent.append(ok)
            if len(recent) == _GIVE_UP_AFTER and sum(recent) < 0.5 * _GIVE_UP_AFTER:
                # mostly not this controller's commands (or not a measurement model rebuilt
                # here): searching on, each tick a full search, is pointless and unbounded
                abandoned, gave_up = True, (int(ticks[f]), len(recent), sum(recent))
                break
            f += 1
    else:
        ctl = FlightController(
            plan, strategy, period, knows, blend_ticks=round(mission.spec.controller.switch_blend_s / plan.h)
        )
        x0, x0_time, ok0, timing0 = _identify_start(ts, cmds, plan, shape, logged, knows)
        counts["checked"] += 1
        counts["matched"] += int(ok0)
        counts["timing"] += int(timing0)
        ctl.start(x0)
        events: dict[int, list[int]] = {}
        if strategy == "semi-open":
            for e in replans or []:
                events.setdefault(int(e["measured_tick"]), []).append(int(e["switch_tick"]))
        first_replan = True
        pend_info: tuple[int, int, int] | None = None  # (measured tick, switch tick, entry) of the pending plan
        for f in range(F):
            k = int(ticks[f])
            pend, pred = ctl.pending, ctl.prediction
            if pend is not None and pend_info is not None and k >= pend.k0:
                still_old = np.all(
                    _mismatch(model.open_command(pred, k, ts.x[f], ts.psi_center[f]), logged[f]) < MATCH_TOL
                ) and not np.all(
                    _mismatch(model.open_command(pend, k, ts.x[f], ts.psi_center[f]), logged[f]) < MATCH_TOL
                )
                if not still_old:  # the new plan is in force from this tick: check its measurement
                    m, sw, fm = pend_info
                    span = np.arange(f, min(f + _SPAN, F))
                    span = span[ts.ticks[span] < sw + period]  # before the next re-plan
                    long = np.arange(f, F)
                    long = long[ts.ticks[long] < sw + period]
                    ks, kl = [int(ts.ticks[g]) for g in span], [int(ts.ticks[g]) for g in long]

                    def snap(Y: np.ndarray, m: int = m, fm: int = fm) -> np.ndarray:
                        return meas(Y, m, fm)

                    def rank(
                        Y: np.ndarray, m: int = m, sw: int = sw, old: Any = pred, kl: list = kl, long: np.ndarray = long
                    ) -> float:
                        """Sum of command errors up to the next re-plan (the longer, the sharper)."""
                        e = _mismatch(
                            model.after_replan(m, sw, snap(Y), old, kl, ts.x[long], ts.psi_center[long]), logged[long]
                        )
                        return float(np.sum(e))

                    def make(
                        k2: int, m: int = m, sw: int = sw, old: Any = pred, ks: list = ks, span: np.ndarray = span
                    ) -> Any:
                        return lambda Y: model.after_replan(m, sw, snap(Y), old, ks, ts.x[span], ts.psi_center[span])

                    saved, saved_changed = R[fm].copy(), changed[fm].copy()
                    ok = resolve(f, make, tick_free=False, target=fm, upto=min(fm + 1, F - 1), span=span, rank=rank)
                    if not ok and first_replan:  # the other measurement model?
                        adv.enabled = not adv.enabled
                        R[fm] = saved
                        counts["checked"] -= 1
                        if not resolve(
                            f, make, tick_free=False, target=fm, upto=min(fm + 1, F - 1), span=span, rank=rank
                        ):
                            adv.enabled = not adv.enabled
                    first_replan = False
                    replan_x[m] = snap(R[fm])  # the worker's snapshot; the tick's own samples stay
                    R[fm], changed[fm] = saved, saved_changed
                    ctl.discard_pending()  # again, from the identified measurement, stepping with the plan in force
                    ctl.replan(m, replan_x[m], sw, _tick_before(sw))
                    ctl.in_force(k)
                    installed.append({"measured_tick": m, "switch_tick": sw, "in_force_tick": k})
                    pend_info = None
            pred_now = ctl.prediction
            assert pred_now is not None  # an open-loop controller, started above
            resolve(
                f,
                lambda k2, f=f, p=pred_now: lambda Y: model.open_command(p, k2, meas(Y, k2, f), ts.psi_center[f]),
                tick_free=False,
            )  # only the heading matters here
            U[f] = pred_now.command(k)
            if f + 1 == _GIVE_UP_AFTER and counts["matched"] < 0.5 * counts["checked"]:
                abandoned = True  # not this controller's commands (another strategy?): stop searching
                gave_up = (k, counts["checked"], counts["matched"])
                break
            last_of_tick = f + 1 == F or int(ts.ticks[f + 1]) > k
            for sw in events.get(k, []) if last_of_tick else []:
                if pend_info is not None:  # an earlier plan never took over: keep the newest
                    installed.append(
                        {"measured_tick": pend_info[0], "switch_tick": pend_info[1], "in_force_tick": None}
                    )
                ctl.replan(k, meas(R[f], k, f), sw, _tick_before(sw))
                pend_info = (k, sw, f)
    X = _measure_all(adv, R, ts.t0_unix + ticks * h, U)
    return Identification(
        R,
        X,
        U,
        ticks,
        changed,
        counts["retimed"],
        counts["checked"],
        counts["matched"],
        counts["timing"],
        adv.enabled,
        x0,
        x0_time,
        installed,
        replan_x,
        abandoned,
        *gave_up,
    )


def _measure_all(adv: Advance, R: np.ndarray, tick_time: np.ndarray, U: np.ndarray) -> np.ndarray:
    """The station's measurement at every entry at once: samples R (F, N, 11) at the tick
    times (F,) s since the epoch, advanced with the previous entry's command U[f - 1]
    (none for the first), each row bit-equal to ``adv(R[f], tick_time[f], U[f - 1])``."""
    if R.shape[0] == 0:
        return np.zeros(R.shape[:2] + (10,))
    first = adv(R[0], float(tick_time[0]), None)
    rest = adv(R[1:], tick_time[1:], U[:-1])
    return np.concatenate([first[None], rest])


def _closed_loop_model(
    ts: TickStates, plan: Plan, model: _TickModel, adv: Advance, logged: np.ndarray, n: int = 30
) -> bool:
    """Whether the first ``n`` closed-loop commands are reproduced better with the
    measurement advanced to the tick time (the station since that change) than without."""
    score = {}
    F = min(n, ts.ticks.size)
    for enabled in (True, False):
        a = Advance.__new__(Advance)
        a.__dict__.update(adv.__dict__)
        a.enabled = enabled
        u_prev = None
        good = 0
        for f in range(F):
            k = int(ts.ticks[f])
            x = a(ts.raw[f], ts.t0_unix + k * ts.h, u_prev)
            good += int(np.all(_mismatch(model.closed(k, x, ts.psi_center[f]), logged[f]) < MATCH_TOL))
            u_prev = plan.command(k, x)
        score[enabled] = good
    return score[True] >= score[False]


def estimate_start_offset(
    ts: TickStates, cmds: CommandLog, plan: Plan, mission: Mission, n: int = 100, max_s: float = 0.005
) -> tuple[float, float]:
    """For a closed-loop log whose mission start was taken from its first command burst:
    how long before that burst (s, 0..``max_s``) tick 0 began, found as the start that
    best reproduces the first ``n`` commands (the station advances every measurement to
    its tick time, so its commands tell the tick times to a few microseconds). 50 commands
    were too few on a loaded machine: a CI flight's raced ticks moved the optimum 0.11 ms
    off, where 100 and 200 found it within 2 us (1.9 s -> 3.4 s of search).
    Returns (offset s, share of those commands reproduced with it minus the share
    reproduced without moving the start)."""
    shape = command_shape(mission)
    model = _TickModel(plan, shape, ts.h, mission.spec.controller.predictor_knows_protection)
    logged = logged_commands(cmds, ts.rows)
    F = min(n, ts.ticks.size)

    def score(d: float) -> tuple[float, float]:
        u_prev, tot, good = None, 0.0, 0
        for f in range(F):
            k = int(ts.ticks[f])
            x = ts.advance(ts.raw[f], ts.t0_unix - d + k * ts.h, u_prev)
            e = _mismatch(model.closed(k, x, ts.psi_center[f]), logged[f])
            tot += float(np.sum(np.minimum(e, 1e-3)))  # capped: a raced tick must not decide
            good += int(np.all(e < MATCH_TOL))
            u_prev = plan.command(k, x)
        return tot, good / max(F, 1)

    grid = np.arange(0.0, max_s + 1e-12, 1e-4)
    best = min(grid, key=lambda d: score(float(d))[0])
    fine = np.arange(max(best - 1e-4, 0.0), best + 1e-4 + 1e-12, 4e-6)
    best = float(min(fine, key=lambda d: score(float(d))[0]))
    return best, score(best)[1] - score(0.0)[1]


def _identify_start(
    ts: TickStates, cmds: CommandLog, plan: Plan, shape: CommandShape, logged: np.ndarray, knows: bool = True
) -> tuple[np.ndarray, float | None, bool, bool]:
    """The open-loop hand-over measurement (the plain latest samples, not advanced): the
    team state at the instant (in the two seconds before tick 0) whose first predicted
    commands reproduce the logged ones. Returns (x0 (N, 10), its time, reproduced,
    reproduced by the tick-0 samples themselves)."""
    if ts.ticks.size == 0 or ts.ticks[0] != 0:
        x = ts.raw[0, :, :10] if ts.ticks.size else np.zeros((len(ts.tracks), 10))
        return x, None, False, False
    X0 = ts.raw[0, :, :10]
    span = np.arange(min(_SPAN, ts.ticks.size))
    lg = logged[span]
    ks = ts.ticks[span]

    def ev(Y: np.ndarray) -> np.ndarray:
        pred = predict(plan, 0, Y[:, :10], int(ks[-1]) + 1, knows)
        u = pred.u[ks]
        q, T, _ = attitude_commands(u, ts.psi_center[span] + _yaw_step(u, shape, ts.h), ts.x[span, :, 8], shape)
        return _wire(q, T)

    if np.all(_mismatch(ev(X0), lg) < MATCH_TOL):
        return X0, float(ts.measured_time[0]), True, True
    cut = int(ts.cut[0])
    t_hi = float(ts.burst_time[0])
    times = np.unique(
        np.concatenate(
            [
                tr._tel_time[(tr._tel_index < cut) & (tr._tel_time <= t_hi) & (tr._tel_time >= t_hi - 2.0)]
                for tr in ts.tracks
            ]
        )
    )
    if times.size == 0:
        return X0, None, False, False
    states = np.stack(
        [
            tr.state(np.full(times.size, cut), times, np.full(times.size, ts.psi_center[0, i]))[0]
            for i, tr in enumerate(ts.tracks)
        ],
        axis=1,
    )  # (T, N, 10)
    best, best_sc, best_t = X0, np.inf, None
    for j in range(times.size):
        if not np.all(np.isfinite(states[j])):
            continue
        sc = float(np.sum(np.minimum(_mismatch(ev(states[j]), lg), 1.0)))
        if sc < best_sc:
            best, best_sc, best_t = states[j], sc, float(times[j])
    j = int(np.searchsorted(times, best_t)) if best_t is not None else 0
    cands = [states[max(j - 4, 0) : j + 5, i] for i in range(states.shape[1])]
    Y, ok = _greedy(best, cands, ev, lg)
    return Y, best_t, ok, False


# -- re-run and comparison -------------------------------------------------------------------
@dataclass(frozen=True)
class VehicleDiff:
    """Re-run minus logged commands of one vehicle over the flown ticks."""

    drone: int
    """1-based drone number."""
    rms: dict[str, float]
    """RMS difference of roll, pitch, yaw (rad) and thrust (0..1)."""
    max: dict[str, float]
    """Largest |difference|."""
    first_divergence_s: float | None
    """Mission time of the first tick with a difference above DIVERGE_TOL, s (None: never)."""
    reproduced_share: float
    """Share of ticks with every difference below MATCH_TOL."""


@dataclass
class RerunResult:
    """What a re-run gives."""

    parameters: dict[str, Any]
    """Strategy, Ts and mission updates of the re-run."""
    same_as_flight: bool
    """The re-run used the flight's own parameters."""
    ticks: np.ndarray
    """Flown ticks compared, (F,)."""
    t: np.ndarray
    """Their mission times, s."""
    rerun: np.ndarray
    """(F, N, 4) re-run (roll, pitch, yaw_ned, thrust) as on the wire."""
    logged: np.ndarray
    """(F, N, 4) logged commands."""
    vehicles: list[VehicleDiff]
    """Per-vehicle comparison."""
    identification: Identification
    """How the measurements were resolved."""
    replans: list[dict] = field(default_factory=list)
    """Re-plans of the re-run: measured_tick, switch_tick (logged ones when unchanged)."""

    def to_json(self) -> dict[str, Any]:
        """JSON-ready summary (no per-tick arrays)."""
        idn = self.identification
        return {
            "parameters": self.parameters,
            "same_as_flight": self.same_as_flight,
            "ticks_compared": int(self.ticks.size),
            "match_tol": MATCH_TOL,
            "divergence_tol": DIVERGE_TOL,
            "vehicles": [
                {
                    "drone": v.drone,
                    "rms": v.rms,
                    "max": v.max,
                    "first_divergence_s": v.first_divergence_s,
                    "reproduced_share": v.reproduced_share,
                }
                for v in self.vehicles
            ],
            "identification": {
                "source": idn.source,
                "ticks_checked": idn.checked,
                "reproduced": idn.matched,
                "reproduced_by_timing_rule": idn.matched_by_timing,
                "samples_replaced": int(idn.changed.sum()),
                "ticks_renumbered": idn.retimed,
                "start_time_unix": idn.x0_time,
            },
            "replans": self.replans,
        }


def _compare(rr: np.ndarray, lg: np.ndarray, t: np.ndarray) -> list[VehicleDiff]:
    names = ("roll", "pitch", "yaw", "thrust")
    out = []
    for i in range(rr.shape[1]):
        m = np.all(np.isfinite(lg[:, i]), axis=1) & np.all(np.isfinite(rr[:, i]), axis=1)
        d = _diff(rr[m, i], lg[m, i]) if m.any() else np.zeros((0, 4))
        ad = np.abs(d)
        rms = {n: float(np.sqrt(np.mean(d[:, j] ** 2))) if d.size else 0.0 for j, n in enumerate(names)}
        mx = {n: float(ad[:, j].max()) if d.size else 0.0 for j, n in enumerate(names)}
        div = np.nonzero(ad.max(axis=1) > DIVERGE_TOL)[0] if d.size else np.zeros(0, int)
        first = float(t[m][div[0]]) if div.size else None
        share = float(np.mean(ad.max(axis=1) < MATCH_TOL)) if d.size else 0.0
        out.append(VehicleDiff(i + 1, rms, mx, first, share))
    return out


def flight_mission(mission: Mission, summary: dict | None) -> Mission:
    """The mission with the flight's own parameters from summary.json (team weights,
    controller settings) put back, so the re-run sees what the flight flew."""
    if not summary:
        return mission
    p = summary.get("parameters", {})
    upd: dict[str, Any] = {"controller": {}, "team": {}}
    for key, (sec, name) in {
        "design": ("controller", "design"),
        "command_rate_hz": ("controller", "command_rate_hz"),
        "predictor_knows_protection": ("controller", "predictor_knows_protection"),
        "alpha": ("team", "alpha"),
        "R": ("team", "R"),
        "leader": ("team", "leader"),
    }.items():
        if key in p and p[key] is not None:
            upd[sec][name] = p[key]
    return mission.with_updates({k: v for k, v in upd.items() if v})


def rerun(
    ts: TickStates,
    cmds: CommandLog,
    mission: Mission,
    *,
    flight_strategy: StrategyName,
    flight_Ts: float,
    replans: list[dict] | None,
    strategy: StrategyName | None = None,
    Ts: float | None = None,
    updates: dict | None = None,
    flight_plan: Plan | None = None,
    identification: Identification | None = None,
) -> RerunResult:
    """Feed the logged measurements through the controller and compare its commands with the logged ones.

    ``mission`` carries the flight's parameters (:func:`flight_mission`);
    ``flight_strategy``/``flight_Ts`` (s) and ``replans`` (summary.json) are the
    flight's. ``strategy``, ``Ts`` and ``updates`` (nested mission fields) change them
    for the re-run (None: unchanged).
    """
    h = ts.h
    plan0 = flight_plan or build_plan(mission, flight_strategy)
    idn = identification or identify_measurements(ts, cmds, plan0, mission, flight_strategy, replans, flight_Ts)
    strat = strategy or flight_strategy
    Ts_r = flight_Ts if Ts is None else Ts
    m2 = mission.with_updates(updates) if updates else mission
    same = strat == flight_strategy and (Ts_r == flight_Ts or strat != "semi-open") and not updates
    plan = plan0 if (same or (not updates and _same_game(strat, flight_strategy))) else build_plan(m2, strat)
    shape = command_shape(m2)
    raw, ticks = idn.raw, idn.ticks
    F, N = raw.shape[:2]
    adv = Advance(m2, idn.advanced)
    c2 = m2.spec.controller
    ctl = FlightController(
        plan,
        strat,
        max(int(round(Ts_r / h)), 1),
        c2.predictor_knows_protection,
        blend_ticks=round(c2.switch_blend_s / h),
    )
    if ctl.open_loop:
        ctl.start(idn.x0 if idn.x0 is not None else raw[0, :, :10])
    period = ctl.period_ticks
    logged_schedule = strat == "semi-open" and flight_strategy == "semi-open" and Ts_r == flight_Ts and bool(replans)
    # (measured tick, switch tick, first tick in force or None)
    if logged_schedule:
        events = [
            (int(e["measured_tick"]), int(e["switch_tick"]), e.get("in_force_tick", int(e["switch_tick"])))
            for e in (idn.replans or replans or [])
        ]
    elif strat == "semi-open":
        leads = [int(e["switch_tick"]) - int(e["measured_tick"]) for e in (replans or [])]
        lead = int(np.median(leads)) if leads else 2
        events = [(m, m + lead, m + lead) for m in range(period, plan.n_ticks, period) if m + lead < plan.n_ticks]
    else:
        events = []
    events.sort(key=lambda e: e[0])
    ei = 0
    deferred: list[tuple[int, int, int, np.ndarray]] = []  # (in-force tick, measured, switch, measurement)
    psi = _start_heading(ts, cmds, idn.x)
    out = np.full((F, N, 4), np.nan)
    done_events: list[dict] = []
    u_prev: np.ndarray | None = None
    for f in range(F):
        k = int(ticks[f])
        while deferred and deferred[0][0] <= k:  # the re-plan is computed now; it switches at once (k >= switch)
            _, m, sw, xm = deferred.pop(0)
            ctl.replan(m, xm, sw, _tick_before(sw))
        x = adv(raw[f], ts.t0_unix + k * h, u_prev)  # the station's measurement, after this re-run's last command
        u = ctl.command(k + idn.lead, x)
        u_prev = u
        psi = psi + _yaw_step(u, shape, h)  # every burst integrates r_d, as send_input does
        yaw = idn.x[f, :, 8] if idn.lead else x[:, 8]  # the station turns at the measured heading
        q, T, _ = attitude_commands(u, psi, yaw, shape)
        out[f] = _wire(q, T)
        if f + 1 < F and int(ticks[f + 1]) == k:
            continue  # the worker's snapshot is the tick's last measurement
        while ei < len(events) and events[ei][0] <= k:
            m, sw, k_in = events[ei]
            ei += 1
            if not logged_schedule:  # the worker measures the first tick at or after its schedule
                m, sw, k_in = k, k + (sw - m), k + (sw - m)
            if sw >= plan.n_ticks:
                continue
            done_events.append({"measured_tick": m, "switch_tick": sw, "in_force_tick": k_in})
            if k_in is not None:
                xm = idn.replan_x.get(m, x) if logged_schedule and same else x
                deferred.append((int(k_in), m, sw, xm.copy()))
                deferred.sort(key=lambda d: d[0])
    logged = logged_commands(cmds, ts.rows)
    out[ts.rows < 0] = np.nan
    t = ticks * h
    params = {"strategy": strat, "Ts_s": Ts_r, "updates": updates or {}}
    return RerunResult(params, same, ticks, t, out, logged, _compare(out, logged, t), idn, done_events)


def _same_game(a: str, b: str) -> bool:
    """Strategies that share one plan (the same game)."""
    return STRATEGIES[a].game == STRATEGIES[b].game


def _start_heading(ts: TickStates, cmds: CommandLog, X: np.ndarray) -> np.ndarray:
    """Heading demand before tick 0 (rad ENU): the last command before the mission (the
    hand-over's level setpoint, which holds the measured heading); else the heading
    measured at the first tick."""
    if ts.ticks.size and ts.ticks[0] == 0:
        return ts.psi_center[0].copy()
    return X[0, :, 8].copy()
