"""The robot process: :class:`swarm.nodes.robot.RobotNode` on Zenoh.

The node decides everything (see its module); this shell only feeds it — every
checked message as it arrives, every liveliness change of the world, the
coordinator, the bridges (and, degrading, the other robots), and the time — and
carries out what it returns: puts, following a neighbour's state key or not,
queries, log lines. It answers queries for the robot's latest state.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import zenoh

from swarm.net.process import Participant, log
from swarm.net.session import Presence, Received
from swarm.nodes.effects import Ask, Effect, Follow, Log, Put, Unfollow
from swarm.nodes.robot import RobotNode
from swarm.run import RunSpec


class RobotAgent:
    """Robot ``i`` of a swarm run, served over Zenoh."""

    def __init__(self, participant: Participant, spec: RunSpec, i: int):
        self.p, self.i = participant, i
        self.node = RobotNode(spec, i, participant.mailbox.rejected)
        self.subs: dict[int, zenoh.Subscriber] = {}
        self.failure: Exception | None = None
        keys, session, box = participant.keys, participant.session, participant.mailbox
        # A degraded run also watches the other robots: it does not wait for lost neighbours.
        roles = ("world", "coordinator", "bridge", *(("agent",) if spec.degrade else ()))
        self.presence = Presence(session, keys, roles=roles, on_change=self._on_alive)
        box.serve(self.on_message)
        box.impair(spec, i, {"odom", "state", "behavior", "params"})  # all that reaches a robot
        box.subscribe(session, keys.robot(i, "odom"), "odom")
        box.subscribe(session, keys.behavior, "behavior")
        box.subscribe(session, keys.params, "params")
        box.subscribe(session, keys.robot(i, "override"), "override")
        self._queryable = session.declare_queryable(keys.robot(i, "state"), self._answer)
        participant.announce()

    def _answer(self, query: zenoh.Query) -> None:
        state = self.node.latest_state  # one read: the node may replace it meanwhile
        if state is not None:
            query.reply(self.p.keys.robot(self.i, "state"), state)

    def _on_alive(self, role: str, ident: str, up: bool) -> None:
        with self.p.mailbox.lock:
            self.node.alive(role, ident, up)

    def on_message(self, got: Received) -> None:
        """A message, on the thread that received it (under the mailbox's lock): the node acts on it at once."""
        self._guarded(lambda: self.node.receive(got.kind, got.msg, got.at, got.source))

    def _guarded(self, step: Callable[[], list[Effect]]) -> None:
        try:
            self._do(step())
        except Exception as exc:  # zenoh would swallow it on its thread: end the robot's loop with it
            self.failure = exc
            self.p.stop.set()

    def _do(self, effects: list[Effect]) -> None:
        keys, session, box = self.p.keys, self.p.session, self.p.mailbox
        for e in effects:
            if isinstance(e, Put):
                self.p.out.put(keys.of(e.topic, e.robot), e.payload)
            elif isinstance(e, Follow):
                self.subs[e.robot] = box.subscribe(session, keys.robot(e.robot, "state"), "state")
            elif isinstance(e, Unfollow):
                self.subs.pop(e.robot).undeclare()
            elif isinstance(e, Ask):
                self.p.ask(keys.behavior if e.robot is None else keys.robot(e.robot, e.what), e.what)
            elif isinstance(e, Log):
                log(e.line)

    def run(self) -> None:
        """Serve ticks until stopped: messages are handled as they arrive; this loop keeps the time."""
        box, stop = self.p.mailbox, self.p.stop
        while not stop.is_set():
            with box.lock:
                wake = self.node.wake_at()
            wait = 0.1 if wake is None else max(wake - time.monotonic(), 0.0)
            if stop.wait(min(wait, 0.1)):
                break
            with box.lock:
                self._guarded(lambda: self.node.tend(time.monotonic()))
        if self.failure is not None:
            raise self.failure
