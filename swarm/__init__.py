"""swarm: learn which coordinated behavior a robot team should run next.

The pure core of the project (behaviors, energies, barrier certificates,
unicycle kinematics, missions, the learner, the batched engine). Nothing here
knows about Zenoh, processes or terminals.
"""

__version__ = "0.1.0"
