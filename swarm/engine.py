"""The batched engine: many episodes at once as arrays ``(batch, robots, ...)``.

Each slot of the batch runs one episode after another from a queue of jobs. A
step computes every robot's control for every episode in a few array operations;
only the rare switching events (a behavior converged, hit its dwell limit, or the
episode ended) are handled one slot at a time, in slot order, so runs are
deterministic. Each episode draws all its randomness from its own two generators
(world and policy), seeded by its job, so its result does not depend on the batch it ran in — unless
its policy learns into a table that other slots share (training's parallel actors).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from swarm.coordination import CONVERGED, DWELL, ENDED, Coordinator, Interval, network_energy
from swarm.model import Model, robot_command, team_control
from swarm.physics import World
from swarm.policies import EpisodePolicy
from swarm.robot import all_of, any_of, control_points, heading

# Seed streams: an episode's seed is SeedSequence([seed, stream, index]); evaluation
# and training never share a stream, so evaluation always runs on unseen seeds.
TRAIN_STREAM, EVAL_STREAM, LEARNER_STREAM = 0, 1, 2

__all__ = ["CONVERGED", "DWELL", "ENDED", "Engine", "EpisodeResult", "Interval", "Job", "Trace", "episode_seed"]


def learner_generator(seed: int) -> np.random.Generator:
    """The generator of a run's learner (its initial Q-table and parameters, its ties and explorations)."""
    return np.random.Generator(np.random.PCG64([seed, LEARNER_STREAM]))


def episode_seed(seed: int, stream: int, index: int) -> np.random.SeedSequence:
    """The seed of episode ``index`` of a stream."""
    return np.random.SeedSequence([seed, stream, index])


def episode_generators(seed: np.random.SeedSequence) -> tuple[np.random.Generator, np.random.Generator]:
    """An episode's two independent generators: the world's (starts, target noise) and its policy's.

    Apart, so that the world and the coordinator can draw in separate processes, and
    so that every policy meets the very same episode whatever it draws.
    """
    return tuple(  # type: ignore[return-value]
        np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed.entropy, spawn_key=(*seed.spawn_key, k))))
        for k in (0, 1)
    )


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
    contacts: int = 0  # steps robots were stopped at a body or a wall (the world's physics)
    intervals: list[Interval] = field(default_factory=list)


@dataclass
class Trace:
    """One episode step by step (``Engine(record=True)``), what figures, renderings and recordings draw. The
    commands of step ``t`` were computed at the poses of step ``t`` and moved the robots to those of ``t + 1``."""

    poses: list[np.ndarray]  # (N, 3) at steps 0..steps
    points: list[complex]  # the target or box at steps 0..steps
    linear: list[np.ndarray] = field(default_factory=list)  # (N,) v, m/s, at steps 0..steps-1
    angular: list[np.ndarray] = field(default_factory=list)  # (N,) ω, rad/s
    shares: list[np.ndarray] = field(default_factory=list)  # (N,) each robot's share of the behavior's energy
    theta: list[float] = field(default_factory=list)  # the running behavior's θ at each step (tuning moves it)
    phi: list[complex] = field(default_factory=list)  # and its φ
    graphs: list[tuple[int, list[tuple[int, int]]]] = field(default_factory=list)  # (step, edges) as each began


class Engine:
    """Runs jobs through ``batch`` slots; see the module docstring."""

    def __init__(self, model: Model, batch: int, avoid_collisions: bool = True, record: bool = False):
        if batch < 1:
            raise ValueError("batch must be at least 1")
        self.model = model
        self.batch = batch
        self.avoid_collisions = avoid_collisions
        self.record = record
        self.traces: dict[int, Trace] = {}  # job index -> its episode step by step, when recording
        self._shares = np.zeros((batch, model.n))  # the energy shares of the commands being computed, when recording
        self.world = World(model, batch)
        self.coordinator = Coordinator(model, batch)
        self.active = np.zeros(batch, dtype=bool)
        self._jobs: list[Job | None] = [None] * batch
        self._sensed = np.ones((batch, model.n, model.n), dtype=bool)  # the engine's robots sense every other

    # --- slot bookkeeping (events only) ---------------------------------------

    def _begin(self, b: int, job: Job) -> None:
        world = self.world
        world_rng, policy_rng = episode_generators(job.seed)
        world.reset(b, world_rng)
        self._jobs[b] = job
        self.active[b] = True
        if self.record:
            self.traces[job.index] = Trace([world.pose(b)], [self._point(b)])
        self.coordinator.begin(b, job.policy(policy_rng), policy_rng, world.points(b), world.env_row(b))

    def _point(self, b: int) -> complex:
        """Team ``b``'s target or box now (what the live view draws)."""
        return complex(self.world.env[self.model.mission.observed][b])

    def _job(self, b: int) -> Job:
        job = self._jobs[b]
        assert job is not None, f"slot {b} runs no episode"
        return job

    def _finish(self, b: int, reached: bool) -> EpisodeResult:
        steps = int(self.world.step[b])
        closest, collisions = self.world.safety_record(b)
        return EpisodeResult(
            index=self._job(b).index,
            ret=float(self.coordinator.ret[b]),
            steps=steps,
            reached=bool(reached),
            time_to_goal=steps * self.model.dt if reached else None,
            collisions=collisions,
            min_separation=closest,
            wheel_breaches=int(self.world.breaches[b]),
            contacts=self.world.contacts(b),
            intervals=self.coordinator.intervals[b],
        )

    def _next_episode(
        self,
        b: int,
        reached: np.ndarray,
        take: Callable[[int], Job | None],
        results: list[EpisodeResult],
        on_result: Callable[[EpisodeResult], None] | None,
        begun: list[int],
    ) -> None:
        """Finish slot ``b``'s episode, and begin the next job in it (noted in ``begun``) if there is one."""
        result = self._finish(b, reached[b])
        results.append(result)
        if on_result is not None:
            on_result(result)
        job = take(b)
        if job is None:
            self.active[b] = False
        else:
            self._begin(b, job)
            begun.append(b)

    # --- the batched step -----------------------------------------------------

    def _control(
        self, x: np.ndarray, rows: slice | np.ndarray = slice(None), live: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Commands and energy shares of the teams ``rows`` (of those ``live`` among them: None, all)."""
        c = self.coordinator
        graph = c.graph if isinstance(rows, slice) else c.graph.rows(rows)
        u, share = team_control(self.model.library, x, graph, c.theta[rows], c.phi[rows], live=live)
        if self.record:
            self._shares[rows] = share
        return u, share

    def run(self, jobs: Sequence[Job], on_result: Callable[[EpisodeResult], None] | None = None) -> list[EpisodeResult]:
        """Run every job; results come back in the order the episodes finished."""
        results: list[EpisodeResult] = []
        for waiting in self.steps(jobs, results, on_result):
            raise RuntimeError(f"teams {waiting} wait for a decision: a policy that decides later needs Engine.steps")
        return results

    def steps(
        self,
        jobs: Iterable[Job] | Callable[[int], Job | None],
        results: list[EpisodeResult],
        on_result: Callable[[EpisodeResult], None] | None = None,
    ) -> Iterator[list[int]]:
        """Run the jobs as :meth:`run` does, into ``results``; whenever every team still running waits for a
        decision its policy left for later, yield those teams. The caller gives each its decision
        (``coordinator.resolve``) and resumes: the teams then finish the tick they were asked at, as if the
        decision had come at once, so an episode is the same whether its policy decides at once or later.

        A waiting team stands still while the others go on: teams share no state but a learning table.
        ``jobs`` may also be a function of the slot that asks for the next one (None: no more in that slot), so
        that each slot runs its own sequence (a vector environment's sub-environments).
        """
        model, mission = self.model, self.model.mission
        coordinator, world = self.coordinator, self.world
        ahead = model.robot.projection_distance
        no_goal = np.zeros(self.batch, dtype=bool)
        if callable(jobs):
            take = jobs
        else:
            queue = iter(jobs)

            def take(b: int) -> Job | None:
                return next(queue, None)

        self.active[:] = False
        for b in range(self.batch):
            job = take(b)
            if job is None:
                break
            self._begin(b, job)
        head = heading(world.psi)
        x = control_points(world.centre, head, ahead)
        u = np.zeros_like(x)
        # The teams asked mid-tick, and what they still owe of that tick once decided: their command then
        # (None: a team that began an episode at that tick, whose command is computed once it has a behavior).
        owed: dict[int, np.ndarray | None] = {}
        while True:
            running = self.active
            if coordinator.pending:  # the rare case: only an environment's agent leaves decisions for later
                running = self.active.copy()
                running[list(coordinator.pending)] = False
            if not any_of(running):
                if not coordinator.pending:
                    break
                yield sorted(coordinator.pending)
                if coordinator.pending:
                    raise RuntimeError(f"teams {sorted(coordinator.pending)} were not given their decisions")
                if owed:
                    head, x, u = self._settle(owed, head, x, u)
                    owed.clear()
                continue
            # The robots' part: commands and energy shares from the behavior each team runs.
            everyone = all_of(running)
            u_now, share = self._control(x, live=None if everyone else running)
            u = u_now if everyone else np.where(running[:, None], u_now, u)
            energy = network_energy(share)
            # The coordinator's part: which intervals end, what runs next, reward and tuning.
            ended = world.step >= mission.steps
            if mission.has_goal:
                reached = mission.reached(x, world.env)
                ended |= reached
            else:
                reached = no_goal
            begun: list[int] = []
            finish = partial(
                self._next_episode, reached=reached, take=take, results=results, on_result=on_result, begun=begun
            )
            asked = set(coordinator.pending)
            if any_of(coordinator.switch(energy, world.step, ended, x, world.env, running, finish)):
                if coordinator.pending:
                    for b in set(coordinator.pending) - asked:
                        owed[b] = None if b in begun else u[b].copy()
                    begun = [b for b in begun if b not in coordinator.pending]
                # A switch decided from this tick's energies takes effect at the next tick, as it
                # does between processes (a robot sends its command and its energy share together);
                # only teams that began a new episode need commands for their new state now.
                if begun:
                    rows = np.array(begun)
                    head[rows] = heading(world.psi[rows])
                    x[rows] = control_points(world.centre[rows], head[rows], ahead)
                    u[rows] = self._control(x[rows], rows)[0]
            live = running & self.active
            if coordinator.pending:
                live[list(coordinator.pending)] = False
            if any_of(live):
                head, x = self._second_half(live, head, x, u)
        return

    def _second_half(
        self, live: np.ndarray, head: np.ndarray, x: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The rest of a tick for the ``live`` teams, once their commands ``u`` are known: reward and tuning, the
        robots' safe speeds, the world's step (and the record)."""
        model, coordinator, world = self.model, self.coordinator, self.world
        everyone = all_of(live)  # the common case: no masking needed
        coordinator.reward_and_tune(x, world.env, world.step, None if everyone else live)
        # The robots again: what each does within its safety and wheel limits.
        v, omega, closest = robot_command(
            model, u, world.centre, head, None, self._sensed, self.avoid_collisions, None if everyone else live
        )
        if self.record:
            self._record_commands(live, v, omega)
        # The world's part: move, and keep the safety record.
        head, x = world.advance(v, omega, head, x, closest, live, everyone)
        if self.record:
            for b in np.flatnonzero(live).tolist():
                trace = self.traces[self._job(b).index]
                trace.poses.append(world.pose(b))
                trace.points.append(self._point(b))
        return head, x

    def _record_commands(self, live: np.ndarray, v: np.ndarray, omega: np.ndarray) -> None:
        """The ``live`` teams' commands of this step, their energy shares and parameters, and the graph of a
        behavior that began at it."""
        c = self.coordinator
        members = range(self.model.n) if c.members is None else c.members.tolist()
        for b in np.flatnonzero(live).tolist():
            trace = self.traces[self._job(b).index]
            if len(trace.graphs) <= len(c.intervals[b]):  # one graph per interval: the running one is new
                trace.graphs.append((int(c.start[b]), c.graph.edges(b, members)))
            trace.linear.append(v[b].copy())
            trace.angular.append(omega[b].copy())
            trace.shares.append(self._shares[b].copy())
            trace.theta.append(float(c.theta[b]))
            trace.phi.append(complex(c.phi[b]))

    def _settle(
        self, owed: dict[int, np.ndarray | None], head: np.ndarray, x: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The teams that were asked mid-tick, now decided, finish that tick (see :meth:`steps`)."""
        world, ahead = self.world, self.model.robot.projection_distance
        rows = np.array(sorted(owed))
        fresh = np.array([b for b in rows.tolist() if owed[b] is None], dtype=int)
        for b in rows.tolist():
            saved = owed[b]
            if saved is not None:
                u[b] = saved
        if fresh.size:
            head[fresh] = heading(world.psi[fresh])
            x[fresh] = control_points(world.centre[fresh], head[fresh], ahead)
            u[fresh] = self._control(x[fresh], fresh)[0]
        live = np.zeros(self.batch, dtype=bool)
        live[rows] = True
        live &= self.active
        head, x = self._second_half(live, head, x, u)
        return head, x, u
