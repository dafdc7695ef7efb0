"""A whole swarm's nodes in one process, on an in-memory bus and a virtual clock: deterministic, and fast.

The world, the coordinator and every robot are the very nodes the processes run;
the bus carries each :class:`~swarm.nodes.effects.Put` to whoever would hear it
over Zenoh — encoded, then decoded and checked as a mailbox does (a bad payload is
dropped and counted by its receiver) — and answers each
:class:`~swarm.nodes.effects.Ask` as the queryables do. Time is virtual: every
message takes ``latency`` seconds, and the clock jumps to the next delivery or
timer (``jitter`` spreads each delay, drawn from the run's seed). A lockstep
episode here is the engine's episode bit for bit; a real-time one
is the emulator's real-time protocol with no scheduler in the way.

Faults are a call away: ``lose`` loses the deliveries it picks, :meth:`Bus.lose` drops a robot's liveliness token (its
node then hears nothing and says nothing), :meth:`Bus.restore` brings it back,
:meth:`Bus.inject` puts any payload on any topic.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from swarm import wire
from swarm.nodes.coordinator import CoordinatorNode, Learning
from swarm.nodes.effects import Ask, Carrier, Effect, Follow, Log, Put, Save, Unfollow, carry
from swarm.nodes.robot import HeardStates, RobotNode, burst_end
from swarm.nodes.world import WorldNode
from swarm.policies import Policy
from swarm.run import RunSpec
from swarm.wire import RejectCounter

TEND = 0.05  # s of virtual time between two looks of the nodes without timers (the shells look as often)
ROBOT_TOPICS = {
    "odom",
    "state",
    "cmd",
    "override",
    "vehicle",
    "table",
    "vote",
}  # keys robot/<i>/<topic>; the rest are the swarm's


@dataclass
class Delivery:
    """A payload on its way: when it arrives, and in what order among those that arrive together."""

    at: float
    seq: int
    to: str  # "world", "coordinator" or the robot's id
    kind: str
    robot: int | None  # the robot of the key it was put on
    msg: dict | str  # the checked message, or why it was rejected
    source: str | None = None


class Bus:
    """Every node of one swarm run, connected in memory (see the module docstring)."""

    def __init__(
        self,
        spec: RunSpec,
        policy: Policy | None = None,
        learning: Learning | None = None,
        latency: float = 0.0,
        on_env: Callable[[dict], None] | None = None,
        lose: Callable[[Delivery], bool] | None = None,
        jitter: float = 0.0,
        per_process: int = 1,
    ):
        self.spec, self.latency, self.on_env, self.lose_if = spec, latency, on_env, lose
        self.jitter = jitter  # s: each delivery takes latency ± up to this, uniformly (drawn from the run's seed)
        self._jitter_rng = np.random.Generator(np.random.PCG64([spec.seed, 8]))
        self.lost: list[Delivery] = []  # what ``lose`` took
        self.coordinator = CoordinatorNode(spec, policy, learning, RejectCounter())
        self.world = WorldNode(spec, RejectCounter())
        n = self.n = self.world.model.n
        # Robots ``per_process`` to a process (``--robots-per-process``): a process's robots are computed together
        # once the deliveries of a moment are in, as the robot process computes them at a burst's end.
        self.per_process = per_process
        views = range(0, n, per_process) if per_process > 1 else ()
        self._views = [HeardStates(n) for _ in views]  # (a process's robots share one)
        self.robots = [self._robot(i) for i in range(n)]
        self.context = wire.Context(n)
        self.now = 0.0
        self.following: list[set[int]] = [set() for _ in range(n)]
        self.up = set(range(n))  # the robots whose tokens are up
        self.logs: list[str] = []
        self.status: dict | None = None  # the coordinator's latest
        self._queue: list[tuple[float, int, Delivery]] = []  # (at, seq, delivery): compared as tuples, in C
        self._seq = 0
        self._tend_at = TEND
        for role, ident in [("world", "0"), ("coordinator", "0"), *(("agent", str(i)) for i in range(n))]:
            self._token(role, ident, True)

    # --- liveliness and faults ------------------------------------------------------

    def _token(self, role: str, ident: str, up: bool) -> None:
        self.coordinator.alive(role, ident, up, self.now)
        if role != "world":
            self.world.alive(role, ident, up)
        for i, robot in enumerate(self.robots):
            if i in self.up and (role != "agent" or (self.spec.degrade and ident != str(i))):
                robot.alive(role, ident, up)

    def lose(self, robot: int) -> None:
        """Robot ``robot``'s process dies: its token drops, it hears nothing and puts nothing."""
        self.up.discard(robot)
        self._token("agent", str(robot), False)

    def _robot(self, i: int) -> RobotNode:
        together = self.per_process > 1  # (and then one view of the states heard, as the robot process keeps)
        view = self._views[i // self.per_process] if together else None
        return RobotNode(self.spec, i, RejectCounter(), together=together, heard=view)

    def restore(self, robot: int) -> None:
        """Robot ``robot`` starts again, a new node that knows nothing yet (but, packed, the states its process's
        view holds: it shares that view)."""
        self.robots[robot] = node = self._robot(robot)
        self.following[robot] = set()
        self.up.add(robot)
        for role, ident in [("world", "0"), ("coordinator", "0")]:
            node.alive(role, ident, True)
        if self.spec.degrade:
            for j in self.up - {robot}:
                node.alive("agent", str(j), True)
        self._token("agent", str(robot), True)

    def inject(self, topic: str, robot: int | None, payload: bytes, source: str | None = None) -> None:
        """Put ``payload`` on ``topic`` (robot ``robot``'s, or the swarm's) as any participant could."""
        self._put(Put(topic, robot, payload), source)

    # --- carrying effects -----------------------------------------------------------

    def _check(self, kind: str, robot: int | None, payload: bytes) -> dict | str:
        """The message a payload holds, checked as every mailbox checks it (once: every receiver would find the
        same), or the reason it is dropped."""
        try:
            msg = wire.decode(kind, payload, self.context)
        except wire.Rejected as exc:
            return exc.reason
        if msg.get("robot") is not None and robot is not None and msg["robot"] != robot:
            return "wrong key"
        return msg

    def _send(self, to: list[str], kind: str, robot: int | None, payload: bytes, source: str | None = None) -> None:
        msg = self._check(kind, robot, payload)
        for who in to:
            self._seq += 1
            delay = self.latency + (self._jitter_rng.uniform(-self.jitter, self.jitter) if self.jitter else 0.0)
            d = Delivery(self.now + max(delay, 0.0), self._seq, who, kind, robot, msg, source)
            if self.lose_if is not None and self.lose_if(d):
                self.lost.append(d)
            else:
                heapq.heappush(self._queue, (d.at, d.seq, d))

    def _put(self, put: Put, source: str | None = None) -> None:
        topic, robot, payload = put.topic, put.robot, put.payload
        if topic == "odom" and robot is not None:
            self._send([str(robot)], topic, robot, payload)
        elif topic == "state":
            self._send([str(j) for j in range(self.n) if robot in self.following[j]], topic, robot, payload)
        elif topic == "cmd":
            self._send(["world", "coordinator"], topic, robot, payload)
        elif topic in ("behavior", "params", "learn"):
            self._send([str(j) for j in range(self.n)], topic, None, payload)
        elif topic == "table":  # to every other robot (the ring neighbours read it) and the coordinator (a copy)
            self._send([str(j) for j in range(self.n) if j != robot] + ["coordinator"], topic, robot, payload)
        elif topic == "vote":
            self._send(["coordinator"], topic, robot, payload)
        elif topic == "env":
            self._send(["coordinator"], topic, None, payload)
            if self.on_env is not None:
                self.on_env(wire.decode("env", payload, self.context))
        elif topic == "status":
            self.status = wire.decode("status", payload, self.context)
        elif topic == "override" and robot is not None:
            self._send([str(robot), "coordinator"], topic, robot, payload, source)
        elif topic == "vehicle":
            self._send(["world"], topic, robot, payload)

    def _carry(self, who: str, effects: list[Effect]) -> None:
        carry(effects, BusCarrier(self, who))

    def _answers(self, ask: Ask) -> list[bytes]:
        """What the queryable of the asked would answer (a dead robot answers nothing)."""
        if ask.what == "env":
            return self.world.env_payloads()
        answer: bytes | None
        if ask.robot is None:
            answer = self.coordinator.behavior_payload
        elif ask.what == "cmd":
            answer = self.world.command_payload(ask.robot)
        else:
            answer = self.robots[ask.robot].latest_state if ask.robot in self.up else None
        return [answer] if answer else []

    def _deliver(self, d: Delivery) -> None:
        if d.to == "world":
            node: WorldNode | CoordinatorNode | RobotNode = self.world
        elif d.to == "coordinator":
            node = self.coordinator
        elif int(d.to) in self.up:
            node = self.robots[int(d.to)]
        else:
            return  # a dead robot hears nothing
        msg = d.msg
        if isinstance(msg, str):
            node.rejected.add(msg)
            return
        if isinstance(node, RobotNode):
            self._carry(d.to, node.receive(d.kind, msg, d.at, d.source))
        elif isinstance(node, CoordinatorNode):
            self._carry(d.to, node.receive(d.kind, msg, d.at, d.source))
        else:
            self._carry(d.to, node.receive(d.kind, msg, d.at))

    # --- the clock ------------------------------------------------------------------

    def _tend(self, now: float, everyone: bool) -> None:
        """The nodes whose timers are due (``everyone``: the periodic look of those without timers too)."""
        for i in sorted(self.up):
            robot = self.robots[i]
            wake = robot.wake_at()
            if everyone or (wake is not None and wake <= now):
                self._carry(str(i), robot.tend(now))
        wake = self.world.wake_at()
        if everyone or (wake is not None and wake <= now):
            self._carry("world", self.world.tend(now))
        wake = self.coordinator.wake_at()
        if everyone or (wake is not None and wake <= now):
            self._carry("coordinator", self.coordinator.tend(now))

    def _next_timer(self) -> float:
        wakes = [w for w in (r.wake_at() for i, r in enumerate(self.robots) if i in self.up) if w is not None]
        wakes += [w for w in (self.world.wake_at(), self.coordinator.wake_at()) if w is not None]
        return min([self._tend_at, *wakes])

    def start(self) -> None:
        """The run begins, as the shells begin it once everyone is up: the coordinator, then the world."""
        self._carry("coordinator", self.coordinator.start(self.now))
        self._carry("world", self.world.start(self.now))

    def run(self, until: float = 3600.0) -> list[dict]:
        """Run until the run's episodes are done (or ``until`` s of virtual time); the coordinator's episodes."""
        self.start()
        while not self.coordinator.done and self.now <= until:
            self.step()
        return [e.as_dict(self.world.model.dt) for e in self.coordinator.finished]

    def step(self) -> None:
        """The next event: every delivery due first, else the next timer."""
        if self._queue and self._queue[0][0] <= self.now:  # no timer can be due before now: it would have run
            self._deliver(heapq.heappop(self._queue)[2])
        else:
            timer = self._next_timer()
            if self._queue and self._queue[0][0] <= timer:
                d = heapq.heappop(self._queue)[2]
                self.now = max(self.now, d.at)
                self._deliver(d)
            else:
                self.now = max(self.now, timer)
                everyone = self.now >= self._tend_at
                if everyone:
                    self._tend_at = self.now + TEND
                self._tend(self.now, everyone)
        if self.per_process > 1 and not (self._queue and self._queue[0][0] <= self.now):
            self._compute_together()

    def _compute_together(self) -> None:
        """The moment's deliveries are in: each process's robots whose ticks can be computed, together."""
        up = sorted(self.up)
        for first in range(0, self.n, self.per_process):
            process = [self.robots[i] for i in up if first <= i < first + self.per_process]
            for i, out in burst_end(process, self.now).items():
                self._carry(str(i), out)


class BusCarrier(Carrier):
    """The effects of node ``who`` (``world``, ``coordinator`` or a robot's id), carried on the bus as its shell
    carries them over Zenoh."""

    def __init__(self, bus: Bus, who: str):
        self.bus, self.who = bus, who

    def put(self, e: Put) -> None:
        self.bus._put(e)

    def follow(self, e: Follow) -> None:
        self.bus.following[int(self.who)].add(e.robot)

    def unfollow(self, e: Unfollow) -> None:
        self.bus.following[int(self.who)].discard(e.robot)

    def ask(self, e: Ask) -> None:
        for answer in self.bus._answers(e):
            self.bus._send([self.who], e.what, e.robot, answer)

    def log(self, e: Log) -> None:
        self.bus.logs.append(e.line)

    def save(self, e: Save) -> None:
        learning = self.bus.coordinator.learning
        if learning is not None:
            learning.checkpoint(learning.learner, e.episodes)
