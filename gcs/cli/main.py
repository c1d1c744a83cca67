"""The ``gcs`` command line. Each subcommand lives in its own module; this one only
assembles them and turns :class:`gcs.errors.GcsError` into a clear message and exit 2."""

from __future__ import annotations

import sys

import click

from .. import __version__
from ..errors import GcsError


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="gcs")
def cli() -> None:
    """Fly a team of drones in formation with cooperative differential-game control."""


def _register() -> None:
    from .fly import fly
    from .mock import mock
    from .replay import replay
    from .sim import sim

    cli.add_command(sim)
    from .results import results
    from .study import study
    from .sweep import sweep
    from .tune import tune

    cli.add_command(study)
    cli.add_command(tune)
    cli.add_command(sweep)
    cli.add_command(results)
    cli.add_command(fly)
    cli.add_command(mock)
    cli.add_command(replay)
    from .bench import bench

    cli.add_command(bench)
    from .identify import identify

    cli.add_command(identify)


_register()


def main() -> None:
    """Console-script entry point."""
    try:
        cli.main(standalone_mode=False)
    except GcsError as err:
        click.echo(f"gcs: error: {err}", err=True)
        sys.exit(2)
    except click.exceptions.Abort:
        click.echo("gcs: aborted", err=True)
        sys.exit(130)
    except click.ClickException as err:
        err.show()
        sys.exit(err.exit_code)
