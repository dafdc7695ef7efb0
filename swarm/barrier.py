"""Decentralized control barrier certificates: robots keep apart and inside the arena.

Two stages, each robot using only its own state and the robots it senses:

1. **Steering** (on the single-integrator command): the barrier QP
   ``min ‖u - û‖² s.t. ḣ_ij ≥ -γ h_ij``, ``h_ij = ‖c_i - c_j‖² - D_s²`` (each robot
   taking half of each pairwise constraint, as if its centre moved with ``u``),
   solved approximately by projection passes, with the removed part turned to the
   right. Its job is to slide the command *around* a neighbour, which a speed limit
   alone cannot do: without it robots meeting head-on stop for good.
2. **Guarantee** (on the robot's forward speed, at the centres): under the
   near-identity map a centre moves along its heading with speed ``v``, so every
   centre constraint ``ḣ ≥ -γ h`` is linear in ``v`` alone and the exact QP is a
   clip of ``v`` to an interval. Forward Euler moves a centre exactly along its
   heading, so ``h`` at the next step is at least ``(1 - γ dt) h``: with
   ``γ dt ≤ 1`` no step breaks the safety distance. The interval holds ``v = 0``
   while ``h ≥ 0``, and wheel clipping only moves ``v`` toward zero, so the limits
   applied afterwards keep it safe.

The two stages are compiled, with the rest of a robot's speeds, in
:func:`swarm.kernels.unicycle_speeds`; this module keeps the barrier's figures and
pair geometry. Pairs come in as ``diff = x_j - x_i`` and ``dist2 = ‖x_j - x_i‖²``
shaped ``(..., K, R)``: the sensed robots ``j`` on axis -2, the robots computed
``i`` on axis -1. A robot's own slot has ``dist2 = 0`` and is ignored.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.config import Table, section_spec


@dataclass(frozen=True)
class BarrierSpec:
    """Collision-avoidance figures (``[barrier]`` of the robot file)."""

    safety_distance: float
    gain: float
    wall_gain: float
    sensing_range: float
    start_separation: float
    steering_passes: int
    right_hand: float

    @classmethod
    def from_config(cls, table: Table) -> BarrierSpec:
        return section_spec(cls, table, "barrier")


def relative(x_self: np.ndarray, x_team: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``diff = x_j - x_i`` and ``‖diff‖²`` of robots ``x_self (..., R)`` against ``x_team (..., K, 1)``.

    The engine passes the whole team both ways, ``relative(x, x[..., :, None])``,
    giving ``(..., N, N)`` with ``j`` on axis -2; one robot passes ``x_self`` of
    shape ``(1,)`` and its neighbours as ``(K, 1)``.
    """
    diff = x_team - x_self[..., None, :]
    return diff, diff.real * diff.real + diff.imag * diff.imag


def within_range(dist2: np.ndarray, barrier: BarrierSpec) -> np.ndarray:
    """Which robots sense which: the others whose centres lie within the sensing range (squared distances in)."""
    return (dist2 > 0.0) & (dist2 < barrier.sensing_range**2)


def binding_distance(barrier: BarrierSpec, speed: float) -> float:
    """Distance beyond which no pair constraint can bind a command of at most ``speed``.

    Steering and the speed clip are both silent for a pair when ``γ h / 4 ≥ d·speed``,
    i.e. past the positive root of ``γ d² - 4 speed·d - γ D_s² = 0``.
    """
    g, s, ds = barrier.gain, speed, barrier.safety_distance
    return (4.0 * s + np.sqrt(16.0 * s * s + 4.0 * g * g * ds * ds)) / (2.0 * g)


def min_separation(centres: np.ndarray) -> np.ndarray:
    """Smallest centre-to-centre distance of each team ``(..., N) -> (...)``."""
    _, dist2 = relative(centres, centres[..., :, None])
    n = centres.shape[-1]
    return np.sqrt(closest2(dist2, np.where(np.eye(n, dtype=bool), np.inf, 0.0)))


def closest2(dist2: np.ndarray, off_diagonal: np.ndarray) -> np.ndarray:
    """Smallest squared distance of each team from its ``(..., N, N)`` squared distances."""
    flat = (dist2 + off_diagonal).reshape(dist2.shape[:-2] + (-1,))
    return np.minimum.reduce(flat, axis=-1)
