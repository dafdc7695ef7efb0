"""Robot ``i`` as a pure state machine: what it hears and the time go in, what it says and asks come out.

It knows only its own odometry (pose and the centres it senses), the behavior the
coordinator told it to run, and the states its graph neighbours publish. For each
tick it answers its odometry with its state, waits for its neighbours' states of
that tick (in real time only until half a step has passed, then it uses the latest
ones younger than ``emulator.state_max_age``), and commands: its unicycle speeds and
its energy share, from :func:`swarm.model.robot_control` and
:func:`swarm.model.robot_speeds`.

It follows exactly its neighbours' state keys, again at every switch; a neighbour
new to it is also asked for its latest state, because a state it put before the
subscription reached it would otherwise be missed.

It commands only while the world and the coordinator hold their liveliness tokens:
without the world its odometry may come from elsewhere (a vehicle) but nothing
keeps the team safe; without the coordinator its behavior and parameters go stale.

In a run that degrades (``--degrade``) it does not wait for a neighbour whose token
has dropped (that neighbour's last state stands in until the coordinator rebuilds
the graph, a tick later), and while the running graph leaves it out (it came back,
and is not in the team yet) it stands by: a zero command and a zero share each tick.

An operator's override (from ``swarm bridge gcs``) takes precedence over the
behavior while that bridge holds its token: disarmed or in HOLD the robot stands
still, in GUIDED it drives at the operator's velocity through the same safety
filter; its share is still the behavior's. Each change of the override it obeys is
logged, with the session it came from.

No Zenoh, no clock, no thread here: the shell (``swarm.agents``) feeds
:meth:`RobotNode.receive`, :meth:`RobotNode.alive` and :meth:`RobotNode.tend` and
carries out the :class:`~swarm.nodes.effects.Effect` list each returns.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from swarm import wire
from swarm.behaviors import TeamGraph
from swarm.engine import learner_generator
from swarm.learning import learning_ring, mixing_weights, proposal, qd_update, table_of
from swarm.mavlink import OVERRIDING_BRIDGE, describe, in_force
from swarm.model import Model, TeamGraphs, aged, neighbours, robots_control, robots_speeds, team_graphs
from swarm.nodes.effects import Ask, Effect, Follow, Log, Put, Unfollow
from swarm.nodes.team import Liveliness
from swarm.policies import initial_tables
from swarm.robot import from_pose, from_xy
from swarm.run import RunSpec
from swarm.wire import RejectCounter

STALL_SAID_AFTER = 4  # resend periods a lockstep tick waits before the robot logs what for


class TableKeeper:
    """Robot ``i``'s own Q-table, when the robots learn (``--decentralized``; :mod:`swarm.learning`). It takes the
    coordinator's rounds in order — an interval that ended, the choice asked. For a round with an update it waits for
    its ring neighbours' tables as they stood after the round before, mixes them into its own and adds its own step;
    it puts its proposal if one was asked, and after every round its table as it stands (tagged with the round:
    what its neighbours mix at the next, and the coordinator's copy)."""

    def __init__(self, spec: RunSpec, i: int, model: Model, rejected: RejectCounter, window: int):
        self.i, self.model, self.rejected, self.window = i, model, rejected, window
        rng = learner_generator(spec.seed)
        self.q = initial_tables(model.library, model.mission, model.learning, rng)[i]  # its own of the draws
        self.done = 0  # the last round taken
        self.rounds: dict[int, dict] = {}  # coordinator's rounds not taken yet
        self.heard: dict[int, dict[int, np.ndarray]] = {}  # round -> robot -> its table after that round
        self.told = False  # whether its first table went out (tagged round 0), at the first round it heard

    def take(self, kind: str, msg: dict, live: list[int], out: list[Effect]) -> None:
        """A ``learn`` round or a robot's ``table``; then every round it can take now."""
        r = msg["round"]
        if kind == "learn":
            if r <= self.done or r > self.done + self.window:
                self.rejected.add("stale round" if r <= self.done else "future round")
                return
            states, actions = self.model.mission.n_states, self.q.shape[1]
            if max(msg["state"], msg["next_state"], msg["ask_state"]) >= states or msg["action"] >= actions:
                self.rejected.add("out of range")
                return
            if not 0.0 <= msg["alpha"] <= 1.0:
                self.rejected.add("out of range")
                return
            if self.rounds.setdefault(r, msg) != msg:
                self.rejected.add("conflicting round")  # another round under a number known (the first stands)
                return
            if not self.told and r == 1:  # its first table, for the first round with an update
                self.told = True
                out.append(Put("table", self.i, self._table(msg["tick"], 0)))
            elif not self.told:  # it joined a run already learning: the rounds it missed are not its to take
                self.told, self.done = True, r - 1
        elif msg["robot"] != self.i:
            if r > self.done + self.window:
                self.rejected.add("future round")
                return
            if r < self.done:
                return  # (honest, and no longer needed: rounds that asked only went by without it)
            q = table_of(msg["q"], self.q.shape)
            if q is None:
                self.rejected.add("wrong shape")
                return
            self.heard.setdefault(r, {}).setdefault(msg["robot"], q)
        self.go_on(live, out)

    def go_on(self, live: list[int], out: list[Effect]) -> None:
        """Take the rounds in order while what they need is in (``live``: the robots of the ring)."""
        while (msg := self.rounds.get(self.done + 1)) is not None:
            r = msg["round"]
            if self.i not in msg["learners"]:  # out of the learning (it was lost, or joined late): it looks on
                self.done = r
                del self.rounds[r]
                continue
            if msg["update"]:
                ring = learning_ring(sorted((set(live) & set(msg["learners"])) | {self.i}))
                heard = self.heard.get(r - 1, {})
                if any(j not in heard for j in ring[self.i]):
                    return  # a neighbour's table of the round before is still to come
                tables = {self.i: self.q, **{j: heard[j] for j in ring[self.i]}}
                weights = mixing_weights(ring)[self.i]
                self.q = qd_update(
                    tables,
                    weights,
                    self.i,
                    msg["state"],
                    msg["action"],
                    msg["reward"],
                    msg["next_state"],
                    msg["terminal"],
                    msg["alpha"],
                    self.model.learning.gamma,
                )
            if msg["ask"]:
                choice = proposal(self.q[msg["ask_state"]])
                out.append(
                    Put("vote", self.i, wire.encode("vote", tick=msg["tick"], round=r, robot=self.i, action=choice))
                )
            self.done = r
            del self.rounds[r]
            self.heard.pop(r - 1, None)
            out.append(Put("table", self.i, self._table(msg["tick"], r)))

    def _table(self, tick: int, r: int) -> bytes:
        """Its table as it stands, after round ``r``."""
        return wire.encode("table", tick=tick, round=r, robot=self.i, q=self.q.tolist())


@dataclass
class Running:
    """The behavior a robot runs: its epoch, graph and the robots it must hear from."""

    epoch: int
    graph: TeamGraph
    graphs: TeamGraphs  # the same, as the law takes it (a batch of one)
    needs: tuple[int, ...]  # the neighbours it must hear from (Python ints: looked at on every message)
    needed: np.ndarray  # the same, as an index (its view is gathered from them at once)
    member: bool  # whether the graph spans this robot (else it stands by)
    reads: np.ndarray  # the entries of its view the law reads: its own, its neighbours' (and a sweep's: the members')

    @property
    def cyclic(self) -> bool:
        """Whether the behavior is cyclic pursuit (its graph says so)."""
        return bool(self.graphs.cyclic[0])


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
        centroid_gain=np.array(msg["centroid_gain"]),
    )


class HeardStates:
    """The newest state heard of each robot of a team of ``n``: its tick, its point and when it arrived. The robots
    of one process may share one (they hear the same states). The points and the arrivals are arrays, so a robot's
    view of the team is gathered in one indexing, not a look at each neighbour (a formation of 100: 99 a robot)."""

    def __init__(self, n: int):
        self.ticks: dict[int, int] = {}  # robot -> the tick of its newest state heard (looked at on every message)
        self.point = np.zeros(n, dtype=complex)  # robot -> its newest point (0 for a robot never heard)
        self.at = np.full(n, -np.inf)  # robot -> when that state arrived (s)

    def keep(self, j: int, tick: int, point: complex, at: float) -> None:
        """Robot ``j``'s state of ``tick``, which arrived at ``at``, if it is the newest heard of ``j``."""
        if tick > self.ticks.get(j, -1):
            self.ticks[j] = tick
            self.point[j], self.at[j] = point, at

    def tick(self, j: int) -> int:
        """The tick of robot ``j``'s newest state heard (-1: none)."""
        return self.ticks.get(j, -1)


class RobotNode:
    """Robot ``i`` of a swarm run (see the module docstring). ``rejected`` counts what it drops. ``heard``: the
    neighbours' states it has heard, if it shares them with the robots of its process (they hear the same messages:
    its shell hands each state to one of them, which keeps it for all)."""

    def __init__(
        self, spec: RunSpec, i: int, rejected: RejectCounter, together: bool = False, heard: HeardStates | None = None
    ):
        self.spec, self.i, self.rejected = spec, i, rejected
        self.together = together  # its shell computes its ticks with its other robots' (compute_together)
        self.model: Model = spec.model()
        n = self.model.n
        self.realtime = spec.clock == "realtime"
        self.window = spec.window(self.model)  # ticks and epochs past its own it takes a message about
        self.patience = 0.5 * self.model.dt / spec.speed  # real time: how long to wait for neighbours' states
        self.max_age = self.model.table["emulator"]["state_max_age"] / spec.speed
        self.resend_after = self.model.table["emulator"]["resend_after"]
        self.max_lag = int(self.model.table["emulator"]["max_lag"])
        self._aged_models: dict[int, Model] = {}
        self.odom: dict | None = None
        self.odom_at = 0.0
        self.done_tick = -1
        self.waited_tick = -1  # the latest tick whose patience ran out before it could be computed
        self.running: Running | None = None
        self._scanned: tuple[tuple[int, int], int] = ((-1, -1), 0)  # (tick, epoch), the needs heard of it so far
        self.running_msg: dict | None = None  # the behavior message of the running behavior
        self.pending: dict[int, dict] = {}  # behaviors by epoch, before their tick comes
        self.params: dict[int, dict] = {}  # by tick
        self.heard = HeardStates(n) if heard is None else heard
        self.following: set[int] = set()
        self.state: dict | None = None  # this tick's state: its fields (a shell may put several robots' in one)
        self.latest_state: bytes | None = None  # and its payload, what it answers a query for its state with
        self.last_cmd: bytes | None = None
        self.asked_at = 0.0
        self.said_stuck = -1  # the latest tick whose stall it logged
        self.lacking = ""  # what ready() last found the tick lacking: tokens, params, behavior or states
        self.asked_behavior_at = -float("inf")
        self.tokens = Liveliness()  # the world's, the coordinator's, the bridges' (and degrading, the robots')
        self.override: dict | None = None  # the operator's latest, from a bridge
        self.override_source: str | None = None  # the session it said it came from
        self.obeying: tuple[str, str | None] | None = None  # the override obeyed now (logged when it changes)
        self.seen = np.zeros(n, dtype=complex)
        self.x_team = np.zeros(n, dtype=complex)
        # Its own Q-table, when the robots learn (--decentralized).
        self.table = TableKeeper(spec, i, self.model, rejected, self.window) if spec.decentralized else None
        self.sensed = np.zeros(n, dtype=bool)
        self.centre = self.x = 0j
        self.head = 0j  # its heading e^{iψ}

    # --- what comes in ----------------------------------------------------------------

    def alive(self, role: str, ident: str, up: bool) -> None:
        """A liveliness token appeared (``up``) or dropped."""
        self.tokens.alive(role, ident, up)

    def receive(self, kind: str, msg: dict, at: float, source: str | None = None) -> list[Effect]:
        """A checked message of ``kind`` that arrived at ``at`` (s); what to do about it, and the command if the
        tick can be computed now (unless the shell computes it with its other robots': :meth:`due`)."""
        out: list[Effect] = []
        self._take(kind, msg, at, source, out)
        if not self.together and self.ready(at, out):
            self.compute(at, out)
        return out

    def tend(self, now: float) -> list[Effect]:
        """What the time alone decides: a real-time tick whose neighbours are late; a lockstep one stuck."""
        out: list[Effect] = []
        if self.table is not None and self.spec.degrade:  # a neighbour lost while its table was awaited: go on
            self.table.go_on(self._live(), out)
        if not self.together and self.due(now, out):
            self.compute(now, out)
        odom = self.odom
        if not self.realtime and odom is not None and self.said_stuck < odom["tick"] > self.done_tick:
            if now - self.odom_at > STALL_SAID_AFTER * self.resend_after and not self.ready(now, out):
                self.said_stuck = odom["tick"]  # once a tick: what an operator reads of a stalled run
                out.append(Log(f"robot {self.i}: lockstep tick {odom['tick']} waits for {self._waiting_for()}"))
        if self._stuck(now) and self.running is not None and self.odom is not None:
            self.asked_at = now
            for j in self.running.needs:
                if self.heard.tick(j) < self.odom["tick"]:
                    out.append(Ask("state", j))
        return out

    def wake_at(self) -> float | None:
        """When :meth:`tend` has something to decide (real time: the patience for this tick runs out)."""
        odom = self.odom
        if self.realtime and odom is not None and odom["tick"] > max(self.done_tick, self.waited_tick):
            return self.odom_at + self.patience
        return None  # (a tick past its patience, still not computable, waits for a message: no busy wait)

    def _take(self, kind: str, msg: dict, at: float, source: str | None, out: list[Effect]) -> None:
        """Keep what a message says: odometry (answered with a state), a neighbour's state, parameters, a behavior
        to come, an override. Nothing about a tick or an epoch past the window of its own (a robot that knows
        none yet takes the first it hears)."""
        if kind in ("odom", "state", "params") and self._ahead(kind, msg["tick"]):
            self.rejected.add("future tick")
            return
        if kind == "odom":
            if self.odom is None or msg["tick"] > self.odom["tick"]:
                self.odom, self.odom_at = msg, at
                out.append(self._state())
            elif msg["tick"] == self.done_tick and self.last_cmd is not None:
                out.append(Put("cmd", self.i, self.last_cmd))  # the world asks again: ours was lost
        elif kind == "state":
            if msg["robot"] != self.i:
                self.heard.keep(msg["robot"], msg["tick"], complex(*msg["point"]), at)
        elif kind == "params":
            self.params[msg["tick"]] = msg
        elif kind == "override":
            self.override, self.override_source = msg, source
        elif kind in ("learn", "table"):
            if self.table is None:
                self.rejected.add("not learning decentralized")
                return
            self.table.take(kind, msg, self._live(), out)
        elif kind == "behavior":
            newest = max([self.running.epoch if self.running else -1, *self.pending])
            if newest >= 0 and msg["epoch"] > newest + self.window:
                self.rejected.add("future epoch")  # it would stand before every real one (those are older)
                return
            if msg["epoch"] == newest:
                if msg != self.pending.get(newest, self.running_msg):
                    self.rejected.add("conflicting behavior")  # another behavior under a known epoch
                return  # else the coordinator sent it again
            if msg["epoch"] < newest:
                self.rejected.add("stale epoch")  # an older behavior than one already known
                return
            self.pending[msg["epoch"]] = msg

    def _ahead(self, kind: str, tick: int) -> bool:
        """Whether ``tick`` is past the window of the robot's latest odometry. Before any, its first odometry may
        be of any tick (a robot joins a run where it stands), what else is about a tick is taken from tick 0's."""
        if self.odom is None:
            return kind != "odom" and tick > self.window
        return tick > self.odom["tick"] + self.window

    def _state(self) -> Put:
        """This tick's state, answering the odometry just taken."""
        odom, i = self.odom, self.i
        assert odom is not None, "a state answers odometry"
        self.centre, self.head, self.x = from_pose(odom["pose"], self.model.robot.projection_distance)
        epoch = self.running.epoch if self.running else 0
        self.state = dict(tick=odom["tick"], epoch=epoch, robot=i, point=[self.x.real, self.x.imag], pose=odom["pose"])
        self.latest_state = wire.encode("state", **self.state)
        return Put("state", i, self.latest_state)

    def _switch(self, msg: dict, out: list[Effect]) -> None:
        """Start running a behavior: its graph, and following exactly its neighbours."""
        graph = graph_of(msg)
        needs = neighbours(graph, self.i, msg["cyclic"])
        needs = needs[needs != self.i]
        graphs = team_graphs(graph, msg["cyclic"])
        reads = np.union1d(needs, [self.i, *(graph.members.tolist() if graphs.tracks[0] else ())])
        member = self.i in msg["members"]
        self.running = Running(msg["epoch"], graph, graphs, tuple(needs.tolist()), needs, member, reads)
        self.running_msg = msg
        wanted = set(self.running.needs)
        for j in sorted(self.following - wanted):
            out.append(Unfollow(j))
        for j in sorted(wanted - self.following):
            out.append(Follow(j))
            out.append(Ask("state", j))  # its state for this tick may have gone out before we followed it
        self.following = wanted

    # --- the tick --------------------------------------------------------------------

    def ready(self, now: float, out: list[Effect]) -> bool:
        """Whether the command for the latest odometry can be computed now (switching to a behavior whose tick has
        come, or asking for one never received, on the way)."""
        odom = self.odom
        if odom is None or odom["tick"] <= self.done_tick:
            return False
        if not self.commanding():
            self.lacking = "tokens"
            return False
        k = odom["tick"]
        params = self.params.get(k)
        if params is None:
            if not self.realtime or not self.params:
                self.lacking = "params"
                return False
            params = self.params[max(self.params)]  # real time: the latest parameters
        for epoch in sorted(self.pending) if self.pending else ():
            if epoch <= params["epoch"]:
                self._switch(self.pending.pop(epoch), out)
        if self.running is None or self.running.epoch != params["epoch"]:
            if params["epoch"] not in self.pending and now - self.asked_behavior_at > self.resend_after:
                # Parameters of a behavior never received (a robot joining or restarted mid-behavior): ask.
                self.asked_behavior_at = now
                out.append(Ask("behavior", None))
            self.lacking = "behavior"
            return False
        self.lacking = "states"
        return self._heard_all(k, self.running) or (self.realtime and now - self.odom_at >= self.patience)

    def _heard_all(self, k: int, run: Running) -> bool:
        """Whether the state of tick ``k`` (or a later one) of every neighbour ``run`` needs is in, or the neighbour
        is lost. It goes on from where its last look at the tick stopped: a state heard is replaced only by a newer
        one, so each is looked at once a tick, not at every message of the burst (a formation of 100: 99 a look)."""
        needs, heard = run.needs, self.heard.ticks
        at = (k, run.epoch)
        start = self._scanned[1] if self._scanned[0] == at else 0
        kept = None  # the first neighbour let go because lost (it may come back: looked at again next time)
        for m in range(start, len(needs)):
            j = needs[m]
            if heard.get(j, -1) >= k:
                continue
            if not self._lost(j):
                self._scanned = (at, m if kept is None else kept)
                return False
            kept = m if kept is None else kept
        self._scanned = (at, len(needs) if kept is None else kept)
        return True

    def due(self, now: float, out: list[Effect]) -> bool:
        """Whether the tick is to be computed now (:meth:`ready`); if not with its patience spent, only a message
        can make it ready now (no more wake-ups for it)."""
        if self.ready(now, out):
            return True
        if self.odom is not None and now >= self.odom_at + self.patience:
            self.waited_tick = self.odom["tick"]
        return False

    def _live(self) -> list[int]:
        """The robots up, as this robot sees them: every one, or in a degraded run those whose tokens are up."""
        return [j for j in range(self.model.n) if not self._lost(j)]

    def _lost(self, j: int) -> bool:
        """Degraded run: whether neighbour ``j`` has lost its token (the tick does not wait for it)."""
        return self.spec.degrade and not self.tokens.up("agent", str(j))

    def commanding(self) -> bool:
        """Whether the world and the coordinator are up (see the module docstring)."""
        return self.tokens.up("world", "0") and self.tokens.up("coordinator", "0")

    def compute(self, now: float, out: list[Effect]) -> None:
        """This tick's command and energy share, from the robot's own odometry and its neighbours' states."""
        compute_together([(self, out)], now)

    def gather(self, now: float, out: list[Effect]) -> Due | None:
        """What the law reads for the tick the robot is ready for: its view of the team (its own state and its
        neighbours', in :attr:`x_team`), and what it senses (:attr:`seen`, :attr:`sensed`). None when it stands
        by instead (left out of the running graph), its zero command already out."""
        odom, run, i = self.odom, self.running, self.i
        assert odom is not None and run is not None, "compute only when ready"
        k = odom["tick"]
        params = self.params.get(k) or self.params[max(self.params)]
        if not run.member:  # left out of the running graph: stand by until the coordinator takes it in
            self._command(k, run.epoch, 0.0, 0.0, 0.0, out)
            return None
        x_team, heard, needed = self.x_team, self.heard, run.needed
        x_team[:] = 0.0
        x_team[i] = self.x
        stale: list[int] = []
        if self.realtime:  # a neighbour not heard from lately is left out
            fresh = now - heard.at[needed] <= self.max_age
            x_team[needed[fresh]] = heard.point[needed[fresh]]
            if not run.cyclic:
                stale = needed[~fresh].tolist()
        else:
            x_team[needed] = heard.point[needed]
        seen, sensed = self.seen, self.sensed
        seen[:] = 0.0
        sensed[:] = False
        ids = odom["ids"]
        if ids:
            seen[ids] = from_xy(odom["centres"])
            sensed[ids] = True
        seen[i] = self.centre
        # Safe for as many steps as its commands have lately been stale when the world applied them, but for no
        # more than max_lag (past it the inflated safety distance would bind beyond the sensing range): a command
        # the world would apply later than its horizon, it stops instead. So a robot whose news is sometimes too
        # old stops on those ticks only, not for all the ticks its stalest command is remembered.
        lag = min(odom["lag"], self.max_lag) if self.realtime else 0
        return Due(self, out, k, run.epoch, params["theta"], complex(*params["phi"]), run.reads, stale, lag)

    def _aged(self, lag: int) -> Model:
        """The model for safety with knowledge ``lag`` steps old (:func:`swarm.model.aged`), built once per lag."""
        model = self._aged_models.get(lag)
        if model is None:
            model = self._aged_models[lag] = aged(self.model, lag)
        return model

    def _operator(self, out: list[Effect]) -> dict | None:
        """The operator's override in force, if any (:func:`swarm.mavlink.in_force`); each change is logged, with
        the session the override came from."""
        override = self.override
        obeyed = override if in_force(override, self.tokens.up("bridge", OVERRIDING_BRIDGE)) else None
        said = None if obeyed is None else (describe(obeyed), self.override_source)
        if said != self.obeying:
            self.obeying = said
            what = "back to the swarm" if said is None else f"override {said[0]}, from session {said[1]}"
            out.append(Log(f"robot {self.i}: {what}" + ("" if said is None else f" (bridge/{OVERRIDING_BRIDGE})")))
        return obeyed

    def _command(
        self, k: int, epoch: int, v: float, omega: float, share: float, out: list[Effect], horizon: int = 0
    ) -> None:
        """Tick ``k``'s command, safe for ``horizon`` steps after it (kept, to send again if the world asks)."""
        self.last_cmd = wire.encode(
            "cmd",
            tick=k,
            epoch=epoch,
            robot=self.i,
            linear=v,
            angular=omega,
            share=share,
            rejected=self.rejected.total,
            horizon=horizon,
            sights=self.odom["sights"] if self.odom is not None and self.odom["tick"] == k else [],
        )
        out.append(Put("cmd", self.i, self.last_cmd))
        self.done_tick = k
        for old in [t for t in self.params if t < k]:
            del self.params[old]

    def _waiting_for(self) -> str:
        """What :meth:`ready` last found the latest odometry's tick lacking, in words."""
        k = self.odom["tick"] if self.odom is not None else -1
        if self.lacking == "tokens":
            down = [role for role in ("world", "coordinator") if not self.tokens.up(role, "0")]
            return f"the {' and '.join(down)} to be up (its token is down)"
        if self.lacking == "params":
            return "its parameters"
        if self.lacking == "behavior":
            return f"the behavior of epoch {self.params[k]['epoch']}"
        assert self.running is not None  # (ready found the behavior running)
        unheard = [j for j in self.running.needs if self.heard.tick(j) < k]
        return f"the states of robot(s) {[j for j in unheard if not self._lost(j)]}"

    def _stuck(self, now: float) -> bool:
        """Lockstep: waiting on neighbours' states for longer than a message should take."""
        return (
            not self.realtime
            and self.odom is not None
            and self.odom["tick"] > self.done_tick
            and self.running is not None
            and now - max(self.odom_at, self.asked_at) > self.resend_after
        )


@dataclass
class Due:
    """A robot ready for tick ``tick``, and what its law reads besides its view (:meth:`RobotNode.gather`)."""

    node: RobotNode
    out: list[Effect]  # where its command goes
    tick: int
    epoch: int
    theta: float
    phi: complex
    reads: np.ndarray
    stale: list[int]  # neighbours left out (real time: not heard from lately)
    lag: int


class Together:
    """Robots of one tick, behavior and parameters whose views agree on every state any of them reads: one call of
    the law, on their views put together."""

    def __init__(self, first: Due):
        self.due = [first]
        self.x_team = first.node.x_team.copy()
        self.known = np.zeros(self.x_team.size, dtype=bool)
        self.known[first.reads] = True

    def take(self, due: Due) -> bool:
        """Take ``due`` in, unless its view and theirs differ on a state both read (a late link, a stale state)."""
        reads, x_team = due.reads, due.node.x_team
        both = reads[self.known[reads]]
        if (self.x_team[both] != x_team[both]).any():
            return False
        self.x_team[reads] = x_team[reads]
        self.known[reads] = True
        self.due.append(due)
        return True

    def law(self) -> tuple[np.ndarray, np.ndarray]:
        """The commands and energy shares of its robots, in their order (:func:`swarm.model.robots_control`)."""
        first = self.due[0]
        run, model = first.node.running, first.node.model
        assert run is not None, "a robot due runs a behavior"
        graphs = run.graphs
        if any(d.stale for d in self.due):
            graphs = replace(graphs, adjacency=graphs.adjacency.copy())
            for d in self.due:
                graphs.adjacency[0, d.stale, d.node.i] = 0.0  # (each robot's own column: the weights it reads)
        x_team = first.node.x_team if len(self.due) == 1 else self.x_team
        rows = np.array([d.node.i for d in self.due])
        return robots_control(model.library, rows, x_team, graphs, first.theta, first.phi, run.graph.members)


def compute_together(ready: Sequence[tuple[RobotNode, list[Effect]]], now: float) -> None:
    """The commands of robots ready for their ticks, each to the effects beside it. Robots of one tick, behavior and
    parameters whose views agree are one call of the law, and of one lag one call of the safety filter
    (:func:`swarm.model.robots_control`, :func:`swarm.model.robots_speeds`): each robot's command the bits it
    computes alone, at a fraction of the cost for robots that share a process."""
    laws: dict[tuple[int, int, float, complex], list[Together]] = {}
    for node, out in sorted(ready, key=lambda r: r[0].i):  # ascending: the rows of one call
        due = node.gather(now, out)
        if due is None:
            continue
        parts = laws.setdefault((due.tick, due.epoch, due.theta, due.phi), [])
        if not any(part.take(due) for part in parts):
            parts.append(Together(due))
    speeds: dict[int, list[tuple[Due, complex, float]]] = {}
    for part in (p for parts in laws.values() for p in parts):
        u, share = part.law()
        for due, u_i, share_i in zip(part.due, u.tolist(), share.tolist(), strict=True):
            operator = due.node._operator(due.out)
            if operator is not None:
                if operator["mode"] == "hold" or not operator["armed"]:
                    due.node._command(due.tick, due.epoch, 0.0, 0.0, share_i, due.out)
                    continue
                u_i = complex(*operator["velocity"])  # guided: the operator's velocity, through the safety filter
            speeds.setdefault(due.lag, []).append((due, u_i, share_i))
    for lag, group in speeds.items():
        nodes = [due.node for due, _, _ in group]
        v, omega = robots_speeds(
            nodes[0]._aged(lag),
            np.array([u_i for _, u_i, _ in group]),
            np.array([node.centre for node in nodes]),
            np.array([node.head for node in nodes]),
            np.column_stack([node.seen for node in nodes]),
            np.column_stack([node.sensed for node in nodes]),
        )
        for (due, _, share_i), v_i, omega_i in zip(group, v.tolist(), omega.tolist(), strict=True):
            due.node._command(due.tick, due.epoch, v_i, omega_i, share_i, due.out, horizon=lag)


def burst_end(nodes: Sequence[RobotNode], now: float) -> dict[int, list[Effect]]:
    """What the robots of one process do once a burst of messages is in (or the time has moved): each robot's effects,
    by id, with the commands of those whose ticks can be computed now, computed together (:func:`compute_together`)."""
    effects: dict[int, list[Effect]] = {node.i: [] for node in nodes}
    ready = [(node, effects[node.i]) for node in nodes if node.due(now, effects[node.i])]
    if ready:
        compute_together(ready, now)
    return effects
