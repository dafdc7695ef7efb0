"""The robot process (issue 3): neighbour states in, wheel command out, over Zenoh.

Not built yet; the laws it will call live in :mod:`swarm.model`.
"""
