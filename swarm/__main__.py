"""``python -m swarm``: the ``swarm`` command (how ``swarm up`` starts its children)."""

from swarm.cli import main

main()
