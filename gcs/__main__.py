"""``python -m gcs`` runs the command line."""

from .cli.main import main

main()
