"""The world's part of a tick, for a batch of teams: physical truth and what is measured of it.

Pure state and laws, no transport: robot centres and headings, the mission's
environment (target or box), the tick counter, and the safety record — closest
approach, safety-distance breaches (``collisions``, per team; ``pair_breaches``,
per robot pair), contacts, wheel-limit breaches. The batched engine composes it
with the robots' laws and the coordinator's; the world process runs the same
class on the commands it receives.

The world is physics, not only an integrator: bodies do not pass through each
other or through the walls, whatever the robots command. A step that would take a
centre out of the arena (less the robot's radius) stops that motion at the wall;
a step that would bring two bodies into contact (centres closer than the robot's
diameter, and closing) does not move those two robots (they may still turn).
Each is counted: ``wall_contacts`` per team, ``pair_contacts`` per robot pair.
Collision avoidance keeps robots far from both, so with it on (and every command
fresh) none of this ever acts and the trajectories are the laws' own.
"""

from __future__ import annotations

import numpy as np

from swarm import kernels
from swarm.barrier import min_separation, relative
from swarm.missions import Env, env_row, sample_team
from swarm.model import Model
from swarm.robot import any_of, control_points, heading, to_xy


class World:
    """Robots, environment and safety record of ``batch`` teams."""

    def __init__(self, model: Model, batch: int):
        n, robot = model.n, model.robot
        self.model = model
        self.centre = np.zeros((batch, n), dtype=complex)
        self.psi = np.zeros((batch, n))
        self.env: Env = model.mission.empty_env(batch)
        self.step = np.zeros(batch, dtype=int)
        self.collisions = np.zeros(batch, dtype=int)
        self.min_sep2 = np.full(batch, np.inf)  # squared, over the states steps started from
        self.breaches = np.zeros(batch, dtype=int)
        self._safety2 = model.barrier.safety_distance**2 * (1.0 - 1e-12)  # rounding is not a collision
        self._rim_limit = robot.rim_speed * (1.0 + 1e-9)
        self._half_axle = 0.5 * robot.axle_length
        self.pair_breaches = np.zeros((batch, n, n), dtype=int)  # steps each pair spent inside the safety distance
        self.pair_contacts = np.zeros((batch, n, n), dtype=int)  # steps each pair was stopped at contact
        self.wall_contacts = np.zeros(batch, dtype=int)  # robot-steps stopped at a wall
        self._contact2 = robot.diameter**2  # centres closer than this: the bodies touch
        # Two centres close by at most twice the rim speed times a step: pairs farther than this cannot touch.
        self._near2 = (robot.diameter + 2.0 * robot.rim_speed * model.dt * (1.0 + 1e-9)) ** 2
        lo, hi = model.arena.shrunk(robot.radius)  # where a centre can be
        self._physics = np.array(
            [
                model.dt,
                self._half_axle,
                self._rim_limit,
                self._near2,
                self._contact2,
                lo.real,
                lo.imag,
                hi.real,
                hi.imag,
                self._safety2,
                model.robot.projection_distance,
            ]
        )  # what swarm.kernels.move_bodies reads
        self._eye = np.eye(n, dtype=bool)

    def reset(self, b: int, rng: np.random.Generator) -> None:
        """A new episode for team ``b``: random start poses and environment, a clean record."""
        model = self.model
        self.centre[b], self.psi[b] = sample_team(rng, model.n, model.arena, model.barrier)
        team = control_points(self.centre[b], heading(self.psi[b]), model.robot.projection_distance)
        for key, value in model.mission.sample_env(rng, team).items():
            self.env[key][b] = value
        self.step[b] = 0
        self.collisions[b] = 0
        self.min_sep2[b] = np.inf
        self.breaches[b] = 0
        self.pair_breaches[b] = 0
        self.pair_contacts[b] = 0
        self.wall_contacts[b] = 0

    def env_row(self, b: int) -> Env:
        """Team ``b``'s environment, as a batch of one (views)."""
        return env_row(self.env, b)

    def points(self, b: int) -> np.ndarray:
        """Team ``b``'s control points ``(N,)``."""
        return control_points(self.centre[b], heading(self.psi[b]), self.model.robot.projection_distance)

    def pose(self, b: int) -> np.ndarray:
        """Team ``b``'s poses ``(N, 3)`` ``[x, y, ψ]``."""
        return np.column_stack((to_xy(self.centre[b]), self.psi[b]))

    def advance(
        self,
        v: np.ndarray,
        omega: np.ndarray,
        head: np.ndarray,
        x: np.ndarray,
        closest2: np.ndarray,
        live: np.ndarray,
        everyone: bool,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One tick: record the safety of the state it starts from, move robots and environment.

        ``closest2`` is each team's smallest squared centre distance now; ``live``
        the teams running (the others stay as they are). Returns the new headings
        ``e^{iψ}`` and control points.
        """
        centre, psi, head_next, x_next, breached = kernels.move_bodies(
            self.centre,
            self.psi,
            head,
            v,
            omega,
            closest2,
            live,
            self._physics,
            self.min_sep2,
            self.collisions,
            self.breaches,
            self.wall_contacts,
            self.pair_contacts,
        )
        if everyone:
            self.model.mission.step_env(self.env, x, x_next, self.step)
        else:
            # The teams not running keep their environment as it is (a target does not drift, a box is not pushed,
            # while a team waits for a decision): a mission's step changes only its per-team entries, shape (B,).
            before = {key: value.copy() for key, value in self.env.items() if value.ndim == 1}
            self.model.mission.step_env(self.env, x, x_next, self.step)
            for key, value in before.items():
                self.env[key] = np.where(live, self.env[key], value)
            # (A team standing still keeps its pose, and so the heading and control points made of it: the very
            # ones it came with, which were made of that pose the same way.)
        self.centre, self.psi = centre, psi
        self.step += live
        if any_of(breached):  # rare: which pairs
            rows = np.flatnonzero(breached)
            _, dist2 = relative(self.centre[rows], self.centre[rows][:, :, None])
            self.pair_breaches[rows] += (dist2 < self._safety2) & ~self._eye
        return head_next, x_next

    def contacts(self, b: int) -> int:
        """Team ``b``'s contacts so far: steps a pair of robots was stopped at contact, and robot-steps stopped at a
        wall."""
        return int(self.pair_contacts[b].sum()) // 2 + int(self.wall_contacts[b])

    def safety_record(self, b: int, closest2_now: float | None = None) -> tuple[float, int]:
        """Team ``b``'s closest approach and collision count, its final state included.

        ``closest2_now``: the squared smallest centre distance of the current state, if already known.
        """
        # The final state, which no step started from.
        last = float(min_separation(self.centre[b])) if closest2_now is None else float(np.sqrt(closest2_now))
        closest = min(float(np.sqrt(self.min_sep2[b])), last)
        return closest, int(self.collisions[b]) + int(last < self.model.barrier.safety_distance * (1.0 - 1e-12))
