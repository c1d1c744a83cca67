"""``gcs study``: one of the paper's studies from the command line.

A study writes ``<name>.csv``, ``<name>.json`` and its PNG figures into its folder
(default ``runs/study-<name>``) and prints its table. Runs go through a process
pool (all cores by default, ``--workers N``), or with ``--scheduler ADDRESS`` through
a Dask distributed cluster (:mod:`gcs.studies.executors`), with a progress bar on stderr.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import click

from ..mission import load_mission
from ..studies.files import source_fingerprint, study_fingerprint, write_study
from ..studies.select import StudyValueError, build_study, check_study_values, study_name
from .params import ensure_writable_dir
from .pool import WORKERS, executor, mapper, scheduler_options

if TYPE_CHECKING:
    from ..sim.simulate import PlantKind


def _floats(text: str | None, option: str = "--values") -> list[float] | None:
    if not text:
        return None
    try:
        vals = [float(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError:
        raise click.BadParameter(f"expected comma-separated numbers, got {text!r}", param_hint=option) from None
    if not vals:
        raise click.BadParameter(f"expected comma-separated numbers, got {text!r}", param_hint=option)
    if len(vals) > 1000:
        raise click.BadParameter(f"at most 1000 values, got {len(vals)}", param_hint=option)
    bad = [v for v in vals if not math.isfinite(v)]
    if bad:
        raise click.BadParameter(f"{bad[0]!r} is not a finite number", param_hint=option)
    return vals


@click.command()
@click.argument("name", metavar="leader|alpha|R|Ts|compare")
@click.argument("mission", type=click.Path(dir_okay=False))
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Output folder (default: runs/study-<name>).",
)
@click.option("--workers", type=WORKERS, default=None, help="Worker processes (default: all cores).")
@click.option(
    "--plant",
    type=click.Choice(["linear", "nonlinear"]),
    default=None,
    help="Plant of every run (default linear; for Ts the default flies both series).",
)
@click.option(
    "--values",
    default=None,
    help="Comma-separated grid: leaders, leader alphas, R values or Ts values (default: the study's).",
)
@click.option("--nonlinear-values", default=None, help="Ts study: the nonlinear series' Ts grid (default: --values).")
@click.option("--no-table-vi", is_flag=True, help="R study: skip the paper's Table VI points.")
@scheduler_options
@click.option("--no-progress", is_flag=True, help="No progress bar.")
def study(
    name: str,
    mission: str,
    out_dir: str | None,
    workers: int | None,
    plant: PlantKind | None,
    values: str | None,
    nonlinear_values: str | None,
    no_table_vi: bool,
    scheduler: str | None,
    scheduler_timeout: float,
    no_progress: bool,
) -> None:
    """Run one of the paper's studies on MISSION: leader (Table V), alpha (Fig. 6),
    R (Fig. 9 / Table VI), Ts (Fig. 11) or compare (cooperative vs Nash vs lqr).
    Writes a CSV, a JSON and PNGs, and prints the table."""
    try:
        name = study_name(name)
    except StudyValueError as err:
        raise click.BadParameter(str(err)) from None
    m = load_mission(mission)
    vals, nl_vals = _floats(values), _floats(nonlinear_values, "--nonlinear-values")
    for option, grid in (("--values", vals), ("--nonlinear-values", nl_vals)):
        try:
            check_study_values(name, m, grid)
        except StudyValueError as err:
            raise click.BadParameter(str(err), param_hint=option) from None
    from ..studies.paper import format_rows, run_study

    s = build_study(name, m, plant, vals, nl_vals, table_vi=not no_table_vi)
    with executor(scheduler, workers, scheduler_timeout) as ex:
        out = ensure_writable_dir(out_dir or f"runs/study-{name}")  # once the scheduler answered
        t0 = time.perf_counter()
        table = run_study(s, mapper(workers, not no_progress, f"study {name}", ex))
        elapsed = time.perf_counter() - t0
    meta = {"elapsed_s": elapsed, "fingerprint": study_fingerprint(s, source_fingerprint())}
    files = write_study(table, m, out, meta)
    click.echo(f"{table.title} -- mission {m.spec.name}")
    for note in table.notes:
        click.echo(f"  ({note})")
    click.echo(format_rows(table.columns, table.rows))
    click.echo(
        f"{len(table.rows)} rows in {elapsed:.1f} s; results in {out}/ ({', '.join(p.name for p in files.values())})"
    )
