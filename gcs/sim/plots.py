"""PNG figures of a run (as the paper's Figs. 2-5) and of sweeps. matplotlib, Agg backend."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ..metrics import formation_errors
from ..team import Team
from ..types import FloatArray

_MARGINS = {"left": 0.12, "right": 0.97, "bottom": 0.13, "top": 0.91}
"""Fixed subplot margins (figure fractions) for the 7 x 3.8 in figures: ``tight_layout`` drew
every figure once more to measure its labels (half of a plot's time)."""


def _save(fig, path: Path, margins: dict[str, float] | None = None) -> Path:
    fig.subplots_adjust(**(margins or _MARGINS))
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_xy(x: FloatArray, xd: FloatArray, path: Path, title: str = "") -> Path:
    """All drones' x-y paths (solid) against the desired ones (dashed), ENU m."""
    fig, ax = plt.subplots(figsize=(6.5, 6))
    for i in range(x.shape[1]):
        (line,) = ax.plot(x[:, i, 0], x[:, i, 3], lw=1.2, label=f"drone {i + 1}")
        ax.plot(xd[:, i, 0], xd[:, i, 3], "--", lw=0.9, color=line.get_color())
        ax.plot(x[0, i, 0], x[0, i, 3], "o", color=line.get_color(), ms=4)
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or "x-y paths (solid) and desired (dashed)")
    return _save(fig, path, {"left": 0.12, "right": 0.97, "bottom": 0.09, "top": 0.94})


def plot_drone_x(
    t: FloatArray,
    x: FloatArray,
    xd: FloatArray,
    path: Path,
    drone: int = 0,
    window: tuple[float, float] | None = None,
    title: str = "",
) -> Path:
    """One drone's x(t) against the demand, over the mission or a time window (s)."""
    fig, ax = plt.subplots(figsize=(7, 3.8))
    sel = slice(None) if window is None else (t >= window[0]) & (t <= window[1])
    ax.plot(t[sel], x[sel, drone, 0], lw=1.3, label=f"drone {drone + 1} x")
    ax.plot(t[sel], xd[sel, drone, 0], "--", lw=1.1, label="demand")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("x east [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    return _save(fig, path)


def plot_formation_error(t: FloatArray, x: FloatArray, xd: FloatArray, team: Team, path: Path) -> Path:
    """Relative position error on each graph edge over time, log scale, m."""
    fe = formation_errors(x, xd, team)
    fig, ax = plt.subplots(figsize=(7, 3.8))
    for e, (a, b) in enumerate(team.edges):
        ax.semilogy(t, np.maximum(fe[:, e], 1e-9), lw=1.0, label=f"edge ({a + 1},{b + 1})")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("formation error [m]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title("formation error on the graph's edges")
    return _save(fig, path)


def plot_sweep(
    xs: FloatArray,
    series: dict[str, FloatArray],
    path: Path,
    xlabel: str,
    ylabel: str,
    title: str = "",
    logx: bool = False,
    logy: bool = True,
) -> Path:
    """Lines of one or more figures against a swept parameter."""
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for name, ys in series.items():
        ax.plot(xs, ys, "o-", lw=1.2, ms=4, label=name)
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3, which="both")
    if len(series) > 1:
        ax.legend(fontsize=8)
    ax.set_title(title)
    return _save(fig, path, {"left": 0.13, "right": 0.97, "bottom": 0.13, "top": 0.91})
