"""``gcs results``: the paper's studies on the paper's mission and the results page
(:mod:`gcs.studies.rebuild`: studies whose cached JSON is fresh are not run again)."""

from __future__ import annotations

from pathlib import Path

import click

from ..mission import load_mission
from .params import ensure_writable_dir
from .pool import WORKERS, mapper


@click.command()
@click.option(
    "--mission", "mission_path", type=click.Path(dir_okay=False), default="missions/paper.yaml", show_default=True
)
@click.option("--out", "out_md", type=click.Path(dir_okay=False), default="docs/results.md", show_default=True)
@click.option("--workers", type=WORKERS, default=None, help="Worker processes (default: all cores).")
@click.option(
    "--cache",
    "cache_dir",
    type=click.Path(file_okay=False),
    default="runs/results",
    show_default=True,
    help="Folder of the studies' CSV/JSON; a study whose JSON there is fresh (same mission, grid and "
    "code) is reused instead of re-run.",
)
@click.option("--fresh", is_flag=True, help="Re-run every study even if the cache is fresh.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
def results(
    mission_path: str, out_md: str, workers: int | None, cache_dir: str, fresh: bool, no_progress: bool
) -> None:
    """Run the paper's studies on the paper's mission (grids sized for a few minutes on
    two cores) and write the results page: our numbers beside the paper's, the
    figures (under <out's folder>/img/) and one line per conclusion of the paper."""
    m = load_mission(mission_path)
    cache = ensure_writable_dir(cache_dir, "--cache")
    ensure_writable_dir(Path(out_md).parent, "--out")
    from ..studies.rebuild import build_results_page

    done = build_results_page(
        m,
        Path(out_md),
        cache,
        mapper(workers, not no_progress, "results"),
        fresh=fresh,
        workers=workers,
        log=lambda line: click.echo(line, err=True),
    )
    click.echo(
        f"wrote {done.out} and {done.out.parent / 'img'}/ in {done.elapsed_s:.1f} s "
        f"({done.count('run')} studies run, {done.count('cache')} from {cache}/)"
    )
