"""The missions: environment dynamics, environment state, reward, tuning cost, end.

A mission is a small class over a batch of episodes (arrays with a leading
``B`` axis), apart from the robots' physics, after VMAS's scenarios. Its
environment lives in a dict of arrays, one row per episode, so that an episode
can be reset in place while the others run on. ``x`` is always the robots'
control points, complex ``(B, N)``; points of the environment are complex too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.barrier import BarrierSpec
from swarm.config import Table
from swarm.errors import SwarmError
from swarm.robot import Arena, RobotSpec, centroid, clip_box, xy_view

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
    offset: np.ndarray
    spread: np.ndarray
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
    goal: complex  # where the mission ends, for a mission that has a goal
    has_adhoc = False  # whether the mission has an ad-hoc ideal solution (:meth:`adhoc`) to compare with
    marker = "●"  # how the live view draws the observed point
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

    def known_object(self, env: Env) -> np.ndarray:
        """Where the team knows the mission's object (the target or the box) to be, ``(B,)``; NaN where it does
        not know (a box not found yet)."""
        return env[self.observed]

    def adhoc(self, env: Env, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Parameters ``(θ, φ)`` of the mission's ad-hoc cyclic pursuit, if it has one."""
        raise NotImplementedError(f"mission {self.name} has no ad-hoc solution")


class Convoy(Mission):
    """Convoy protection: surround a target ``z`` moving as ``dz = v_z dt + σ dW`` at distance Δ."""

    name = "convoy"
    has_adhoc = True
    marker = "◎"
    observed = "target"

    def __init__(self, table: Table, robot: RobotSpec, arena: Arena):
        super().__init__(table, robot, arena)
        bins = self.mission["state_bins"]
        self.bins = np.asarray(bins, dtype=float)
        self.state_names = tuple(
            [f"e<{bins[0]:g}"] + [f"{a:g}≤e<{b:g}" for a, b in zip(bins, bins[1:])] + [f"e≥{bins[-1]:g}"]
        )
        self.standoff = float(self.mission["standoff"])
        self.target_lo, self.target_hi = arena.shrunk(
            self.standoff + self.mission["wall_clearance"], "mission.standoff + mission.wall_clearance"
        )
        self.target_xy_lo = np.array([self.target_lo.real, self.target_lo.imag])
        self.target_xy_hi = np.array([self.target_hi.real, self.target_hi.imag])

    def empty_env(self, batch: int) -> Env:
        return {
            "target": np.zeros(batch, dtype=complex),
            "velocity": np.zeros(batch, dtype=complex),
            "noise": np.zeros((batch, self.steps + 1), dtype=complex),
        }

    def sample_env(self, rng: np.random.Generator, team: np.ndarray) -> dict[str, np.ndarray]:
        heading = rng.uniform(-np.pi, np.pi)
        noise = rng.standard_normal((self.steps + 1, 2))
        return {
            "target": uniform_point(rng, self.target_lo, self.target_hi),
            "velocity": self.mission["target_speed"] * np.exp(1j * heading),
            # The whole episode's disturbance is drawn up front, so it does not depend on the batch.
            "noise": self.mission["target_noise"] * np.sqrt(self.dt) * (noise[:, 0] + 1j * noise[:, 1]),
        }

    def step_env(self, env: Env, x: np.ndarray, x_next: np.ndarray, step: np.ndarray) -> None:
        # An episode never steps past its last noise row: it ends at step == steps.
        z = env["target"] + self.dt * env["velocity"] + env["noise"][np.arange(x.shape[0]), step]
        xy, lo, hi = xy_view(z), self.target_xy_lo, self.target_xy_hi
        below, above = xy < lo, xy > hi
        if below.any() or above.any():
            # Reflect at the walls of the target's region: position and velocity, per axis.
            xy = np.minimum(np.maximum(np.where(below, 2 * lo - xy, np.where(above, 2 * hi - xy, xy)), lo), hi)
            vel = np.where(below | above, -xy_view(env["velocity"]), xy_view(env["velocity"]))
            env["velocity"] = vel[..., 0] + 1j * vel[..., 1]
            z = xy[..., 0] + 1j * xy[..., 1]
        env["target"] = z

    def separation(self, x: np.ndarray, env: Env) -> np.ndarray:
        """``e_t = ‖x̄ - z‖``."""
        return np.abs(centroid(x) - env["target"])

    def observe(self, x: np.ndarray, env: Env) -> np.ndarray:
        return np.searchsorted(self.bins, self.separation(x, env), side="right")

    def reward(self, x: np.ndarray, env: Env) -> np.ndarray:
        z = env["target"]
        gap = z - centroid(x)
        ring = np.abs(x - z[:, None]) - self.standoff
        return -(gap * gap.conj()).real - np.add.reduce(ring * ring, axis=-1) * (1.0 / x.shape[-1])

    def tuning_target(self, x: np.ndarray, env: Env) -> TuningTarget:
        batch = x.shape[0]
        return TuningTarget(
            centroid=env["target"],
            offset=np.zeros(batch, dtype=complex),
            spread=np.full(batch, self.standoff),
            centroid_weight=self.tuning["centroid_weight"],
            spread_weight=self.tuning["spread_weight"],
            theta_weight=0.0,
        )

    def adhoc(self, env: Env, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Cyclic pursuit of radius Δ centred on the target (the paper's ideal solution)."""
        theta = 2.0 * self.standoff * np.sin(np.pi / n)
        return np.full(env["target"].shape[0], theta), env["target"].copy()


class Box(Mission):
    """Simplified object manipulation: the box moves with the centroid while a robot touches it."""

    name = "box"
    observed = "box"
    marker = "■"
    state_names: tuple[str, ...] = ("no contact", "contact, far", "contact, near")
    has_goal = True

    def __init__(self, table: Table, robot: RobotSpec, arena: Arena):
        super().__init__(table, robot, arena)
        self.goal = complex(*self.mission["goal"])
        self.box_lo, self.box_hi = arena.shrunk(table["library"]["phi_margin"], "library.phi_margin")
        corners = [
            complex(x, y) for x in (self.box_lo.real, self.box_hi.real) for y in (self.box_lo.imag, self.box_hi.imag)
        ]
        self.farthest = max(abs(c - self.goal) for c in corners)  # the farthest the box can be from the goal
        if self.farthest <= self.mission["box_start_min_distance"]:
            raise SwarmError("mission.box_start_min_distance: no start in the arena is that far from the goal")

    def empty_env(self, batch: int) -> Env:
        return {"box": np.zeros(batch, dtype=complex)}

    def sample_env(self, rng: np.random.Generator, team: np.ndarray) -> dict[str, np.ndarray]:
        while True:  # rejection: the box starts far enough from the goal
            box = uniform_point(rng, self.box_lo, self.box_hi)
            if abs(box - self.goal) >= self.mission["box_start_min_distance"]:
                return {"box": box}

    def in_contact(self, x: np.ndarray, env: Env) -> np.ndarray:
        """Whether the nearest robot is within the contact distance of the box."""
        gap = x - env["box"][:, None]
        return np.minimum.reduce(gap.real**2 + gap.imag**2, axis=-1) <= self.mission["contact_distance"] ** 2

    def step_env(self, env: Env, x: np.ndarray, x_next: np.ndarray, step: np.ndarray) -> None:
        moved = centroid(x_next) - centroid(x)
        box = env["box"] + np.where(self.in_contact(x, env), moved, 0.0)
        env["box"] = clip_box(box, self.box_lo, self.box_hi)

    def goal_distance(self, env: Env) -> np.ndarray:
        return np.abs(env["box"] - self.goal)

    def observe(self, x: np.ndarray, env: Env) -> np.ndarray:
        near = self.goal_distance(env) < self.mission["near_goal"]
        return np.where(self.in_contact(x, env), np.where(near, 2, 1), 0)

    def reward(self, x: np.ndarray, env: Env) -> np.ndarray:
        return -(self.mission["kappa"] + self.goal_distance(env))

    def reached(self, x: np.ndarray, env: Env) -> np.ndarray:
        return self.goal_distance(env) <= self.mission["goal_tolerance"]

    def tuning_target(self, x: np.ndarray, env: Env) -> TuningTarget:
        contact = self.in_contact(x, env)
        batch = x.shape[0]
        # Before contact: bring the team to the box. After: the box rides at its offset
        # from the centroid, so put the centroid where that offset lands the box on the goal.
        return TuningTarget(
            centroid=np.where(contact, self.goal, env["box"]),
            offset=np.where(contact, env["box"] - centroid(x), 0.0),
            spread=np.zeros(batch),
            centroid_weight=self.tuning["centroid_weight"],
            spread_weight=0.0,
            theta_weight=self.tuning["theta_weight"],
        )


class Search(Box):
    """Find a box nobody knows the place of, then bring it to the goal as in :class:`Box`.

    The team knows the box only where a robot last sensed it (within the sensing radius):
    ``known``, with ``found`` once it has been. Until then the state says "not found", the
    tuning cost asks only for a wide spread (look wide: there is nowhere to aim) and the
    reward prices the box's distance at the farthest it could be; from then on the state,
    reward and tuning are ``box``'s on the known box (the box moves only when touched, and
    contact is within sensing, so the known box is where the box is). The world keeps the
    true box: the episode ends when it is at the goal. Exploring is the job of a behavior
    that moves on its own (the library's ``sweep``); carrying the box, one that holds it.
    """

    name = "search"
    state_names = ("not found", *Box.state_names)
    observed = "box"  # the world shows its watchers the true box; the coordinator knows only what robots sensed
    senses = True

    def __init__(self, table: Table, robot: RobotSpec, arena: Arena):
        super().__init__(table, robot, arena)
        m = self.mission
        self.sensing_radius = float(m["sensing_radius"])
        if self.sensing_radius < m["contact_distance"]:
            raise SwarmError("mission.sensing_radius must be at least mission.contact_distance")
        self.search_spread = float(m["search_spread"])
        self.unknown_distance = self.farthest  # what the box's distance is priced at until it is found

    def empty_env(self, batch: int) -> Env:
        return {
            **super().empty_env(batch),
            "found": np.zeros(batch, dtype=bool),
            "known": np.zeros(batch, dtype=complex),
        }

    def sample_env(self, rng: np.random.Generator, team: np.ndarray) -> dict[str, np.ndarray]:
        while True:  # rejection: a box in sight from the start is no search
            env = super().sample_env(rng, team)
            if np.min(np.abs(team - env["box"])) > self.sensing_radius:
                return {**env, "found": np.asarray(False), "known": np.asarray(0j)}

    def sightings(self, x: np.ndarray, env: Env) -> np.ndarray:
        gap = x - env["box"][:, None]
        return gap.real**2 + gap.imag**2 <= self.sensing_radius**2

    def step_env(self, env: Env, x: np.ndarray, x_next: np.ndarray, step: np.ndarray) -> None:
        super().step_env(env, x, x_next, step)
        sensed = np.logical_or.reduce(self.sightings(x_next, env), axis=-1)
        env["found"], env["known"] = self.remembered(env, sensed, env["box"])

    def remembered(self, before: Env, sensed: np.ndarray, where: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What the team knows after teams ``sensed`` ``(B,)`` the box at ``where``: found once sensed, known
        where last sensed (the one rule, for the world's episodes and the coordinator's picture alike)."""
        return before["found"] | sensed, np.where(sensed, where, before["known"])

    def observed_env(self, point: complex, sighting: complex | None, before: Env | None) -> Env:
        seen = sighting is not None
        found, known = self.remembered(
            self.empty_env(1) if before is None else before, np.array([seen]), np.array([sighting if seen else 0j])
        )
        return {"found": found, "known": known, "box": known}

    def belief(self, env: Env) -> Env:
        """The environment as the team knows it: the box where it was last sensed."""
        return {"box": env["known"]}

    def known_object(self, env: Env) -> np.ndarray:
        return np.where(env["found"], env["known"], complex(np.nan, np.nan))

    def observe(self, x: np.ndarray, env: Env) -> np.ndarray:
        return np.where(env["found"], 1 + super().observe(x, self.belief(env)), 0)

    def reward(self, x: np.ndarray, env: Env) -> np.ndarray:
        distance = np.where(env["found"], self.goal_distance(self.belief(env)), self.unknown_distance)
        return -(self.mission["kappa"] + distance)

    def reached(self, x: np.ndarray, env: Env) -> np.ndarray:
        return env["found"] & super().reached(x, env)

    def tuning_target(self, x: np.ndarray, env: Env) -> TuningTarget:
        known, found = super().tuning_target(x, self.belief(env)), env["found"]
        return TuningTarget(
            centroid=np.where(found, known.centroid, centroid(x)),  # before it is found, nothing to aim at
            offset=np.where(found, known.offset, 0.0),
            spread=np.where(found, 0.0, self.search_spread),
            centroid_weight=np.where(found, self.tuning["centroid_weight"], 0.0),
            spread_weight=np.where(found, 0.0, self.tuning["spread_weight"]),
            theta_weight=np.where(found, self.tuning["theta_weight"], 0.0),
        )


MISSION_CLASSES: dict[str, type[Mission]] = {"convoy": Convoy, "box": Box, "search": Search}


def build_mission(table: Table, robot: RobotSpec, arena: Arena) -> Mission:
    """The mission a configuration names."""
    return MISSION_CLASSES[table["mission"]["kind"]](table, robot, arena)
