"""The coordinator's part of a tick, for a batch of teams: switching, learning, tuning.

Pure state and laws, no transport: the batched engine composes it with the
robots' laws and the world's, and the coordinator process runs the same class on
what it receives. Per team it holds the running behavior, its
parameters and graph, the interval being accumulated, and the episode's policy.

A tick, in order, is two calls, the same in the engine and the coordinator node:
:meth:`Coordinator.switch` — :meth:`Coordinator.due` tells from the energy which
intervals end, :meth:`Coordinator.close` ends each (the policy learns from it) and,
unless its episode ended, :meth:`Coordinator.decide` starts the next (its graph,
state ``s`` and parameters come from this tick's positions; it takes effect at the
next tick); then :meth:`Coordinator.reward_and_tune` — :meth:`Coordinator.accrue`
adds the tick's reward × dt and :meth:`Coordinator.tune` moves the parameters of
the teams that tune. Between the two the caller finishes the episodes that ended.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from swarm import kernels
from swarm.behaviors import Library, TeamGraph, embed, start_graph, team_library
from swarm.learning import tuning_step
from swarm.missions import Env, env_row, reward_of, state_of
from swarm.model import Model, TeamGraphs, every_team
from swarm.policies import Decision, EpisodePolicy
from swarm.robot import any_of

# Why an interval ended: its energy fell below ε, the dwell limit passed, the episode ended.
CONVERGED, DWELL, ENDED = "converged", "dwell", "ended"


def network_energy(shares: np.ndarray) -> np.ndarray:
    """The network's energy ``(...,)``: the sum of the robots' shares ``(..., N)`` (summed in index order, the same
    in the engine and the coordinator node)."""
    return np.add.reduce(shares, axis=-1)


@dataclass(frozen=True)
class Interval:
    """One behavior's run: ``[start, end)`` in steps, why it ended, its state and reward, the network energy at
    its end."""

    behavior: int
    start: int
    end: int
    reason: str
    state: int
    reward: float
    energy: float = 0.0


class Coordinator:
    """Switching, learning and tuning for ``batch`` teams (see the module docstring)."""

    def __init__(self, model: Model, batch: int):
        n, lib = model.n, model.library
        self.model = model
        self.behavior = np.zeros(batch, dtype=int)
        self.theta = np.full(batch, lib.theta_lo[0])
        self.phi = np.zeros(batch, dtype=complex)
        self.tuning = np.zeros(batch, dtype=bool)  # whether each team tunes its parameters online
        self.threshold = np.zeros(batch)  # ε of each team's behavior
        self.dwell_limit = np.zeros(batch, dtype=int)  # T_max of each team's behavior, in steps
        self.graph = TeamGraphs.empty(batch, n)
        self.start = np.zeros(batch, dtype=int)
        self.risen = np.zeros(batch, dtype=bool)  # whether each team's energy has been above ε in this interval
        self.interval_reward = np.zeros(batch)
        self.ret = np.zeros(batch)
        self.state = np.zeros(batch, dtype=int)
        self.policies: list[EpisodePolicy | None] = [None] * batch
        self.rngs: list[np.random.Generator | None] = [None] * batch
        self.intervals: list[list[Interval]] = [[] for _ in range(batch)]
        self.members: np.ndarray | None = None  # the robots the graphs span; None: the whole team (see carry_on)
        self.pending: dict[int, tuple[int, np.ndarray, int]] = {}  # team -> (state, control points, step) asked at
        self.library: Library = lib  # the library for them

    def carry_on(self, members: np.ndarray | None) -> None:
        """From now on the graphs, the state, reward and tuning take in only the robots ``members``
        (ascending ids; ``None`` or all of them: the whole team again). A run that goes on without its
        lost robots does this; it is one team's (a batch of one) and needs at least 2 robots."""
        n, lib = self.model.n, self.model.library
        if members is not None and members.size == n:
            members = None
        self.members = members
        self.library = lib if members is None else team_library(lib, members)

    def team(self, x: np.ndarray) -> np.ndarray:
        """The members' columns of control points ``x`` ``(..., N)`` (``x`` itself for the whole team)."""
        return x if self.members is None else x[..., self.members]

    def _graph(self, m: int, x: np.ndarray, theta: float, phi: complex) -> TeamGraph:
        if self.members is None:
            return start_graph(self.library, m, x, theta, phi)
        return embed(start_graph(self.library, m, x[self.members], theta, phi), self.members, self.model.n)

    def regraph(self, b: int, x: np.ndarray) -> None:
        """Team ``b``'s running behavior's graph built again, for the members, at control points ``x`` ``(N,)``;
        its interval, parameters and policy go on as they were."""
        m = int(self.behavior[b])
        self.graph.set(b, self._graph(m, x, float(self.theta[b]), complex(self.phi[b])), bool(self.library.cyclic[m]))

    def begin(self, b: int, policy: EpisodePolicy, rng: np.random.Generator, x: np.ndarray, env: Env) -> None:
        """A new episode for team ``b`` at control points ``x`` ``(N,)``: its first decision."""
        self.policies[b], self.rngs[b] = policy, rng
        self.intervals[b] = []
        self.ret[b] = 0.0
        self.decide(b, int(state_of(self.model.mission, self.team(x[None]), env)[0]), x, env, step=0)

    def decide(self, b: int, s: int, x: np.ndarray, env: Env, step: int) -> None:
        """Team ``b``'s next behavior, chosen by its policy in state ``s`` at control points ``x`` — or, if the
        policy leaves it for later (an agent outside, :mod:`swarm.envs`), the team waits in :attr:`pending` until
        :meth:`resolve`."""
        policy, rng = self.policies[b], self.rngs[b]
        assert policy is not None and rng is not None, "decide before begin"
        decision = policy.decide(s, env, rng)
        if decision is None:
            self.pending[b] = (s, x.copy(), step)
            return
        self._start(b, s, x, decision, step)

    def resolve(self, b: int, decision: Decision) -> None:
        """The decision team ``b`` waits for (see :meth:`decide`): its behavior starts where the team stood when
        it was asked."""
        s, x, step = self.pending.pop(b)
        self._start(b, s, x, decision, step)

    def _start(self, b: int, s: int, x: np.ndarray, decision: Decision, step: int) -> None:
        lib = self.library
        m = decision.behavior
        self.behavior[b] = m
        phi = complex(lib.sweep_point(np.array([step]), self.model.dt)[0]) if lib.sweeps[m] else decision.phi
        self.theta[b], self.phi[b] = decision.theta, phi
        self.tuning[b] = decision.tune
        self.threshold[b] = lib.energy_threshold[m] * decision.scale
        self.dwell_limit[b] = lib.dwell_steps[m]
        self.start[b] = step
        self.risen[b] = False
        self.interval_reward[b] = 0.0
        self.state[b] = s
        self.graph.set(b, self._graph(m, x, decision.theta, phi), bool(lib.cyclic[m]))

    def due(self, energy: np.ndarray, step: np.ndarray, ended: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which teams' intervals end at this tick, and which of those converged.

        A behavior converges when its energy *falls* below ε: one chosen while its energy is already below (the
        behavior that just converged, chosen again) runs on until its energy has risen above ε and fallen back,
        or to the dwell limit. Counted from the level instead, such a choice ended a
        second later (the least dwell) with the state unchanged and cost almost nothing, so a briefly trained
        policy could loop on it for a whole episode: a box policy trained 60 episodes chose the static formation
        in "no contact" 100 times in a row."""
        return kernels.intervals_due(
            energy, step, ended, self.start, self.threshold, self.dwell_limit, self.library.min_dwell_steps, self.risen
        )

    def close(self, b: int, step: int, s_next: int, reason: str, energy: float) -> None:
        """End team ``b``'s interval at ``step``, its network energy then ``energy``; its policy learns from it."""
        m, s, reward = int(self.behavior[b]), int(self.state[b]), float(self.interval_reward[b])
        self.intervals[b].append(Interval(m, int(self.start[b]), step, reason, s, reward, energy))
        policy = self.policies[b]
        assert policy is not None, "close before begin"
        policy.interval_ended(s, m, reward, s_next, reason == ENDED, float(self.theta[b]), complex(self.phi[b]))

    def switch(
        self,
        energy: np.ndarray,
        step: np.ndarray,
        ended: np.ndarray,
        x: np.ndarray,
        env: Env,
        live: np.ndarray,
        finish: Callable[[int], None],
    ) -> np.ndarray:
        """The tick's first half: close the intervals that end now (of the ``live`` teams), in team order, and
        decide the next behavior of each whose episode goes on, or ``finish(b)`` the episode of team ``b`` that
        ``ended`` (before the next team's interval closes: teams may learn into one table). Returns the teams whose
        interval ended."""
        due, converged = self.due(energy, step, ended)
        due &= live
        if any_of(due):
            s_now = state_of(self.model.mission, self.team(x), env)
            for b in np.flatnonzero(due).tolist():
                reason = ENDED if ended[b] else (CONVERGED if converged[b] else DWELL)
                self.close(b, int(step[b]), int(s_now[b]), reason, float(energy[b]))
                if ended[b]:
                    finish(b)
                else:
                    self.decide(b, int(s_now[b]), x[b], env_row(env, b), int(step[b]))
        return due

    def reward_and_tune(self, x: np.ndarray, env: Env, step: np.ndarray, live: np.ndarray | None = None) -> None:
        """The tick's second half at episode step ``step`` ``(B,)``: the reward × dt of the state ``x`` into the
        intervals and returns, then a tuning step and the sweeps' next waypoint — for the ``live`` teams (None:
        all)."""
        model = self.model
        r = reward_of(model.mission, self.team(x), env)
        kernels.accrue_rewards(
            r, model.dt, every_team(r.shape[0]) if live is None else live, self.interval_reward, self.ret
        )
        self.tune(x, env, self.tuning if live is None else live & self.tuning)
        self.sweep(step + 1)

    def sweep(self, step: np.ndarray) -> None:
        """The φ of teams running a sweep, for episode step ``step``: its point on the lanes (not tuned)."""
        sweeping = self.library.sweeps[self.behavior]
        if any_of(sweeping):
            self.phi = np.where(sweeping, self.library.sweep_point(step, self.model.dt), self.phi)

    def leader(self) -> np.ndarray:
        """The member (a column of :meth:`team`) that leads each team's behavior; 0 for a team not led."""
        leader = self.graph.leader
        return leader if self.members is None else np.searchsorted(self.members, leader)

    def tune(self, x: np.ndarray, env: Env, tuned: np.ndarray) -> None:
        """One projected gradient step on the parameters of the ``tuned`` teams."""
        if not any_of(tuned):
            return
        model, x = self.model, self.team(x)
        target = model.mission.tuning_target(x, env)
        step = model.tuning_rate * model.dt
        self.theta, self.phi = tuning_step(
            self.library, self.behavior, self.theta, self.phi, x, self.leader(), target, step, tuned
        )
