"""The world process (issue 3): unicycle kinematics, target or box, sensing, over Zenoh.

Not built yet; the laws it will call live in :mod:`swarm.robot` and :mod:`swarm.missions`.
"""
