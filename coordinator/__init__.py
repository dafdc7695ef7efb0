"""The coordinator process: :class:`swarm.nodes.coordinator.CoordinatorNode` on Zenoh.

The node decides everything (see its module); this shell feeds it the world's
environment, the robots' commands and the operators' overrides as they arrive,
every liveliness change, and the time (a few times a second); it puts what the
node returns, checkpoints the learner when the node says so, and answers queries
for the run's description and the running behavior.
"""

from __future__ import annotations

import time

import zenoh

from swarm.net.process import Participant
from swarm.net.session import Received, wait_alive
from swarm.nodes.coordinator import CoordinatorNode, EpisodeSummary, Learning
from swarm.nodes.effects import Ask, Carrier, Effect, Put, Save, carry
from swarm.policies import Policy
from swarm.run import RunSpec

__all__ = ["CoordinatorProcess", "EpisodeSummary", "Learning"]

TEND = 0.05  # s between two looks at the time (resends, status)


class CoordinatorProcess(Carrier):
    """The coordinator of one swarm run, served over Zenoh."""

    def __init__(
        self, participant: Participant, spec: RunSpec, policy: Policy | None, learning: Learning | None = None
    ):
        self.p, self.learning = participant, learning
        self.node = CoordinatorNode(spec, policy, learning, participant.mailbox.rejected)
        box, session, keys = participant.mailbox, participant.session, participant.keys
        self.presence = participant.presence()
        participant.serve(self._on_message, self._on_alive)
        box.impair(spec, self.node.model.n + 1, {"cmd", "cmds"})  # the robots' commands come over their links
        box.subscribe(session, keys.env, "env")
        box.subscribe_every(session, keys, "cmd")  # the commands carry the energy shares
        box.subscribe(session, keys.all_robots("override"), "override")  # shown: who takes robots from the swarm
        if spec.decentralized:  # the robots learn: their votes, and their tables (copied, for the checkpoint)
            box.subscribe(session, keys.all_robots("vote"), "vote")
            box.subscribe(session, keys.all_robots("table"), "table")
        self._queryable = session.declare_queryable(keys.run, self._answer_run)
        # A robot that (re)joins mid-behavior asks for it: behaviors are put only at a switch.
        self._behavior_queryable = session.declare_queryable(keys.behavior, self._answer_behavior)
        participant.announce()

    def _answer_run(self, query: zenoh.Query) -> None:
        query.reply(self.p.keys.run, self.node.run_payload)

    def _answer_behavior(self, query: zenoh.Query) -> None:
        payload = self.node.behavior_payload  # one read: a switch may replace it meanwhile
        if payload:
            query.reply(self.p.keys.behavior, payload)

    def _on_alive(self, role: str, ident: str, up: bool) -> None:
        self.node.alive(role, ident, up, time.time())

    def _on_message(self, got: Received) -> None:
        """A message, on the mailbox's thread (under its lock): the node acts on it at once."""
        self._do(self.node.receive(got.kind, got.msg, got.at, got.source))

    def _do(self, effects: list[Effect]) -> None:
        carry(effects, self)

    def put(self, e: Put) -> None:
        self.p.out.put(self.p.keys.of(e.topic, e.robot), e.payload)

    def ask(self, e: Ask) -> None:  # a command the world had and this node missed, or a lost environment
        self.p.ask(self.p.keys.of(e.what, e.robot), e.what)

    def save(self, e: Save) -> None:
        if self.learning is not None:
            self.learning.checkpoint(self.learning.learner, e.episodes)

    def outcome(self) -> dict:
        """The run as it ended (:meth:`CoordinatorNode.outcome`), with the stop that ended it."""
        return self.node.outcome(self.p.stopped_by)

    def run(self) -> list[EpisodeSummary]:
        """Serve the run until its episodes are done (or until stopped); returns the episodes."""
        p, node = self.p, self.node
        timeout = node.emulator["startup_timeout"]
        wait_alive(p.session, p.keys, "agent", {str(i) for i in range(node.model.n)}, timeout, p.stop.is_set)
        wait_alive(p.session, p.keys, "world", {"0"}, timeout, p.stop.is_set)
        with p.mailbox.lock:
            self._do(node.start(time.monotonic()))
        while not p.stop.wait(TEND) and not node.done:
            with p.mailbox.lock:
                self._do(node.tend(time.monotonic()))
        p.raise_failure()
        with p.mailbox.lock:
            p.out.put(p.keys.status, node.status())
            if node.done:
                p.say_stop(node.tick, "done")
            return node.finished
