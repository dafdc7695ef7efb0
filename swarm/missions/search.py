"""The search: find a box nobody knows the place of, then bring it to the goal; its constants in search.toml
beside it."""

from __future__ import annotations

import numpy as np

from swarm.config import Table
from swarm.errors import SwarmError
from swarm.missions import Env, TuningTarget
from swarm.missions.box import Box
from swarm.robot import Arena, RobotSpec, centroid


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


MISSION = Search
