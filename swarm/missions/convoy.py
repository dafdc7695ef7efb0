"""The convoy (SPEC §4): surround a moving target at a distance; its constants in convoy.toml beside it."""

from __future__ import annotations

import numpy as np

from swarm.config import Table
from swarm.missions import Env, Mission, TuningTarget, uniform_point
from swarm.robot import Arena, RobotSpec, any_of, centroid, xy_view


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
        noise = env["noise"]
        z = env["target"] + self.dt * env["velocity"] + noise[np.arange(x.shape[0]), step]
        xy, lo, hi = xy_view(z), self.target_xy_lo, self.target_xy_hi
        below, above = xy < lo, xy > hi
        if any_of(below) or any_of(above):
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
        return TuningTarget(
            centroid=env["target"],
            offset=0j,
            spread=self.standoff,
            centroid_weight=self.tuning["centroid_weight"],
            spread_weight=self.tuning["spread_weight"],
            theta_weight=0.0,
        )

    def adhoc(self, env: Env, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Cyclic pursuit of radius Δ centred on the target (the paper's ideal solution)."""
        theta = 2.0 * self.standoff * np.sin(np.pi / n)
        return np.full(env["target"].shape[0], theta), env["target"].copy()


MISSION = Convoy
