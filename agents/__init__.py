"""The robot process: neighbour states in, wheel command out, over Zenoh.

A thin shell over :func:`swarm.model.robot_control` and
:func:`swarm.model.robot_speeds`. Robot ``i`` knows its own odometry (pose and
the centres it senses), the behavior the coordinator told it to run, and the
states its graph neighbours publish — nothing else. For each tick it publishes
its state, waits for its neighbours' states of that tick (in real time only until
half a step has passed, then it uses the latest ones younger than
``emulator.state_max_age``), and publishes its command with its energy share.

It subscribes only to its neighbours' state keys, again at every switch; a
neighbour new to it is also asked for its latest state, because a state it put
before the subscription reached it would otherwise be missed.

It commands only while the world and the coordinator hold their liveliness
tokens: without the world its odometry may come from elsewhere (a vehicle) but
nothing keeps the team safe; without the coordinator its behavior and parameters
go stale. It holds — sends nothing — until both are back.

In a run that degrades (``--degrade``) it does not wait for a neighbour whose
token has dropped (that neighbour's last state stands in until the coordinator
rebuilds the graph, a tick later), and while the running graph leaves it out
(it came back, and is not in the team yet) it stands by: a zero command and a
zero share each tick.

An operator's override (from ``swarm bridge gcs``) takes precedence over the
behavior while that bridge holds its token: disarmed or in HOLD the robot stands
still, in GUIDED it drives at the operator's velocity through the same safety
filter; its share is still the behavior's.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, replace

import numpy as np
import zenoh

from swarm import wire
from swarm.behaviors import TeamGraph
from swarm.mavlink import OVERRIDING_BRIDGE, describe, in_force
from swarm.model import Model, neighbours, robot_control, robot_speeds
from swarm.net.process import Participant, log
from swarm.net.session import Presence, Received
from swarm.robot import from_poses
from swarm.run import RunSpec


@dataclass
class Running:
    """The behavior a robot runs: its epoch, graph and the robots it must hear from."""

    epoch: int
    graph: TeamGraph
    cyclic: bool
    needs: np.ndarray
    member: bool  # whether the graph spans this robot (else it stands by)


def graph_of(msg: dict) -> TeamGraph:
    """The graph a behavior message carries (the slots are the coordinator's business)."""
    n = len(msg["prev"])
    return TeamGraph(
        slot=np.arange(n),
        adjacency=np.array(msg["adjacency"]),
        lengths2=np.array(msg["lengths2"]),
        leader_gain=np.array(msg["leader_gain"]),
        prev=np.array(msg["prev"]),
        nxt=np.array(msg["next"]),
        members=np.array(msg["members"]),
    )


class RobotAgent:
    """Robot ``i`` of a swarm run (see the module docstring)."""

    def __init__(self, participant: Participant, spec: RunSpec, i: int):
        self.p, self.spec, self.i = participant, spec, i
        self.model: Model = spec.model()
        n = self.model.n
        self.realtime = spec.clock == "realtime"
        self.patience = 0.5 * self.model.dt / spec.speed  # real time: how long to wait for neighbours' states
        self.max_age = self.model.table["emulator"]["state_max_age"] / spec.speed
        self.odom: dict | None = None
        self.odom_at = 0.0
        self.done_tick = -1
        self.running: Running | None = None
        self.running_msg: dict | None = None  # the behavior message of the running behavior
        self.pending: dict[int, dict] = {}  # behaviors by epoch, before their tick comes
        self.params: dict[int, dict] = {}  # by tick
        self.heard: dict[int, tuple[int, complex, float]] = {}  # neighbour -> (tick, point, arrival)
        self.subs: dict[int, zenoh.Subscriber] = {}
        self.latest_state: bytes | None = None
        self.last_cmd: bytes | None = None
        self.resend_after = self.model.table["emulator"]["resend_after"]
        self.asked_at = 0.0
        self.asked_behavior_at = -float("inf")
        self.failure: Exception | None = None
        self.seen = np.zeros(n, dtype=complex)
        self.x_team = np.zeros(n, dtype=complex)
        self.sensed = np.zeros(n, dtype=bool)
        keys, session, box = participant.keys, participant.session, participant.mailbox
        # A degraded run also watches the other robots: it does not wait for lost neighbours.
        self.presence = Presence(
            session, keys, roles=("world", "coordinator", "bridge", *(("agent",) if spec.degrade else ()))
        )
        self.override: dict | None = None  # the operator's latest, from a bridge
        self.override_source: str | None = None  # the session it said it came from
        self.obeying: tuple[str, str | None] | None = None  # the override obeyed now (logged when it changes)
        box.serve(self.on_message)
        box.impair(spec, i, {"odom", "state", "behavior", "params"})  # all that reaches a robot
        box.subscribe(session, keys.robot(i, "odom"), "odom")
        box.subscribe(session, keys.behavior, "behavior")
        box.subscribe(session, keys.params, "params")
        box.subscribe(session, keys.robot(i, "override"), "override")
        self._queryable = session.declare_queryable(keys.robot(i, "state"), self._answer)
        participant.announce()

    def _answer(self, query: zenoh.Query) -> None:
        state = self.latest_state  # one read: the loop may replace it meanwhile
        if state is not None:
            query.reply(self.p.keys.robot(self.i, "state"), state)

    # --- what arrives --------------------------------------------------------------

    def handle(self, got: Received) -> None:
        """Keep what a message says: odometry (and answer it with a state), a neighbour's state, parameters,
        a behavior to come."""
        kind, msg = got.kind, got.msg
        if kind == "odom":
            if self.odom is None or msg["tick"] > self.odom["tick"]:
                self.odom, self.odom_at = msg, got.at
                self._publish_state()
            elif msg["tick"] == self.done_tick and self.last_cmd is not None:
                self.p.out.put(self.p.keys.robot(self.i, "cmd"), self.last_cmd)  # the world asks again: ours was lost
        elif kind == "state":
            j = msg["robot"]
            if j != self.i and (j not in self.heard or msg["tick"] > self.heard[j][0]):
                self.heard[j] = (msg["tick"], complex(*msg["point"]), got.at)
        elif kind == "params":
            self.params[msg["tick"]] = msg
        elif kind == "override":
            self._take_override(msg, got.source)
        elif kind == "behavior":
            newest = max([self.running.epoch if self.running else -1, *self.pending])
            if msg["epoch"] == newest:
                if msg != self.pending.get(newest, self.running_msg):
                    self.p.mailbox.reject("conflicting behavior")  # another behavior under a known epoch
                return  # else the coordinator sent it again
            if msg["epoch"] < newest:
                self.p.mailbox.reject("stale epoch")  # an older behavior than one already known
                return
            self.pending[msg["epoch"]] = msg

    def _publish_state(self) -> None:
        odom, i, keys = self.odom, self.i, self.p.keys
        assert odom is not None, "a state answers odometry"
        centre, self.head, x = from_poses([odom["pose"]], self.model.robot.projection_distance)
        self.centre, self.x = complex(centre[0]), complex(x[0])
        epoch = self.running.epoch if self.running else 0
        self.latest_state = wire.encode(
            "state", tick=odom["tick"], epoch=epoch, robot=i, point=[self.x.real, self.x.imag], pose=odom["pose"]
        )
        self.p.out.put(keys.robot(i, "state"), self.latest_state)

    def _switch(self, msg: dict) -> None:
        """Start running a behavior: its graph, and subscriptions to exactly its neighbours."""
        graph = graph_of(msg)
        needs = neighbours(graph, self.i, msg["cyclic"])
        needs = needs[needs != self.i]
        self.running = Running(msg["epoch"], graph, msg["cyclic"], needs, self.i in msg["members"])
        self.running_msg = msg
        keys, session = self.p.keys, self.p.session
        wanted = set(needs.tolist())
        for j in set(self.subs) - wanted:
            self.subs.pop(j).undeclare()
        for j in sorted(wanted - set(self.subs)):
            self.subs[j] = self.p.mailbox.subscribe(session, keys.robot(j, "state"), "state")
            self._ask(j)  # its state for this tick may have gone out before the subscription reached it

    def _ask(self, j: int) -> None:
        """Query robot ``j`` for its latest state; the answer arrives like a published one."""
        self.p.session.get(self.p.keys.robot(j, "state"), lambda reply: self._reply(reply), timeout=5.0)

    def _reply(self, reply: zenoh.Reply, kind: str = "state") -> None:
        if reply.ok is not None:
            self.p.mailbox.post(kind, str(reply.ok.key_expr), reply.ok.payload.to_bytes())

    # --- the tick --------------------------------------------------------------------

    def ready(self, now: float) -> bool:
        """Whether the command for the latest odometry can be computed now."""
        odom = self.odom
        if odom is None or odom["tick"] <= self.done_tick:
            return False
        if not self.commanding():
            return False
        k = odom["tick"]
        params = self.params.get(k)
        if params is None:
            if not self.realtime or not self.params:
                return False
            params = self.params[max(self.params)]  # real time: the latest parameters
        for epoch in sorted(self.pending):
            if epoch <= params["epoch"]:
                self._switch(self.pending.pop(epoch))
        if self.running is None or self.running.epoch != params["epoch"]:
            if params["epoch"] not in self.pending and now - self.asked_behavior_at > self.resend_after:
                # Parameters of a behavior never received (a robot joining or restarted mid-behavior): ask.
                self.asked_behavior_at = now
                self.p.session.get(self.p.keys.behavior, lambda reply: self._reply(reply, "behavior"), timeout=5.0)
            return False
        have = all((j in self.heard and self.heard[j][0] >= k) or self._lost(j) for j in self.running.needs.tolist())
        return have or (self.realtime and now - self.odom_at >= self.patience)

    def _lost(self, j: int) -> bool:
        """Degraded run: whether neighbour ``j`` has lost its token (the tick does not wait for it)."""
        return self.spec.degrade and not self.presence.up("agent", str(j))

    def commanding(self) -> bool:
        """Whether the world and the coordinator are up (see the module docstring)."""
        return self.presence.up("world", "0") and self.presence.up("coordinator", "0")

    def compute(self, now: float) -> None:
        """This tick's command and energy share, from the robot's own odometry and its neighbours' states."""
        odom, run, i, model = self.odom, self.running, self.i, self.model
        assert odom is not None and run is not None, "compute only when ready"
        k = odom["tick"]
        params = self.params.get(k) or self.params[max(self.params)]
        x_team = self.x_team
        x_team[:] = 0.0
        x_team[i] = self.x
        graph = run.graph
        for j in run.needs.tolist():
            heard = self.heard.get(j)
            if heard is not None and (not self.realtime or now - heard[2] <= self.max_age):
                x_team[j] = heard[1]
            elif not run.cyclic:  # real time: a neighbour not heard from lately is left out
                graph = replace(graph, adjacency=graph.adjacency.copy())
                graph.adjacency[j, i] = 0.0
        phi = complex(*params["phi"])
        if not run.member:  # left out of the running graph: stand by until the coordinator takes it in
            self._command(k, run.epoch, 0.0, 0.0, 0.0)
            return
        u, share = robot_control(model.library, i, x_team, graph, run.cyclic, params["theta"], phi)
        operator = self._operator()
        if operator is not None:
            if operator["mode"] == "hold" or not operator["armed"]:
                self._command(k, run.epoch, 0.0, 0.0, share)
                return
            u = complex(*operator["velocity"])  # guided
        seen, sensed = self.seen, self.sensed
        seen[:] = 0.0
        sensed[:] = False
        ids = odom["ids"]
        if ids:
            centres = np.array(odom["centres"])
            seen[ids] = centres[:, 0] + 1j * centres[:, 1]
            sensed[ids] = True
        seen[i] = self.centre
        v, omega = robot_speeds(model, u, self.centre, complex(self.head[0]), seen, sensed)
        self._command(k, run.epoch, v, omega, share)

    def _take_override(self, msg: dict, source: str | None) -> None:
        """Keep the operator's latest override, and the session it says it came from."""
        self.override, self.override_source = msg, source

    def _operator(self) -> dict | None:
        """The operator's override in force, if any (:func:`swarm.mavlink.in_force`); each change is logged, with
        the session the override came from."""
        override = self.override
        obeyed = override if in_force(override, self.presence.up("bridge", OVERRIDING_BRIDGE)) else None
        said = None if obeyed is None else (describe(obeyed), self.override_source)
        if said != self.obeying:
            self.obeying = said
            log(
                f"robot {self.i}: "
                + (
                    "back to the swarm"
                    if said is None
                    else f"override {said[0]}, from session {said[1]} (bridge/{OVERRIDING_BRIDGE})"
                )
            )
        return obeyed

    def _command(self, k: int, epoch: int, v: float, omega: float, share: float) -> None:
        """Put tick ``k``'s command (kept, to send again if the world asks)."""
        self.last_cmd = wire.encode(
            "cmd",
            tick=k,
            epoch=epoch,
            robot=self.i,
            linear=v,
            angular=omega,
            share=share,
            rejected=self.p.mailbox.rejected.total,
        )
        self.p.out.put(self.p.keys.robot(self.i, "cmd"), self.last_cmd)
        self.done_tick = k
        for old in [t for t in self.params if t < k]:
            del self.params[old]

    def on_message(self, got: Received) -> None:
        """A message, on the thread that received it (under the mailbox's lock): act on it at once."""
        try:
            self.handle(got)
            now = time.monotonic()
            if self.ready(now):
                self.compute(now)
        except Exception as exc:  # zenoh would swallow it on its thread: end the robot's loop with it
            self.failure = exc
            self.p.stop.set()

    def run(self) -> None:
        """Serve ticks until stopped: messages are handled as they arrive; this loop keeps the time."""
        box, stop = self.p.mailbox, self.p.stop
        while not stop.is_set():
            wait = 0.1
            with box.lock:
                if self.realtime and self.odom is not None and self.odom["tick"] > self.done_tick:
                    wait = max(self.patience - (time.monotonic() - self.odom_at), 0.0)
            if stop.wait(min(wait, 0.1)):
                break
            with box.lock:
                self._tend(time.monotonic())
        if self.failure is not None:
            raise self.failure

    def _tend(self, now: float) -> None:
        """What the time alone decides: a real-time tick whose neighbours are late; a lockstep one stuck."""
        if self.ready(now):
            self.compute(now)
        elif self._stuck(now) and self.running is not None and self.odom is not None:
            self.asked_at = now
            for j in self.running.needs.tolist():
                if j not in self.heard or self.heard[j][0] < self.odom["tick"]:
                    self._ask(j)

    def _stuck(self, now: float) -> bool:
        """Lockstep: waiting on neighbours' states for longer than a message should take."""
        return (
            not self.realtime
            and self.odom is not None
            and self.odom["tick"] > self.done_tick
            and self.running is not None
            and now - max(self.odom_at, self.asked_at) > self.resend_after
        )


def run_agents(participants: list[Participant], spec: RunSpec, ids: list[int]) -> None:
    """Robots ``ids`` in one process, each its own participant, each served by its own thread."""
    agents = [RobotAgent(p, spec, i) for p, i in zip(participants, ids)]
    if len(agents) == 1:
        agents[0].run()
        return
    errors: list[BaseException] = []

    def serve(agent: RobotAgent) -> None:
        try:
            agent.run()
        except BaseException as exc:  # a robot's failure ends the process, as it would alone
            errors.append(exc)
            agent.p.stop.set()

    threads = [threading.Thread(target=serve, args=(a,), name=f"robot-{a.i}", daemon=True) for a in agents]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]
