"""A wedge: the team in a V behind a leader who drives to the goal φ — a plough, which the library does not have.

One file is the whole behavior (docs/behaviors.md): ``BEHAVIOR(n, leader_gain)`` makes it for a team of ``n``. It
is a weighted-consensus formation like the library's: its graph and its template (the V at θ = 1) give the edge
weights ``w_ij = (‖x_i - x_j‖² - d_ij²) / d_ij²`` with ``d_ij = θ·δ_ij`` and the energy the switching reads; the
leader's goal term ``k_l (φ - x_l)`` pulls the robot at the V's point to φ, and the rest trail it.

    swarm train --mission box --behavior examples/behaviors/wedge.py --out wedge.policy.json
    swarm up --policy wedge.policy.json          # every process loads its own copy of this file
"""

from __future__ import annotations

import numpy as np

from swarm import graphs
from swarm.behaviors import Behavior

HALF_ANGLE = np.deg2rad(40.0)  # rad: each arm trails this far off the line from the goal back through the point
THETA_MIN = 0.27  # m: robots of one arm stand θ apart, as close as the library lets any formation (theta_min)
DEPTH_MAX = 0.7  # m: the V's depth behind its point at the top of Θ: it fits between a goal and a wall, and converges
# from 100 % of random starts at 5 robots (at 0.9 m, 62 % at the top of Θ; tests/test_user_behaviors.py)


def template(n: int) -> np.ndarray:
    """The V at θ = 1, centred: slot 0 at its point, then one robot a side in turn, each one unit further back."""
    slot = np.arange(n)
    rank = (slot + 1) // 2  # 0 at the point, then 1, 1, 2, 2, ...
    side = np.where(slot % 2 == 1, 1.0, -1.0)
    points = rank * np.exp(1j * (np.pi - side * HALF_ANGLE))
    return points - points.mean()


def wedge(n: int, leader_gain: float) -> Behavior:
    """The wedge for ``n`` robots: a rigid V (every pair an edge, at its distance in the template), led from slot 0."""
    shape = template(n)
    adjacency = graphs.complete(n)
    gain = np.zeros(n)
    gain[0] = leader_gain  # the robot that takes slot 0 when the wedge starts leads it
    arm = n // 2  # robots on the longer arm (ranks 1..n // 2)
    theta_max = max(THETA_MIN, DEPTH_MAX / (arm * np.cos(HALF_ANGLE)))
    return Behavior(
        name="wedge",
        adjacency=adjacency,
        lengths=graphs.edge_lengths(adjacency, shape),
        leader_gain=gain,
        template=shape,
        cyclic=False,
        follows_phi=True,  # its centroid moves with φ
        led=True,  # ... at φ plus the team's offset from its leader
        ordering="led",  # robots take slots by least travel, the one at the point leading
        theta=(THETA_MIN, theta_max),
    )


BEHAVIOR = wedge
