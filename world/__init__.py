"""The world process: unicycle kinematics, target or box, sensing, over Zenoh.

A thin shell over :class:`swarm.physics.World` (a batch of one team). Every tick
it publishes each robot's odometry (its pose and the centres it senses) and the
environment, then integrates the robots' commands: in lockstep once every
robot's command for the tick is in, in real time at the step's period with the
latest command of each (a robot silent for ``emulator.command_timeout`` is
stopped). When an episode ends it starts the run's next one.
"""

from __future__ import annotations

import time

import numpy as np

from net.process import Participant
from net.session import Keys, wait_alive
from swarm import wire
from swarm.barrier import closest2, relative
from swarm.errors import SwarmError
from swarm.model import Model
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
        self.episode = 0
        self.tick = 0
        self.sent_at: dict[int, float] = {}
        self.odom: list[bytes] = [b""] * n  # this tick's odometry payloads, to send again if one is lost
        participant.mailbox.subscribe(participant.session, participant.keys.all_robots("cmd"), "cmd")
        participant.announce()

    # --- one tick ----------------------------------------------------------------

    def _geometry(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        w = self.world
        head = heading(w.psi)
        x = control_points(w.centre, head, self.model.robot.projection_distance)
        _, c_dist2 = relative(w.centre, w.centre[:, :, None])
        return head, x, c_dist2, closest2(c_dist2, self._off_diagonal)

    def publish(self, x: np.ndarray, c_dist2: np.ndarray, ended: bool, reached: bool) -> None:
        """Odometry of every robot and the environment for this tick."""
        w, keys, out, model = self.world, self.p.keys, self.p.out, self.model
        poses = w.pose(0).tolist()
        xy = np.column_stack((w.centre[0].real, w.centre[0].imag))
        near = (c_dist2[0] > 0.0) & (c_dist2[0] < model.barrier.sensing_range**2)
        self.sent_at[self.tick] = time.monotonic()
        self.sent_at.pop(self.tick - 64, None)  # ages are measured over the last few ticks only
        for i in range(model.n):
            ids = np.flatnonzero(near[:, i])
            self.odom[i] = wire.encode(
                "odom", tick=self.tick, robot=i, pose=poses[i], ids=ids.tolist(), centres=xy[ids].tolist(),
            )
            out.put(keys.robot(i, "odom"), self.odom[i])
        closest, collisions = w.safety_record(0)
        point = complex(w.env[model.mission.observed][0])
        out.put(keys.env, wire.encode(
            "env", tick=self.tick, episode=self.episode, step=int(w.step[0]), mission=model.mission.name,
            point=[point.real, point.imag], poses=poses, ended=ended, reached=reached, collisions=collisions,
            min_separation=closest, late=self.late, rejected=self.p.mailbox.rejected.total, ages=self.ages.tolist(),
        ))

    def _take(self, msg: dict, at: float) -> None:
        """A command: kept if it is the robot's newest."""
        i, tick = msg["robot"], msg["tick"]
        if tick > self.tick:
            self.p.mailbox.reject("future tick")  # no robot can answer odometry not yet sent
            return
        if tick <= self.cmd_tick[i]:
            return  # an older or repeated command: a leftover of a tick already integrated
        self.cmd_tick[i], self.cmd_at[i] = tick, at
        self.v[0, i], self.omega[0, i] = msg["linear"], msg["angular"]
        sent = self.sent_at.get(tick)
        if sent is not None:
            self.ages[i] = at - sent

    def _gather_lockstep(self) -> None:
        """Wait until every robot's command for this tick is in; send the odometry again to the silent ones."""
        start = time.monotonic()
        deadline = start + self.emulator["lockstep_timeout"]
        resend = start + self.emulator["resend_after"]
        while np.any(self.cmd_tick < self.tick):
            if self.p.stop.is_set():
                return
            got = self.p.mailbox.get(min(0.1, max(min(deadline, resend) - time.monotonic(), 0.0)))
            if got is not None:
                self._take(got.msg, got.at)
            elif time.monotonic() > resend:
                resend = time.monotonic() + self.emulator["resend_after"]
                for i in np.flatnonzero(self.cmd_tick < self.tick):
                    self.p.out.put(self.p.keys.robot(int(i), "odom"), self.odom[i])
            elif time.monotonic() > deadline:
                missing = np.flatnonzero(self.cmd_tick < self.tick).tolist()
                raise SwarmError(f"lockstep: no command for tick {self.tick} from robot(s) {missing} "
                                 f"within {self.emulator['lockstep_timeout']:g} s")

    def _gather_realtime(self, deadline: float) -> None:
        """Take commands until the tick's deadline; stop robots silent too long; count a late tick."""
        while not self.p.stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0.0:
                break
            got = self.p.mailbox.get(left)
            if got is not None:
                self._take(got.msg, got.at)
        if np.any(self.cmd_tick < self.tick):
            self.late += 1
        silent = time.monotonic() - self.cmd_at > self.emulator["command_timeout"]
        self.v[0, silent] = 0.0
        self.omega[0, silent] = 0.0

    def _reset(self) -> None:
        world_rng, _ = self.spec.generators(self.episode)
        self.world.reset(0, world_rng)

    # --- the run -----------------------------------------------------------------

    def run(self) -> None:
        """Run the episodes of the run (or until stopped)."""
        p, n = self.p, self.model.n
        wait_alive(p.session, p.keys, "agent", {str(i) for i in range(n)}, self.emulator["startup_timeout"], p.stop.is_set)
        wait_alive(p.session, p.keys, "coordinator", {"0"}, self.emulator["startup_timeout"], p.stop.is_set)
        mission, live = self.model.mission, np.ones(1, dtype=bool)
        self._reset()
        next_tick_at = time.monotonic()
        while not p.stop.is_set():
            head, x, c_dist2, closest = self._geometry()
            ended = bool(self.world.step[0] >= mission.steps)
            reached = bool(mission.reached(x, self.world.env)[0]) if mission.has_goal else False
            self.publish(x, c_dist2, ended or reached, reached)
            if self.spec.clock == "lockstep":
                if not (ended or reached):  # an ended tick's commands are never used
                    self._gather_lockstep()
            else:
                next_tick_at += self.period
                self._gather_realtime(next_tick_at)
                if time.monotonic() > next_tick_at + self.emulator["late_tolerance"] * self.period:
                    next_tick_at = time.monotonic()  # the world itself fell behind: do not rush to catch up
            if p.stop.is_set():
                break
            if ended or reached:
                self.episode += 1
                self.tick += 1
                if self.spec.episodes and self.episode >= self.spec.episodes:
                    break  # the coordinator closes the run
                self._reset()
                continue
            self.world.advance(self.v, self.omega, head, x, closest, live, True)
            self.tick += 1
        p.stop.wait(self.emulator["lockstep_timeout"])  # stay until the coordinator says stop
