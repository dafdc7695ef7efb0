"""Rally: the team gathers at a beacon dropped somewhere new each episode — a mission in one file.

Its constants are in ``rally.toml`` beside it, each with its range, as the shipped missions' are. Run it with
``swarm eval --mission examples/missions/rally.py`` (and ``train``, ``up``, ``swarm.envs.register``); see
docs/missions.md, which walks through it.
"""

from __future__ import annotations

import numpy as np

from swarm.missions import Env, Mission, TuningTarget, uniform_point
from swarm.robot import centroid


class Rally(Mission):
    """Gather within ``gather_radius`` of a beacon ``p``: every robot, not just the team's centroid."""

    name = "rally"  # the file's stem: the mission's name everywhere (`mission.kind` in its TOML)
    observed = "beacon"  # the environment entry the coordinator sees, and the live view draws
    marker = "✚"
    state_names = ("far", "near", "gathered")
    has_goal = True  # an episode ends early when the team has gathered (and so has a success rate)

    def __init__(self, table, robot, arena):
        super().__init__(table, robot, arena)  # self.mission, self.tuning: this mission's sections
        self.beacon_lo, self.beacon_hi = arena.shrunk(self.mission["beacon_margin"], "mission.beacon_margin")

    # The environment: one row per episode of a batch, so that an episode can start over while others run on.
    def empty_env(self, batch: int) -> Env:
        return {"beacon": np.zeros(batch, dtype=complex)}

    def sample_env(self, rng: np.random.Generator, team: np.ndarray) -> dict[str, np.ndarray]:
        return {"beacon": uniform_point(rng, self.beacon_lo, self.beacon_hi)}

    def step_env(self, env: Env, x: np.ndarray, x_next: np.ndarray, step: np.ndarray) -> None:
        pass  # the beacon stays where it fell

    # What the coordinator decides on and learns from: the state, the reward, the end.
    def farthest(self, x: np.ndarray, env: Env) -> np.ndarray:
        """How far the robot farthest from the beacon is, ``(B,)``."""
        return np.max(np.abs(x - env["beacon"][:, None]), axis=-1)

    def observe(self, x: np.ndarray, env: Env) -> np.ndarray:
        near = np.abs(centroid(x) - env["beacon"]) < self.mission["near"]
        return np.where(self.reached(x, env), 2, np.where(near, 1, 0))

    def reward(self, x: np.ndarray, env: Env) -> np.ndarray:
        return -(self.mission["kappa"] + self.farthest(x, env))

    def reached(self, x: np.ndarray, env: Env) -> np.ndarray:
        return self.farthest(x, env) <= self.mission["gather_radius"]

    # What online tuning asks of a behavior's parameters: its equilibrium centred on the beacon, and small.
    def tuning_target(self, x: np.ndarray, env: Env) -> TuningTarget:
        batch = x.shape[0]
        return TuningTarget(
            centroid=env["beacon"],
            offset=np.zeros(batch, dtype=complex),
            spread=np.zeros(batch),
            centroid_weight=self.tuning["centroid_weight"],
            spread_weight=0.0,
            theta_weight=self.tuning["theta_weight"],
        )


MISSION = Rally  # what swarm loads from this file
