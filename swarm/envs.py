"""Gymnasium environments: the paper's decision problem, one step per switching interval.

``import swarm.envs`` registers ``swarm/Convoy-v0``, ``swarm/Box-v0`` and ``swarm/Search-v0``::

    import gymnasium as gym
    import swarm.envs  # noqa: F401  (registers the ids)

    env = gym.make("swarm/Box-v0", robots=5)
    state, info = env.reset(seed=0)
    state, reward, terminated, truncated, info = env.step(env.action_space.sample())

An action picks the behavior to run next. With ``tuning=True`` (the paper's) its
parameters are the behavior's own, kept from its last run and tuned online while
it runs; with ``tuning=False`` the action also gives them: θ as a fraction of the
behavior's Θ, φ from -1 to 1 across Φ. The step runs the batched engine until the next switch (the
energy falls below ε, or the dwell limit) and returns the interval's reward (the
per-step reward × dt, summed), the next discrete state, ``terminated`` at the goal
and ``truncated`` at the episode's time limit. ``reset(seed=s)`` starts episode 0
of evaluation seed ``s`` — the very episode ``swarm eval --seed s`` runs first — and
each ``reset()`` without a seed the next one; the same actions give the same
episode, step for step.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from swarm import config
from swarm.engine import EVAL_STREAM, Engine, EpisodeResult, Job, episode_seed, learner_generator
from swarm.missions import Env
from swarm.model import Model
from swarm.policies import Decision, EpisodePolicy, ParameterStore

IDS = {mission: f"swarm/{mission.capitalize()}-v0" for mission in config.MISSIONS}


class _AgentEpisode(EpisodePolicy):
    """The engine's side of the agent: every decision left for later (the environment's step gives it); each
    interval's outcome noted for the step's return, the behavior's tuned parameters kept."""

    def __init__(self, env: SwarmEnv):
        self.env = env

    def decide(self, s: int, env: Env, rng: np.random.Generator) -> Decision | None:
        return None

    def interval_ended(self, s, m, reward, s_next, terminal, theta, phi) -> None:
        self.env._ended(m, reward, s_next, theta, phi)


class SwarmEnv(gymnasium.Env):
    """One team of ``robots`` on ``mission`` (a shipped mission's name), configured by ``config`` (a TOML file
    over the mission's defaults, as ``--config``); see the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        mission: str = "box",
        robots: int | None = None,
        config_file: str | Path | None = None,
        tuning: bool = True,
        render_mode: str | None = None,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.model = Model.from_config(
            config.load(mission, Path(config_file) if config_file is not None else None, robots)
        )
        self.mission_name, self.tuning, self.render_mode = mission, tuning, render_mode
        lib = self.model.library
        m = len(lib.behaviors)
        self.observation_space = spaces.Discrete(self.model.mission.n_states)
        if tuning:
            self.action_space: spaces.Space = spaces.Discrete(m)
        else:
            # Normalised, as learners expect: θ a fraction of the behavior's Θ, φ from -1 to 1 across Φ.
            self.action_space = spaces.Dict(
                {
                    "behavior": spaces.Discrete(m),
                    "theta": spaces.Box(0.0, 1.0, (1,), dtype=np.float64),
                    "phi": spaces.Box(-1.0, 1.0, (2,), dtype=np.float64),
                }
            )
        self._seed = 0
        self._index = -1
        self.store = ParameterStore.uniform(lib, learner_generator(0))
        self._engine: Engine | None = None
        self._steps: Any = None
        self._results: list[EpisodeResult] = []
        self._outcome: tuple[int, float, int, float, complex] | None = None

    # --- Gymnasium's interface --------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[int, dict]:
        super().reset(seed=seed)
        if seed is not None:
            if seed < 0:
                raise ValueError(f"seed must be at least 0, got {seed}")
            # A seed starts the sequence again: its first episode, and the behaviors' parameters drawn afresh.
            self._seed, self._index = seed, -1
            self.store = ParameterStore.uniform(self.model.library, learner_generator(seed))
        self._index += 1
        self._engine = Engine(self.model, 1, record_poses=self.render_mode is not None)
        self._results = []
        job = Job(episode_seed(self._seed, EVAL_STREAM, self._index), lambda rng: _AgentEpisode(self), self._index)
        self._steps = self._engine.steps([job], self._results)
        next(self._steps)  # to the first decision
        return self._state(), {"episode": self._index, "seed": self._seed}

    def step(self, action: Any) -> tuple[int, float, bool, bool, dict]:
        if self._engine is None:
            raise RuntimeError("step before reset")
        if self._results:
            raise RuntimeError("the episode has ended: reset first")
        decision = self._decision(action)
        engine = self._engine
        engine.coordinator.resolve(0, decision)
        start = engine.world.step[0]
        self._outcome = None
        try:
            next(self._steps)
            done = False
        except StopIteration:
            done = True
        outcome = self._outcome
        assert outcome is not None, "the step ended no interval"
        m, reward, state, theta, phi = outcome
        if done:
            result = self._results[0]
            terminated = bool(result.reached)
            truncated = not terminated
            steps, collisions = result.steps, result.collisions
        else:
            terminated = truncated = False
            steps, collisions = int(engine.world.step[0]), engine.world.safety_record(0)[1]
        interval = engine.coordinator.intervals[0][-1]
        info = {
            "behavior": self.model.library.names[m],
            "theta": theta,
            "phi": (phi.real, phi.imag),
            "duration": float((steps - start) * self.model.dt),
            "ended_by": interval.reason,
            "collisions": collisions,
        }
        return state, float(reward), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self._engine is None:
            return None
        from swarm.evaluation import arena_image

        engine = self._engine
        poses = engine.poses[self._index][-1]
        point = engine.points[self._index][-1]
        return arena_image(self.model, poses, point)

    # --- the engine's side ------------------------------------------------------

    def _state(self) -> int:
        pending = self._engine.coordinator.pending if self._engine is not None else {}
        return int(pending[0][0]) if 0 in pending else 0

    def _decision(self, action: Any) -> Decision:
        lib = self.model.library
        if self.tuning:
            if not self.action_space.contains(action):
                raise ValueError(f"action must be a behavior 0..{len(lib.behaviors) - 1}, got {action!r}")
            m = int(action)
            return Decision(m, float(self.store.theta[m]), complex(self.store.phi[m]), tune=True)
        if not isinstance(action, dict) or not self.action_space.contains(
            {k: np.asarray(v, dtype=np.float64) if k != "behavior" else v for k, v in action.items()}
        ):
            raise ValueError(f"action must be {self.action_space}, got {action!r}")
        m = int(action["behavior"])
        fraction = float(np.asarray(action["theta"]).reshape(-1)[0])
        theta = float(lib.theta_lo[m] + fraction * (lib.theta_hi[m] - lib.theta_lo[m]))
        x, y = np.asarray(action["phi"], dtype=float).reshape(2)
        middle, half = 0.5 * (lib.phi_lo + lib.phi_hi), 0.5 * (lib.phi_hi - lib.phi_lo)
        return Decision(m, theta, middle + complex(half.real * x, half.imag * y), tune=False)

    def _ended(self, m: int, reward: float, s_next: int, theta: float, phi: complex) -> None:
        """An interval of behavior ``m`` ended with ``reward`` in state ``s_next``, its parameters last at
        ``(theta, phi)``."""
        if self.tuning:
            self.store.keep(m, theta, phi)
        self._outcome = (m, reward, s_next, theta, phi)


for _mission, _id in IDS.items():
    if _id not in gymnasium.registry:
        gymnasium.register(id=_id, entry_point="swarm.envs:SwarmEnv", kwargs={"mission": _mission})
