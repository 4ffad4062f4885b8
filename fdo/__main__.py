"""``python -m fdo`` is ``fdo`` (how the launcher starts fresh node processes)."""

from fdo.cli.app import main

main()
