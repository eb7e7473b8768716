"""``python -m colonverify`` runs the command line."""

from colonverify.cli import main

main()
