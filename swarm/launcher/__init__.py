"""``swarm up`` and the live view: start a whole swarm, watch it, stop it cleanly."""
