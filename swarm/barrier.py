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

Pairs come in as ``diff = x_j - x_i`` and ``dist2 = ‖x_j - x_i‖²`` shaped
``(..., K, R)``: the sensed robots ``j`` on axis -2, the robots computed ``i`` on
axis -1 (reducing over a short non-innermost axis is several times faster in
numpy than over the innermost one). A robot's own slot has ``dist2 = 0`` and is
ignored.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.config import Table, section_spec
from swarm.robot import Arena, xy_view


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


def pair_weights(dist2: np.ndarray, sensed: np.ndarray | bool, barrier: BarrierSpec) -> np.ndarray:
    """``1/‖c_i - c_j‖`` for each sensed robot within range, 0 for the rest (and oneself)."""
    near = within_range(dist2, barrier)
    if sensed is not True:
        near &= sensed
    inv = np.zeros(dist2.shape)
    np.divide(1.0, np.sqrt(dist2), out=inv, where=near)
    return inv


def _dot(diff: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``Re(conj(diff)·w)`` with ``w`` ``(..., R)`` broadcast over axis -2, in float operations."""
    return diff.real * w.real[..., None, :] + diff.imag * w.imag[..., None, :]


def steer(
    u: np.ndarray,
    centre: np.ndarray,
    diff: np.ndarray,
    dist2: np.ndarray,
    inv_dist: np.ndarray | None,
    arena: Arena,
    radius: float,
    barrier: BarrierSpec,
) -> np.ndarray:
    """Commands moved toward the barrier QP's solution (stage 1).

    Each pass removes, at once, the part of the command that breaks each pairwise
    constraint ``n·u ≥ c`` (``n`` the unit normal away from the neighbour) and
    turns as much of it to the right; then the part that runs into a wall, so a
    robot pressed against a wall slides along it. ``inv_dist`` is
    :func:`pair_weights` (robots it zeroes drop out), or None when no pair can bind.
    """
    low, high = _wall_room(centre, arena, radius, barrier)
    if inv_dist is not None:
        # With n = -diff/‖diff‖: n·u ≥ c  ⇔  (g + diff·u)/‖diff‖ ≤ 0, g = -γ h / 4.
        slack = (-0.25 * barrier.gain) * (dist2 - barrier.safety_distance**2)
        inv_dist2 = inv_dist * inv_dist
    turn = -(1.0 - 1j * barrier.right_hand)  # veer right: two robots meeting head-on pass instead of stopping
    for _ in range(barrier.steering_passes):  # a fixed handful of passes, each over all robots at once
        if inv_dist is not None:
            short = np.maximum(slack + _dot(diff, u), 0.0) * inv_dist2  # shortfall / ‖diff‖, per unit of diff
            u = u + turn * np.add.reduce(short * diff, axis=-2)
        # Per axis: -γ_w·(c - lo) ≤ u ≤ γ_w·(hi - c).
        u = np.minimum(np.maximum(u.real, low.real), high.real) + 1j * np.minimum(
            np.maximum(u.imag, low.imag), high.imag
        )
    return u


def _wall_room(centre: np.ndarray, arena: Arena, radius: float, barrier: BarrierSpec) -> tuple[np.ndarray, np.ndarray]:
    """Per axis, the most a centre may move toward the low and the high walls: ``γ_w`` × clearance."""
    low = -barrier.wall_gain * (centre - complex(arena.x_min + radius, arena.y_min + radius))
    high = barrier.wall_gain * (complex(arena.x_max - radius, arena.y_max - radius) - centre)
    return low, high


def pair_speed_bounds(
    head: np.ndarray, diff: np.ndarray, dist2: np.ndarray, inv_dist: np.ndarray, barrier: BarrierSpec
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds on the forward speed from the sensed robots (``inv_dist`` says which count)."""
    # Pairs: a·v ≥ b with a = 2 (c_i - c_j)·e^{iψ} and b = -γ h / 2 ≤ 0 (h ≥ 0 while safe).
    # With t = a / |b|, a > 0 bounds v below by b/a = -1/t and a < 0 above by -1/t = 1/|t|:
    # the tightest bounds come from the largest and the smallest t, two reductions.
    # (A pair at or inside the safety distance counts as h = 0⁺: v may not close it at all.)
    counted = inv_dist > 0.0
    t = _dot(diff, head) * (counted * (-4.0 / barrier.gain) / np.maximum(dist2 - barrier.safety_distance**2, 1e-300))
    lo = -1.0 / np.maximum(np.maximum.reduce(t, axis=-2), 1e-300)
    hi = 1.0 / np.maximum(-np.minimum.reduce(t, axis=-2), 1e-300)
    return lo, hi


def wall_speed_bounds(
    centre: np.ndarray, head: np.ndarray, arena: Arena, radius: float, barrier: BarrierSpec
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds on the forward speed from the walls: the wall ahead caps v, the one behind bounds it below."""
    c, h = xy_view(centre), xy_view(head)  # float views (..., N, 2): both axes in one go
    # A centre at or past its margin (a real-time robot's radius is inflated by how far it may have moved) counts
    # as clearance 0⁺, as a pair inside the safety distance does: v may not close it, and is never pushed. With
    # a negative clearance a heading square to the wall (rate ~∞) would demand full speed along it.
    ahead = np.maximum(np.array([arena.x_max - radius, arena.y_max - radius]) - c, 0.0)
    behind = np.maximum(c - np.array([arena.x_min + radius, arena.y_min + radius]), 0.0)
    forward = h > 0.0
    # A heading square to an axis meets neither of its walls: dividing by ~0 gives ~∞.
    rate = barrier.wall_gain / np.maximum(np.abs(h), 1e-300)
    upper = rate * np.where(forward, ahead, behind)
    lower = -rate * np.where(forward, behind, ahead)
    return np.maximum(lower[..., 0], lower[..., 1]), np.minimum(upper[..., 0], upper[..., 1])


def safe_speed_interval(
    centre: np.ndarray,
    head: np.ndarray,
    diff: np.ndarray,
    dist2: np.ndarray,
    inv_dist: np.ndarray | None,
    arena: Arena,
    radius: float,
    barrier: BarrierSpec,
) -> tuple[np.ndarray, np.ndarray]:
    """Interval ``[lo, hi]`` of forward speeds that keeps each robot's centre safe (stage 2).

    ``diff``/``dist2`` relate the robots' centres to the sensed centres, ``inv_dist``
    (:func:`pair_weights`) says which of them count, or is None when none can bind.
    """
    lo, hi = wall_speed_bounds(centre, head, arena, radius, barrier)
    if inv_dist is not None:
        pair_lo, pair_hi = pair_speed_bounds(head, diff, dist2, inv_dist, barrier)
        lo, hi = np.maximum(lo, pair_lo), np.minimum(hi, pair_hi)
    return lo, hi


def binding_distance(barrier: BarrierSpec, speed: float) -> float:
    """Distance beyond which no pair constraint can bind a command of at most ``speed``.

    Steering and the speed clip are both silent for a pair when ``γ h / 4 ≥ d·speed``,
    i.e. past the positive root of ``γ d² - 4 speed·d - γ D_s² = 0``.
    """
    g, s, ds = barrier.gain, speed, barrier.safety_distance
    return (4.0 * s + np.sqrt(16.0 * s * s + 4.0 * g * g * ds * ds)) / (2.0 * g)


def near_walls(centre: np.ndarray, arena: Arena, margin: float) -> np.ndarray:
    """Which teams ``(..., N) -> (...)`` have a centre within ``margin`` of a wall."""
    # Distance outside the shrunk rectangle along the worse axis, > 0 when too near a wall.
    middle = complex(arena.x_min + arena.x_max, arena.y_min + arena.y_max) / 2.0
    half = complex(arena.x_max - arena.x_min, arena.y_max - arena.y_min) / 2.0 - complex(margin, margin)
    off = np.abs(xy_view(centre - middle)) - (half.real, half.imag)
    return np.maximum.reduce(off.reshape(off.shape[:-2] + (-1,)), axis=-1) > 0.0


def filter_speed(v: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The speed nearest ``v`` inside ``[lo, hi]`` (the exact QP's solution)."""
    return np.minimum(np.maximum(v, lo), hi)


def min_separation(centres: np.ndarray) -> np.ndarray:
    """Smallest centre-to-centre distance of each team ``(..., N) -> (...)``."""
    _, dist2 = relative(centres, centres[..., :, None])
    n = centres.shape[-1]
    return np.sqrt(closest2(dist2, np.where(np.eye(n, dtype=bool), np.inf, 0.0)))


def closest2(dist2: np.ndarray, off_diagonal: np.ndarray) -> np.ndarray:
    """Smallest squared distance of each team from its ``(..., N, N)`` squared distances."""
    flat = (dist2 + off_diagonal).reshape(dist2.shape[:-2] + (-1,))
    return np.minimum.reduce(flat, axis=-1)
