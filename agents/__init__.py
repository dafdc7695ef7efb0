"""The robot process: the :class:`swarm.nodes.robot.RobotNode` of each of its robots, on one Zenoh session.

The nodes decide everything (see their module); this shell only feeds them — every
checked message as it arrives, to the robots it is for, every liveliness change of
the world, the coordinator, the bridges (and, degrading, the other robots), and the
time — and carries out what they return: puts, following a neighbour's state key or
not, queries, log lines. It answers queries for each robot's latest state.

However many robots a process serves, it has one session, one mailbox and one
thread that handles what comes in (:meth:`swarm.net.session.Mailbox.serve`), one
liveliness watcher, and one subscription per key its robots need: the behavior and
the parameters once, its robots' odometry (one batch a tick from the world, which
its process token ``alive/process/<ids>`` tells how its robots are served; each
robot's own key too, for a robot sent alone) and overrides, and the states its
robots read (zenoh calls back on its own thread, which only queues: no Python
thread per subscription). What its robots make in one burst of what came in (a
tick's odometry, mostly) goes out together (:class:`swarm.net.session.Batches`):
one ``states`` batch, on a key that names each of them (``robot/<first>/states/
<second>/…``), so a process hears exactly the batches that hold a state its robots
read — two key expressions a robot it reads, or one for everyone's when its robots
read more than half the team (a formation's complete graph) — and one ``cmds``
batch (a robot's alone on ``robot/<i>/cmd``). The robots whose ticks a burst made
computable are computed together (:func:`swarm.nodes.robot.compute_together`): one
call of the law and one of the safety filter for all of them. They keep one view of
the states they hear (each state goes to one of its readers, who keeps it for all),
but where the run impairs links: there each robot's link loses its own.
"""

from __future__ import annotations

import bisect
import time
from functools import partial

import zenoh

from swarm.net.impair import Impairment
from swarm.net.process import Participant, log
from swarm.net.session import Batches, Heard, Received
from swarm.nodes.effects import Ask, Carrier, Effect, Follow, Log, Put, Unfollow, carry
from swarm.nodes.robot import HeardStates, RobotNode, burst_end
from swarm.run import RunSpec
from swarm.wire import RejectCounter

TEND = 0.1  # s between two looks at the time when no robot waits on it


class Robots:
    """Robots ``ids`` of a swarm run, served in one process over ``participant``'s session."""

    def __init__(self, participant: Participant, spec: RunSpec, ids: list[int]):
        self.p, self.ids = participant, ids
        keys, session, box = participant.keys, participant.session, participant.mailbox
        # The process's own drops (bad payloads, wrong keys: before any robot sees them) count as its first robot's.
        # Its robots hear the same states, and keep them once, in one view: each state goes to one of its readers (a
        # formation's 20 robots a process hear 100 a tick). Not when each robot's impaired link loses its own.
        self.view: HeardStates | None = None if spec.impaired else HeardStates(spec.model().n)
        self.nodes = {
            i: RobotNode(spec, i, box.rejected if k == 0 else RejectCounter(), together=True, heard=self.view)
            for k, i in enumerate(ids)
        }
        self.links = {i: self._link(spec, i) for i in ids}  # each robot's impaired link, if the run impairs them
        self.carriers = {i: RobotCarrier(self, i) for i in ids}
        self.readers: dict[int, list[int]] = {}  # a robot whose states the process's robots read -> those, ascending
        self.made: dict[int, dict] = {}  # the newest state each robot has made since the last went out
        self.states = Batches(participant.out, keys, "state")
        self.commands = Batches(participant.out, keys, "cmd")
        self.hearing: dict[str, Heard] = {}  # the states' key expressions it subscribes to
        self.team = self.nodes[ids[0]].model.n
        # A degraded run also watches the other robots: it does not wait for lost neighbours.
        roles = ("world", "coordinator", "bridge", *(("agent",) if spec.degrade else ()))
        self.presence = participant.presence(roles)
        participant.serve(self._on_message, self._on_alive, self._send)
        box.subscribe(session, keys.behavior, "behavior")
        box.subscribe(session, keys.params, "params")
        if spec.decentralized:  # each robot learns its own table: the coordinator's rounds, the others' tables
            box.subscribe(session, keys.learn, "learn")
            box.subscribe(session, keys.all_robots("table"), "table")  # (its own robots' too: they read each other's)
        if len(ids) > 1:
            box.subscribe(session, keys.batch("odoms", ids), "odoms")
        for i in ids:
            box.subscribe(session, keys.robot(i, "odom"), "odom")
            box.subscribe(session, keys.robot(i, "override"), "override")
        self._queryables = [session.declare_queryable(keys.robot(i, "state"), partial(self._answer, i)) for i in ids]
        # Before the robots' tokens: the world starts once they are up, and it should know to batch from tick 0.
        self._process_token = session.liveliness().declare_token(keys.process(ids))
        participant.announce()

    def _link(self, spec: RunSpec, i: int) -> Impairment | None:
        """Robot ``i``'s impaired link (all that reaches a robot passes through it), if the run impairs links."""
        if not spec.impaired:
            return None
        late = lambda item: self.p.mailbox.call(partial(self._arrived, *item))  # noqa: E731
        return Impairment(spec.drop, spec.delay, spec.jitter, spec.link_rng(i), late)

    def _answer(self, i: int, query: zenoh.Query) -> None:
        state = self.nodes[i].latest_state  # one read: the node may replace it meanwhile
        if state is not None:
            query.reply(self.p.keys.robot(i, "state"), state)

    def _on_alive(self, role: str, ident: str, up: bool) -> None:
        for node in self.nodes.values():
            node.alive(role, ident, up)

    def _for(self, got: Received) -> list[int]:
        """The robots of the process a message is for: its own robot's odometry and override, a neighbour's state
        to those that read it (to the first, who keeps it in their view, when they share one), the behavior and the
        parameters to all."""
        if got.kind in ("odom", "override"):
            i = got.msg["robot"]  # (the mailbox has checked that the key names it)
            return [i] if i in self.nodes else []
        if got.kind == "state":
            readers = self.readers.get(got.msg["robot"], [])
            return readers[:1] if self.view is not None else readers
        return self.ids

    def _on_message(self, got: Received) -> None:
        """A message, on the mailbox's thread (under its lock): each robot it is for acts on it at once, or once its
        impaired link has carried it."""
        for i in self._for(got):
            link = self.links[i]
            if link is not None:
                link.pass_on((i, got))
            elif effects := self.nodes[i].receive(got.kind, got.msg, got.at, got.source):  # (a state's: none, mostly)
                self._do(i, effects)

    def _arrived(self, i: int, got: Received) -> None:
        """A message robot ``i``'s impaired link delivers, late, now."""
        self._do(i, self.nodes[i].receive(got.kind, got.msg, time.monotonic(), got.source))

    def _do(self, i: int, effects: list[Effect]) -> None:
        carrier = self.carriers[i]
        carrier.followed = False
        carry(effects, carrier)
        if carrier.followed:
            self._hear()  # the robots' neighbours changed (a switch): hear theirs

    def _hear(self) -> None:
        """Subscribe to exactly the states the process's robots read from other processes (its own robots' it hands
        over itself): each one's two key expressions, or everyone's when that is more than half the team."""
        others = sorted(j for j in self.readers if j not in self.nodes)
        keys = self.p.keys
        heard: list[int | str] = ["*"] if 2 * len(others) > self.team else list(others)  # "*": everyone's
        wanted = {k for j in heard for k in keys.batches_of("states", j)}
        for key in sorted(wanted - set(self.hearing)):  # the new first: no state falls between the two
            self.hearing[key] = self.p.mailbox.subscribe(self.p.session, key, "states", remote=True)
        for key in set(self.hearing) - wanted:
            self.hearing.pop(key).undeclare()

    def _send(self) -> None:
        """What the process's robots made since the last went out (after a burst): their states in one batch, and to
        the process's own robots that read them; then the commands of those whose ticks can now be computed,
        computed together, in one."""
        self.states.put()
        now = time.monotonic()
        if self.made:
            made, self.made = self.made, {}
            key = self.p.keys.batch("states", sorted(made))
            for i, state in made.items():
                if i in self.readers:
                    self._on_message(Received("state", key, state, now))
        for i, out in burst_end(list(self.nodes.values()), now).items():
            if out:
                self._do(i, out)
        self.commands.put()

    def run(self) -> None:
        """Serve ticks until stopped: messages are handled as they arrive; this loop keeps the time."""
        box, stop = self.p.mailbox, self.p.stop
        while not stop.is_set():
            with box.lock:
                wakes = [w for node in self.nodes.values() if (w := node.wake_at()) is not None]
            wait = TEND if not wakes else max(min(wakes) - time.monotonic(), 0.0)
            if stop.wait(min(wait, TEND)):
                break
            with box.lock:
                now = time.monotonic()
                for i, node in self.nodes.items():
                    self._do(i, node.tend(now))
                self._send()
        self.p.raise_failure()


class RobotCarrier(Carrier):
    """Robot ``i``'s effects, as its process carries them out: its state and command out with its other robots'
    (:meth:`Robots._send`), the states it follows heard by the process."""

    def __init__(self, robots: Robots, i: int):
        self.robots, self.i = robots, i
        self.followed = False  # whether the effects carried changed whom it follows

    def put(self, e: Put) -> None:
        robots, i = self.robots, self.i
        if e.topic == "state":
            state = robots.nodes[i].state
            assert state is not None, "a node puts a state it has made"
            robots.states.add(i, e.payload)  # out with the others' (_send)
            robots.made[i] = state
        elif e.topic == "cmd":
            robots.commands.add(i, e.payload)
        else:
            robots.p.out.put(robots.p.keys.of(e.topic, e.robot), e.payload)

    def follow(self, e: Follow) -> None:
        readers = self.robots.readers.setdefault(e.robot, [])
        if self.i not in readers:
            bisect.insort(readers, self.i)
        self.followed = True

    def unfollow(self, e: Unfollow) -> None:
        readers = self.robots.readers[e.robot]
        if self.i in readers:
            readers.remove(self.i)
        if not readers:
            del self.robots.readers[e.robot]
        self.followed = True

    def ask(self, e: Ask) -> None:
        self.robots.p.ask(self.robots.p.keys.of(e.what, e.robot), e.what)

    def log(self, e: Log) -> None:
        log(e.line)
