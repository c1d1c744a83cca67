"""System identification of the per-drone model (:mod:`gcs.model`) from logged
command and response time series. Pure numerics: arrays in, fits out, no I/O.

Models (times in s, angles in rad, rates in rad/s, accelerations in m/s^2):

* **first-order lag plus dead time** (pitch and roll loops, world-frame tilt)::

      x'(t) = a (k u(t - tau) - x(t))

  with the command ``u`` held between its samples (zero-order hold, as the vehicle
  holds the last setpoint) and ``k = 1`` (the model's unity gain). The response is
  simulated *exactly* between events (command changes shifted by ``tau`` and output
  samples): over a stretch of length h with the input held at ``u``,
  ``x <- k u + (x - k u) exp(-a h)`` (:func:`simulate_lag`). ``tau`` is found on a grid
  (every :data:`DELAY_STEP_S`), ``a`` by a one-dimensional search at each grid delay,
  then both are refined together by Gauss-Newton (:func:`fit_lag`).
* **heading loop**: the vehicle turns the heading demand into a yaw-rate demand
  ``K (psi_d(t - tau) - psi(t))`` and its rate loop follows it,
  ``r' = a_r (K (psi_d(t - tau) - psi) - r)``. With the measured heading psi this is the
  lag above on the measured yaw rate r, input ``e = psi_d(t - tau) - psi`` and gain
  ``K`` free (:func:`fit_heading`); K is linear and solved exactly at every (a_r, tau).
* **thrust map** (vertical axis): ``z'' = slope (T(t - tau) - hover)``, T the
  normalized thrust the vehicle applies (after the station's tilt compensation where
  the vehicle expects it). Integrated exactly between two velocity samples,
  ``dv = slope * int T(s - tau) ds - slope hover * dt``, which is linear in
  (slope, slope hover): no differentiated velocity is needed (:func:`fit_thrust`).

Quality: RMS residual, variance accounted for (VAF = 1 - var(residual) / var(measured),
the R^2 of the simulation), and 95 % confidence intervals from the least-squares
covariance, classically ``s^2 (J^T J)^-1`` (s^2 = SSE / (n - p)). The residuals of a flight are
correlated (model error, not white noise), which makes that interval optimistic, so
the intervals use the Newey-West (autocorrelation-consistent) sandwich covariance over
:data:`HAC_WINDOW_S` of lags, never narrower than the classical one. A fit is also
checked for excitation and for estimates at the search bounds. A parameter that the data cannot
determine comes back with ``value = None`` and the reason, never a made-up number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy.optimize import minimize_scalar

from ..numba_cache import ensure_locator
from ..types import FloatArray

ensure_locator(__file__)  # before any @njit(cache=True), a read-only install's too

__all__ = [
    "DELAY_STEP_S",
    "Estimate",
    "FitSettings",
    "LagFit",
    "ThrustFit",
    "cumulative_hold",
    "fit_heading",
    "fit_lag",
    "fit_thrust",
    "lag_sse",
    "simulate_lag",
]

DELAY_STEP_S = 0.005
"""Grid step of the dead-time search, s."""

Z95 = 1.959963984540054
"""Two-sided 95 % normal quantile."""

HAC_WINDOW_S = 1.0
"""Bandwidth of the Newey-West covariance, s: residual correlation over about this
long (the model error of a flight, not white noise) widens the intervals."""


@dataclass(frozen=True)
class FitSettings:
    """Search ranges and identifiability thresholds."""

    max_delay_s: float = 0.5
    """Largest dead time searched, s."""
    a_min: float = 0.2
    """Smallest lag rate searched, 1/s."""
    a_max: float = 200.0
    """Largest lag rate searched, 1/s."""
    min_excitation: float = math.radians(0.3)
    """Smallest standard deviation of a tilt or heading command (rad) worth fitting."""
    min_thrust_excitation: float = 0.002
    """Smallest standard deviation of the normalized thrust worth fitting."""
    max_rel_ci: float = 0.25
    """Largest 95 % half-width relative to the estimate for a usable value."""
    min_vaf: float = 0.5
    """Smallest variance accounted for of a usable fit."""


@dataclass(frozen=True)
class Estimate:
    """One identified parameter: its value and 95 % interval, or why there is none."""

    name: str
    """Parameter name (as in the mission file where it has one)."""
    unit: str
    """Unit of value and interval."""
    value: float | None
    """The estimate; None when not identifiable."""
    ci95: tuple[float, float] | None = None
    """95 % confidence interval (least-squares covariance)."""
    reason: str = ""
    """Why the value is None (or a caveat)."""

    @property
    def identified(self) -> bool:
        """True if there is a value."""
        return self.value is not None

    def text(self, spec: str = ".4g") -> str:
        """``value [lo, hi] unit`` or ``not identifiable (reason)``."""
        if self.value is None:
            return f"not identifiable ({self.reason})"
        ci = f" [{self.ci95[0]:{spec}}, {self.ci95[1]:{spec}}]" if self.ci95 is not None else ""
        return f"{self.value:{spec}}{ci} {self.unit}".rstrip()


@dataclass(frozen=True)
class LagFit:
    """A fitted first-order lag plus dead time (and gain, for the heading loop)."""

    a: Estimate
    """Lag rate, 1/s."""
    delay: Estimate
    """Dead time, s."""
    gain: Estimate | None
    """Gain K (heading loop: yaw-rate demand per rad of heading error, 1/s); None: fixed 1."""
    rms: float
    """RMS of the simulation residual, in the unit of the response."""
    vaf: float
    """Variance accounted for, 0..1 (1: perfect)."""
    n: int
    """Number of response samples used."""
    t: FloatArray = field(repr=False)
    """Response sample times, s."""
    measured: FloatArray = field(repr=False)
    """Measured response."""
    simulated: FloatArray = field(repr=False)
    """Simulated response with the fitted parameters (nan where not fitted)."""


@dataclass(frozen=True)
class ThrustFit:
    """A fitted thrust map."""

    hover: Estimate
    """Normalized hover thrust 0..1."""
    slope: Estimate
    """Vertical acceleration per unit of normalized thrust, m/s^2."""
    delay: Estimate
    """Dead time from thrust command to acceleration, s."""
    rms: float
    """RMS of the velocity-increment residual, m/s."""
    vaf: float
    """Variance accounted for of the vertical velocity (simulated from its first sample)."""
    n: int
    """Number of velocity increments used."""
    t: FloatArray = field(repr=False)
    """Velocity sample times, s."""
    measured: FloatArray = field(repr=False)
    """Measured vertical velocity, m/s (up)."""
    simulated: FloatArray = field(repr=False)
    """Vertical velocity integrated from the commands with the fitted map, m/s."""


# -- simulation ------------------------------------------------------------------------------


@njit(cache=True)
def _lag_run(tk: np.ndarray, uk: np.ndarray, t_out: np.ndarray, a: float, x0: float) -> np.ndarray:
    """x' = a (u - x), u = uk[i] held from tk[i] (uk[0] before tk[0]), sampled at t_out
    (sorted), x(t_out[0]) = x0. Exact between events."""
    n = t_out.size
    out = np.empty(n)
    x = x0
    t = t_out[0]
    i = np.searchsorted(tk, t, side="right") - 1  # segment in force at t
    out[0] = x0
    m = tk.size
    for k in range(1, n):
        t_end = t_out[k]
        while True:
            u = uk[i] if i >= 0 else uk[0]
            nxt = tk[i + 1] if i + 1 < m else np.inf
            stop = nxt if nxt < t_end else t_end
            h = stop - t
            if h > 0.0:
                x = u + (x - u) * math.exp(-a * h)
            t = stop
            if nxt < t_end:
                i += 1
            else:
                break
        out[k] = x
    return out


def simulate_lag(
    t_cmd: FloatArray, u: FloatArray, t_out: FloatArray, a: float, delay: float, x0: float, gain: float = 1.0
) -> FloatArray:
    """Exact response of ``x' = a (gain * u(t - delay) - x)`` at ``t_out`` (s, sorted).

    ``u`` (command samples at ``t_cmd``, s, sorted) is held from each sample to the
    next; before the first shifted sample it is ``u[0]``. ``x(t_out[0]) = x0``.
    ``a`` in 1/s, ``delay`` in s.
    """
    t_cmd = np.ascontiguousarray(t_cmd, dtype=float)
    uk = np.ascontiguousarray(u, dtype=float) * float(gain)
    return _lag_run(t_cmd + float(delay), uk, np.ascontiguousarray(t_out, dtype=float), float(a), float(x0))


def lag_sse(
    t_cmd: FloatArray, u: FloatArray, t_out: FloatArray, y: FloatArray, a: float, delay: float, gain: float = 1.0
) -> float:
    """Sum of squared simulation residuals of :func:`simulate_lag` against ``y``."""
    r = y - simulate_lag(t_cmd, u, t_out, a, delay, float(y[0]), gain)
    return float(r @ r)


# -- generic helpers -------------------------------------------------------------------------


def _vaf(y: FloatArray, r: FloatArray) -> float:
    vy = float(np.var(y))
    return float(1.0 - np.var(r) / vy) if vy > 0 else float("nan")


def _ci(value: float, std: float) -> tuple[float, float]:
    return (value - Z95 * std, value + Z95 * std)


def _gauss_newton(
    resid, p0: np.ndarray, steps: np.ndarray, lower: np.ndarray, upper: np.ndarray, iters: int = 20
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on ``resid(p)`` with forward-difference Jacobians (step ``steps``),
    parameters kept within [lower, upper]. Returns (p, residual, jacobian at p)."""
    p = p0.astype(float).copy()
    r = resid(p)
    sse = float(r @ r)
    lam = 1e-3

    def jac(p: np.ndarray, r: np.ndarray) -> np.ndarray:
        J = np.empty((r.size, p.size))
        for j in range(p.size):
            q = p.copy()
            q[j] += steps[j]
            J[:, j] = (resid(q) - r) / steps[j]
        return J

    J = jac(p, r)
    for _ in range(iters):
        A = J.T @ J
        g = J.T @ r
        improved = False
        converged: bool | np.bool_ = False
        for _ in range(8):
            try:
                dp = -np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), g)
            except np.linalg.LinAlgError:
                break
            q = np.clip(p + dp, lower, upper)
            rq = resid(q)
            sq = float(rq @ rq)
            if sq < sse:
                converged = sse - sq <= 1e-10 * max(sse, 1e-300) or np.all(np.abs(q - p) <= 1e-3 * steps)
                p, r, sse = q, rq, sq
                lam = max(lam / 3, 1e-9)
                improved = True
                break
            lam *= 4
        if not improved:
            break
        J = jac(p, r)
        if converged:
            break
    return p, r, J


def _bandwidth(t: FloatArray) -> int:
    """Newey-West lags covering :data:`HAC_WINDOW_S` at the median sample spacing."""
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    return max(int(math.ceil(HAC_WINDOW_S / dt)) if dt > 0 else 1, 1)


def _hac_cov(J: np.ndarray, r: np.ndarray, lags: int, s2: float) -> np.ndarray:
    """Newey-West (heteroscedasticity and autocorrelation consistent) covariance of
    least-squares parameters: the sandwich ``(J^T J)^-1 S (J^T J)^-1`` with
    ``S = sum_l w_l sum_t g_t g_{t-l}^T``, ``g_t = J_t r_t``, Bartlett weights
    ``w_l = 1 - l / (lags + 1)``, scaled by n / (n - p); rescaled where needed so that no
    variance is below the classical ``s2 (J^T J)^-1``. inf if singular."""
    n, p = J.shape
    try:
        inv = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return np.full((p, p), np.inf)
    g = J * r[:, None]
    S = g.T @ g
    for lag in range(1, min(lags, n - 1) + 1):
        G = g[lag:].T @ g[:-lag]
        S += (1.0 - lag / (lags + 1.0)) * (G + G.T)
    cov = inv @ S @ inv * (n / max(n - p, 1))
    classical = inv * s2
    scale = np.sqrt(np.maximum(np.diag(classical), 1e-300) / np.maximum(np.diag(cov), 1e-300))
    scale = np.maximum(scale, 1.0)
    return cov * np.outer(scale, scale)


def _hac_std(J: np.ndarray, r: np.ndarray, lags: int, npar: int) -> np.ndarray:
    """Standard errors of least-squares parameters with Jacobian ``J`` (of the model or
    of the residual: the sign cancels) and residual ``r``, from :func:`_hac_cov`."""
    s2 = float(r @ r) / max(r.size - npar, 1)
    return np.sqrt(np.maximum(np.diag(_hac_cov(J, r, lags, s2)), 0.0))


def _excitation_ok(u: FloatArray, threshold: float) -> tuple[bool, float]:
    s = float(np.std(u))
    return s >= threshold, s


# -- first-order lag --------------------------------------------------------------------------


def _best_a(sse_of_a, a_min: float, a_max: float) -> tuple[float, float]:
    """Minimise over log a on [a_min, a_max]: a coarse log grid, then a bounded Brent step."""
    grid = np.geomspace(a_min, a_max, 25)
    vals = np.array([sse_of_a(a) for a in grid])
    k = int(np.argmin(vals))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    res = minimize_scalar(
        lambda la: sse_of_a(math.exp(la)),
        bounds=(math.log(lo), math.log(hi)),
        method="bounded",
        options={"xatol": 1e-5},
    )
    if res.fun < vals[k]:
        return math.exp(float(res.x)), float(res.fun)
    return float(grid[k]), float(vals[k])


def _fit_lag_core(
    input_of,
    t_out: np.ndarray,
    y: np.ndarray,
    s: FitSettings,
    free_gain: bool,
    names: tuple[str, str, str],
    a_unit: str,
    mask: np.ndarray | None = None,
) -> LagFit:
    """The lag fit for an input that depends on the dead time: ``input_of(tau)`` gives
    the knots (s) and held values of the input *already delayed by tau*."""
    n_a, n_d, n_k = names
    w = np.ones(y.size) if mask is None else np.asarray(mask, dtype=float)
    keep = w > 0

    def sse_at(a: float, d: float) -> tuple[float, float]:
        return sse_on(a, *input_of(d))

    def sse_on(a: float, tk: np.ndarray, uk: np.ndarray) -> tuple[float, float]:
        """SSE (and the best gain) at ``a`` for the input delayed to knots ``tk``."""
        if not free_gain:
            r = (y - _lag_run(tk, uk, t_out, a, float(y[0]))) * w
            return float(r @ r), 1.0
        free = _lag_run(tk, np.zeros_like(uk), t_out, a, float(y[0]))
        forced = _lag_run(tk, uk, t_out, a, 0.0) * w
        ff = float(forced @ forced)
        k = float(forced @ ((y - free) * w)) / ff if ff > 0 else 0.0
        r = (y - free) * w - k * forced
        return float(r @ r), k

    delays = np.arange(0.0, s.max_delay_s + 1e-12, DELAY_STEP_S)
    best = (math.inf, 0.0, 0.0)
    for d in delays:
        tk_d, uk_d = input_of(d)  # the delayed input, once per grid delay
        a, sse = _best_a(lambda a_: sse_on(a_, tk_d, uk_d)[0], s.a_min, s.a_max)  # noqa: B023 - called in the loop
        if sse < best[0]:
            best = (sse, a, d)
    _, a0, d0 = best
    k0 = sse_at(a0, d0)[1]

    def resid(p: np.ndarray) -> np.ndarray:
        tk, uk = input_of(float(p[1]))
        gain = float(p[2]) if free_gain else 1.0
        return (y - _lag_run(tk, uk * gain, t_out, math.exp(p[0]), float(y[0]))) * w

    if free_gain:
        p0 = np.array([math.log(a0), d0, k0])
        steps = np.array([1e-4, 1e-4, 1e-4 * max(abs(k0), 1e-3)])
        lower = np.array([math.log(s.a_min), 0.0, -np.inf])
        upper = np.array([math.log(s.a_max), s.max_delay_s, np.inf])
    else:
        p0 = np.array([math.log(a0), d0])
        steps = np.array([1e-4, 1e-4])
        lower = np.array([math.log(s.a_min), 0.0])
        upper = np.array([math.log(s.a_max), s.max_delay_s])
    p, r, J = _gauss_newton(resid, p0, steps, lower, upper)
    npar = p.size
    sim = y - r  # (masked samples: r = 0 there; the simulation is recomputed below)
    r, J = r[keep], J[keep]
    n = r.size
    sse = float(r @ r)
    std = _hac_std(J, r, _bandwidth(t_out[keep]), npar)
    a_hat, d_hat = math.exp(p[0]), float(p[1])
    a_std = a_hat * std[0]  # delta method: d a = a d(log a)
    vaf = _vaf(y[keep], r)
    rms = math.sqrt(sse / n)
    tk, uk = input_of(float(p[1]))
    sim = _lag_run(tk, uk * (float(p[2]) if free_gain else 1.0), t_out, math.exp(p[0]), float(y[0]))

    def judge(name: str, unit: str, v: float, sd: float, lo: float, hi: float) -> Estimate:
        ci = _ci(v, sd)
        if not math.isfinite(sd):
            return Estimate(name, unit, None, reason="singular least-squares problem")
        if v <= lo * 1.0001 or v >= hi * 0.9999:
            return Estimate(name, unit, None, reason=f"estimate {v:.4g} at the search bound [{lo:g}, {hi:g}]")
        if vaf < s.min_vaf:
            return Estimate(name, unit, None, reason=f"fit explains only {100 * vaf:.0f} % of the variance")
        if Z95 * sd > s.max_rel_ci * abs(v):
            return Estimate(
                name,
                unit,
                None,
                reason=f"95 % interval {ci[0]:.3g}..{ci[1]:.3g} wider than +-{100 * s.max_rel_ci:.0f} %",
            )
        return Estimate(name, unit, float(v), ci)

    a_est = judge(n_a, a_unit, a_hat, a_std, s.a_min, s.a_max)
    if not a_est.identified:
        d_est = Estimate(n_d, "s", None, reason=f"{n_a} not identifiable")
    elif not math.isfinite(std[1]):
        d_est = Estimate(n_d, "s", None, reason="singular least-squares problem")
    elif d_hat >= s.max_delay_s * 0.9999:
        d_est = Estimate(n_d, "s", None, reason=f"at the search bound {s.max_delay_s:g} s")
    else:
        lo, hi = _ci(d_hat, float(std[1]))
        d_est = Estimate(n_d, "s", d_hat, (max(lo, 0.0), hi))
    k_est = judge(n_k, "1/s", float(p[2]), float(std[2]), -math.inf, math.inf) if free_gain else None
    return LagFit(a_est, d_est, k_est, rms, vaf, n, t_out, y, sim)


def _unfit(
    names: tuple[str, str, str], a_unit: str, free_gain: bool, t_out: np.ndarray, y: np.ndarray, reason: str
) -> LagFit:
    n_a, n_d, n_k = names
    return LagFit(
        Estimate(n_a, a_unit, None, reason=reason),
        Estimate(n_d, "s", None, reason=reason),
        Estimate(n_k, "1/s", None, reason=reason) if free_gain else None,
        float("nan"),
        float("nan"),
        int(t_out.size),
        t_out,
        y,
        np.full(y.shape, np.nan),
    )


def fit_lag(
    t_cmd: FloatArray,
    u: FloatArray,
    t_out: FloatArray,
    y: FloatArray,
    *,
    settings: FitSettings = FitSettings(),
    free_gain: bool = False,
    names: tuple[str, str, str] = ("a", "delay", "gain"),
    a_unit: str = "1/s",
    mask: np.ndarray | None = None,
) -> LagFit:
    """Fit ``x' = a (K u(t - tau) - x)`` to the response ``y`` sampled at ``t_out``.

    ``t_cmd``, ``u``: command samples (s, held between samples); ``t_out``, ``y``: the
    response (s, sorted, same unit as ``u``). ``K = 1`` unless ``free_gain`` (then
    estimated, linear at each (a, tau)). Dead time on the grid 0..``max_delay_s`` every
    :data:`DELAY_STEP_S`, ``a`` searched on [a_min, a_max] per grid delay, then (a, tau,
    K) refined together by Gauss-Newton; 95 % intervals from the final Jacobian.
    ``mask`` (bool per response sample, default all): the samples the fit weighs (the
    simulation runs through the others).
    """
    t_cmd = np.ascontiguousarray(t_cmd, dtype=float)
    u = np.ascontiguousarray(u, dtype=float)
    t_out = np.ascontiguousarray(t_out, dtype=float)
    y = np.ascontiguousarray(y, dtype=float)
    s = settings
    if t_cmd.size < 10 or t_out.size < 10:
        return _unfit(names, a_unit, free_gain, t_out, y, f"only {min(t_cmd.size, t_out.size)} samples")
    std = float(np.std(u))
    if std < s.min_excitation:
        return _unfit(
            names,
            a_unit,
            free_gain,
            t_out,
            y,
            f"command varies by only {math.degrees(std):.3g} deg (std), need {math.degrees(s.min_excitation):.3g}",
        )
    return _fit_lag_core(lambda d: (t_cmd + d, u), t_out, y, s, free_gain, names, a_unit, mask)


def fit_heading(
    t_cmd: FloatArray,
    psi_d: FloatArray,
    t_att: FloatArray,
    psi: FloatArray,
    r: FloatArray,
    *,
    settings: FitSettings = FitSettings(),
    mask: np.ndarray | None = None,
) -> LagFit:
    """Fit the heading loop ``r' = a_r (K (psi_d(t - tau) - psi(t)) - r)`` (module doc).

    ``psi_d`` (rad, unwrapped) at ``t_cmd`` (s); ``psi`` (rad, unwrapped, same branch)
    and the yaw rate ``r`` (rad/s), both ENU, at ``t_att`` (s). The heading error is
    held over every stretch between two events (command samples delayed by tau and
    attitude samples) at its value in the stretch's middle (psi interpolated
    linearly, psi_d held). Returns a :class:`LagFit` whose ``a`` is a_r, ``gain`` the
    heading gain K (1/s) and whose response is r.
    """
    t_cmd = np.ascontiguousarray(t_cmd, dtype=float)
    psi_d = np.ascontiguousarray(psi_d, dtype=float)
    t_att = np.ascontiguousarray(t_att, dtype=float)
    psi = np.ascontiguousarray(psi, dtype=float)
    r = np.ascontiguousarray(r, dtype=float)
    names = ("a_r", "delay", "yaw_gain")
    s = settings
    if t_cmd.size < 10 or t_att.size < 10:
        return _unfit(names, "1/s", True, t_att, r, f"only {min(t_cmd.size, t_att.size)} samples")
    std = float(np.std(psi_d))
    if std < s.min_excitation:
        return _unfit(
            names,
            "1/s",
            True,
            t_att,
            r,
            f"heading demand varies by only {math.degrees(std):.3g} deg "
            f"(std), need {math.degrees(s.min_excitation):.3g}",
        )

    def input_of(d: float) -> tuple[np.ndarray, np.ndarray]:
        tk = np.union1d(t_cmd + d, t_att)
        mid = np.append(0.5 * (tk[1:] + tk[:-1]), tk[-1])
        j = np.searchsorted(t_cmd + d, mid, side="right") - 1
        return tk, psi_d[np.maximum(j, 0)] - np.interp(mid, t_att, psi)

    return _fit_lag_core(input_of, t_att, r, s, True, names, "1/s", mask)


# -- thrust map -------------------------------------------------------------------------------


def cumulative_hold(t_cmd: FloatArray, u: FloatArray, t: FloatArray) -> FloatArray:
    """``int_{t[0]}^{t} u(s) ds`` at the times ``t`` (s, sorted) for ``u`` held from each
    sample at ``t_cmd`` to the next (``u[0]`` before the first). Exact."""
    t_cmd = np.asarray(t_cmd, dtype=float)
    u = np.asarray(u, dtype=float)
    t = np.asarray(t, dtype=float)
    lo = min(float(t[0]), float(t_cmd[0]))
    knots = np.concatenate([[lo], t_cmd[t_cmd > lo]])
    vals = np.concatenate([[u[0]], u[t_cmd > lo]])
    F = np.concatenate([[0.0], np.cumsum(vals[:-1] * np.diff(knots))])
    j = np.searchsorted(knots, t, side="right") - 1
    out = F[j] + vals[j] * (t - knots[j])
    return out - out[0]


def _thrust_ls(t_cmd, thrust, t_v, vz, delay, inc=None):
    F = cumulative_hold(t_cmd + delay, thrust, t_v)
    dF = np.diff(F)
    dt = np.diff(t_v)
    dv = np.diff(vz)
    if inc is not None:
        dF, dt, dv = dF[inc], dt[inc], dv[inc]
    X = np.column_stack([dF, -dt])
    coef, *_ = np.linalg.lstsq(X, dv, rcond=None)
    r = dv - X @ coef
    return coef, r, X


def fit_thrust(
    t_cmd: FloatArray,
    thrust: FloatArray,
    t_v: FloatArray,
    vz: FloatArray,
    *,
    settings: FitSettings = FitSettings(),
    mask: np.ndarray | None = None,
) -> ThrustFit:
    """Fit ``vz' = slope (T(t - tau) - hover)`` to the vertical velocity (module doc).

    ``thrust`` (normalized, as the vehicle applies it) at ``t_cmd`` (s); ``vz`` (m/s,
    up) at ``t_v`` (s, sorted). For each grid delay the velocity increments are
    regressed on (int T, -dt) by linear least squares; the delay with the least SSE is
    refined by a bounded scalar search. hover = (slope hover) / slope with its interval
    by the delta method. ``mask`` (bool per velocity sample): increments between two
    kept samples are used.
    """
    t_cmd = np.asarray(t_cmd, dtype=float)
    thrust = np.asarray(thrust, dtype=float)
    t_v = np.asarray(t_v, dtype=float)
    vz = np.asarray(vz, dtype=float)
    s = settings

    def unfit(reason: str) -> ThrustFit:
        e = Estimate
        return ThrustFit(
            e("hover", "", None, reason=reason),
            e("slope", "m/s^2", None, reason=reason),
            e("delay", "s", None, reason=reason),
            float("nan"),
            float("nan"),
            int(t_v.size),
            t_v,
            vz,
            np.full(vz.shape, np.nan),
        )

    if t_cmd.size < 10 or t_v.size < 10:
        return unfit(f"only {min(t_cmd.size, t_v.size)} samples")
    ok, std = _excitation_ok(thrust, s.min_thrust_excitation)
    if not ok:
        return unfit(f"thrust varies by only {std:.3g} (std), need {s.min_thrust_excitation:g}")
    delays = np.arange(0.0, s.max_delay_s + 1e-12, DELAY_STEP_S)
    inc = np.ones(max(t_v.size - 1, 0), dtype=bool) if mask is None else (mask[1:] & mask[:-1])
    sses = np.array([float(np.sum(_thrust_ls(t_cmd, thrust, t_v, vz, d, inc)[1] ** 2)) for d in delays])
    k = int(np.argmin(sses))
    res = minimize_scalar(
        lambda d: float(np.sum(_thrust_ls(t_cmd, thrust, t_v, vz, d, inc)[1] ** 2)),
        bounds=(delays[max(k - 1, 0)], delays[min(k + 1, delays.size - 1)]),
        method="bounded",
        options={"xatol": 1e-6},
    )
    d_hat = float(res.x) if res.fun < sses[k] else float(delays[k])
    coef, r, X = _thrust_ls(t_cmd, thrust, t_v, vz, d_hat, inc)
    slope, c = float(coef[0]), float(coef[1])
    n = r.size
    s2 = float(r @ r) / max(n - 3, 1)
    # covariance of (slope, c, delay): Jacobian of the residual, delay by finite difference
    h = 1e-4
    r_h = _thrust_ls_fixed(t_cmd, thrust, t_v, vz, d_hat + h, coef, inc)
    J = np.column_stack([-X[:, 0], -X[:, 1], (r_h - r) / h])
    cov = _hac_cov(J, r, _bandwidth(t_v), s2)
    hover = c / slope if slope != 0 else float("nan")
    g = np.array([-c / slope**2, 1.0 / slope])  # d hover / d (slope, c)
    hover_std = float(np.sqrt(max(g @ cov[:2, :2] @ g, 0.0)))
    slope_std = float(np.sqrt(max(cov[0, 0], 0.0)))
    d_std = float(np.sqrt(max(cov[2, 2], 0.0)))
    F = cumulative_hold(t_cmd + d_hat, thrust, t_v)
    sim = vz[0] + slope * F - c * (t_v - t_v[0])
    vaf = _vaf(vz, vz - sim)
    rms = math.sqrt(float(r @ r) / n)
    vaf_inc = _vaf(np.diff(vz)[inc], r)

    def judge(name: str, unit: str, v: float, sd: float, lo: float, hi: float) -> Estimate:
        if not (math.isfinite(v) and math.isfinite(sd)):
            return Estimate(name, unit, None, reason="singular least-squares problem")
        if not lo < v < hi:
            return Estimate(name, unit, None, reason=f"estimate {v:.4g} outside ({lo:g}, {hi:g})")
        if vaf_inc < s.min_vaf:
            return Estimate(
                name, unit, None, reason=f"fit explains only {100 * vaf_inc:.0f} % of the velocity increments' variance"
            )
        if Z95 * sd > s.max_rel_ci * abs(v):
            return Estimate(name, unit, None, reason=f"95 % interval +-{Z95 * sd:.3g} too wide")
        return Estimate(name, unit, v, _ci(v, sd))

    slope_e = judge("slope", "m/s^2", slope, slope_std, 0.0, 1000.0)
    hover_e = judge("hover", "", hover, hover_std, 0.0, 1.0)
    if not slope_e.identified:
        d_e = Estimate("delay", "s", None, reason="slope not identifiable")
    elif d_hat >= s.max_delay_s * 0.9999:
        d_e = Estimate("delay", "s", None, reason=f"at the search bound {s.max_delay_s:g} s")
    else:
        d_e = Estimate("delay", "s", d_hat, (max(d_hat - Z95 * d_std, 0.0), d_hat + Z95 * d_std))
    return ThrustFit(hover_e, slope_e, d_e, rms, vaf, n, t_v, vz, sim)


def _thrust_ls_fixed(t_cmd, thrust, t_v, vz, delay, coef, inc):
    F = cumulative_hold(t_cmd + delay, thrust, t_v)
    return (np.diff(vz) - (coef[0] * np.diff(F) - coef[1] * np.diff(t_v)))[inc]
