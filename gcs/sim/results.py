"""Writing a run's results folder: trajectories (npz and CSV), metrics.json, PNG plots."""

from __future__ import annotations

import csv
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from ..fileio import write_json_atomic
from ..types import FloatArray

if TYPE_CHECKING:  # not imported at run time: the plotting process imports this module early
    from ..team import Team
    from .runs import Run


class Plotter(Protocol):
    """Draws a run's plots elsewhere (:class:`gcs.sim.plot_process.PlotProcess`)."""

    def send(self, args: tuple[Any, ...]) -> bool:
        """Hand over :func:`render_plots`' arguments; False if it cannot take them."""
        ...

    def wait(self) -> bool:
        """Wait until the plots are written; False if they were not."""
        ...


def write_trajectories_csv(run: Run, path: Path) -> None:
    """One row per tick and drone: t, drone, actual and desired position, inputs, saturation."""
    r = run.result
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            ["t_s", "drone", "x", "y", "z", "xd", "yd", "zd", "psi", "theta_d", "phi_d", "dF_d", "r_d", "saturated"]
        )
        K = len(r.u)
        last = np.minimum(np.arange(len(r.t)), K - 1)
        # Python floats, not numpy scalars: formatting them is several times faster
        t, x, xd = r.t.tolist(), r.x[:, :, [0, 3, 6, 8]].tolist(), r.xd[:, :, [0, 3, 6]].tolist()
        u, sat = r.u[last].tolist(), r.saturated[last].any(axis=2).astype(int).tolist()
        row = "%.4f,%d," + "%.6f," * 6 + "%.5f," + "%.6g," * 4 + "%d\r\n"  # csv.writer's own line ends
        f.writelines(
            row % (t[k], i + 1, *x[k][i][:3], *xd[k][i], x[k][i][3], *u[k][i], sat[k][i])
            for k in range(len(t))
            for i in range(len(x[k]))
        )


def sharpest_turn_time(run: Run) -> float | None:
    """Mid time (s) of the path's sharpest turn (largest angle over radius)."""
    from ..planning import mission_path

    turns = mission_path(run.mission).turns()
    if not turns:
        return None
    return max(turns, key=lambda tr: tr.angle / tr.radius).t_mid


def write_run(run: Run, out: Path, plotter: Plotter | None = None) -> dict[str, Path]:
    """Write the results folder of a run; return the files written by name. ``plotter``: a
    process started early (matplotlib imported while the run was computed) that draws the
    plots while this one writes the trajectories; if it fails they are drawn here."""
    out.mkdir(parents=True, exist_ok=True)
    r = run.result
    name = run.mission.spec.name
    plot_args = (r.t, r.x, r.xd, run.mission.team(), name, str(run.figures["strategy"]), sharpest_turn_time(run), out)
    sent = plotter is not None and plotter.send(plot_args)
    files: dict[str, Path] = {}
    files["npz"] = out / "trajectories.npz"
    np.savez_compressed(
        files["npz"], t=r.t, x=r.x, xd=r.xd, u=r.u, saturated=r.saturated, replans=np.array(r.replans, dtype=int)
    )
    files["csv"] = out / "trajectories.csv"
    write_trajectories_csv(run, files["csv"])
    files["metrics"] = out / "metrics.json"
    write_json_atomic(files["metrics"], run.figures)
    if not (sent and plotter is not None and plotter.wait()):
        render_plots(*plot_args)
    files.update(plot_files(out, plot_args[6] is not None))
    return files


def plot_files(out: Path, with_turn: bool = True) -> dict[str, Path]:
    """The plots of a results folder by name."""
    names = {
        "xy": "xy_paths.png",
        "x_full": "drone1_x.png",
        "x_start": "drone1_x_start.png",
        "x_turn": "drone1_x_turn.png",
        "formation": "formation_error.png",
    }
    return {k: out / v for k, v in names.items() if with_turn or k != "x_turn"}


def render_plots(
    t: FloatArray, x: FloatArray, xd: FloatArray, team: Team, name: str, strat: str, turn_t: float | None, out: Path
) -> None:
    """Draw a run's plots into ``out`` (t (K+1,) s; x, xd (K+1, N, 10) ENU; ``turn_t`` the
    sharpest turn's mid time, s, or None)."""
    from . import plots

    files = plot_files(out)
    jobs: list[tuple[str, Path, Callable[[Path], Path]]] = [  # the two slowest first (the child's share)
        ("formation", files["formation"], lambda p: plots.plot_formation_error(t, x, xd, team, p)),
        ("xy", files["xy"], lambda p: plots.plot_xy(x, xd, p, f"{name}: x-y paths, {strat}")),
        ("x_full", files["x_full"], lambda p: plots.plot_drone_x(t, x, xd, p, title="drone 1 x(t): whole mission")),
        (
            "x_start",
            files["x_start"],
            lambda p: plots.plot_drone_x(t, x, xd, p, window=(0.0, min(10.0, t[-1])), title="drone 1 x(t): start"),
        ),
    ]
    if turn_t is not None:
        tm = turn_t
        jobs.append(
            (
                "x_turn",
                files["x_turn"],
                lambda p: plots.plot_drone_x(
                    t, x, xd, p, window=(tm - 4.0, tm + 4.0), title=f"drone 1 x(t): sharpest turn (t = {tm:.1f} s)"
                ),
            )
        )
    _render_two_ways(jobs)


def _render_two_ways(jobs: list[tuple[str, Path, Callable[[Path], Path]]]) -> None:
    """Render the plot jobs, the first two in a forked child process (matplotlib holds the GIL:
    two processes halve the plots' wall time on two cores). If the child fails, its jobs are
    rendered here again (so an error surfaces here); without fork everything runs here."""
    if not hasattr(os, "fork") or len(jobs) < 3:
        for _, path, job in jobs:
            job(path)
        return
    theirs, mine = jobs[:2], jobs[2:]
    pid = os.fork()
    if pid == 0:  # the child: render, report by exit status only
        status = 1
        try:
            for _, path, job in theirs:
                job(path)
            status = 0
        finally:
            os._exit(status)
    try:
        for _, path, job in mine:
            job(path)
    finally:
        _, status = os.waitpid(pid, 0)
    if status != 0:
        for _, path, job in theirs:
            job(path)
