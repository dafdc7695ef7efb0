"""Algorithm 1's learner: ε-greedy Q-learning over behaviors, online tuning of (θ, φ).

The Q-table ``Q ∈ R^{|S|×M}`` scores behavior ``m`` in environment state ``s`` (with learned switching times,
``Q ∈ R^{|S|×MK}``: behavior ``m`` run until its energy falls below ``ε_m`` times the ``k``-th of K scales).
At each switching time a behavior is chosen ε-greedily on ``Q(s, ·)``; when its
interval ends ``Q(s, m) ← Q(s, m) + α (r + γ max_j Q(s', j) - Q(s, m))``, with the
max taken as 0 when the episode ended. While behavior ``m`` runs, projected
gradient descent moves its ``(θ_m, φ_m)`` on the mission's tuning cost.

Decentralized (the paper's first future direction; ours, after QD-learning, Kar et al. 2013): each robot ``i``
keeps its own table ``Q_i``. At each switching time every robot proposes its greedy behavior and the team runs
the plurality of the proposals (ties: the lowest column), or, with probability ε, a column drawn at random from the
episode's shared generator. When the interval ends every robot, at once, mixes its table with its learning
neighbours' (consensus) and adds its own temporal-difference step (innovation):
``Q_i ← Σ_j W_ij Q_j``, then ``Q_i(s, a) += α (r + γ max_b Q_i(s', b) - Q_i(s, a))`` with ``Q_i`` before the mix,
``W`` the Metropolis weights of the robots' ring (:func:`learning_ring`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm import kernels
from swarm.behaviors import Library, equilibrium_centroid
from swarm.config import Table, section_spec
from swarm.missions import TuningTarget


@dataclass(frozen=True)
class LearningSpec:
    """Learning constants (``[learning]`` of a mission file)."""

    episodes: int
    actors: int
    alpha: float
    alpha_end: float
    gamma: float
    epsilon_start: float
    epsilon_end: float
    q_init_low: float
    q_init_high: float
    table_spread: float  # decentralized: how far apart the robots' own tables start
    switch_scales: tuple[float, ...]  # ε × each: the switching rules an action may pair with its behavior

    @classmethod
    def from_config(cls, table: Table) -> LearningSpec:
        return section_spec(cls, table, "learning")


def exploration_rate(episode: int | np.ndarray, episodes: int, start: float, end: float) -> np.ndarray:
    """ε (or α) of a training episode: exponential decay from ``start`` (first) to ``end`` (last)."""
    if episodes <= 1 or start == 0.0:
        return np.full(np.shape(episode), start)
    if end <= 0.0:
        end = 1e-12  # exponential decay never reaches zero; land just above it
    frac = np.clip(np.asarray(episode, dtype=float) / (episodes - 1), 0.0, 1.0)
    # Python's power (libm's), not numpy's: numpy's AVX-512 power differs in the last bit on some machines, and a
    # learning rate a bit off makes another Q-table; this way training makes the same table on every x86 CPU.
    ratio = end / start
    return np.array([start * ratio**f for f in frac.ravel().tolist()], dtype=float).reshape(frac.shape)


def schedules(spec: LearningSpec, episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """ε and α of each of a run's ``episodes`` episodes: both decay exponentially from their start to their end
    (early updates move fast, late ones average out the noise)."""
    k = np.arange(episodes)
    return (
        exploration_rate(k, episodes, spec.epsilon_start, spec.epsilon_end),
        exploration_rate(k, episodes, spec.alpha, spec.alpha_end),
    )


def initial_q(n_states: int, n_behaviors: int, spec: LearningSpec, rng: np.random.Generator) -> np.ndarray:
    """A new Q-table, ``Q(s, m) ~ U(q_init_low, q_init_high)``."""
    return rng.uniform(spec.q_init_low, spec.q_init_high, size=(n_states, n_behaviors))


def greedy(q_row: np.ndarray, rng: np.random.Generator) -> int:
    """The best behavior of a Q row, ties broken at random."""
    best = np.flatnonzero(q_row == q_row.max())
    return int(best[0] if best.size == 1 else rng.choice(best))


def action_of(a: int, scales: tuple[float, ...]) -> tuple[int, float]:
    """Column ``a`` of a Q-table over behaviors × switching rules (behavior-major): its behavior, and the scale of
    that behavior's ε it switches at (learned switching times, issue 31; ``scales`` ``(1.0,)``: the paper's rule,
    and the columns are the behaviors)."""
    m, k = divmod(a, len(scales))
    return m, scales[k]


def epsilon_greedy(q_row: np.ndarray, epsilon: float, rng: np.random.Generator) -> int:
    """With probability ε a uniformly random behavior, else the greedy one."""
    if rng.random() < epsilon:
        return int(rng.integers(q_row.size))
    return greedy(q_row, rng)


def q_update(
    q: np.ndarray, s: int, m: int, reward: float, s_next: int, terminal: bool, alpha: float, gamma: float
) -> None:
    """One Q-learning update of ``q`` in place."""
    future = 0.0 if terminal else float(q[s_next].max())
    q[s, m] += alpha * (reward + gamma * future - q[s, m])


def learning_ring(robots: list[int]) -> dict[int, tuple[int, ...]]:
    """Each robot's learning neighbours: the nearest robots before and after it in the ring of ``robots`` (ascending
    ids; a robot lost is left out, and the ring closes over it), none for a robot alone."""
    ids = sorted(robots)
    if len(ids) < 2:
        return {i: () for i in ids}
    ring = {i: tuple(sorted({ids[k - 1], ids[(k + 1) % len(ids)]})) for k, i in enumerate(ids)}
    return ring


def mixing_weights(ring: dict[int, tuple[int, ...]]) -> dict[int, tuple[tuple[int, float], ...]]:
    """The consensus weights of each robot over itself and its neighbours, in ascending ids: Metropolis weights
    ``W_ij = 1 / (1 + max(d_i, d_j))`` for a neighbour, ``W_ii = 1 - Σ_j W_ij`` (symmetric, rows summing to 1, so the
    team's mean table is kept by a mix and every disagreement shrinks on a connected ring)."""
    weights: dict[int, tuple[tuple[int, float], ...]] = {}
    for i, near in ring.items():
        w = {j: 1.0 / (1.0 + max(len(near), len(ring[j]))) for j in near}
        w[i] = 1.0 - sum(w[j] for j in near)
        weights[i] = tuple(sorted(w.items()))
    return weights


def qd_update(
    tables: dict[int, np.ndarray],
    weights: tuple[tuple[int, float], ...],
    own: int,
    s: int,
    a: int,
    reward: float,
    s_next: int,
    terminal: bool,
    alpha: float,
    gamma: float,
) -> np.ndarray:
    """Robot ``own``'s next table: the weighted mix of the ``tables`` it holds (its own and its neighbours', before
    anyone's update), summed in ascending ids, then its own temporal-difference step at ``(s, a)`` (see the module
    docstring). The same arithmetic in the engine and in a robot process."""
    mine = tables[own]
    mixed = np.zeros_like(mine)
    for j, w in weights:
        mixed += w * tables[j]
    future = 0.0 if terminal else float(mine[s_next].max())
    mixed[s, a] += alpha * (reward + gamma * future - mine[s, a])
    return mixed


def table_of(rows: list[list[float]], shape: tuple[int, ...]) -> np.ndarray | None:
    """A table a message carries, as an array, if it has ``shape`` (states × columns); None if not."""
    if len(rows) != shape[0] or any(len(row) != shape[1] for row in rows):
        return None
    return np.asarray(rows, dtype=float)


def proposal(q_row: np.ndarray) -> int:
    """A robot's proposal: the best column of its Q row, ties to the lowest (every robot breaks them alike)."""
    return int(np.argmax(q_row))


def vote(proposals: list[int]) -> int:
    """The team's choice: the column most robots propose, ties to the lowest."""
    counts: dict[int, int] = {}
    for a in proposals:
        counts[a] = counts.get(a, 0) + 1
    most = max(counts.values())
    return min(a for a, c in counts.items() if c == most)


def voted_choice(q: np.ndarray, s: int, epsilon: float, rng: np.random.Generator) -> int:
    """The column a team of tables ``q`` ``(R, S, A)`` runs from state ``s``: with probability ε one drawn from the
    episode's shared generator, else the vote of the robots' proposals."""
    if rng.random() < epsilon:
        return int(rng.integers(q.shape[2]))
    return vote([proposal(q[r, s]) for r in range(q.shape[0])])


def disagreement(q: np.ndarray) -> float:
    """The robots' largest disagreement: the widest spread of one entry over the tables ``(R, S, A)``, as a share
    of the range of their mean table (0: every robot holds the same table)."""
    spread = float((q.max(axis=0) - q.min(axis=0)).max())
    mean = q.mean(axis=0)
    scale = float(mean.max() - mean.min())
    return spread / scale if scale > 0.0 else spread


def tuning_cost(
    library: Library,
    behavior: np.ndarray,
    theta: np.ndarray,
    phi: np.ndarray,
    x: np.ndarray,
    leader: np.ndarray,
    target: TuningTarget,
) -> np.ndarray:
    """The mission's tuning cost ``C_t`` at ``(θ, φ)`` for each episode (see :class:`TuningTarget`); ``leader``
    ``(B,)`` is the column of ``x`` that leads a led behavior."""
    centroid = equilibrium_centroid(library, behavior, x, phi, leader)
    miss = centroid + target.offset - target.centroid
    spread = library.spreads[behavior] * theta - target.spread
    return 0.5 * (
        target.centroid_weight * (miss.real**2 + miss.imag**2)
        + target.spread_weight * spread**2
        + target.theta_weight * (theta - library.theta_lo[behavior]) ** 2
    )


def tuning_step(
    library: Library,
    behavior: np.ndarray,
    theta: np.ndarray,
    phi: np.ndarray,
    x: np.ndarray,
    leader: np.ndarray,
    target: TuningTarget,
    step: float,
    tuned: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One projected gradient step of length ``step`` (= rate × dt) on ``C_t`` for the ``tuned`` teams (None: all),
    with the analytic gradient, onto each behavior's Θ × Φ (a box, so a clip): :func:`swarm.kernels.tuning_steps`."""
    batch = x.shape[0]
    aims, weights = np.empty((3, batch), dtype=complex), np.empty((3, batch))  # filled row by row: a scalar spreads
    aims[0], aims[1], aims[2] = target.centroid, target.offset, target.spread
    weights[0], weights[1], weights[2] = target.centroid_weight, target.spread_weight, target.theta_weight
    return kernels.tuning_steps(
        np.ascontiguousarray(x, dtype=complex),
        np.ascontiguousarray(behavior, dtype=np.int64),
        np.ascontiguousarray(theta, dtype=float),
        np.ascontiguousarray(phi, dtype=complex),
        np.ascontiguousarray(leader, dtype=np.int64),
        np.ones(batch, dtype=bool) if tuned is None else np.ascontiguousarray(tuned, dtype=bool),
        aims,
        weights,
        library.tuning_table,
        library.phi_box,
        step,
    )
