"""The path manager of docs/method.md §5 (the paper's appendix B): a central path through
waypoints, flown at constant speed, and the desired states of the formation.

Frame: local ENU (x east, y north, z up), metres from the mission origin; times in
seconds from the start of the path; speeds in m/s. Pure numpy, no I/O.

Geometry
--------
Consecutive waypoints closer than :data:`DUPLICATE_TOL` are merged (the later one is
dropped). The path is made of straight segments between the remaining waypoints and,
at every interior waypoint W_j where the direction turns by the angle
``dsigma_j = angle(u_{j-1}, u_j)`` (u the unit segment directions), a circular fillet
in the plane of the two segments, tangent to both. With radius ``r`` the fillet's
tangent points lie ``d = r tan(dsigma / 2)`` from W_j on the two segments.

Shrink rule. Each fillet first asks for ``d_j = r_min tan(dsigma_j / 2)``. A segment
k of length L_k carries the tangent distances of the fillets at both its ends (only
one for the first and last segments); if their sum exceeds L_k, both fillets on it
are scaled by ``L_k / (sum)``. A fillet keeps the smaller of the factors of its two
segments::

    f_j = min(1, L_{j-1} / (d_{j-1} + d_j), L_j / (d_j + d_{j+1}))   (d = 0 at the ends)
    d_j' = f_j d_j,   r_j = d_j' / tan(dsigma_j / 2) = f_j r_min

so the tangent distances on every segment sum to at most its length (neighbouring
fillets may touch but never overlap, and no fillet passes a segment's end), and
the radius is exactly r_min wherever there is room. Collinear interior waypoints
(dsigma < :data:`COLLINEAR_TOL`) get no fillet. A reversal (dsigma within
:data:`REVERSAL_TOL` of pi) is rejected with :class:`~gcs.errors.PathError`: the
plane of the turn is undefined and a constant-speed path cannot turn back in place;
add a waypoint to the side instead. Sharp but not reversing turns are kept: the
shrink rule caps their tangent distance by the available segment length, which
gives a small but well-defined radius.

Timing
------
The path is travelled at constant ``speed`` along its arc length s = speed * t for
0 <= t <= length / speed, then held at the last waypoint with zero velocity for
``hold_s`` seconds (and forever after: sampling is clamped). Before t = 0 the path
sits at its first waypoint with zero velocity.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from .errors import PathError, ShapeError
from .model import AXIS_STATES, N_STATES, POSITION_STATES, VELOCITY_STATES
from .reference import FormationReference
from .types import FloatArray

DUPLICATE_TOL = 1e-6
"""Consecutive waypoints closer than this (m) are treated as one."""

COLLINEAR_TOL = 1e-9
"""Turning angles below this (rad) are straight: no fillet."""

REVERSAL_TOL = 1e-6
"""Turning angles within this (rad) of pi are rejected as reversals."""

_LINE = 0
_ARC = 1


class Turn(NamedTuple):
    """One fillet of the path."""

    t_mid: float
    """Time (s) at which the path passes the midpoint of the arc."""
    radius: float
    """Arc radius (m): r_min unless shrunk."""
    angle: float
    """Turning angle dsigma (rad), in (0, pi)."""


def _check_positive(name: str, value: float, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise PathError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise PathError(f"{name} must be a finite number {bound}, got {value!r}")
    return v


class CentralPath:
    """The central path through waypoints with circular fillets (docs/method.md §5).

    Args:
        waypoints: (W, 3) ENU positions in m, W >= 2 distinct consecutive points.
        speed: constant travel speed along the path in m/s, > 0.
        r_min: fillet radius in m, > 0 (shrunk where the segments are too short,
            see the module docstring).
        hold_s: time in s spent at the last waypoint after the travel, >= 0.

    Raises:
        PathError: too few distinct waypoints, non-finite values, a bad shape,
            speed or r_min <= 0, hold_s < 0, or a direction reversal.
    """

    def __init__(self, waypoints: npt.ArrayLike, speed: float, r_min: float, hold_s: float = 0.0) -> None:
        try:
            pts = np.array(waypoints, dtype=float)
        except (TypeError, ValueError):
            raise PathError("waypoints must be a (W, 3) array of numbers") from None
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise PathError(f"waypoints must have shape (W, 3), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            bad = int(np.argwhere(~np.isfinite(pts))[0, 0])
            raise PathError(f"waypoint {bad} is not finite: {pts[bad].tolist()}")
        self.speed: float = _check_positive("speed", speed)
        """Travel speed in m/s."""
        self.r_min: float = _check_positive("r_min", r_min)
        """Requested fillet radius in m."""
        self.hold_s: float = _check_positive("hold_s", hold_s, allow_zero=True)
        """Hold time at the last waypoint in s."""

        keep = [0]
        for k in range(1, len(pts)):
            if np.linalg.norm(pts[k] - pts[keep[-1]]) >= DUPLICATE_TOL:
                keep.append(k)
        if len(keep) < 2:
            raise PathError(
                f"a path needs at least 2 distinct waypoints, got {len(keep)} "
                f"(from {len(pts)} waypoints, consecutive points closer than {DUPLICATE_TOL} m merged)"
            )
        self.waypoints: FloatArray = pts[keep]
        """(W', 3) waypoints actually used (consecutive duplicates dropped), ENU m."""
        self._build(np.array(keep))

    def _build(self, source_index: np.ndarray) -> None:
        """Compute fillets, pieces and their start arc lengths."""
        P = self.waypoints
        seg = np.diff(P, axis=0)
        L = np.linalg.norm(seg, axis=1)
        u = seg / L[:, None]
        m = len(L)  # segments; interior waypoints are 1 .. m-1

        angle = np.zeros(m + 1)
        for j in range(1, m):
            cross = np.linalg.norm(np.cross(u[j - 1], u[j]))
            angle[j] = math.atan2(cross, float(np.dot(u[j - 1], u[j])))
            if angle[j] > math.pi - REVERSAL_TOL:
                raise PathError(
                    f"waypoint {int(source_index[j])} {P[j].tolist()} reverses the direction of travel "
                    f"(turn of {math.degrees(angle[j]):.4f} deg); add a waypoint to the side"
                )
        has_fillet = angle > COLLINEAR_TOL
        d = np.where(has_fillet, self.r_min * np.tan(angle / 2.0), 0.0)
        # Shrink rule: on segment k the distances d_k (start) + d_{k+1} (end) must fit in L_k.
        need = d[:-1] + d[1:]
        seg_factor = np.where(need > L, L / np.where(need > 0, need, 1.0), 1.0)
        factor = np.ones(m + 1)
        factor[1:] = np.minimum(factor[1:], seg_factor)
        factor[:-1] = np.minimum(factor[:-1], seg_factor)
        d = d * factor
        radius = self.r_min * factor

        # Pieces: kind, start point p0, direction u (arc: incoming direction),
        # inward normal n (arc only), centre c (arc only), radius r, length.
        kinds: list[int] = []
        p0s: list[np.ndarray] = []
        us: list[np.ndarray] = []
        ns: list[np.ndarray] = []
        cs: list[np.ndarray] = []
        rs: list[float] = []
        lens: list[float] = []
        turn_piece: list[tuple[int, float, float]] = []
        zero = np.zeros(3)
        for k in range(m):
            start = P[k] + d[k] * u[k]
            line_len = L[k] - d[k] - d[k + 1]
            if line_len > 1e-12:
                kinds.append(_LINE)
                p0s.append(start)
                us.append(u[k])
                ns.append(zero)
                cs.append(zero)
                rs.append(1.0)
                lens.append(float(line_len))
            j = k + 1
            if j < m and has_fillet[j]:
                r = float(radius[j])
                perp = u[j] - np.dot(u[j], u[j - 1]) * u[j - 1]
                n = perp / np.linalg.norm(perp)
                t_in = P[j] - d[j] * u[j - 1]
                kinds.append(_ARC)
                p0s.append(t_in)
                us.append(u[j - 1])
                ns.append(n)
                cs.append(t_in + r * n)
                rs.append(r)
                lens.append(r * float(angle[j]))
                turn_piece.append((len(kinds) - 1, r, float(angle[j])))

        self._kind = np.array(kinds, dtype=np.int8)
        self._p0 = np.array(p0s)
        self._u = np.array(us)
        self._n = np.array(ns)
        self._c = np.array(cs)
        self._r = np.array(rs)
        self._len = np.array(lens)
        self._s0 = np.concatenate(([0.0], np.cumsum(self._len)[:-1]))
        self.length: float = float(np.sum(self._len))
        """Arc length of the path in m."""
        self.travel_time: float = self.length / self.speed
        """Time in s to travel the path, without the hold."""
        self.duration: float = self.travel_time + self.hold_s
        """Travel time plus hold, in s."""
        self._turns = [
            Turn(t_mid=float(self._s0[i] + 0.5 * self._len[i]) / self.speed, radius=r, angle=a)
            for i, r, a in turn_piece
        ]

    @property
    def knot_times(self) -> FloatArray:
        """(P + 1,) times in s where the pieces (lines and arcs) start, then the end of travel."""
        return np.append(self._s0, self.length) / self.speed

    def turns(self) -> list[Turn]:
        """The fillets in path order: midpoint time (s), radius (m), turning angle (rad)."""
        return list(self._turns)

    def _locate(self, t: npt.ArrayLike) -> tuple[FloatArray, np.ndarray, FloatArray]:
        """Times as a 1-D array (K,), the index of the piece of each sample (K,) and
        the arc length travelled within that piece (K,), m."""
        tt = np.asarray(t, dtype=float)
        if tt.ndim > 1:
            raise ShapeError(f"sample times must be 1-D, got shape {tt.shape}")
        tt = np.atleast_1d(tt)
        s = np.clip(tt * self.speed, 0.0, self.length)
        idx = np.clip(np.searchsorted(self._s0, s, side="right") - 1, 0, len(self._s0) - 1)
        return tt, idx, s - self._s0[idx]

    def _evaluate(self, t: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position (m), velocity (m/s) and acceleration (m/s^2), each (K, 3), ENU."""
        tt, idx, ds = self._locate(t)
        u = self._u[idx]
        pos = self._p0[idx] + ds[:, None] * u
        vel = self.speed * u
        acc = np.zeros_like(pos)
        a = np.nonzero(self._kind[idx] == _ARC)[0]
        if a.size:
            ia = idx[a]
            ua, na, r = u[a], self._n[ia], self._r[ia][:, None]
            phi = ds[a, None] / r
            cos, sin = np.cos(phi), np.sin(phi)
            pos[a] = self._c[ia] + r * (sin * ua - cos * na)
            vel[a] = self.speed * (sin * na + cos * ua)
            acc[a] = (self.speed**2 / r) * (cos * na - sin * ua)
        before, after = tt < 0.0, tt > self.travel_time
        pos[before] = self.waypoints[0]
        pos[after] = self.waypoints[-1]
        still = before | after
        vel[still] = 0.0
        acc[still] = 0.0
        unknown = np.isnan(tt)
        pos[unknown] = vel[unknown] = acc[unknown] = np.nan
        return pos, vel, acc

    def sample(self, t: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Position and velocity of the path at times ``t``.

        Args:
            t: (K,) times in s from the start of the path (a scalar is read as (1,)).

        Returns:
            ``(pos, vel)``, each (K, 3), ENU m and m/s. Before t = 0: the first
            waypoint, zero velocity; after the end of travel: the last waypoint,
            zero velocity. NaN times give NaN rows.
        """
        pos, vel, _ = self._evaluate(t)
        return pos, vel

    def acceleration(self, t: npt.ArrayLike) -> FloatArray:
        """(K, 3) acceleration in m/s^2 (ENU) at times ``t``: speed^2 / r toward the
        centre on arcs, zero on lines and outside the travel. At a join the value of
        the piece that starts there is returned."""
        return self._evaluate(t)[2]


def formation_reference(
    path: CentralPath, offsets: npt.ArrayLike, heading: float, t: npt.ArrayLike
) -> FormationReference:
    """Desired states of the formation along ``path`` (docs/method.md §5), as the central path's
    states plus each drone's constant offset (the exact compact form of
    :func:`desired_states`).

    Args:
        path: the central path.
        offsets: (N, 3) formation offsets from the central path, ENU m.
        heading: fixed heading psi in rad, ENU (counter-clockwise from east).
        t: (K,) sample times in s.

    Returns:
        common (K, 10) in the state order of :mod:`gcs.model`,
        (x, xdot, theta, y, ydot, phi, z, zdot, psi, r): position = path position,
        velocity = path velocity, theta = phi = 0, psi = heading, r = 0; offsets (N, 10):
        the formation offset in the position states, zero elsewhere.
    """
    off = np.asarray(offsets, dtype=float)
    if off.ndim != 2 or off.shape[1] != 3:
        raise ShapeError(f"offsets must have shape (N, 3), got {off.shape}")
    psi = float(heading)
    if not math.isfinite(psi):
        raise PathError(f"heading must be finite, got {heading!r}")
    pos, vel = path.sample(t)
    common = np.zeros((pos.shape[0], N_STATES))
    state_off = np.zeros((off.shape[0], N_STATES))
    for axis, (ip, iv) in enumerate(zip(POSITION_STATES, VELOCITY_STATES, strict=True)):
        common[:, ip] = pos[:, axis]
        common[:, iv] = vel[:, axis]
        state_off[:, ip] = off[:, axis]
    common[:, AXIS_STATES["heading"][0]] = psi
    return FormationReference(common, state_off)


def desired_states(path: CentralPath, offsets: npt.ArrayLike, heading: float, t: npt.ArrayLike) -> FloatArray:
    """Desired states of the formation along ``path`` (docs/method.md §5), (K, N, 10): the dense
    form of :func:`formation_reference` (same arguments), drone i's states being the
    central path's plus offset_i in position.
    """
    return formation_reference(path, offsets, heading, t).dense()
