"""The ``swarm`` command's commands, by job: the engine's (:mod:`.offline`), the processes' (:mod:`.processes`),
a whole swarm's (:mod:`.up`); what they share (:mod:`.common`, :mod:`.plan`). ``swarm.cli`` assembles them."""
