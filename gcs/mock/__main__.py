"""``python -m gcs.mock``: the same command as ``gcs mock``."""

from __future__ import annotations

import sys

import click

from ..cli_mock import mock
from ..errors import GcsError


def main() -> None:
    """Run the ``mock`` command; usage errors exit as click decides, a :class:`GcsError` exits 2."""
    try:
        mock.main(prog_name="python -m gcs.mock", standalone_mode=False)
    except click.ClickException as err:
        err.show()
        sys.exit(err.exit_code)
    except click.exceptions.Abort:
        sys.exit(130)
    except GcsError as err:
        click.echo(f"gcs mock: error: {err}", err=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
