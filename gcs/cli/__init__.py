"""The ``gcs`` command line: :mod:`gcs.cli.main` assembles the commands, one thin module
per command (click options and calls only; the library raises typed errors and the
commands turn them into click errors).

Nothing here is imported at package import, so ``python -m gcs.cli.mock`` (the mock
processes) loads only what the mock command needs.
"""
