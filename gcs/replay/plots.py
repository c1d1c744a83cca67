"""The replay report's drawings (PNG, matplotlib's Agg backend), each a function of arrays
and the file (last) so that a plotting process (:mod:`gcs.replay.plotting`) can be handed
it; :func:`gcs.replay.report.plot_jobs` lists them with their arrays. Times in s from the
mission start, positions in the mission ENU frame, m. matplotlib is imported by the first
drawing (:mod:`gcs.sim.plots`: the Agg backend), so that listing the jobs does not."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .rerun import RerunResult

__all__ = ["drone_x", "formation", "replans", "rerun", "saturation", "xy"]


def _plt() -> Any:
    """matplotlib.pyplot on the Agg backend (which :mod:`gcs.sim.plots` selects)."""
    from ..sim import plots as sim_plots

    return sim_plots.plt


def saturation(
    t: np.ndarray, tilt: np.ndarray, thr: np.ndarray, limits: tuple[float, float, float], path: Path
) -> Path:
    """Per drone: largest |roll|, |pitch| (deg, (K, N)) against the tilt limit, and thrust
    (K, N) against its bounds; ``limits`` (tilt limit deg, thrust max, thrust min)."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for i in range(tilt.shape[1]):
        a1.plot(t, tilt[:, i], lw=0.8, label=f"drone {i + 1}")
        a2.plot(t, thr[:, i], lw=0.8)
    a1.axhline(limits[0], color="k", ls="--", lw=0.8, label="limit")
    a2.axhline(limits[1], color="k", ls="--", lw=0.8)
    a2.axhline(limits[2], color="k", ls="--", lw=0.8)
    a1.set_ylabel("max |roll|, |pitch| [deg]")
    a2.set_ylabel("thrust [0..1]")
    a2.set_xlabel("t [s]")
    a1.legend(fontsize=7, ncol=3, loc="upper right")  # (the default "best" searched 10 long lines)
    a1.grid(alpha=0.3)
    a2.grid(alpha=0.3)
    a1.set_title("logged commands against the protection")
    fig.subplots_adjust(left=0.09, right=0.98, top=0.94, bottom=0.09, hspace=0.12)  # (tight_layout drew it twice)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def xy(x: np.ndarray, xd: np.ndarray, title: str, path: Path) -> Path:
    """All drones' x-y paths against the desired ones (:func:`gcs.sim.plots.plot_xy`)."""
    from ..sim import plots as sim_plots

    return sim_plots.plot_xy(x, xd, path, title)


def drone_x(
    t: np.ndarray, x: np.ndarray, xd: np.ndarray, window: tuple[float, float] | None, title: str, path: Path
) -> Path:
    """Drone 1's x(t) against the demand, over a time ``window`` (s) or all (:func:`gcs.sim.plots.plot_drone_x`)."""
    from ..sim import plots as sim_plots

    return sim_plots.plot_drone_x(t, x, xd, path, window=window, title=title)


def formation(t: np.ndarray, x: np.ndarray, xd: np.ndarray, team: Any, path: Path) -> Path:
    """The formation error on the graph's edges (:func:`gcs.sim.plots.plot_formation_error`)."""
    from ..sim import plots as sim_plots

    return sim_plots.plot_formation_error(t, x, xd, team, path)


def replans(events: list[dict], h: float, path: Path) -> Path:
    """Compute time of each re-plan against its switch time; late ones in red."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    t = [e["switch_tick"] * h for e in events]
    c = [e["compute_ms"] for e in events]
    col = ["tab:red" if e.get("late") else "tab:blue" for e in events]
    ax.bar(t, c, width=max(h * 20, 0.1), color=col)
    ax.set_xlabel("switch time [s]")
    ax.set_ylabel("compute [ms]")
    ax.set_title("semi-open re-plans (red: late)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def rerun(rr: RerunResult, path: Path, drone: int = 0) -> Path:
    """Logged and re-run roll, pitch and thrust of one drone."""
    plt = _plt()
    fig, axs = plt.subplots(4, 1, figsize=(8, 7.5), sharex=True)
    for ax, j, name in zip(axs, (0, 1, 3), ("roll [rad]", "pitch [rad]", "thrust"), strict=False):
        ax.plot(rr.t, rr.logged[:, drone, j], lw=1.2, label="logged")
        ax.plot(rr.t, rr.rerun[:, drone, j], "--", lw=1.0, label="re-run")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
        axs[3].semilogy(
            rr.t,
            np.maximum(np.abs(rr.rerun[:, drone, j] - rr.logged[:, drone, j]), 1e-9),
            lw=0.8,
            label=name.split()[0],
        )
    axs[3].set_ylabel("|re-run - logged|")
    axs[3].grid(alpha=0.3, which="both")
    axs[3].legend(fontsize=7)
    axs[0].legend(fontsize=8)
    axs[0].set_title(
        f"drone {drone + 1}: logged vs re-run commands ({rr.parameters['strategy']}, Ts {rr.parameters['Ts_s']:g} s)"
    )
    axs[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
