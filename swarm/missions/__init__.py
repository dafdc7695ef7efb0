"""The missions: environment dynamics, environment state, reward, tuning cost, end.

A mission is a small class over a batch of episodes (arrays with a leading
``B`` axis), apart from the robots' physics, after VMAS's scenarios. Its
environment lives in a dict of arrays, one row per episode, so that an episode
can be reset in place while the others run on. ``x`` is always the robots'
control points, complex ``(B, N)``; points of the environment are complex too.

Each mission is one Python file with its constants in a TOML file beside it:
the shipped ones here (``convoy.py``, ``box.py``, ``search.py``), a user's
anywhere (``swarm eval --mission path/to/mine.py``; docs/missions.md). The file
sets ``MISSION`` to its subclass of :class:`Mission`, whose ``name`` is the
file's name. This module holds what they share.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass

import numpy as np

from swarm import config, user_files
from swarm.barrier import BarrierSpec
from swarm.config import Table
from swarm.errors import SwarmError
from swarm.robot import Arena, RobotSpec

Env = dict[str, np.ndarray]


def env_row(env: Env, b: int) -> Env:
    """Team ``b``'s environment, as a batch of one (views)."""
    return {key: value[b : b + 1] for key, value in env.items()}


@dataclass(frozen=True)
class TuningTarget:
    """What the tuning cost ``C_t`` asks of a behavior's equilibrium, per episode.

    ``C = ½ w_c ‖c_eq(θ, φ) + offset - centroid‖² + ½ w_s (s·θ - spread)² + ½ w_θ (θ - θ_min)²``
    where ``c_eq`` is the behavior's equilibrium centroid and ``s·θ`` its spread.
    """

    centroid: np.ndarray
    offset: np.ndarray | complex  # a number: the same for every episode
    spread: np.ndarray | float
    centroid_weight: float | np.ndarray
    spread_weight: float | np.ndarray
    theta_weight: float | np.ndarray


def uniform_point(rng: np.random.Generator, lo: complex, hi: complex, size: int | None = None) -> np.ndarray:
    """Points uniform in the rectangle with corners ``lo`` and ``hi``."""
    return rng.uniform(lo.real, hi.real, size) + 1j * rng.uniform(lo.imag, hi.imag, size)


def start_separation(n: int, arena: Arena, barrier: BarrierSpec) -> float:
    """How far apart random starts are placed: the configured separation, less for big teams.

    Random sequential placement fills a plane region quickly up to about a third of
    its area in disks (it jams near 55 %): past that the separation shrinks with the
    team, down to the safety distance, and a team that does not fit even then is refused.
    """
    lo, hi = arena.shrunk(arena.start_margin, "arena.start_margin")
    area = (hi.real - lo.real) * (hi.imag - lo.imag)
    fits = float(np.sqrt(1.4 * area / (np.pi * n)))  # n disks of this diameter cover 35 % of the area
    if fits < barrier.safety_distance:
        raise SwarmError(
            f"{n} robots do not fit in the arena {arena.x_max - arena.x_min:g} m × {arena.y_max - arena.y_min:g} m "
            f"at the safety distance {barrier.safety_distance:g} m"
        )
    return min(barrier.start_separation, fits)


def sample_team(rng: np.random.Generator, n: int, arena: Arena, barrier: BarrierSpec) -> tuple[np.ndarray, np.ndarray]:
    """Random start centres ``(n,)`` and headings ``(n,)``: inside the arena, apart, uniform."""
    lo, hi = arena.shrunk(arena.start_margin)
    separation = start_separation(n, arena, barrier)
    placed = np.empty(0, dtype=complex)
    # Dart throwing at reset time (once per episode), a batch of candidates per robot.
    while placed.size < n:
        candidates = uniform_point(rng, lo, hi, 64)
        if placed.size:
            gaps = np.min(np.abs(candidates[:, None] - placed[None, :]), axis=1)
            candidates = candidates[gaps >= separation]
        if candidates.size == 0:
            placed = np.empty(0, dtype=complex)  # crowded: start the team over
            continue
        placed = np.append(placed, candidates[0])
    return placed, rng.uniform(-np.pi, np.pi, size=n)


class Mission:
    """Interface every mission follows. ``steps`` is the episode's length in control steps."""

    name: str
    state_names: tuple[str, ...]
    has_goal = False  # whether an episode can end early by completing the mission (and so has a success rate)
    goal: complex | None = None  # a fixed point the mission ends at (the box's goal), drawn on the arena
    has_adhoc = False  # whether the mission has an ad-hoc ideal solution (:meth:`adhoc`) to compare with
    marker = "●"  # how the live view draws the observed point
    shape = "disc"  # how the figures and Foxglove draw it: a "disc" (a target) or a "square" (a box)
    observed = ""  # the environment entry the coordinator sees (the target or the box); the rest is the world's
    senses = False  # whether the robots must sense it instead (the coordinator knows only what they report)
    sensing_radius = 0.0  # m: how near a robot must come to sense it, when it must

    def observed_env(self, point: complex, sighting: complex | None, before: Env | None) -> Env:
        """The environment as the coordinator knows it at a tick, a batch of one: from the world's observed
        ``point`` here; a mission the robots must sense instead (:meth:`sightings`) builds it from ``sighting``
        (where a robot sensed the box at this tick, if one did) and ``before`` (what it knew at the last tick;
        None at an episode's start)."""
        return {self.observed: np.array([point], dtype=complex)}

    def sightings(self, x: np.ndarray, env: Env) -> np.ndarray | None:
        """Which robots at control points ``x`` ``(B, N)`` sense the mission's object, ``(B, N)`` — or None: the
        robots sense nothing of the environment (the coordinator is told it by the world)."""
        return None

    def __init__(self, table: Table, robot: RobotSpec, arena: Arena):
        self.table = table
        self.mission = table["mission"]
        self.tuning = table["tuning"]
        self.dt = robot.time_step
        self.arena = arena
        self.steps = int(round(self.mission["duration"] / self.dt))

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    def empty_env(self, batch: int) -> Env:
        """Environment arrays for ``batch`` episodes (filled by :meth:`sample_env`)."""
        raise NotImplementedError

    def sample_env(self, rng: np.random.Generator, team: np.ndarray) -> dict[str, np.ndarray]:
        """A new episode's environment (one row of :meth:`empty_env`), for a team starting at control points
        ``team`` ``(N,)``."""
        raise NotImplementedError

    def step_env(self, env: Env, x: np.ndarray, x_next: np.ndarray, step: np.ndarray) -> None:
        """Advance the environment one step, in place, as the robots move ``x → x_next``."""
        raise NotImplementedError

    def observe(self, x: np.ndarray, env: Env) -> np.ndarray:
        """The environment state ``s ∈ S`` of each episode, ``(B,)`` ints."""
        raise NotImplementedError

    def reward(self, x: np.ndarray, env: Env) -> np.ndarray:
        """Per-step reward ``r_t`` of each episode."""
        raise NotImplementedError

    def reached(self, x: np.ndarray, env: Env) -> np.ndarray:
        """Which episodes have completed the mission (they end at once)."""
        return np.zeros(x.shape[0], dtype=bool)

    def tuning_target(self, x: np.ndarray, env: Env) -> TuningTarget:
        """The tuning cost's targets for each episode at this step."""
        raise NotImplementedError

    # What every view draws of the mission besides its robots (the live view, the figures, Foxglove): the object
    # (``observed``, as ``marker`` or ``shape``) with its radius, the goal with its radius.

    @property
    def object_radius(self) -> float:
        """m about the mission's object that matters to the team, for viewers to draw: within it robots sense the
        object, or else touch it (0: no such radius)."""
        return self.sensing_radius if self.senses else float(self.mission.get("contact_distance", 0.0))

    @property
    def goal_radius(self) -> float:
        """m about :attr:`goal` within which the mission counts it reached (0: no fixed goal)."""
        return 0.0

    def known_object(self, env: Env) -> np.ndarray:
        """Where the team knows the mission's object (the target or the box) to be, ``(B,)``; NaN where it does
        not know (a box not found yet)."""
        return env[self.observed]

    def adhoc(self, env: Env, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Parameters ``(θ, φ)`` of the mission's ad-hoc cyclic pursuit, if it has one."""
        raise NotImplementedError(f"mission {self.name} has no ad-hoc solution")


def state_of(mission: Mission, x: np.ndarray, env: Env) -> np.ndarray:
    """The mission's state ``s`` of each episode (:meth:`Mission.observe`), checked: integers of ``S`` only. A
    mission is a user's code: what it returns wrong is said in one line, naming the mission, not met later as a
    traceback deep in the learner."""
    s = np.asarray(mission.observe(x, env))
    states = f"one state in 0..{mission.n_states - 1} per episode"
    if s.shape != x.shape[:1]:
        raise SwarmError(f"mission {mission.name}: observe() gave an array of shape {s.shape}, not {states}")
    wrong = s[(s < 0) | (s >= mission.n_states)] if s.dtype.kind in "iub" else s
    if wrong.size:
        raise SwarmError(f"mission {mission.name}: observe() gave {wrong.flat[0]}, not {states}")
    return s


def reward_of(mission: Mission, x: np.ndarray, env: Env) -> np.ndarray:
    """The mission's reward ``r_t`` of each episode (:meth:`Mission.reward`), checked: finite numbers only (one
    NaN and the Q-table is NaN, and no greedy action is left)."""
    r = np.ascontiguousarray(mission.reward(x, env), dtype=float)
    numbers = "one finite number per episode"
    if r.shape != x.shape[:1]:
        raise SwarmError(f"mission {mission.name}: reward() gave an array of shape {r.shape}, not {numbers}")
    if not math.isfinite(np.add.reduce(r)) and not np.all(np.isfinite(r)):  # (a sum of finite numbers may yet overflow)
        raise SwarmError(f"mission {mission.name}: reward() gave {r[~np.isfinite(r)][0]}, not {numbers}")
    return r


def mission_class(name: str) -> type[Mission]:
    """The class of the mission ``name`` (see :func:`swarm.config.use_mission`): the ``MISSION`` of its module — a
    shipped one's, ``swarm/missions/<name>.py``, or the file a user gave."""
    path = config.mission_file(name)
    module = importlib.import_module(f"swarm.missions.{name}") if path is None else user_files.module("mission", name)
    found = getattr(module, "MISSION", None)
    where = path or f"swarm/missions/{name}.py"
    if not (isinstance(found, type) and issubclass(found, Mission)):
        raise SwarmError(f"mission file {where}: it must set MISSION to its Mission class (a swarm.missions.Mission)")
    if found.name != name:
        raise SwarmError(f"mission file {where}: its class's name is {found.name!r}, not the file's {name!r}")
    return found


def build_mission(table: Table, robot: RobotSpec, arena: Arena) -> Mission:
    """The mission a configuration names."""
    return mission_class(table["mission"]["kind"])(table, robot, arena)
