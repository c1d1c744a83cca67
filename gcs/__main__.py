"""``python -m gcs`` runs the command line."""

from .cli import main

main()
