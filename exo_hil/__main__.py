"""``python -m exo_hil`` runs the command line."""

from exo_hil.cli.main import main

main()
