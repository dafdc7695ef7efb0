"""The coordinator process: energy sums, switching, Q-learning and tuning, over Zenoh.

A thin shell over :class:`swarm.coordination.Coordinator` (a batch of one team).
For each tick it takes the world's environment message (every pose, the target
or box, whether the episode ended) and, after the first tick of a behavior, every
robot's energy share; it sums the shares, decides whether the behavior's interval
ends, and publishes the parameters for the next tick — and the next behavior,
with its graph, at a switch. It answers queries for the run's description, and
publishes a status for the live view.

A run that degrades (``--degrade``) carries on without a lost robot: at the next
tick the running behavior's graph is built again for the robots left (a new
epoch; the interval, its parameters and the learning go on), the energy is theirs
alone, and so are the state, reward and tuning. A robot that comes back joins
again, the same way, once it has sent a command.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import zenoh

from swarm import wire
from swarm.coordination import CONVERGED, DWELL, ENDED, Coordinator
from swarm.graphs import MIN_TEAM
from swarm.learning import schedules
from swarm.mavlink import OVERRIDING_BRIDGE, describe, in_force
from swarm.model import Model
from swarm.net.process import Participant
from swarm.net.session import Presence, Received, wait_alive
from swarm.policies import EpisodePolicy, Learner, Policy
from swarm.robot import from_poses
from swarm.run import RunSpec

KEEP_EPISODES = 200  # finished episodes the status carries (the live view's returns plot)
KEEP_SWITCHES = 20  # switches the status carries (the live view's log)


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
        }


@dataclass
class Learning:
    """``--learn``: Algorithm 1 online, with the engine's schedules over the run's episodes."""

    learner: Learner
    episodes: int
    checkpoint: Callable[[Learner, int], None]
    epsilons: np.ndarray = field(init=False)
    alphas: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.epsilons, self.alphas = schedules(self.learner.spec, self.episodes)

    def episode(self, e: int) -> EpisodePolicy:
        k = min(e, self.episodes - 1)
        return self.learner.episode_with(float(self.epsilons[k]), float(self.alphas[k]))


class CoordinatorProcess:
    """The coordinator of one swarm run (see the module docstring)."""

    def __init__(
        self, participant: Participant, spec: RunSpec, policy: Policy | None, learning: Learning | None = None
    ):
        if (policy is None) == (learning is None):
            raise ValueError("give a policy to run or a learner, not both")
        self.p, self.spec, self.policy, self.learning = participant, spec, policy, learning
        self.model: Model = spec.model()
        n = self.model.n
        self.c = Coordinator(self.model, 1)
        self.emulator = self.model.table["emulator"]
        self.realtime = spec.clock == "realtime"
        self.epoch = -1
        self.behavior_payload = b""  # the running behavior's message, to send again as it was
        self.epoch_at: dict[int, int] = {}  # tick -> epoch of the behavior the robots run at it
        self.envs: dict[int, dict] = {}
        self.shares: dict[int, np.ndarray] = {}
        self.heard: dict[int, np.ndarray] = {}
        self.latest_share = np.full(n, np.nan)  # real time: each robot's latest share at the current epoch
        self.robot_rejects = np.zeros(n, dtype=int)
        self.world_rejects = 0
        self.tick = 0  # the next tick to process
        self.energy = float("nan")
        self.finished: list[EpisodeSummary] = []
        self.switches: deque[dict] = deque(maxlen=KEEP_SWITCHES)
        self.episode = -1
        self.last_status = 0.0
        self.done = False
        self._run_payload = spec.encode()
        self.failure: Exception | None = None
        self.waiting_since = time.monotonic()
        self.degraded_steps = 0  # of this episode
        box, session, keys = participant.mailbox, participant.session, participant.keys
        self.presence = Presence(session, keys)
        box.serve(self._on_message)
        box.impair(spec, n + 1, {"cmd"})  # the robots' commands (and shares) come over their links
        box.subscribe(session, keys.env, "env")
        box.subscribe(session, keys.all_robots("cmd"), "cmd")  # the commands carry the energy shares
        box.subscribe(session, keys.all_robots("override"), "override")  # shown: who takes robots from the swarm
        self.overrides: dict[
            int, tuple[dict, str | None]
        ] = {}  # robot -> its latest override and the session it came from
        self._queryable = session.declare_queryable(keys.run, self._answer)
        # A robot that (re)joins mid-behavior asks for it: behaviors are put only at a switch.
        self._behavior_queryable = session.declare_queryable(keys.behavior, self._answer_behavior)
        participant.announce()

    def _answer(self, query: zenoh.Query) -> None:
        query.reply(self.p.keys.run, self._run_payload)

    def _answer_behavior(self, query: zenoh.Query) -> None:
        payload = self.behavior_payload  # one read: a switch may replace it meanwhile
        if payload:
            query.reply(self.p.keys.behavior, payload)

    # --- what arrives --------------------------------------------------------------

    def handle(self, kind: str, msg: dict, source: str | None = None) -> None:
        if kind == "override":
            self.overrides[msg["robot"]] = (msg, source)
            return
        if kind == "env":
            if msg["tick"] >= self.tick:
                self.envs[msg["tick"]] = msg
            self.world_rejects = msg["rejected"]
            return
        i, k = msg["robot"], msg["tick"]
        self.robot_rejects[i] = msg["rejected"]
        if self.spec.degrade:
            self.presence.answered(i)
        expected = self.epoch_at.get(k, self.epoch)
        if msg["epoch"] != expected:
            if self.realtime and msg["epoch"] < expected:
                return  # real time: a robot still on the previous behavior; late, not bad
            # Lockstep, or a behavior not yet decided: no robot computing honestly sends that.
            self.p.mailbox.reject("stale epoch" if msg["epoch"] < expected else "wrong epoch")
            return
        if self.realtime:
            if msg["epoch"] == self.epoch:
                self.latest_share[i] = msg["share"]
            return
        if k < self.tick:
            return  # a tick already decided (an episode's first tick needs no shares)
        shares = self.shares.setdefault(k, np.zeros(self.model.n))
        heard = self.heard.setdefault(k, np.zeros(self.model.n, dtype=bool))
        shares[i], heard[i] = msg["share"], True

    # --- a tick ------------------------------------------------------------------------

    def _stuck(self, waited: float, resend_after: float) -> bool:
        """Lockstep: this tick's commands are overdue (a robot may have missed the behavior or parameters)."""
        return not self.realtime and self.epoch >= 0 and self.tick in self.envs and waited > resend_after

    def _publish_behavior(self, tick: int) -> None:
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
            prev=g.prev[0].tolist(),
            next=g.nxt[0].tolist(),
            members=self.members().tolist(),
        )
        self.p.out.put(self.p.keys.behavior, self.behavior_payload)
        self.switches.append(
            {
                "tick": tick,
                "episode": self.episode,
                "behavior": lib.names[m],
                "theta": float(c.theta[0]),
                "state": int(c.state[0]),
            }
        )

    def _publish_params(self, tick: int) -> None:
        c = self.c
        phi = complex(c.phi[0])
        self.epoch_at[tick] = self.epoch
        self.epoch_at.pop(tick - 64, None)
        self.p.out.put(
            self.p.keys.params,
            wire.encode("params", tick=tick, epoch=self.epoch, theta=float(c.theta[0]), phi=[phi.real, phi.imag]),
        )

    def members(self) -> np.ndarray:
        """The robots the running behavior's graph spans (ascending)."""
        return np.arange(self.model.n) if self.c.members is None else self.c.members

    def _regroup(self) -> bool:
        """Degraded run: whether the team changed since the graphs were built (and if so, take it)."""
        team = self.presence.team()
        if team.size < MIN_TEAM or np.array_equal(team, self.members()):
            return False
        self.c.carry_on(team)
        return True

    def _new_behavior(self, tick: int) -> None:
        self.epoch += 1
        self.latest_share[:] = np.nan
        self._publish_behavior(tick)

    def _begin(self, env_msg: dict, x: np.ndarray, env: dict) -> None:
        self.episode = env_msg["episode"]
        _, policy_rng = self.spec.generators(self.episode)
        if self.learning is not None:
            policy = self.learning.episode(self.episode)
        else:
            assert self.policy is not None  # one of the two (checked when built)
            policy = self.policy.episode(policy_rng)
        self.degraded_steps = 0
        self.c.begin(0, policy, policy_rng, x[0], env)

    def _finish(self, env_msg: dict) -> None:
        c = self.c
        self.finished.append(
            EpisodeSummary(
                env_msg["episode"],
                float(c.ret[0]),
                env_msg["step"],
                env_msg["reached"],
                env_msg["collisions"],
                env_msg["min_separation"],
                len(c.intervals[0]),
                env_msg["paused"],
                self.degraded_steps * self.model.dt,
            )
        )
        done = self.spec.first + len(self.finished)  # a resumed run counts the episodes before it
        if self.learning is not None:
            self.learning.checkpoint(self.learning.learner, done)
        if self.spec.episodes and done >= self.spec.episodes:
            self.done = True

    def step(self, env_msg: dict, shares: np.ndarray | None) -> None:
        """Tick ``env_msg['tick']``: the engine's coordinator part, in the engine's order."""
        c, model, mission = self.c, self.model, self.model.mission
        k, step = env_msg["tick"], env_msg["step"]
        _, _, x = from_poses([env_msg["poses"]], model.robot.projection_distance)
        env = mission.observed_env(complex(*env_msg["point"]))
        ended = env_msg["ended"]
        regrouped = self.spec.degrade and not ended and self._regroup()
        if step == 0:
            self._begin(env_msg, x, env)
            if not ended:
                self._new_behavior(k)
                self._publish_params(k)
        if ended:
            s_now = int(mission.observe(c.team(x), env)[0])
            c.close(0, step, s_now, ENDED)
            self._finish(env_msg)
            return
        if step > 0:
            assert shares is not None, "a tick after the first comes with the robots' shares"
            energy = np.add.reduce(shares[None], axis=-1)
            self.energy = float(energy[0])
            due, converged = c.due(energy, np.array([step]), np.zeros(1, dtype=bool))
            if due[0]:
                s_now = int(mission.observe(c.team(x), env)[0])
                c.close(0, step, s_now, CONVERGED if converged[0] else DWELL)
                c.decide(0, s_now, x[0], env, step)
                self._new_behavior(k + 1)  # a switch decided at tick k takes effect at tick k + 1
            elif regrouped:  # the same behavior, its graph for the robots left (or back)
                c.regraph(0, x[0])
                self._new_behavior(k + 1)
        if c.members is not None:
            self.degraded_steps += 1
        c.accrue(mission.reward(c.team(x), env) * model.dt)
        c.tune(x, env, c.tuning)
        self._publish_params(k + 1)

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
        if heard is None or not heard[self._awaited()].all():
            return None
        return env_msg, self._of_members(self.shares[self.tick])

    def _awaited(self) -> np.ndarray | slice:
        """Whose shares a lockstep tick waits for: every robot's, or in a degraded run the members' still in the
        team."""
        if not self.spec.degrade:
            return slice(None)
        return np.intersect1d(self.members(), self.presence.team())

    def _of_members(self, shares: np.ndarray) -> np.ndarray:
        """The shares that make the energy: the members' (the others stand by, or are gone)."""
        if self.c.members is None:
            return shares
        kept = np.zeros_like(shares)
        kept[self.c.members] = shares[self.c.members]
        return kept

    # --- status and the run ------------------------------------------------------------

    def rejected(self) -> dict:
        """The payloads dropped so far: the coordinator's own (by reason), the world's and the robots'."""
        own = dict(self.p.mailbox.rejected.counts)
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
        bridge_up = self.presence.up("bridge", OVERRIDING_BRIDGE)
        return [
            {"robot": i, "override": describe(msg), "session": source, "bridge": f"bridge/{OVERRIDING_BRIDGE}"}
            for i, (msg, source) in sorted(self.overrides.items())
            if in_force(msg, bridge_up)
        ]

    def outcome(self) -> dict:
        """The run as it ended: every finished episode, whether its episodes are all done, the stop that ended it
        otherwise (its reason and the session it came from), and the payloads dropped."""
        return {
            "episodes": [e.as_dict(self.model.dt) for e in self.finished],
            "done": self.done,
            "stopped_by": self.p.stopped_by,
            "rejected": self.rejected(),
        }

    def status(self) -> bytes:
        c, lib = self.c, self.model.library
        phi = complex(c.phi[0])
        q = self.learning.learner.q if self.learning else getattr(self.policy, "q", None)
        rejected = self.rejected()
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
            episodes=[e.as_dict(self.model.dt) for e in self.finished[-KEEP_EPISODES:]],
            switches=list(self.switches),
            rejected=rejected,
            done=self.done,
            alive={
                "world": "0" in self.presence.ids("world"),
                "robots": [int(i) for i in self.presence.ids("agent") if i.isdigit()],
            },
            lost=self.presence.losses(),
            waiting=self.presence.missing(self.model.n, "world", self.spec.degrade),
            team=self.members().tolist(),
            overrides=self.overridden(),
        )

    def _advance(self) -> None:
        """Every tick whose inputs are all in, in order."""
        while not self.done and (ready := self._ready()) is not None:
            self.step(*ready)
            self.envs.pop(self.tick, None)
            self.shares.pop(self.tick, None)
            self.heard.pop(self.tick, None)
            self.tick += 1
            self.waiting_since = time.monotonic()

    def _on_message(self, got: Received) -> None:
        """A message, on the thread that received it (under the mailbox's lock): act on it at once."""
        try:
            self.handle(got.kind, got.msg, got.source)
            self._advance()
        except Exception as exc:  # zenoh would swallow it on its thread: end the loop with it
            self.failure = exc
            self.p.stop.set()

    def run(self) -> list[EpisodeSummary]:
        """Serve the run until its episodes are done (or until stopped); returns the episodes."""
        p, n = self.p, self.model.n
        timeout = self.emulator["startup_timeout"]
        wait_alive(p.session, p.keys, "agent", {str(i) for i in range(n)}, timeout, p.stop.is_set)
        wait_alive(p.session, p.keys, "world", {"0"}, timeout, p.stop.is_set)
        self.presence.enlist(n)
        period = 1.0 / self.emulator["status_rate"]
        resend_after = self.emulator["resend_after"]
        lock = p.mailbox.lock
        with lock:
            self.waiting_since = time.monotonic()
        while not p.stop.wait(0.05) and not self.done:
            with lock:
                if self.spec.degrade:
                    self._advance()  # a robot lost while its tick's share was awaited: go on without it
                if self._stuck(time.monotonic() - self.waiting_since, resend_after):
                    self.waiting_since = time.monotonic()
                    self.p.out.put(p.keys.behavior, self.behavior_payload)  # the very same bytes
                    self._publish_params(self.tick)  # a robot may have missed them: they are idempotent
                now = time.monotonic()
                if now - self.last_status >= period:
                    self.last_status = now
                    p.out.put(p.keys.status, self.status())
        if self.failure is not None:
            raise self.failure
        with lock:
            p.out.put(p.keys.status, self.status())
            if self.done:
                p.say_stop(self.tick, "done")
            return self.finished
