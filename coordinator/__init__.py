"""The coordinator process (issue 3): energy sums, switching, Q-learning and tuning, over Zenoh.

Not built yet; the laws it will call live in :mod:`swarm.learning` and :mod:`swarm.policies`.
"""
