"""The world process: unicycle kinematics, target or box, sensing, over Zenoh.

A thin shell over :class:`swarm.physics.World` (a batch of one team). Every tick
it publishes each robot's odometry (its pose and the centres it senses) and the
environment, then integrates the robots' commands: in lockstep as soon as the
last command of the tick arrives (on the thread that received it), in real time
at the step's period with the latest command of each (a robot silent for
``emulator.command_timeout`` is stopped). When an episode ends it starts the
run's next one.

While a robot of the run or the coordinator has lost its liveliness token the
episode is paused: in real time the world holds the tick (every robot stopped)
until the token is back; in lockstep it waits without timing out. The paused
time is marked in every environment message of the episode (``paused``).

A run that degrades (``--degrade``) pauses only for the coordinator, or when
fewer than two robots are left: the world integrates the team — the robots whose
tokens are up, a returning one once it commands again — and holds the others
where they stand.

A robot a real vehicle stands in for (``swarm bridge vehicles``) is not
simulated: from the first ``vehicle`` message on, its pose each tick is the
vehicle's latest, and the world only senses and records it.
"""

from __future__ import annotations

import time

import numpy as np

from swarm import wire
from swarm.barrier import closest2, relative, within_range
from swarm.errors import SwarmError
from swarm.model import Model
from swarm.net.process import Participant
from swarm.net.session import Presence, Received, wait_alive
from swarm.physics import World
from swarm.robot import control_points, heading
from swarm.run import RunSpec


class WorldProcess:
    """The world of one swarm run (see the module docstring)."""

    def __init__(self, participant: Participant, spec: RunSpec):
        self.p, self.spec = participant, spec
        self.model: Model = spec.model()
        n = self.model.n
        self.world = World(self.model, 1)
        self.emulator = self.model.table["emulator"]
        self.period = self.model.dt / spec.speed
        self._off_diagonal = np.where(np.eye(n, dtype=bool), np.inf, 0.0)[None]
        self.v, self.omega = np.zeros((1, n)), np.zeros((1, n))
        self.cmd_tick = np.full(n, -1)  # the tick of each robot's latest command
        self.cmd_at = np.full(n, -np.inf)  # when it arrived (monotonic s)
        self.ages = np.zeros(n)  # latest odometry -> command latency of each robot, s
        self.late = 0
        self.episode = spec.first
        self.tick = 0
        self.sent_at: dict[int, float] = {}
        self.odom: list[bytes] = [b""] * n  # this tick's odometry payloads, to send again if one is lost
        self.running = True
        self.ended = False
        self.failure: Exception | None = None
        self._live = np.ones(1, dtype=bool)
        self.paused = 0.0  # s this episode has been paused
        self.tended_at = self.tick_started = self.resend_at = 0.0  # lockstep: monotonic s (set as it runs)
        self.vehicles: dict[int, list[float]] = {}  # robot -> the latest pose of the real vehicle standing in for it
        self.presence = Presence(participant.session, participant.keys, roles=("agent", "coordinator"))
        participant.mailbox.serve(self._on_message)
        participant.mailbox.impair(spec, n, {"cmd"})  # the robots' commands come over their links
        participant.mailbox.subscribe(participant.session, participant.keys.all_robots("cmd"), "cmd")
        participant.mailbox.subscribe(participant.session, participant.keys.all_robots("vehicle"), "vehicle")
        participant.announce()

    # --- one tick ----------------------------------------------------------------

    def _geometry(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        w = self.world
        head = heading(w.psi)
        x = control_points(w.centre, head, self.model.robot.projection_distance)
        _, c_dist2 = relative(w.centre, w.centre[:, :, None])
        return head, x, c_dist2, closest2(c_dist2, self._off_diagonal)

    def publish(self, x: np.ndarray, c_dist2: np.ndarray, closest2_now: np.ndarray, ended: bool, reached: bool) -> None:
        """Odometry of every robot and the environment for this tick."""
        w, keys, out, model = self.world, self.p.keys, self.p.out, self.model
        poses = w.pose(0).tolist()
        xy = np.column_stack((w.centre[0].real, w.centre[0].imag))
        near = within_range(c_dist2[0], model.barrier)
        self.sent_at[self.tick] = time.monotonic()
        self.sent_at.pop(self.tick - 64, None)  # ages are measured over the last few ticks only
        for i in range(model.n):
            ids = np.flatnonzero(near[:, i])
            self.odom[i] = wire.encode(
                "odom",
                tick=self.tick,
                robot=i,
                pose=poses[i],
                ids=ids.tolist(),
                centres=xy[ids].tolist(),
            )
            out.put(keys.robot(i, "odom"), self.odom[i])
        closest, collisions = w.safety_record(0, float(closest2_now[0]))  # the N × N distances, computed once
        point = complex(w.env[model.mission.observed][0])
        out.put(
            keys.env,
            wire.encode(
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
                min_separation=closest,
                late=self.late,
                rejected=self.p.mailbox.rejected.total,
                ages=self.ages.tolist(),
                paused=self.paused,
            ),
        )

    def _take(self, msg: dict, at: float) -> None:
        """A command: kept if it is the robot's newest."""
        i, tick = msg["robot"], msg["tick"]
        if tick > self.tick:
            self.p.mailbox.reject("future tick")  # no robot can answer odometry not yet sent
            return
        if self.spec.degrade:
            self.presence.answered(i)
        if tick <= self.cmd_tick[i]:
            return  # an older or repeated command: a leftover of a tick already integrated
        self.cmd_tick[i], self.cmd_at[i] = tick, at
        self.v[0, i], self.omega[0, i] = msg["linear"], msg["angular"]
        sent = self.sent_at.get(tick)
        if sent is not None:
            self.ages[i] = at - sent

    def _close_realtime_tick(self) -> None:
        """Real time, at the tick's deadline: count it late if a command is missing; stop robots silent too long."""
        team = self.team()
        if not self.ended and np.any(self.cmd_tick[team] < self.tick):
            self.late += 1
        silent = time.monotonic() - self.cmd_at > self.emulator["command_timeout"]
        self.v[0, silent] = 0.0
        self.omega[0, silent] = 0.0

    def team(self) -> np.ndarray:
        """The robots the world integrates (``(N,)`` mask): all, or in a degraded run the team left."""
        team = np.ones(self.model.n, dtype=bool)
        if self.spec.degrade:
            team[:] = False
            team[self.presence.team()] = True
        return team

    def _reset(self) -> None:
        world_rng, _ = self.spec.generators(self.episode)
        self.world.reset(0, world_rng)
        self.paused = 0.0

    def missing(self) -> list[str]:
        """Who the run waits for: robots and the coordinator whose liveliness tokens are down."""
        return self.presence.missing(self.model.n, "coordinator", self.spec.degrade)

    # --- the run -----------------------------------------------------------------

    def _begin_tick(self) -> None:
        """Publish this tick; if it ends the episode, note it (its commands will not be used)."""
        mission = self.model.mission
        for i, pose in self.vehicles.items():  # real vehicles are where they say they are
            self.world.centre[0, i], self.world.psi[0, i] = complex(pose[0], pose[1]), pose[2]
        self.head, self.x, c_dist2, self.closest = self._geometry()
        reached = bool(mission.reached(self.x, self.world.env)[0]) if mission.has_goal else False
        self.ended = reached or bool(self.world.step[0] >= mission.steps)
        self.publish(self.x, c_dist2, self.closest, self.ended, reached)
        self.tick_started = time.monotonic()
        self.resend_at = self.tick_started + self.emulator["resend_after"]

    def _end_tick(self) -> bool:
        """Integrate this tick's commands (or start the next episode); False when the run's episodes are done."""
        if self.ended:
            self.episode += 1
            self.tick += 1
            if self.spec.episodes and self.episode >= self.spec.episodes:
                return False  # the coordinator closes the run
            self._reset()
            return True
        if self.spec.degrade:  # the robots left out stand where they are
            out = ~self.team()
            self.v[0, out], self.omega[0, out] = 0.0, 0.0
        for i in self.vehicles:  # not simulated: the vehicle moves itself
            self.v[0, i], self.omega[0, i] = 0.0, 0.0
        self.world.advance(self.v, self.omega, self.head, self.x, self.closest, self._live, True)
        self.tick += 1
        return True

    def _lockstep_step(self) -> None:
        """Lockstep, on the receiving thread: once every command of the tick is in, the next tick."""
        while self.running and not self.p.stop.is_set() and (self.ended or self._all_in()):
            self.running = self._end_tick()
            if self.running:
                self._begin_tick()

    def _all_in(self) -> bool:
        """Lockstep: every command of the tick is in — of the team left, in a degraded run that has one."""
        if not self.spec.degrade:
            return bool(np.all(self.cmd_tick >= self.tick))
        return not self.missing() and bool(np.all(self.cmd_tick[self.team()] >= self.tick))

    def _on_message(self, got: Received) -> None:
        try:
            if got.kind == "vehicle":
                self.vehicles[got.msg["robot"]] = got.msg["pose"]
                return
            self._take(got.msg, got.at)
            if self.spec.clock == "lockstep":
                self._lockstep_step()
        except Exception as exc:  # zenoh would swallow it on its thread: end the loop with it
            self.failure = exc
            self.p.stop.set()

    def _tend_lockstep(self) -> None:
        """What time alone decides in lockstep: ask silent robots again; give up after the timeout."""
        now = time.monotonic()
        if self.missing():  # paused: wait for them as long as it takes
            self.paused += now - self.tended_at
            self.tick_started = now
        self.tended_at = now
        if self.spec.degrade:
            self._lockstep_step()  # a robot lost while the tick waited for it: go on without it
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
            for i in silent:
                self.p.out.put(self.p.keys.robot(int(i), "odom"), self.odom[i])

    def run(self) -> None:
        """Run the episodes of the run (or until stopped)."""
        p, n = self.p, self.model.n
        wait_alive(
            p.session, p.keys, "agent", {str(i) for i in range(n)}, self.emulator["startup_timeout"], p.stop.is_set
        )
        wait_alive(p.session, p.keys, "coordinator", {"0"}, self.emulator["startup_timeout"], p.stop.is_set)
        self.presence.enlist(n)
        lock = p.mailbox.lock
        with lock:
            self._reset()
            self._begin_tick()
        if self.spec.clock == "lockstep":
            with lock:
                self.tended_at = time.monotonic()
                self._lockstep_step()  # an episode can end on its first tick
            while self.running and not p.stop.wait(0.1):
                with lock:
                    self._tend_lockstep()
        else:
            next_tick_at = time.monotonic()
            while self.running and not p.stop.is_set():
                next_tick_at += self.period
                p.stop.wait(max(next_tick_at - time.monotonic(), 0.0))
                with lock:
                    if self.missing():  # paused: hold the tick, every robot stopped
                        self.paused += self.period
                        self.v[:], self.omega[:] = 0.0, 0.0
                        self.cmd_tick[:] = self.tick  # the tick is not late for robots that cannot answer it
                        continue
                    self._close_realtime_tick()
                    if time.monotonic() > next_tick_at + self.emulator["late_tolerance"] * self.period:
                        next_tick_at = time.monotonic()  # the world itself fell behind: do not rush to catch up
                    self.running = self._end_tick()
                    if self.running:
                        self._begin_tick()
        if self.failure is not None:
            raise self.failure
        p.stop.wait(self.emulator["lockstep_timeout"])  # stay until the coordinator says stop
