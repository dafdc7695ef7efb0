"""The box (SPEC §4): bring a box to the goal; its constants in box.toml beside it."""

from __future__ import annotations

import numpy as np

from swarm.config import Table
from swarm.errors import SwarmError
from swarm.missions import Env, Mission, TuningTarget, uniform_point
from swarm.robot import Arena, RobotSpec, centroid, clip_box


class Box(Mission):
    """Simplified object manipulation: the box moves with the centroid while a robot touches it."""

    name = "box"
    observed = "box"
    marker = "■"
    shape = "square"
    state_names: tuple[str, ...] = ("no contact", "contact, far", "contact, near")
    has_goal = True
    goal: complex  # ē, from the mission's constants

    def __init__(self, table: Table, robot: RobotSpec, arena: Arena):
        super().__init__(table, robot, arena)
        self.goal = complex(*self.mission["goal"])
        self._contact2 = float(self.mission["contact_distance"]) ** 2
        self.box_lo, self.box_hi = arena.shrunk(table["library"]["phi_margin"], "library.phi_margin")
        corners = [
            complex(x, y) for x in (self.box_lo.real, self.box_hi.real) for y in (self.box_lo.imag, self.box_hi.imag)
        ]
        self.farthest = max(abs(c - self.goal) for c in corners)  # the farthest the box can be from the goal
        if self.farthest <= self.mission["box_start_min_distance"]:
            raise SwarmError("mission.box_start_min_distance: no start in the arena is that far from the goal")

    @property
    def goal_radius(self) -> float:
        return float(self.mission["goal_tolerance"])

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
        return np.minimum.reduce(gap.real * gap.real + gap.imag * gap.imag, axis=-1) <= self._contact2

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


MISSION = Box
