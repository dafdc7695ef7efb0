"""The batched engine: many episodes at once as arrays ``(batch, robots, ...)``.

Each slot of the batch runs one episode after another from a queue of jobs. A
step computes every robot's control for every episode in a few array operations;
only the rare switching events (a behavior converged, hit its dwell limit, or the
episode ended) are handled one slot at a time, in slot order, so runs are
deterministic. Each episode draws all its randomness from its own generator,
seeded by its job, so its result does not depend on the batch it ran in — unless
its policy learns into a table that other slots share (training's parallel actors).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterator, Sequence

import numpy as np

from swarm.barrier import closest2, min_separation, relative
from swarm.coordination import CONVERGED, DWELL, ENDED, Coordinator, Interval
from swarm.missions import Env, sample_team
from swarm.model import Model, robot_command, team_control
from swarm.policies import EpisodePolicy
from swarm.robot import control_points, heading, to_xy, unicycle_step

# Seed streams: an episode's seed is SeedSequence([seed, stream, index]); evaluation
# and training never share a stream, so evaluation always runs on unseen seeds.
TRAIN_STREAM, EVAL_STREAM, LEARNER_STREAM = 0, 1, 2

__all__ = ["CONVERGED", "DWELL", "ENDED", "Engine", "EpisodeResult", "Interval", "Job", "episode_seed"]


def episode_seed(seed: int, stream: int, index: int) -> np.random.SeedSequence:
    """The seed of episode ``index`` of a stream."""
    return np.random.SeedSequence([seed, stream, index])


@dataclass(frozen=True)
class Job:
    """One episode to run: its seed and a maker of its policy (given the episode's generator)."""

    seed: np.random.SeedSequence
    policy: Callable[[np.random.Generator], EpisodePolicy]
    index: int = 0


@dataclass
class EpisodeResult:
    """What one episode did."""

    index: int
    ret: float
    steps: int
    reached: bool
    time_to_goal: float | None
    collisions: int
    min_separation: float
    wheel_breaches: int
    intervals: list[Interval] = field(default_factory=list)


class Engine:
    """Runs jobs through ``batch`` slots; see the module docstring."""

    def __init__(self, model: Model, batch: int, avoid_collisions: bool = True, record_poses: bool = False):
        if batch < 1:
            raise ValueError("batch must be at least 1")
        self.model = model
        self.batch = batch
        self.avoid_collisions = avoid_collisions
        self.record_poses = record_poses
        self.poses: dict[int, list[np.ndarray]] = {}  # job index -> (N, 3) pose per step, when recording
        n = model.n
        self.coordinator = Coordinator(model, batch)
        # The world's part: physical truth and what is measured of it.
        self.centre = np.zeros((batch, n), dtype=complex)
        self.psi = np.zeros((batch, n))
        self.env: Env = model.mission.empty_env(batch)
        self.step = np.zeros(batch, dtype=int)
        self.active = np.zeros(batch, dtype=bool)
        self.collisions = np.zeros(batch, dtype=int)
        self.min_sep = np.full(batch, np.inf)  # squared, over the states steps started from
        self.breaches = np.zeros(batch, dtype=int)
        self._jobs: list[Job | None] = [None] * batch

    # --- slot bookkeeping (events only) ---------------------------------------

    def _env_row(self, b: int) -> Env:
        return {key: value[b : b + 1] for key, value in self.env.items()}

    def _begin(self, b: int, job: Job) -> None:
        model = self.model
        rng = np.random.Generator(np.random.PCG64(job.seed))
        self.centre[b], self.psi[b] = sample_team(rng, model.n, model.arena, model.barrier)
        for key, value in model.mission.sample_env(rng).items():
            self.env[key][b] = value
        self._jobs[b] = job
        self.step[b] = 0
        self.collisions[b] = 0
        self.min_sep[b] = np.inf
        self.breaches[b] = 0
        self.active[b] = True
        if self.record_poses:
            self.poses[job.index] = [self.pose(b)]
        self.coordinator.begin(b, job.policy(rng), rng, self._points(b), self._env_row(b))

    def _points(self, b: int) -> np.ndarray:
        return control_points(self.centre[b], heading(self.psi[b]), self.model.robot.projection_distance)

    def pose(self, b: int) -> np.ndarray:
        """Poses ``(N, 3)`` ``[x, y, ψ]`` of the robots of slot ``b``."""
        return np.column_stack((to_xy(self.centre[b]), self.psi[b]))

    def _finish(self, b: int, reached: bool) -> EpisodeResult:
        steps = int(self.step[b])
        last = float(min_separation(self.centre[b]))  # the final state, which no step started from
        closest = min(float(np.sqrt(self.min_sep[b])), last)
        collisions = int(self.collisions[b]) + int(last < self.model.barrier.safety_distance * (1.0 - 1e-12))
        return EpisodeResult(
            index=self._jobs[b].index,
            ret=float(self.coordinator.ret[b]),
            steps=steps,
            reached=bool(reached),
            time_to_goal=steps * self.model.dt if reached else None,
            collisions=collisions,
            min_separation=closest,
            wheel_breaches=int(self.breaches[b]),
            intervals=self.coordinator.intervals[b],
        )

    def _events(self, due: np.ndarray, s_now: np.ndarray, ended: np.ndarray, reached: np.ndarray,
                converged: np.ndarray, queue: Iterator[Job], results: list[EpisodeResult],
                on_result: Callable[[EpisodeResult], None] | None) -> np.ndarray:
        """Close the due intervals, finish or continue their episodes; return the slots that began a new one."""
        begun = []
        coordinator = self.coordinator
        for b in np.flatnonzero(due):
            reason = ENDED if ended[b] else (CONVERGED if converged[b] else DWELL)
            coordinator.close(b, int(self.step[b]), int(s_now[b]), reason)
            if not ended[b]:
                coordinator.decide(b, int(s_now[b]), self._points(b), self._env_row(b), int(self.step[b]))
                continue
            result = self._finish(b, reached[b])
            results.append(result)
            if on_result is not None:
                on_result(result)
            job = next(queue, None)
            if job is None:
                self.active[b] = False
            else:
                self._begin(b, job)
                begun.append(b)
        return np.array(begun, dtype=int)

    # --- the batched step -----------------------------------------------------

    def _control(self, x: np.ndarray, rows: slice | np.ndarray = slice(None)) -> tuple[np.ndarray, ...]:
        """Commands, energy shares and the control points' pairwise geometry of ``rows``."""
        c = self.coordinator
        diff, dist2 = relative(x, x[:, :, None])
        graph = c.graph if isinstance(rows, slice) else c.graph.rows(rows)
        u, share = team_control(self.model.library, x, diff, dist2, graph, c.theta[rows], c.phi[rows])
        return u, share, diff, dist2

    def run(self, jobs: Sequence[Job], on_result: Callable[[EpisodeResult], None] | None = None) -> list[EpisodeResult]:
        """Run every job; results come back in the order the episodes finished."""
        model, mission, coordinator = self.model, self.model.mission, self.coordinator
        robot, dt, ahead = model.robot, model.dt, model.robot.projection_distance
        safety2 = model.barrier.safety_distance**2 * (1.0 - 1e-12)
        off_diagonal = np.where(np.eye(model.n, dtype=bool), np.inf, 0.0)
        rim_limit = robot.max_wheel_speed * robot.wheel_radius * (1.0 + 1e-9)
        half_axle = 0.5 * robot.axle_length
        no_goal = np.zeros(self.batch, dtype=bool)
        queue = iter(jobs)
        results: list[EpisodeResult] = []
        self.active[:] = False
        for b in range(self.batch):
            job = next(queue, None)
            if job is None:
                break
            self._begin(b, job)
        head = heading(self.psi)
        x = control_points(self.centre, head, ahead)
        while True:
            u, share, x_diff, x_dist2 = self._control(x)
            energy = np.add.reduce(share, axis=-1)
            ended = self.step >= mission.steps
            if mission.has_goal:
                reached = mission.reached(x, self.env)
                ended |= reached
            else:
                reached = no_goal
            due, converged = coordinator.due(energy, self.step, ended)
            due &= self.active
            if due.any():
                s_now = mission.observe(x, self.env)
                begun = self._events(due, s_now, ended, reached, converged, queue, results, on_result)
                if not self.active.any():
                    break
                # A switch decided from this tick's energies takes effect at the next tick, as it
                # does between processes (a robot sends its command and its energy share together);
                # only teams that began a new episode need commands for their new state now.
                if begun.size:
                    head[begun] = heading(self.psi[begun])
                    x[begun] = control_points(self.centre[begun], head[begun], ahead)
                    u[begun], _, x_diff[begun], x_dist2[begun] = self._control(x[begun], begun)
            live = self.active
            everyone = live.all()  # the common case: no masking needed
            r = mission.reward(x, self.env) * dt
            coordinator.accrue(r if everyone else np.where(live, r, 0.0))
            coordinator.tune(x, self.env, coordinator.tuning if everyone else live & coordinator.tuning)
            c_diff, c_dist2 = relative(self.centre, self.centre[:, :, None])
            # Safety of the state this step starts from (the last state is checked at the end).
            closest = closest2(c_dist2, off_diagonal)
            v, omega = robot_command(model, u, self.centre, head, c_diff, c_dist2, True, self.avoid_collisions, closest)
            # The faster wheel turns at (|v| + |ω|·L/2)/R.
            over = np.maximum.reduce(np.abs(v) + half_axle * np.abs(omega), axis=-1) > rim_limit
            centre, psi = unicycle_step(self.centre, self.psi, head, v, omega, dt)
            head_next = heading(psi)
            x_next = control_points(centre, head_next, ahead)
            mission.step_env(self.env, x, x_next, self.step)
            if everyone:
                self.centre, self.psi, head, x = centre, psi, head_next, x_next
            else:
                closest = np.where(live, closest, np.inf)
                over &= live
                keep = live[:, None]
                self.centre = np.where(keep, centre, self.centre)
                self.psi = np.where(keep, psi, self.psi)
                head = np.where(keep, head_next, head)
                x = np.where(keep, x_next, x)
            self.min_sep = np.minimum(self.min_sep, closest)
            self.collisions += closest < safety2
            self.breaches += over
            self.step += live
            if self.record_poses:
                for b in np.flatnonzero(live):
                    self.poses[self._jobs[b].index].append(self.pose(b))
        return results
