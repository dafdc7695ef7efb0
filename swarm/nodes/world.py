"""The world as a pure state machine: unicycle kinematics, target or box, sensing, for one swarm run.

A :class:`swarm.physics.World` (a batch of one team) driven by the robots'
commands. Every tick it puts each robot's odometry (its pose and the centres it
senses) and the environment, then integrates the robots' commands: in lockstep as
soon as the last command of the tick arrives, in real time at the step's period
with the latest command of each (a robot silent for ``emulator.command_timeout`` is
stopped). When an episode ends it starts the run's next one.

While a robot of the run or the coordinator has lost its liveliness token the
episode is paused: in real time the world holds the tick (every robot stopped)
until the token is back; in lockstep it waits without timing out. The paused time
is marked in every environment message of the episode (``paused``).

A run that degrades (``--degrade``) pauses only for the coordinator, or when fewer
than two robots are left: the world integrates the team — the robots whose tokens
are up, a returning one once it commands again — and holds the others where they
stand.

A robot a real vehicle stands in for (``swarm bridge vehicles``) is not simulated:
from the first ``vehicle`` message on, its pose each tick is the vehicle's latest,
and the world only senses and records it.

No Zenoh, no clock, no thread: the shell (``swarm.world``) feeds
:meth:`WorldNode.receive`, :meth:`WorldNode.alive` and :meth:`WorldNode.tend` (at
:meth:`WorldNode.wake_at` in real time) and puts what they return.
"""

from __future__ import annotations

import numpy as np

from swarm import wire
from swarm.barrier import closest2, relative, within_range
from swarm.errors import SwarmError
from swarm.model import Model
from swarm.nodes.effects import Effect, Put
from swarm.nodes.team import Liveliness
from swarm.physics import World
from swarm.robot import control_points, heading
from swarm.run import RunSpec
from swarm.wire import RejectCounter

LAG_WINDOW = 32  # ticks over which the world remembers how stale each robot's applied commands were


class WorldNode:
    """The world of one swarm run (see the module docstring). ``rejected`` counts what it drops."""

    def __init__(self, spec: RunSpec, rejected: RejectCounter):
        self.spec, self.rejected = spec, rejected
        self.model: Model = spec.model()
        n = self.model.n
        self.world = World(self.model, 1)
        self.emulator = self.model.table["emulator"]
        self.period = self.model.dt / spec.speed
        self.realtime = spec.clock == "realtime"
        self._off_diagonal = np.where(np.eye(n, dtype=bool), np.inf, 0.0)[None]
        self.v, self.omega = np.zeros((1, n)), np.zeros((1, n))
        self.cmd_tick = np.full(n, -1)  # the tick of each robot's latest command
        self.answered = 0  # the robots whose latest command is of this tick (lockstep: all in at N, no scan a message)
        self.cmd_at = np.full(n, -np.inf)  # when it arrived (s)
        self.cmd_horizon = np.zeros(n, dtype=int)  # steps after its tick that command is safe for (real time)
        self.commands: dict[int, dict] = {}  # robot -> its newest command as it came (the coordinator may ask)
        self.lags = np.zeros((n, LAG_WINDOW), dtype=int)  # how stale each robot's applied commands were, lately
        self.stale = 0  # robot-ticks stopped because their command outlived its horizon
        self.ages = np.zeros(n)  # latest odometry -> command latency of each robot, s
        self.late = 0
        self.episode = spec.first
        self.tick = 0
        self.sent_at: dict[int, float] = {}
        self.odom: list[bytes] = [b""] * n  # this tick's odometry payloads, to send again if one is lost
        self.recent_envs: dict[int, bytes] = {}  # lockstep: the last ticks' environments, for a coordinator lost one
        self._keep_envs = spec.window(self.model)
        self.running = True
        self.ended = False
        self._live = np.ones(1, dtype=bool)
        self.paused = 0.0  # s this episode has been paused
        self.tended_at = self.tick_started = self.resend_at = 0.0  # lockstep (s)
        self.next_tick_at = 0.0  # real time: when the tick closes (s)
        self.vehicles: dict[int, list[float]] = {}  # robot -> the latest pose of the real vehicle standing in for it
        self.tokens = Liveliness()  # the robots' and the coordinator's

    # --- what comes in ------------------------------------------------------------

    def alive(self, role: str, ident: str, up: bool) -> None:
        """A liveliness token appeared (``up``) or dropped."""
        self.tokens.alive(role, ident, up)

    def start(self, now: float) -> list[Effect]:
        """The run begins (every robot and the coordinator are up): its first episode's first tick."""
        out: list[Effect] = []
        self.tokens.enlist(self.model.n)
        self._reset()
        self._begin_tick(now, out)
        self.tended_at, self.next_tick_at = now, now + self.period
        if not self.realtime:
            self._lockstep_step(now, out)  # an episode can end on its first tick
        return out

    def receive(self, kind: str, msg: dict, at: float) -> list[Effect]:
        """A checked message: a robot's command (in lockstep the last one of a tick ends it), or a vehicle's pose."""
        out: list[Effect] = []
        if kind == "vehicle":
            self.vehicles[msg["robot"]] = msg["pose"]
            return out
        self._take(msg, at)
        if not self.realtime:
            self._lockstep_step(at, out)
        return out

    def env_payloads(self) -> list[bytes]:
        """The environments of the last few ticks (the run's window), oldest first: lockstep, the coordinator needs
        every tick's, and one put just before a link went down is lost with it (the world, stopped for longer than
        the lease, came back a tick ahead of the coordinator for good)."""
        return [self.recent_envs[t] for t in sorted(self.recent_envs)]

    def command_payload(self, robot: int) -> bytes | None:
        """Robot ``robot``'s newest command, encoded again, for a coordinator that missed it (lockstep: the world
        went on to the next tick, so it had every command of the tick the coordinator waits on)."""
        msg = self.commands.get(robot)
        return None if msg is None else wire.encode("cmd", **msg)

    def wake_at(self) -> float | None:
        """When :meth:`tend` must run next: the end of the real-time tick (lockstep: whenever, a few times a
        second)."""
        return self.next_tick_at if self.realtime and self.running else None

    def tend(self, now: float) -> list[Effect]:
        """What the time alone decides: in real time, the tick's end once it is due; in lockstep, asking silent
        robots again, and giving up after the timeout (raises :class:`SwarmError`)."""
        out: list[Effect] = []
        if not self.running:
            return out
        if not self.realtime:
            self._tend_lockstep(now, out)
        elif now >= self.next_tick_at:
            self._realtime_step(now, out)
        return out

    # --- one tick ----------------------------------------------------------------

    def _geometry(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        w = self.world
        head = heading(w.psi)
        x = control_points(w.centre, head, self.model.robot.projection_distance)
        _, c_dist2 = relative(w.centre, w.centre[:, :, None])
        return head, x, c_dist2, closest2(c_dist2, self._off_diagonal)

    def _publish(
        self, now: float, c_dist2: np.ndarray, closest2_now: np.ndarray, ended: bool, reached: bool, out: list[Effect]
    ) -> None:
        """Odometry of every robot and the environment for this tick."""
        w, model = self.world, self.model
        poses = w.pose(0).tolist()
        xy = np.column_stack((w.centre[0].real, w.centre[0].imag)).tolist()
        # Whom each robot senses, for all at once: (robot, sensed) pairs in the order of the robots, then of the sensed.
        sensing, sensed = np.nonzero(within_range(c_dist2[0], model.barrier).T)
        ends = np.searchsorted(sensing, np.arange(model.n + 1)).tolist()
        sensed_ids = sensed.tolist()
        lags = self.lags.max(axis=1).tolist()
        sighted = model.mission.sightings(self.x, w.env)  # search: who senses the box (it learns where it is)
        point = complex(w.env[model.mission.observed][0])
        nothing: list[list[float]] = []
        seen = [[point.real, point.imag]]
        self.sent_at[self.tick] = now
        self.sent_at.pop(self.tick - 64, None)  # ages are measured over the last few ticks only
        for i in range(model.n):
            ids = sensed_ids[ends[i] : ends[i + 1]]
            self.odom[i] = wire.encode(
                "odom",
                tick=self.tick,
                robot=i,
                pose=poses[i],
                ids=ids,
                centres=[xy[j] for j in ids],
                lag=lags[i],
                sights=seen if sighted is not None and sighted[0, i] else nothing,
            )
            out.append(Put("odom", i, self.odom[i]))
        closest, collisions = w.safety_record(0, float(closest2_now[0]))  # the N × N distances, computed once
        env = wire.encode(
            "env",
            tick=self.tick,
            episode=self.episode,
            step=int(w.step[0]),
            mission=model.mission.name,
            point=[point.real, point.imag],
            poses=poses,
            ended=ended,
            reached=reached,
            collisions=collisions,
            contacts=w.contacts(0),
            min_separation=closest,
            late=self.late,
            rejected=self.rejected.total,
            ages=self.ages.tolist(),
            paused=self.paused,
        )
        out.append(Put("env", None, env))
        if not self.realtime:  # (real time, the coordinator goes past a lost tick: it does not wait for it)
            self.recent_envs[self.tick] = env
            self.recent_envs.pop(self.tick - self._keep_envs, None)

    def _take(self, msg: dict, at: float) -> None:
        """A command: kept if it is the robot's newest."""
        i, tick = msg["robot"], msg["tick"]
        if tick > self.tick:
            self.rejected.add("future tick")  # no robot can answer odometry not yet sent
            return
        if self.spec.degrade:
            self.tokens.answered(i)
        if tick <= self.cmd_tick[i]:
            return  # an older or repeated command: a leftover of a tick already integrated
        self.cmd_tick[i], self.cmd_at[i], self.cmd_horizon[i] = tick, at, msg["horizon"]
        self.answered += tick == self.tick
        self.commands[i] = msg
        self.v[0, i], self.omega[0, i] = msg["linear"], msg["angular"]
        sent = self.sent_at.get(tick)
        if sent is not None:
            self.ages[i] = at - sent

    def _close_realtime_tick(self, now: float) -> None:
        """Real time, at the tick's deadline: count it late if a command is missing; stop robots silent too long."""
        team = self.team()
        if not self.ended and np.any(self.cmd_tick[team] < self.tick):
            self.late += 1
        lag = np.where(self.cmd_tick >= 0, self.tick - self.cmd_tick, 0)
        self.lags[:, self.tick % LAG_WINDOW] = lag
        # A command used past its horizon would act on positions older than its robot allowed for: stop instead.
        expired = lag > self.cmd_horizon
        self.stale += int(np.count_nonzero(expired & team))
        silent = (now - self.cmd_at > self.emulator["command_timeout"]) | expired
        self.v[0, silent] = 0.0
        self.omega[0, silent] = 0.0

    def team(self) -> np.ndarray:
        """The robots the world integrates (``(N,)`` mask): all, or in a degraded run the team left."""
        team = np.ones(self.model.n, dtype=bool)
        if self.spec.degrade:
            team[:] = False
            team[self.tokens.team()] = True
        return team

    def _reset(self) -> None:
        world_rng, _ = self.spec.generators(self.episode)
        self.world.reset(0, world_rng)
        self.paused = 0.0

    def missing(self) -> list[str]:
        """Who the run waits for: robots and the coordinator whose liveliness tokens are down."""
        return self.tokens.missing(self.model.n, "coordinator", self.spec.degrade)

    # --- the run -----------------------------------------------------------------

    def _begin_tick(self, now: float, out: list[Effect]) -> None:
        """Publish this tick; if it ends the episode, note it (its commands will not be used)."""
        mission = self.model.mission
        for i, pose in self.vehicles.items():  # real vehicles are where they say they are
            self.world.centre[0, i], self.world.psi[0, i] = complex(pose[0], pose[1]), pose[2]
        self.head, self.x, c_dist2, self.closest = self._geometry()
        reached = bool(mission.reached(self.x, self.world.env)[0]) if mission.has_goal else False
        self.ended = reached or bool(self.world.step[0] >= mission.steps)
        self._publish(now, c_dist2, self.closest, self.ended, reached, out)
        self.tick_started = now
        self.resend_at = now + self.emulator["resend_after"]

    def _end_tick(self) -> bool:
        """Integrate this tick's commands (or start the next episode); False when the run's episodes are done."""
        if self.ended:
            self.episode += 1
            self._next_tick()
            if self.spec.episodes and self.episode >= self.spec.episodes:
                return False  # the coordinator closes the run
            self._reset()
            return True
        if self.spec.degrade:  # the robots left out stand where they are
            left_out = ~self.team()
            self.v[0, left_out], self.omega[0, left_out] = 0.0, 0.0
        for i in self.vehicles:  # not simulated: the vehicle moves itself
            self.v[0, i], self.omega[0, i] = 0.0, 0.0
        self.world.advance(self.v, self.omega, self.head, self.x, self.closest, self._live, True)
        self._next_tick()
        return True

    def _next_tick(self) -> None:
        """On to the next tick: no command is of it yet (every one taken is of a tick up to this one)."""
        self.tick += 1
        self.answered = 0

    def _lockstep_step(self, now: float, out: list[Effect]) -> None:
        """Lockstep: once every command of the tick is in, the next tick."""
        while self.running and (self.ended or self._all_in()):
            self.running = self._end_tick()
            if self.running:
                self._begin_tick(now, out)

    def _all_in(self) -> bool:
        """Lockstep: every command of the tick is in — of the team left, in a degraded run that has one."""
        if not self.spec.degrade:
            return self.answered == self.model.n
        return not self.missing() and bool(np.all(self.cmd_tick[self.team()] >= self.tick))

    def _tend_lockstep(self, now: float, out: list[Effect]) -> None:
        """What time alone decides in lockstep: ask silent robots again; give up after the timeout."""
        if self.missing():  # paused: wait for them as long as it takes
            self.paused += now - self.tended_at
            self.tick_started = now
        self.tended_at = now
        if self.spec.degrade:
            self._lockstep_step(now, out)  # a robot lost while the tick waited for it: go on without it
            if not self.running:
                return
        silent = np.flatnonzero(self.cmd_tick < self.tick)
        if now > self.tick_started + self.emulator["lockstep_timeout"]:
            raise SwarmError(
                f"lockstep: no command for tick {self.tick} from robot(s) {silent.tolist()} "
                f"within {self.emulator['lockstep_timeout']:g} s"
            )
        if now > self.resend_at:
            self.resend_at = now + self.emulator["resend_after"]
            for i in silent.tolist():
                out.append(Put("odom", i, self.odom[i]))

    def _realtime_step(self, now: float, out: list[Effect]) -> None:
        """Real time, at the tick's end: hold it while the run waits for someone, else integrate and begin the
        next; the next tick ends a period later (from now, if the world itself fell behind)."""
        if self.missing():  # paused: hold the tick, every robot stopped
            self.paused += self.period
            self.v[:], self.omega[:] = 0.0, 0.0
            self.cmd_tick[:] = self.tick  # the tick is not late for robots that cannot answer it
        else:
            self._close_realtime_tick(now)
            if now > self.next_tick_at + self.emulator["late_tolerance"] * self.period:
                self.next_tick_at = now  # the world itself fell behind: do not rush to catch up
            self.running = self._end_tick()
            if self.running:
                self._begin_tick(now, out)
        self.next_tick_at += self.period
