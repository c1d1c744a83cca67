"""The ``gcs`` command line. Each subcommand lives in its own module; this one only
assembles them and turns :class:`gcs.errors.GcsError` into a clear message and exit 2."""

from __future__ import annotations

import gc
import importlib
import sys

import click

from .. import __version__
from ..errors import GcsError

COMMANDS = ("bench", "fly", "identify", "mock", "replay", "results", "sim", "study", "sweep", "tune")
"""The subcommands: each is the click command of the same name in the module of that name."""


class _Commands(click.Group):
    """A group whose subcommands are imported when one is used: ``gcs sim`` imports neither
    the station nor the replay (a third of a second off every command)."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in COMMANDS:
            return None
        if cmd_name not in self.commands:
            self.add_command(getattr(importlib.import_module(f".{cmd_name}", __package__), cmd_name))
        return self.commands[cmd_name]


@click.group(cls=_Commands, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="gcs")
def cli() -> None:
    """Fly a team of drones in formation with cooperative differential-game control."""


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
    finally:
        # The command is over. One collection finalizes its cyclic garbage (a file left to
        # the collector is flushed and closed); then the heap is frozen, so that shutdown's
        # repeated full collections of it (numba, scipy, pymavlink: ~150 000 objects) are
        # skipped: a dry-run flight's exit 2.6-3.4 s -> 0.65-1.0 s at load 10 on 2 cores.
        gc.collect()
        gc.freeze()
