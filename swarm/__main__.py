"""``python -m swarm`` is ``fdo`` (how the launcher starts fresh node processes)."""

from swarm.cli import main

main()
