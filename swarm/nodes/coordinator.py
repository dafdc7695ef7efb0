"""The coordinator as a pure state machine: energy sums, switching, Q-learning and tuning, for one swarm run.

A :class:`swarm.coordination.Coordinator` (a batch of one team). For each tick it
takes the world's environment message (every pose, the target or box, whether the
episode ended) and, after the first tick of a behavior, every robot's energy
share; it sums the shares, decides whether the behavior's interval ends, and puts
the parameters for the next tick — and the next behavior, with its graph, at a
switch. In lockstep a tick waits for every share of its epoch; in real time the
latest share of each robot at the running epoch stands (an unheard one: not
converged). A lockstep tick whose shares are overdue puts the behavior and the
parameters again (they are idempotent). It puts a status for the live view a few
times a second.

A run that degrades (``--degrade``) carries on without a lost robot: at the next
tick the running behavior's graph is built again for the robots left (a new
epoch; the interval, its parameters and the learning go on), the energy is theirs
alone, and so are the state, reward and tuning. A robot that comes back joins
again, the same way, once it has sent a command.

No Zenoh, no clock, no thread: the shell (``swarm.coordinator``) feeds
:meth:`CoordinatorNode.receive`, :meth:`CoordinatorNode.alive` and
:meth:`CoordinatorNode.tend`, carries out what they return, and answers queries
with :attr:`CoordinatorNode.run_payload` and :attr:`CoordinatorNode.behavior_payload`.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from swarm import health, wire
from swarm.coordination import Coordinator, network_energy
from swarm.graphs import MIN_TEAM
from swarm.learning import schedules, table_of, vote
from swarm.mavlink import OVERRIDING_BRIDGE, describe, in_force, override_mode
from swarm.model import Model
from swarm.nodes.effects import Ask, Effect, Put, Save
from swarm.nodes.team import Liveliness
from swarm.policies import EpisodePolicy, Learner, Policy, RobotsLearner, _AskedEpisode
from swarm.robot import from_poses
from swarm.run import RunSpec
from swarm.wire import RejectCounter

KEEP_EPISODES = 200  # finished episodes the status carries (the live view's returns plot; the outcome has all)
KEEP_SWITCHES = 20  # switches the status carries (the live view's log)
KEEP_LOSSES = 50  # lost liveliness tokens the status carries
EPOCH_MEMORY = 64  # ticks whose epoch is remembered (a robot's share is checked against its tick's epoch)


@dataclass
class EpisodeSummary:
    """One finished episode as the coordinator saw it."""

    episode: int
    ret: float
    steps: int
    reached: bool
    collisions: int
    min_separation: float
    switches: int
    paused: float = 0.0  # s the world held the episode, waiting for a robot or the coordinator
    degraded: float = 0.0  # s the episode ran without some of its robots (--degrade)
    contacts: int = 0  # steps robots were stopped at a body or a wall (the world's physics)
    late: float = 0.0  # share of the episode's ticks that were late (real time)
    command_age_p50: float = 0.0  # s, over the episode's ticks and robots
    command_age_p99: float = 0.0

    def as_dict(self, dt: float) -> dict:
        return {
            "episode": self.episode,
            "return": self.ret,
            "steps": self.steps,
            "reached": self.reached,
            "time_to_goal": self.steps * dt if self.reached else None,
            "collisions": self.collisions,
            "min_separation": self.min_separation,
            "switches": self.switches,
            "paused": self.paused,
            "degraded": self.degraded,
            "contacts": self.contacts,
            "late": self.late,
            "command_age_p50": self.command_age_p50,
            "command_age_p99": self.command_age_p99,
        }


@dataclass
class Learning:
    """``--learn``: Algorithm 1 online, with the engine's schedules over the run's episodes. ``checkpoint`` (the
    shell's) writes the learner after each episode, when the node says :class:`~swarm.nodes.effects.Save`."""

    learner: Learner | RobotsLearner  # (RobotsLearner: the robots learn, each its own table: --decentralized)
    episodes: int
    checkpoint: Callable[[Learner | RobotsLearner, int], None]
    epsilons: np.ndarray = field(init=False)
    alphas: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.epsilons, self.alphas = schedules(self.learner.spec, self.episodes)

    def episode(self, e: int) -> EpisodePolicy:
        k = min(e, self.episodes - 1)
        return self.learner.episode_with(float(self.epsilons[k]), float(self.alphas[k]))

    def alpha(self, e: int) -> float:
        """Episode ``e``'s learning rate."""
        return float(self.alphas[min(e, self.episodes - 1)])


class CoordinatorNode:
    """The coordinator of one swarm run (see the module docstring). ``rejected`` counts what it drops."""

    def __init__(self, spec: RunSpec, policy: Policy | None, learning: Learning | None, rejected: RejectCounter):
        if (policy is None) == (learning is None):
            raise ValueError("give a policy to run or a learner, not both")
        if spec.decentralized != (learning is not None and isinstance(learning.learner, RobotsLearner)):
            raise ValueError("a run whose robots learn (decentralized) takes the robots' learner, and only it")
        self.spec, self.policy, self.learning, self.rejected = spec, policy, learning, rejected
        self.model: Model = spec.model()
        n = self.model.n
        self.c = Coordinator(self.model, 1)
        self.emulator = self.model.table["emulator"]
        self.realtime = spec.clock == "realtime"
        self.window = spec.window(self.model)  # ticks past its own it takes a message about (see RunSpec.window)
        self.status_period = 1.0 / self.emulator["status_rate"]
        self.epoch = -1
        self.behavior_payload = b""  # the running behavior's message, to send again as it was
        self.run_payload = spec.encode()  # the run's description, answered to whoever asks
        self.epoch_at: dict[int, int] = {}  # tick -> epoch of the behavior the robots run at it
        self.envs: dict[int, dict] = {}
        self.last_env: dict | None = None  # the latest environment message taken (real time: to end an episode by)
        self.skipped = 0  # real-time ticks whose environment never came (lost while a link was down), gone past
        self.shares: dict[int, np.ndarray] = {}
        self.heard: dict[int, set[int]] = {}  # tick -> the robots whose shares of it are in (lockstep)
        self.latest_share = np.full(n, np.nan)  # real time: each robot's latest share at the current epoch
        self.sightings: dict[int, complex] = {}  # tick -> where a robot sensed the mission's object at it (search)
        self.known: dict | None = None  # the environment as the coordinator knew it at the last tick
        self.robot_rejects = np.zeros(n, dtype=int)
        self.world_rejects = 0
        self.tick = 0  # the next tick to process
        self.energy = float("nan")
        self.finished: list[EpisodeSummary] = []
        self.switches: deque[dict] = deque(maxlen=KEEP_SWITCHES)
        self.episode = -1
        self.done = False
        self.started = False
        self.waiting_since = 0.0
        self.status_at = 0.0  # when the next status is due
        self.degraded_steps = 0  # of this episode
        self.late_before = 0  # late ticks of the run before this episode
        self.episode_ages: list[list[float]] = []  # the command ages of each of this episode's ticks
        self.tokens = Liveliness()
        self.lost: deque[dict] = deque(maxlen=KEEP_LOSSES)
        self.overrides: dict[int, tuple[dict, str | None]] = {}  # robot -> its latest override and whose session
        # Decentralized learning: the robots' rounds so far, the one whose vote is awaited, its votes, the learn
        # message last put (put again when the vote is overdue), and the rest of the tick that waits for the vote.
        self.round = 0
        self.learners = list(range(n))  # the robots that learn; one lost leaves it for the run (--degrade)
        self.asked_round: int | None = None
        self.votes: dict[int, int] = {}
        self.learn_payload = b""
        self.owed: Callable[[list[Effect]], None] | None = None
        self.table_round = np.zeros(n, dtype=int)  # the round each robot's table copy is of
        self.closing: list[tuple[int, int]] = []  # finished episodes (count, last round) awaiting the robots' tables

    # --- what comes in -----------------------------------------------------------------

    def alive(self, role: str, ident: str, up: bool, at: float = 0.0) -> None:
        """A liveliness token appeared (``up``) or dropped (at wall-clock time ``at``, for the status)."""
        self.tokens.alive(role, ident, up)
        if not up:
            self.lost.append({"role": role, "id": ident, "at": at})
            robot = wire.number(ident) if role == "agent" else None
            if self.spec.degrade and robot in self.learners:
                # Out of the robots' learning for the run: one that comes back starts from nothing, and its table
                # would pull the others' back (it votes and mixes no more; the others lose none of theirs).
                self.learners.remove(robot)

    def start(self, now: float) -> list[Effect]:
        """The run begins (every robot and the world are up)."""
        self.tokens.enlist(self.model.n)
        self.started, self.waiting_since, self.status_at = True, now, now
        out: list[Effect] = []
        self._advance(now, out)
        return out

    def receive(self, kind: str, msg: dict, at: float, source: str | None = None) -> list[Effect]:
        """A checked message: the world's environment, a robot's command (its share), an override."""
        out: list[Effect] = []
        self._take(kind, msg, source)
        if self.started:
            if kind == "vote":
                self._counted(out)
            elif kind == "table" and self.closing:
                self._closed(out)
            self._advance(at, out)
        return out

    def wake_at(self) -> float | None:
        """When :meth:`tend` has something to do next: the next status (and, lockstep, a resend)."""
        if not self.started or self.done:
            return None
        return self.status_at

    def tend(self, now: float) -> list[Effect]:
        """What the time alone decides: going on without a lost robot's share (degrading), putting the behavior
        and parameters of a stuck lockstep tick again, and the status."""
        out: list[Effect] = []
        if not self.started or self.done:
            return out
        if self.spec.degrade:
            self._counted(out)  # a robot lost while its vote was awaited: count the others'
            self._closed(out)  # (or its last table)
            self._advance(now, out)  # a robot lost while its tick's share was awaited: go on without it
        if self.owed is not None:
            if now - self.waiting_since > self.emulator["resend_after"]:
                self.waiting_since = now
                out.append(Put("learn", None, self.learn_payload))  # the very same bytes: a robot may have missed it
        elif self._stuck(now - self.waiting_since):
            self.waiting_since = now
            out.append(Put("behavior", None, self.behavior_payload))  # the very same bytes
            self._publish_params(self.tick, out)  # a robot may have missed them
            out.extend(Ask("cmd", int(i)) for i in self._unheard_past())
        elif self._env_lost(now - self.waiting_since):
            self.waiting_since = now
            out.append(Ask("env", None))  # the world keeps its last few
        if now >= self.status_at:
            self.status_at = now + self.status_period
            out.append(Put("status", None, self.status()))
        return out

    def _take(self, kind: str, msg: dict, source: str | None) -> None:
        if kind == "override":
            self.overrides[msg["robot"]] = (msg, source)
            return
        if kind in ("vote", "table"):
            self._take_learning(kind, msg)
            return
        if msg["tick"] > self.tick + self.window:
            self.rejected.add("future tick")  # no honest world or robot is that far ahead: keep nothing of it
            return
        if kind == "env":
            if msg["tick"] >= self.tick:
                self.envs[msg["tick"]] = msg
            self.world_rejects = msg["rejected"]
            return
        i, k = msg["robot"], msg["tick"]
        self.robot_rejects[i] = msg["rejected"]
        if self.spec.degrade:
            self.tokens.answered(i)
        expected = self.epoch_at.get(k, self.epoch)
        if msg["sights"] and (msg["epoch"] == expected or (self.realtime and msg["epoch"] < expected)):
            self.sightings[k] = complex(*msg["sights"][0])  # a fact whatever the behavior (late, in real time)
        if msg["epoch"] != expected:
            if self.realtime and msg["epoch"] < expected:
                return  # real time: a robot still on the previous behavior; late, not bad
            # Lockstep, or a behavior not yet decided: no robot computing honestly sends that.
            self.rejected.add("stale epoch" if msg["epoch"] < expected else "wrong epoch")
            return
        if self.realtime:
            if msg["epoch"] == self.epoch:
                self.latest_share[i] = msg["share"]
            return
        if k < self.tick:
            return  # a tick already decided (an episode's first tick needs no shares)
        shares = self.shares.get(k)
        if shares is None:  # (not setdefault: a share a robot-tick, and two arrays made for each would cost)
            shares = self.shares[k] = np.zeros(self.model.n)
        shares[i] = msg["share"]
        self.heard.setdefault(k, set()).add(i)

    def _take_learning(self, kind: str, msg: dict) -> None:
        """A robot's vote for the awaited round, or its table (kept, as last heard, for the status and the
        checkpoint: the robots learn; the coordinator only copies)."""
        learning = self.learning
        if not self.spec.decentralized or learning is None or not isinstance(learning.learner, RobotsLearner):
            self.rejected.add("not learning decentralized")
            return
        learner, i = learning.learner, msg["robot"]
        if kind == "table":
            q = table_of(msg["q"], learner.q.shape[1:])
            if q is None:
                self.rejected.add("wrong shape")
                return
            if self.table_round[i] <= msg["round"] <= self.round:
                learner.q[i], self.table_round[i] = q, msg["round"]
            return
        if msg["action"] >= learner.q.shape[2]:
            self.rejected.add("out of range")
            return
        if msg["round"] != self.asked_round:
            self.rejected.add("stale round" if msg["round"] < self.round else "wrong round")
            return
        if self.votes.setdefault(i, msg["action"]) != msg["action"]:
            self.rejected.add("conflicting vote")

    def _voters(self) -> list[int]:
        """Whose votes a choice waits for: every robot's, or in a degraded run those still in the team."""
        if not self.spec.degrade:
            return list(range(self.model.n))
        team = set(self.tokens.team().tolist())
        return [i for i in self.learners if i in team]

    def _ask(self, k: int, out: list[Effect]) -> bool:
        """Decentralized learning: put what the robots must hear of this tick's switch — the interval that ended (they
        learn from it), the choice asked of them — as one round; whether the tick waits for their vote."""
        policy = self.c.policies[0]
        if not isinstance(policy, _AskedEpisode) or (policy.ended is None and policy.asked is None):
            return False
        assert self.learning is not None
        s, a, r, s_next, terminal = policy.ended if policy.ended is not None else (0, 0, 0.0, 0, False)
        self.round += 1
        self.learn_payload = wire.encode(
            "learn",
            tick=k,
            round=self.round,
            update=policy.ended is not None,
            state=s,
            action=a,
            reward=r,
            next_state=s_next,
            terminal=terminal,
            alpha=self.learning.alpha(self.episode),
            ask=policy.asked is not None,
            ask_state=0 if policy.asked is None else policy.asked,
            learners=self.learners,
        )
        out.append(Put("learn", None, self.learn_payload))
        policy.ended = None
        if policy.asked is None:
            return False
        self.asked_round, self.votes = self.round, {}
        return True

    def _counted(self, out: list[Effect]) -> None:
        """The awaited vote, once every voter's is in: the plurality, ties to the lowest column; the tick that
        waited goes on."""
        if self.asked_round is None or self.owed is None:
            return
        voters = self._voters()
        if not voters or any(i not in self.votes for i in voters):
            return
        policy = self.c.policies[0]
        assert isinstance(policy, _AskedEpisode)
        self.c.resolve(0, policy.voted(vote([self.votes[i] for i in voters])))
        self.asked_round, owed, self.owed = None, self.owed, None
        owed(out)

    # --- a tick ------------------------------------------------------------------------

    def _stuck(self, waited: float) -> bool:
        """Lockstep: this tick's commands are overdue (a robot may have missed the behavior or parameters)."""
        overdue = waited > self.emulator["resend_after"]
        return not self.realtime and self.epoch >= 0 and self.tick in self.envs and overdue

    def _env_lost(self, waited: float) -> bool:
        """Lockstep: this tick's environment is overdue (lost as a link went down: the world went on to the next
        tick, or waits for commands that need it)."""
        return not self.realtime and waited > self.emulator["resend_after"] and self.tick not in self.envs

    def _unheard_past(self) -> np.ndarray:
        """Lockstep: the robots whose share of the awaited tick has not come. The world is asked for their
        commands: if it went on past the tick it had them (a robot may have died between its two sends, or the share
        was lost), and the robots cannot answer a tick they have left; if it waits too, it has none of this tick and
        answers an older one, which is ignored. Whether it went on cannot be told from here: the next tick's
        environment may have been lost with the shares (a coordinator stopped past its lease)."""
        heard = self.heard.get(self.tick, set())
        return np.array([i for i in self._awaited() if i not in heard], dtype=int)

    def _publish_behavior(self, tick: int, out: list[Effect]) -> None:
        c, lib = self.c, self.model.library
        m, g = int(c.behavior[0]), c.graph
        phi = complex(c.phi[0])
        self.behavior_payload = wire.encode(
            "behavior",
            tick=tick,
            epoch=self.epoch,
            behavior=lib.names[m],
            theta=float(c.theta[0]),
            phi=[phi.real, phi.imag],
            cyclic=bool(g.cyclic[0]),
            adjacency=g.adjacency[0].tolist(),
            lengths2=g.lengths2[0].tolist(),
            leader_gain=g.leader_gain[0].tolist(),
            centroid_gain=g.centroid_gain[0].tolist(),
            prev=g.prev[0].tolist(),
            next=g.nxt[0].tolist(),
            members=self.members().tolist(),
        )
        out.append(Put("behavior", None, self.behavior_payload))
        self.switches.append(
            {
                "tick": tick,
                "episode": self.episode,
                "behavior": lib.names[m],
                "theta": float(c.theta[0]),
                "state": int(c.state[0]),
            }
        )

    def _publish_params(self, tick: int, out: list[Effect]) -> None:
        c = self.c
        phi = complex(c.phi[0])
        self.epoch_at[tick] = self.epoch
        self.epoch_at.pop(tick - EPOCH_MEMORY, None)
        params = wire.encode("params", tick=tick, epoch=self.epoch, theta=float(c.theta[0]), phi=[phi.real, phi.imag])
        out.append(Put("params", None, params))

    def members(self) -> np.ndarray:
        """The robots the running behavior's graph spans (ascending)."""
        return np.arange(self.model.n) if self.c.members is None else self.c.members

    def _regroup(self) -> bool:
        """Degraded run: whether the team changed since the graphs were built (and if so, take it)."""
        team = self.tokens.team()
        if team.size < MIN_TEAM or np.array_equal(team, self.members()):
            return False
        self.c.carry_on(team)
        return True

    def _new_behavior(self, tick: int, out: list[Effect]) -> None:
        self.epoch += 1
        self.latest_share[:] = np.nan
        self._publish_behavior(tick, out)

    def _begin(self, env_msg: dict, x: np.ndarray, env: dict) -> None:
        self.episode = env_msg["episode"]
        _, policy_rng = self.spec.generators(self.episode)
        if self.learning is not None:
            policy = self.learning.episode(self.episode)
        else:
            assert self.policy is not None  # one of the two (checked when built)
            policy = self.policy.episode(policy_rng)
        self.degraded_steps = 0
        self.late_before, self.episode_ages = env_msg["late"], []
        self.c.begin(0, policy, policy_rng, x[0], env)

    def _summary(self, env_msg: dict) -> EpisodeSummary:
        """The episode as it stands at ``env_msg``: its return and record so far."""
        c = self.c
        ages = health.command_ages(self.episode_ages)
        return EpisodeSummary(
            env_msg["episode"],
            float(c.ret[0]),
            env_msg["step"],
            env_msg["reached"],
            env_msg["collisions"],
            env_msg["min_separation"],
            len(c.intervals[0]),
            env_msg["paused"],
            self.degraded_steps * self.model.dt,
            env_msg["contacts"],
            health.late_share(env_msg["late"] - self.late_before, env_msg["step"]),
            ages["command_age_p50"],
            ages["command_age_p99"],
        )

    def partial(self) -> EpisodeSummary | None:
        """The episode in progress, if the run stops inside one: its return and record up to its last tick taken."""
        last = self.last_env
        if last is None or last["ended"] or last["episode"] != self.episode or last["step"] == 0:
            return None  # (at its first tick nothing of it has happened yet; a finished one's last message ended it)
        return self._summary(last)

    def _finish(self, env_msg: dict, out: list[Effect]) -> None:
        self.finished.append(self._summary(env_msg))
        done = self.spec.first + len(self.finished)  # a resumed run counts the episodes before it
        if self.spec.decentralized:
            # The robots' tables after the episode's last round, before its checkpoint (and the run's end).
            self.closing.append((done, self.round))
            self._closed(out)
            return
        if self.learning is not None:
            out.append(Save(done))
        if self.spec.episodes and done >= self.spec.episodes:
            self.done = True

    def _closed(self, out: list[Effect]) -> None:
        """Decentralized learning: each finished episode whose last round's tables every voter has put is
        checkpointed (its copies of the robots' tables are then those the robots hold), in order."""
        while self.closing:
            done, last = self.closing[0]
            if any(self.table_round[i] < last for i in self._voters()):
                return
            self.closing.pop(0)
            out.append(Save(done))
            if self.spec.episodes and done >= self.spec.episodes:
                self.done = True

    def step(self, env_msg: dict, shares: np.ndarray | None, out: list[Effect]) -> None:
        """Tick ``env_msg['tick']``: the coordinator's part of the engine's tick (:meth:`Coordinator.switch`, then
        :meth:`Coordinator.reward_and_tune`), and what the robots must hear of it."""
        model, mission = self.model, self.model.mission
        k, step = env_msg["tick"], env_msg["step"]
        _, _, x = from_poses([env_msg["poses"]], model.robot.projection_distance)
        env = mission.observed_env(
            complex(*env_msg["point"]), self._sighting(k, k - step), None if step == 0 else self.known
        )
        self.known = env
        ended = env_msg["ended"]
        regrouped = self.spec.degrade and not ended and self._regroup()
        first = step == 0 or env_msg["episode"] != self.episode  # (real time: an episode whose first tick was lost)
        self.last_env = env_msg
        if first:
            self._begin(env_msg, x, env)
            if self._ask(k, out):  # the robots choose the episode's first behavior: the tick waits for their vote
                self.owed = lambda later: self._switch(env_msg, shares, x, env, ended, regrouped, first, later)
                return
        self._switch(env_msg, shares, x, env, ended, regrouped, first, out)

    def _switch(
        self,
        env_msg: dict,
        shares: np.ndarray | None,
        x: np.ndarray,
        env: dict,
        ended: bool,
        regrouped: bool,
        first: bool,
        out: list[Effect],
    ) -> None:
        """The tick's switching (:meth:`Coordinator.switch`): the energy, an interval that ends, the next behavior."""
        c, k, step = self.c, env_msg["tick"], env_msg["step"]
        self.episode_ages.append(env_msg["ages"])
        # The first tick of a behavior has no shares yet: its energy is not below any threshold.
        energy = network_energy(shares[None]) if shares is not None else np.full(1, np.inf)
        if shares is not None:
            self.energy = float(energy[0])
        due = c.switch(energy, np.array([step]), np.array([ended]), x, env, np.ones(1, dtype=bool), lambda b: None)
        waits = self._ask(k, out)  # (decentralized: the interval that ended, and the next choice, to the robots)
        if ended:
            self._finish(env_msg, out)
            return
        if waits:
            self.owed = lambda later: self._rest(env_msg, x, env, regrouped, first, bool(due[0]), later)
            return
        self._rest(env_msg, x, env, regrouped, first, bool(due[0]), out)

    def _rest(
        self, env_msg: dict, x: np.ndarray, env: dict, regrouped: bool, first: bool, due: bool, out: list[Effect]
    ) -> None:
        """The rest of the tick once its behavior is known: what the robots must hear of it, reward and tuning."""
        c, k, step = self.c, env_msg["tick"], env_msg["step"]
        if first or due:  # the episode's first behavior takes effect now, a switch at the next tick
            self._new_behavior(k if first else k + 1, out)
        elif regrouped:  # the same behavior, its graph for the robots left (or back)
            c.regraph(0, x[0])
            self._new_behavior(k + 1, out)
        if first:
            self._publish_params(k, out)
        if c.members is not None:
            self.degraded_steps += 1
        c.reward_and_tune(x, env, np.array([step]))
        self._publish_params(k + 1, out)

    def _sighting(self, k: int, first: int) -> complex | None:
        """The newest sighting robots reported for a tick of this episode (from its ``first`` tick) up to ``k``,
        if any; those are used up, and older ones dropped (lockstep: only tick ``k``'s can be there)."""
        ticks = [t for t in self.sightings if t <= k]
        newest = max((t for t in ticks if t >= first), default=None)
        point = None if newest is None else self.sightings[newest]
        for t in ticks:
            del self.sightings[t]
        return point

    def _go_past_lost(self, out: list[Effect]) -> None:
        """Real time: the world does not wait for the coordinator, so an environment message lost (a link down
        while a process was stopped or starved) never comes again. Once a later one is in, go on from it: an
        episode whose last tick was lost ends at the last one taken; one whose first was lost begins at the first
        that came. (Lockstep: the world waits, and the resends bring every tick.)"""
        if not self.realtime or self.tick in self.envs or not self.envs:
            return
        later = min(self.envs)
        self.skipped += later - self.tick
        last = self.last_env
        if last is not None and not last["ended"] and self.envs[later]["episode"] != last["episode"]:
            self.step(dict(last, ended=True), None, out)  # its own last tick taken, as its end
        self.tick = later

    def _ready(self) -> tuple[dict, np.ndarray | None] | None:
        env_msg = self.envs.get(self.tick)
        if env_msg is None:
            return None
        if env_msg["step"] == 0 or env_msg["ended"]:
            return env_msg, None
        if self.realtime:
            shares = np.where(np.isnan(self.latest_share), np.inf, self.latest_share)  # unheard: not converged
            return env_msg, self._of_members(shares)
        heard = self.heard.get(self.tick)
        if heard is None or not self._all_shares_in(heard):
            return None
        return env_msg, self._of_members(self.shares[self.tick])

    def _all_shares_in(self, heard: set[int]) -> bool:
        """Lockstep: whether the share of every robot the tick awaits is in ``heard`` (all N, the common case, is told
        by the count alone: this is asked at each share)."""
        return len(heard) == self.model.n or (self.spec.degrade and heard.issuperset(self._awaited()))

    def _awaited(self) -> list[int]:
        """Whose shares a lockstep tick waits for: every robot's, or in a degraded run the members' still in the
        team."""
        if not self.spec.degrade:
            return list(range(self.model.n))
        return np.intersect1d(self.members(), self.tokens.team()).tolist()

    def _of_members(self, shares: np.ndarray) -> np.ndarray:
        """The shares that make the energy: the members' (the others stand by, or are gone)."""
        if self.c.members is None:
            return shares
        kept = np.zeros_like(shares)
        kept[self.c.members] = shares[self.c.members]
        return kept

    def _advance(self, now: float, out: list[Effect]) -> None:
        """Every tick whose inputs are all in, in order (none while a tick waits for the robots' vote)."""
        while not self.done and self.owed is None:
            self._go_past_lost(out)
            ready = None if self.done else self._ready()
            if ready is None:
                return
            self.step(*ready, out)
            self.envs.pop(self.tick, None)
            self.shares.pop(self.tick, None)
            self.heard.pop(self.tick, None)
            self.tick += 1
            self.waiting_since = now

    # --- status and the run ------------------------------------------------------------

    def rejected_counts(self) -> dict:
        """The payloads dropped so far: the coordinator's own (by reason), the world's and the robots'."""
        own = dict(self.rejected.counts)
        coordinator, world, robots = sum(own.values()), self.world_rejects, int(self.robot_rejects.sum())
        return {
            "coordinator": coordinator,
            "world": world,
            "robots": robots,
            "reasons": own,
            "total": coordinator + world + robots,
        }

    def overridden(self) -> list[dict]:
        """The robots an operator has taken from the swarm now, by the rule the robots obey, and by whom."""
        bridge_up = self.tokens.up("bridge", OVERRIDING_BRIDGE)
        return [
            {
                "robot": i,
                "override": describe(msg),
                "mode": override_mode(msg),
                "session": source,
                "bridge": f"bridge/{OVERRIDING_BRIDGE}",
            }
            for i, (msg, source) in sorted(self.overrides.items())
            if in_force(msg, bridge_up)
        ]

    def _known(self) -> dict:
        """What the team knows of the object its robots must sense (search: whether the box is found, where), for
        the status; ``{}`` for a mission the world tells the coordinator of."""
        env = self.known
        if env is None or not self.model.mission.senses:
            return {}
        box = complex(env["known"][0])
        return {"found": bool(env["found"][0]), "box": [box.real, box.imag]}

    def outcome(self, stopped_by: dict | None) -> dict:
        """The run as it ended: every finished episode, whether its episodes are all done, the stop that ended it
        otherwise (its reason and the session it came from), and the payloads dropped."""
        partial = self.partial()
        return {
            "episodes": [e.as_dict(self.model.dt) for e in self.finished],
            "partial": None if partial is None else partial.as_dict(self.model.dt),  # the episode a stop cut short
            "done": self.done,
            "stopped_by": stopped_by,
            "rejected": self.rejected_counts(),
        }

    def status(self) -> bytes:
        c, lib = self.c, self.model.library
        phi = complex(c.phi[0])
        q = self.learning.learner.q if self.learning else getattr(self.policy, "q", None)
        if q is not None and np.ndim(q) == 3:  # the robots' own tables (decentralized): their mean, as last heard
            q = np.asarray(q).mean(axis=0)
        shares = self.latest_share if self.realtime else self.shares.get(self.tick - 1, np.zeros(self.model.n))
        return wire.encode(
            "status",
            tick=self.tick,
            episode=max(self.episode, 0),
            behavior=lib.names[int(c.behavior[0])],
            epoch=max(self.epoch, 0),
            theta=float(c.theta[0]),
            phi=[phi.real, phi.imag],
            energy=self.energy if np.isfinite(self.energy) else 0.0,
            threshold=float(c.threshold[0]),
            shares=np.nan_to_num(shares, nan=0.0, posinf=0.0).tolist(),
            q=[] if q is None else np.asarray(q).tolist(),
            known=self._known(),
            episodes=[e.as_dict(self.model.dt) for e in self.finished[-KEEP_EPISODES:]],
            switches=list(self.switches),
            rejected=self.rejected_counts(),
            done=self.done,
            alive={
                "world": self.tokens.up("world", "0"),
                "robots": [r for r in map(wire.number, self.tokens.ids("agent")) if r is not None and r < self.model.n],
            },
            lost=list(self.lost),
            waiting=self.tokens.missing(self.model.n, "world", self.spec.degrade),
            team=self.members().tolist(),
            overrides=self.overridden(),
        )
