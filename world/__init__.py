"""The world process: :class:`swarm.nodes.world.WorldNode` on Zenoh.

The node decides everything (see its module); this shell feeds it the robots'
commands and the vehicles' poses as they arrive, the robots' and the
coordinator's liveliness, and the time — at each real-time tick's end, or a few
times a second in lockstep — and puts the odometry and environment it returns.
"""

from __future__ import annotations

import time

import zenoh

from swarm.net.process import Participant
from swarm.net.session import Batches, Received, key_robot, wait_alive
from swarm.nodes.effects import Carrier, Effect, Put, carry
from swarm.nodes.world import WorldNode
from swarm.run import RunSpec

LOCKSTEP_TEND = 0.1  # s between two looks at a lockstep tick that waits (resends, timeout)


class WorldProcess(Carrier):
    """The world of one swarm run, served over Zenoh."""

    def __init__(self, participant: Participant, spec: RunSpec):
        self.p, self.spec = participant, spec
        self.node = WorldNode(spec, participant.mailbox.rejected)
        n, box, keys, session = self.node.model.n, participant.mailbox, participant.keys, participant.session
        self.odometry = Batches(participant.out, keys, "odom")
        self.processes: list[tuple[int, ...]] = []  # the robot processes up: their robots' odometry goes in one batch
        self.presence = participant.presence(("agent", "coordinator", "process"))
        participant.serve(self._on_message, self._on_alive)
        box.impair(spec, n, {"cmd", "cmds"})  # the robots' commands come over their links
        box.subscribe_every(session, keys, "cmd")
        box.subscribe(session, keys.all_robots("vehicle"), "vehicle")
        # A coordinator that missed a command of a tick the world went past asks for it here; one that missed an
        # environment (lockstep), for the last few.
        self._queryable = session.declare_queryable(keys.all_robots("cmd"), self._answer_command)
        self._env_queryable = session.declare_queryable(keys.env, self._answer_env)
        participant.announce()

    def _answer_command(self, query: zenoh.Query) -> None:
        robot = key_robot(str(query.key_expr))
        if robot is None:
            return
        with self.p.mailbox.lock:
            payload = self.node.command_payload(robot)  # None for a robot it has no command of (or no such robot)
        if payload is not None:
            query.reply(self.p.keys.robot(robot, "cmd"), payload)

    def _answer_env(self, query: zenoh.Query) -> None:
        with self.p.mailbox.lock:
            payloads = self.node.env_payloads()
        for payload in payloads:
            query.reply(self.p.keys.env, payload)

    def _on_alive(self, role: str, ident: str, up: bool) -> None:
        self.node.alive(role, ident, up)
        if role == "process":
            self.processes = self.node.tokens.processes(self.node.model.n)

    def _on_message(self, got: Received) -> None:
        self._put(self.node.receive(got.kind, got.msg, got.at))

    def _put(self, effects: list[Effect]) -> None:
        """Put what the node returns; the robots' odometry at the end, a batch for each robot process."""
        carry(effects, self)
        self.odometry.put(self.processes)

    def put(self, e: Put) -> None:
        if e.topic == "odom" and e.robot is not None:
            self.odometry.add(e.robot, e.payload)
        else:
            self.p.out.put(self.p.keys.of(e.topic, e.robot), e.payload)

    def run(self) -> None:
        """Run the episodes of the run (or until stopped)."""
        p, node = self.p, self.node
        timeout = node.emulator["startup_timeout"]
        wait_alive(p.session, p.keys, "agent", {str(i) for i in range(node.model.n)}, timeout, p.stop.is_set)
        wait_alive(p.session, p.keys, "coordinator", {"0"}, timeout, p.stop.is_set)
        lock = p.mailbox.lock
        with lock:
            self._put(node.start(time.monotonic()))
        while node.running:
            with lock:
                wake = node.wake_at()
            wait = LOCKSTEP_TEND if wake is None else max(wake - time.monotonic(), 0.0)
            if p.stop.wait(wait):
                break
            with lock:
                self._put(node.tend(time.monotonic()))
        p.raise_failure()
        # The episodes are done: stay (the coordinator may still want the last tick) until it says stop, or is
        # gone, or the lockstep timeout says it never will.
        deadline = time.monotonic() + node.emulator["lockstep_timeout"]
        while node.tokens.up("coordinator", "0") and time.monotonic() < deadline and not p.stop.wait(LOCKSTEP_TEND):
            pass
