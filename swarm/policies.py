"""Policies: who picks the next behavior and its parameters at a switching time.

A :class:`Policy` makes one :class:`EpisodePolicy` per episode, from that episode's
random generator. At each switching time the engine asks it to :meth:`decide`
and, when the interval ends, tells it the interval's reward
(:meth:`interval_ended`); that is where a learner updates its Q-table and keeps
the tuned parameters.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from swarm.behaviors import Library
from swarm.learning import (
    LearningSpec,
    action_of,
    epsilon_greedy,
    initial_q,
    learning_ring,
    mixing_weights,
    q_update,
    qd_update,
    voted_choice,
)
from swarm.missions import Env, Mission, uniform_point


@dataclass
class Decision:
    """A behavior to run, its starting parameters, and whether to tune them online."""

    behavior: int
    theta: float
    phi: complex
    tune: bool
    scale: float = 1.0  # of the behavior's ε: when its interval ends (learned switching times)


@dataclass
class ParameterStore:
    """Each behavior's own ``(θ_m, φ_m)``, kept from one run of ``m`` to the next."""

    theta: np.ndarray
    phi: np.ndarray

    @classmethod
    def uniform(cls, library: Library, rng: np.random.Generator) -> ParameterStore:
        """``θ_m ~ U(Θ_m)``, ``φ_m ~ U(Φ)`` for every behavior (Algorithm 1)."""
        m = len(library.behaviors)
        return cls(
            theta=rng.uniform(library.theta_lo, library.theta_hi, size=m),
            phi=uniform_point(rng, library.phi_lo, library.phi_hi, m),
        )

    def copy(self) -> ParameterStore:
        return ParameterStore(self.theta.copy(), self.phi.copy())

    def placed_afresh(self, library: Library, rng: np.random.Generator) -> ParameterStore:
        """An episode's start: this store's shapes ``θ_m``, and places ``φ_m ~ U(Φ)`` drawn as
        :meth:`uniform` draws them (a behavior alone, tuned, starts an episode from the same ``φ``)."""
        start = ParameterStore.uniform(library, rng)
        start.theta[:] = self.theta
        return start

    def keep(self, m: int, theta: float, phi: complex) -> None:
        self.theta[m] = theta
        self.phi[m] = phi


class EpisodePolicy:
    """One episode's decision maker (see module docstring)."""

    def decide(self, s: int, env: Env, rng: np.random.Generator) -> Decision | None:
        """The behavior to run from state ``s``; ``None`` leaves it to an agent outside the engine, which gives it
        later (:meth:`swarm.coordination.Coordinator.resolve`)."""
        raise NotImplementedError

    def interval_ended(
        self, s: int, m: int, reward: float, s_next: int, terminal: bool, theta: float, phi: complex
    ) -> None:
        """The interval of behavior ``m`` from state ``s`` earned ``reward`` and led to ``s_next``."""


class Policy:
    """A family of episode policies with one name (a row of the evaluation table)."""

    name: str

    def episode(self, rng: np.random.Generator) -> EpisodePolicy:
        raise NotImplementedError


@dataclass
class _QEpisode(EpisodePolicy):
    q: np.ndarray
    store: ParameterStore
    epsilon: float
    learning: LearningSpec | None  # None: act only, never update
    alpha: float = 0.0
    scales: tuple[float, ...] = (1.0,)  # the switching rules the table's columns pair with each behavior
    action: int = -1  # the column chosen for the interval running

    def decide(self, s: int, env: Env, rng: np.random.Generator) -> Decision:
        self.action = epsilon_greedy(self.q[s], self.epsilon, rng)
        m, scale = action_of(self.action, self.scales)
        return Decision(m, float(self.store.theta[m]), complex(self.store.phi[m]), tune=True, scale=scale)

    def interval_ended(self, s, m, reward, s_next, terminal, theta, phi) -> None:
        self.store.keep(m, theta, phi)
        if self.learning is not None:
            q_update(self.q, s, self.action, reward, s_next, terminal, self.alpha, self.learning.gamma)


@dataclass
class TrainedPolicy(Policy):
    """Greedy on a learned Q-table, each episode tuning from the learned shapes ``θ_m`` and from places ``φ_m``
    drawn for it. A place belongs to one episode's target or box: where training's last episode left a
    formation is no start for the next (box, seed 0: cyclic pursuit from the learned ``φ`` lost 4.1 ± 3.8 of
    return to cyclic pursuit alone from random starts — the whole gap of the learned sequence, which was that
    behavior in every state; from a fresh ``φ``, −0.2 ± 1.8; docs/model.md)."""

    q: np.ndarray
    store: ParameterStore
    library: Library
    scales: tuple[float, ...] = (1.0,)  # the switching rules of the table's columns (LearningSpec.switch_scales)
    name: str = "trained"

    def episode(self, rng: np.random.Generator) -> EpisodePolicy:
        return _QEpisode(self.q, self.store.placed_afresh(self.library, rng), 0.0, None, scales=self.scales)


def columns(library: Library, spec: LearningSpec) -> int:
    """A Q-table's columns: every behavior with each switching rule (:func:`swarm.learning.action_of`)."""
    return len(library.behaviors) * len(spec.switch_scales)


@dataclass
class _Learning:
    """What every learner is drawn from and holds: its table(s) ``q`` and its store of tuned parameters."""

    library: Library
    mission: Mission
    spec: LearningSpec
    rng: np.random.Generator
    q: np.ndarray = field(init=False)
    store: ParameterStore = field(init=False)


@dataclass
class Learner(_Learning):
    """Algorithm 1 in training: parallel actors share one Q-table and one parameter store."""

    def __post_init__(self) -> None:
        self.q = initial_q(self.mission.n_states, columns(self.library, self.spec), self.spec, self.rng)
        self.store = ParameterStore.uniform(self.library, self.rng)

    def episode_with(self, epsilon: float, alpha: float) -> EpisodePolicy:
        """An actor for one training episode, exploring with ``epsilon`` and learning at rate ``alpha``."""
        return _QEpisode(self.q, self.store, epsilon, self.spec, alpha, self.spec.switch_scales)

    def trained(self) -> TrainedPolicy:
        return TrainedPolicy(self.q.copy(), self.store.copy(), self.library, self.spec.switch_scales)


def column_decision(a: int, store: ParameterStore, scales: tuple[float, ...]) -> Decision:
    """Column ``a`` of a Q-table as the behavior to run: its behavior and switching rule, from the store's
    ``(θ_m, φ_m)``, tuned."""
    m, scale = action_of(a, scales)
    return Decision(m, float(store.theta[m]), complex(store.phi[m]), tune=True, scale=scale)


def initial_tables(library: Library, mission: Mission, spec: LearningSpec, rng: np.random.Generator) -> np.ndarray:
    """The robots' own first tables ``(R, S, A)``, drawn apart (``table_spread``), robot by robot from ``rng``."""
    spread = replace(spec, q_init_high=spec.q_init_high + spec.table_spread)
    return np.stack([initial_q(mission.n_states, columns(library, spec), spread, rng) for _ in range(library.n)])


@dataclass
class _VotedEpisode(EpisodePolicy):
    """One episode of a team of robots each with its own table ``q[i]`` (decentralized: see :mod:`swarm.learning`):
    the team runs the vote of their proposals, and, learning, every robot mixes and updates its table as each
    interval ends."""

    q: np.ndarray  # (R, S, A): robot i's table is q[i]
    store: ParameterStore
    epsilon: float
    learning: LearningSpec | None  # None: act only, never update
    weights: dict[int, tuple[tuple[int, float], ...]]  # each robot's consensus weights (learning.mixing_weights)
    alpha: float = 0.0
    scales: tuple[float, ...] = (1.0,)
    action: int = -1

    def decide(self, s: int, env: Env, rng: np.random.Generator) -> Decision:
        self.action = voted_choice(self.q, s, self.epsilon, rng)
        return column_decision(self.action, self.store, self.scales)

    def interval_ended(self, s, m, reward, s_next, terminal, theta, phi) -> None:
        self.store.keep(m, theta, phi)
        if self.learning is not None:
            tables = {i: self.q[i].copy() for i in range(self.q.shape[0])}  # every robot mixes what the others held
            for i in tables:
                self.q[i] = qd_update(
                    tables,
                    self.weights[i],
                    i,
                    s,
                    self.action,
                    reward,
                    s_next,
                    terminal,
                    self.alpha,
                    self.learning.gamma,
                )


@dataclass
class VotedPolicy(Policy):
    """The robots' own tables, learned decentralized: each episode the team runs the vote of their greedy
    proposals, tuning from the learned shapes and from places drawn for it (as :class:`TrainedPolicy`)."""

    q: np.ndarray  # (R, S, A)
    store: ParameterStore
    library: Library
    scales: tuple[float, ...] = (1.0,)
    name: str = "trained"

    def episode(self, rng: np.random.Generator) -> EpisodePolicy:
        store = self.store.placed_afresh(self.library, rng)
        return _VotedEpisode(self.q, store, 0.0, None, {}, scales=self.scales)


@dataclass
class DecentralizedLearner(_Learning):
    """Algorithm 1 learned by the robots themselves: each robot its own table, started apart (``table_spread``),
    mixed over the ring of robots (:func:`swarm.learning.learning_ring`); parallel actors share the tables and one
    parameter store, as :class:`Learner`'s share one table."""

    weights: dict[int, tuple[tuple[int, float], ...]] = field(init=False)

    def __post_init__(self) -> None:
        self.q = initial_tables(self.library, self.mission, self.spec, self.rng)
        self.store = ParameterStore.uniform(self.library, self.rng)
        self.weights = mixing_weights(learning_ring(list(range(self.library.n))))

    def episode_with(self, epsilon: float, alpha: float) -> EpisodePolicy:
        """An actor for one training episode, exploring with ``epsilon`` and learning at rate ``alpha``."""
        return _VotedEpisode(self.q, self.store, epsilon, self.spec, self.weights, alpha, self.spec.switch_scales)

    def trained(self) -> VotedPolicy:
        return VotedPolicy(self.q.copy(), self.store.copy(), self.library, self.spec.switch_scales)


@dataclass
class _AskedEpisode(EpisodePolicy):
    """An episode of a swarm whose robots learn (``swarm up --learn --decentralized``), as its coordinator plays it:
    it holds no table. At a switching time it draws the exploration coin from the episode's generator (as
    :func:`swarm.learning.voted_choice` does) and, unless it explores, leaves the choice for later
    (``decide`` → None: :attr:`asked`), for the robots' vote (:meth:`voted`); an interval that ends is kept in
    :attr:`ended` for the robots to learn from. The coordinator node publishes both."""

    store: ParameterStore
    epsilon: float
    actions: int
    scales: tuple[float, ...] = (1.0,)
    action: int = -1
    asked: int | None = None  # the state whose choice waits for the robots' vote
    ended: tuple[int, int, float, int, bool] | None = None  # (s, a, r, s', terminal) of the interval just ended

    def decide(self, s: int, env: Env, rng: np.random.Generator) -> Decision | None:
        if rng.random() < self.epsilon:
            self.action = int(rng.integers(self.actions))
            return column_decision(self.action, self.store, self.scales)
        self.asked = s
        return None

    def voted(self, a: int) -> Decision:
        """The robots' vote came: column ``a``."""
        self.action, self.asked = a, None
        return column_decision(a, self.store, self.scales)

    def interval_ended(self, s, m, reward, s_next, terminal, theta, phi) -> None:
        self.store.keep(m, theta, phi)
        self.ended = (s, self.action, float(reward), s_next, terminal)


@dataclass
class RobotsLearner(_Learning):
    """The coordinator's part of decentralized learning: the tuned parameters' store and the exploration, no table
    (the robots hold theirs; ``q`` is its copy of them as last heard, for the status and the checkpoint). Drawn from
    the learner's generator as :class:`DecentralizedLearner` is — the robots' first tables, then the store — so that
    the emulator's run is the engine's."""

    def __post_init__(self) -> None:
        self.q = initial_tables(self.library, self.mission, self.spec, self.rng)
        self.store = ParameterStore.uniform(self.library, self.rng)

    def episode_with(self, epsilon: float, alpha: float) -> _AskedEpisode:
        return _AskedEpisode(self.store, epsilon, columns(self.library, self.spec), self.spec.switch_scales)

    def trained(self) -> VotedPolicy:
        return VotedPolicy(self.q.copy(), self.store.copy(), self.library, self.spec.switch_scales)


@dataclass
class _RandomEpisode(EpisodePolicy):
    library: Library

    def decide(self, s: int, env: Env, rng: np.random.Generator) -> Decision:
        lib = self.library
        m = int(rng.integers(len(lib.behaviors)))
        theta = float(rng.uniform(lib.theta_lo[m], lib.theta_hi[m]))
        return Decision(m, theta, complex(uniform_point(rng, lib.phi_lo, lib.phi_hi)), tune=False)


@dataclass
class RandomPolicy(Policy):
    """Behaviors and parameters uniformly at random at every switching time."""

    library: Library
    name: str = "random"

    def episode(self, rng: np.random.Generator) -> EpisodePolicy:
        return _RandomEpisode(self.library)


@dataclass
class _AdhocEpisode(EpisodePolicy):
    behavior: int
    mission: Mission
    n: int

    def decide(self, s: int, env: Env, rng: np.random.Generator) -> Decision:
        theta, phi = self.mission.adhoc(env, self.n)
        return Decision(self.behavior, float(theta[0]), complex(phi[0]), tune=False)


@dataclass
class AdhocPolicy(Policy):
    """The convoy's ideal solution: cyclic pursuit of radius Δ re-centred on the target."""

    library: Library
    mission: Mission
    name: str = "adhoc"

    def episode(self, rng: np.random.Generator) -> EpisodePolicy:
        return _AdhocEpisode(self.library.index("cyclic_pursuit"), self.mission, self.library.n)


@dataclass
class _SingleEpisode(EpisodePolicy):
    behavior: int
    store: ParameterStore
    tune: bool

    def decide(self, s: int, env: Env, rng: np.random.Generator) -> Decision:
        m = self.behavior
        return Decision(m, float(self.store.theta[m]), complex(self.store.phi[m]), tune=self.tune)

    def interval_ended(self, s, m, reward, s_next, terminal, theta, phi) -> None:
        self.store.keep(m, theta, phi)


@dataclass
class SinglePolicy(Policy):
    """One behavior re-run all episode, from parameters drawn at random per episode."""

    library: Library
    behavior: int
    tune: bool
    name: str = ""

    def __post_init__(self) -> None:
        if not self.name:
            suffix = "tuned" if self.tune else "fixed"
            self.name = f"single:{self.library.names[self.behavior]}:{suffix}"

    def episode(self, rng: np.random.Generator) -> EpisodePolicy:
        return _SingleEpisode(self.behavior, ParameterStore.uniform(self.library, rng), self.tune)
