"""Gymnasium environments: the paper's decision problem, one step per switching interval.

``import swarm.envs`` registers ``swarm/Convoy-v0``, ``swarm/Box-v0`` and ``swarm/Search-v0``, and
:func:`register` a mission from a user's file::

    import gymnasium as gym
    import swarm.envs  # noqa: F401  (registers the ids)

    env = gym.make("swarm/Box-v0", robots=5)
    state, info = env.reset(seed=0)
    state, reward, terminated, truncated, info = env.step(env.action_space.sample())

    envs = gym.make_vec("swarm/Box-v0", num_envs=256, vectorization_mode="vector_entry_point")

An action picks the behavior to run next. With ``tuning=True`` (the paper's) its
parameters are the behavior's own, kept from its last run and tuned online while
it runs; with ``tuning=False`` the action also gives them: θ as a fraction of the
behavior's Θ, φ from -1 to 1 across Φ. The step runs the batched engine until the
next switch (the energy falls below ε, or the dwell limit) and returns the
interval's reward (the per-step reward × dt, summed), the next discrete state,
``terminated`` at the goal and ``truncated`` at the episode's time limit.
``reset(seed=s)`` starts episode 0 of evaluation seed ``s`` — the very episode
``swarm eval --seed s`` runs first — and each ``reset()`` without a seed the next
one; the same actions give the same episode, step for step. The vector
environment runs its sub-environments as the slots of one batched engine, sub-environment
``i`` exactly as the single environment seeded ``s + i``, reset within the step
its episode ends (Gymnasium's same-step autoreset: ``final_obs`` and
``final_info`` in ``info``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array
from pettingzoo import ParallelEnv

from swarm import config
from swarm.behaviors import use_behaviors
from swarm.engine import EVAL_STREAM, TRAIN_STREAM, Engine, EpisodeResult, Job, episode_seed, learner_generator
from swarm.missions import Env
from swarm.model import Model
from swarm.policies import Decision, EpisodePolicy, ParameterStore

IDS = {mission: f"swarm/{mission.capitalize()}-v0" for mission in config.MISSIONS}
STREAMS = {"eval": EVAL_STREAM, "train": TRAIN_STREAM}  # which episodes a seed names: swarm eval's or swarm train's
OBSERVATIONS = ("state", "features")
# The continuous observation, at each decision, in metres relative to the team's centroid (the centroid itself in
# the arena's frame): where the team is and how spread out, where the mission's object (target or box) is known to
# be (0 where it is not: a box not found yet), where the goal is (0 for a mission without one), and the network
# energy at which the last interval ended.
FEATURES = ("centroid_x", "centroid_y", "spread", "object_x", "object_y", "goal_x", "goal_y", "energy")


class Teams:
    """The engine's side of one or many environments: a batch of teams, each its own sequence of episodes (seed,
    episode index, the behaviors' parameters), each leaving every decision to the caller."""

    def __init__(
        self,
        mission: str,
        robots: int | None,
        config_file: str | Path | None,
        tuning: bool,
        n: int,
        autoreset: bool,
        episodes: str = "eval",
        observation: str = "state",
        behaviors: Sequence[str | Path] = (),
    ):
        if episodes not in STREAMS:
            raise ValueError(f"episodes must be one of {sorted(STREAMS)}, got {episodes!r}")
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
        own = use_behaviors(behaviors)  # users' files, in the mission's library
        self.model = Model.from_config(
            config.load(mission, Path(config_file) if config_file is not None else None, robots, own)
        )
        self.tuning, self.n, self.autoreset = tuning, n, autoreset
        self.stream, self.features = STREAMS[episodes], observation == "features"
        lib = self.model.library
        m = len(lib.behaviors)
        states = spaces.Discrete(self.model.mission.n_states)
        self.observation_space: spaces.Space = states
        if self.features:
            box = spaces.Box(-np.inf, np.inf, (len(FEATURES),), dtype=np.float64)
            self.observation_space = spaces.Dict({"state": states, "features": box})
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
        self.seeds = np.arange(n)
        self.index = np.full(n, -1)
        self.stores = [ParameterStore.uniform(lib, learner_generator(int(s))) for s in self.seeds]
        self.engine: Engine | None = None
        self.results: list[EpisodeResult] = []
        self.outcomes: list[dict | None] = [None] * n
        self.finished: list[EpisodeResult | None] = [None] * n
        self._steps: Any = None
        self._jobs = 0
        self._due: set[int] = set()  # the teams whose next episode a reset has asked for
        self._slot: dict[int, int] = {}  # job index -> the team (engine slot) that runs it

    def reset(self, seeds: list[int] | None, record: bool = False) -> None:
        """Every team to its next episode; ``seeds`` (one per team) start each's sequence again."""
        if seeds is not None:
            if min(seeds) < 0:
                raise ValueError(f"seeds must be at least 0, got {seeds}")
            self.seeds, self.index = np.array(seeds), np.full(self.n, -1)
            self.stores = [ParameterStore.uniform(self.model.library, learner_generator(int(s))) for s in seeds]
        self.engine = Engine(self.model, self.n, record=record)
        self.results = []
        self.outcomes, self.finished = [None] * self.n, [None] * self.n
        self._due, self._slot = set(range(self.n)), {}
        self._steps = self.engine.steps(self._next_job, self.results, self._finished)
        next(self._steps)  # to every team's first decision

    def _next_job(self, b: int) -> Job | None:
        if not self.autoreset and b not in self._due:
            return None  # the episode ended; the next waits for reset()
        self._due.discard(b)
        self.index[b] += 1
        self._jobs += 1
        self._slot[self._jobs] = b
        seed = episode_seed(int(self.seeds[b]), self.stream, int(self.index[b]))
        return Job(seed, lambda rng: _AgentEpisode(self, b), self._jobs)

    def _finished(self, result: EpisodeResult) -> None:
        self.finished[self._slot.pop(result.index)] = result

    def observe(self, b: int) -> Any:
        """What team ``b``'s agent observes where it waits to decide: the state, and with
        ``observation="features"`` the :data:`FEATURES` too."""
        assert self.engine is not None
        s, x, _ = self.engine.coordinator.pending[b]
        return self._observation(b, int(s), x)

    def _observation(self, b: int, s: int, x: np.ndarray) -> Any:
        """State ``s`` as team ``b``'s agent observes it, the robots at control points ``x`` ``(N,)``."""
        if not self.features:
            return s
        assert self.engine is not None
        mission, coordinator = self.model.mission, self.engine.coordinator
        team = coordinator.team(x)
        centroid = complex(team.mean())
        spread = float(np.sqrt(np.mean(np.abs(team - centroid) ** 2)))
        known = complex(mission.known_object(self.engine.world.env_row(b))[0])
        seen = known - centroid if np.isfinite(known) else 0j
        goal = mission.goal - centroid if mission.goal is not None else 0j
        intervals = coordinator.intervals[b]
        energy = intervals[-1].energy if intervals else 0.0
        features = [centroid.real, centroid.imag, spread, seen.real, seen.imag, goal.real, goal.imag, energy]
        return {"state": s, "features": np.array(features)}

    def step(self, actions: list[Any]) -> None:
        """Each team's decision from its action; the engine runs until every team waits again."""
        engine = self.engine
        if engine is None:
            raise RuntimeError("step before reset")
        decisions = [self.decision(b, a) for b, a in enumerate(actions)]  # all checked before any is given
        self.outcomes, self.finished = [None] * self.n, [None] * self.n
        for b, decision in enumerate(decisions):
            engine.coordinator.resolve(b, decision)
        next(self._steps, None)  # to every team's next decision; None: without autoreset, every episode ended

    def decision(self, b: int, action: Any) -> Decision:
        lib = self.model.library
        if self.tuning:
            if not self.action_space.contains(action):
                raise ValueError(f"action must be a behavior 0..{len(lib.behaviors) - 1}, got {action!r}")
            m = int(action)
            store = self.stores[b]
            return Decision(m, float(store.theta[m]), complex(store.phi[m]), tune=True)
        checked = {k: (v if k == "behavior" else np.asarray(v, dtype=np.float64)) for k, v in dict(action).items()}
        if not self.action_space.contains(checked):
            raise ValueError(f"action must be {self.action_space}, got {action!r}")
        m = int(checked["behavior"])
        theta = float(lib.theta_lo[m] + float(checked["theta"].reshape(-1)[0]) * (lib.theta_hi[m] - lib.theta_lo[m]))
        x, y = checked["phi"].reshape(2)
        middle, half = 0.5 * (lib.phi_lo + lib.phi_hi), 0.5 * (lib.phi_hi - lib.phi_lo)
        return Decision(m, theta, middle + complex(half.real * x, half.imag * y), tune=False)

    def ended(self, b: int, m: int, reward: float, s_next: int, theta: float, phi: complex) -> None:
        """Team ``b``'s interval of behavior ``m`` ended with ``reward`` in state ``s_next``, its parameters last
        at ``(theta, phi)``."""
        assert self.engine is not None
        if self.tuning:
            self.stores[b].keep(m, theta, phi)
        interval = self.engine.coordinator.intervals[b][-1]
        self.outcomes[b] = {
            "reward": reward,
            # Now, while the world still holds where this interval left the team (a next episode may follow).
            "observation": self._observation(b, s_next, self.engine.world.points(b)),
            "behavior": self.model.library.names[m],
            "theta": theta,
            "phi": (phi.real, phi.imag),
            "duration": float((interval.end - interval.start) * self.model.dt),
            "ended_by": interval.reason,
        }

    def outcome(self, b: int) -> tuple[int, float, bool, bool, dict]:
        """What team ``b``'s step did: the Gymnasium step's five values (the state after the interval)."""
        outcome = self.outcomes[b]
        assert outcome is not None and self.engine is not None, "the step ended no interval"
        result = self.finished[b]
        info = {k: v for k, v in outcome.items() if k not in ("reward", "observation")}
        if result is None:
            info["collisions"] = self.engine.world.safety_record(b)[1]
            return outcome["observation"], float(outcome["reward"]), False, False, info
        info["collisions"] = result.collisions
        return outcome["observation"], float(outcome["reward"]), bool(result.reached), not result.reached, info


class _AgentEpisode(EpisodePolicy):
    """Team ``b``'s policy in the engine: every decision left for later, every interval's end noted."""

    def __init__(self, teams: Teams, b: int):
        self.teams, self.b = teams, b

    def decide(self, s: int, env: Env, rng: np.random.Generator) -> Decision | None:
        return None

    def interval_ended(self, s, m, reward, s_next, terminal, theta, phi) -> None:
        self.teams.ended(self.b, m, reward, s_next, theta, phi)


class SwarmEnv(gymnasium.Env):
    """One team of ``robots`` on ``mission`` (a shipped mission's name), configured by ``config_file`` (a TOML
    file over the mission's defaults, as ``--config``); see the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        mission: str = "box",
        robots: int | None = None,
        config_file: str | Path | None = None,
        tuning: bool = True,
        render_mode: str | None = None,
        episodes: str = "eval",
        observation: str = "state",
        behaviors: Sequence[str | Path] = (),
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.teams = Teams(mission, robots, config_file, tuning, 1, False, episodes, observation, behaviors)
        self.model, self.tuning, self.render_mode = self.teams.model, tuning, render_mode
        self.observation_space, self.action_space = self.teams.observation_space, self.teams.action_space

    @property
    def store(self) -> ParameterStore:
        """The behaviors' own parameters (θ, φ), kept and tuned from one run of each to the next."""
        return self.teams.stores[0]

    @store.setter
    def store(self, store: ParameterStore) -> None:
        self.teams.stores[0] = store

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self.teams.reset(None if seed is None else [seed], record=self.render_mode is not None)
        return self.teams.observe(0), {"episode": int(self.teams.index[0]), "seed": int(self.teams.seeds[0])}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        if self.teams.engine is None:
            raise RuntimeError("step before reset")
        if self.teams.finished[0] is not None:
            raise RuntimeError("the episode has ended: reset first")
        self.teams.step([action])
        return self.teams.outcome(0)

    @property
    def result(self) -> EpisodeResult | None:
        """The episode's result once it has ended (the engine's, as `swarm eval` reports it)."""
        return self.teams.finished[0]

    def render(self) -> np.ndarray | None:
        engine = self.teams.engine
        if self.render_mode != "rgb_array" or engine is None:
            return None
        from swarm.evaluation import arena_image

        job = engine._job(0).index
        return arena_image(self.model, engine.traces[job].poses[-1], engine.traces[job].points[-1])


class SwarmVectorEnv(VectorEnv):
    """``num_envs`` teams on one mission as the slots of one batched engine (see the module docstring)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        mission: str = "box",
        robots: int | None = None,
        config_file: str | Path | None = None,
        tuning: bool = True,
        episodes: str = "eval",
        observation: str = "state",
        behaviors: Sequence[str | Path] = (),
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        self.teams = Teams(mission, robots, config_file, tuning, num_envs, True, episodes, observation, behaviors)
        self.num_envs, self.model = num_envs, self.teams.model
        self.single_observation_space, self.single_action_space = self.teams.observation_space, self.teams.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed if isinstance(seed, int) else None)
        seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else seed
        self.teams.reset(seeds)
        return self._batch([self.teams.observe(b) for b in range(self.num_envs)]), {}

    def _batch(self, observations: list[Any]) -> Any:
        out: Any = create_empty_array(self.single_observation_space, self.num_envs)
        return concatenate(self.single_observation_space, observations, out)

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict]:
        if self.teams.engine is None:
            raise RuntimeError("step before reset")
        per_env = list(gymnasium.vector.utils.iterate(self.action_space, actions))
        self.teams.step(per_env)
        observations: list[Any] = []
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        infos: dict = {}
        for b in range(self.num_envs):
            observation, rewards[b], terminated[b], truncated[b], info = self.teams.outcome(b)
            if terminated[b] or truncated[b]:  # same-step autoreset: its next episode has begun
                infos = self._add_info(infos, {"final_obs": observation, "final_info": info}, b)
                observation = self.teams.observe(b)
            observations.append(observation)
            infos = self._add_info(infos, info, b)
        return self._batch(observations), rewards, terminated, truncated, infos


class SwarmParallelEnv(ParallelEnv):
    """One team on ``mission`` with one agent per robot: the decentralized selection the paper leaves open.

    At each switch every robot proposes a behavior (``Discrete(M)``); the team runs the one most proposals name,
    a tie going to the lowest index (:func:`agreed`), with that behavior's own parameters, tuned online as in the
    single environment. Each robot observes the team's state ``s``, itself (where it stands, its heading) and
    only its neighbours in the graph of the behavior that ran last — where each stands relative to it, in the
    rows of ``neighbours`` that ``mask`` marks (none before the first behavior). Every robot gets the team's
    reward; all end together, the episode's end. Seeds, episodes and rendering are the single environment's.
    """

    metadata = {"name": "swarm_parallel_v0", "render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        mission: str = "box",
        robots: int | None = None,
        config_file: str | Path | None = None,
        render_mode: str | None = None,
        episodes: str = "eval",
        behaviors: Sequence[str | Path] = (),
    ):
        self.env = SwarmEnv(mission, robots, config_file, True, render_mode, episodes, behaviors=behaviors)
        self.model, self.render_mode = self.env.model, render_mode
        n, m = self.model.n, len(self.model.library.behaviors)
        self.possible_agents = [f"robot_{i}" for i in range(n)]
        self.agents: list[str] = []
        self._observation_space = spaces.Dict(
            {
                "state": spaces.Discrete(self.model.mission.n_states),
                "self": spaces.Box(-np.inf, np.inf, (3,), dtype=np.float64),  # x, y (m), heading (rad)
                "neighbours": spaces.Box(-np.inf, np.inf, (n - 1, 2), dtype=np.float64),  # relative x, y (m)
                "mask": spaces.MultiBinary(n - 1),
            }
        )
        self._action_space = spaces.Discrete(m)

    def observation_space(self, agent: str) -> spaces.Space:
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Space:
        return self._action_space

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        state, info = self.env.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        return self._observations(state), {a: dict(info) for a in self.agents}

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"every agent proposes a behavior: none from {missing}")
        proposals = [actions[a] for a in self.agents]
        for a, proposal in zip(self.agents, proposals):
            if not self._action_space.contains(proposal):
                raise ValueError(f"{a} must propose a behavior 0..{self._action_space.n - 1}, got {proposal!r}")
        chosen = agreed(proposals, int(self._action_space.n))
        state, reward, terminated, truncated, info = self.env.step(chosen)
        observations = self._observations(state)
        agents, info = self.agents, {**info, "proposals": [int(p) for p in proposals]}
        if terminated or truncated:
            self.agents = []
        return (
            observations,
            {a: reward for a in agents},
            {a: terminated for a in agents},
            {a: truncated for a in agents},
            {a: dict(info) for a in agents},
        )

    def _observations(self, state: int) -> dict[str, dict]:
        engine = self.env.teams.engine
        assert engine is not None
        centre, psi, graph = engine.world.centre[0], engine.world.psi[0], engine.coordinator.graph
        n = self.model.n
        observations = {}
        for i, agent in enumerate(self.possible_agents):
            others = np.delete(np.arange(n), i)
            near = np.isin(others, graph.neighbours(0, i))  # a robot on its own (the graph's start) has none
            relative = np.where(near, centre[others] - centre[i], 0j)
            observations[agent] = {
                "state": state,
                "self": np.array([centre[i].real, centre[i].imag, psi[i]]),
                "neighbours": np.column_stack((relative.real, relative.imag)),
                "mask": near.astype(np.int8),
            }
        return observations

    def render(self) -> np.ndarray | None:
        return self.env.render()

    def close(self) -> None:
        self.env.close()


def agreed(proposals: list[Any], behaviors: int) -> int:
    """The behavior a team runs on its robots' ``proposals``: the one most of them name, a tie to the lowest
    index."""
    return int(np.argmax(np.bincount(np.asarray(proposals, dtype=int), minlength=behaviors)))


def parallel_env(**kwargs: Any) -> SwarmParallelEnv:
    """A PettingZoo parallel environment: one agent per robot (see :class:`SwarmParallelEnv`)."""
    return SwarmParallelEnv(**kwargs)


def register(mission: str) -> str:
    """The Gymnasium id of ``mission`` — a shipped mission's name, or a mission's Python file (docs/missions.md) —
    registered if it is not yet: ``swarm/<Name>-v0``."""
    name = config.use_mission(mission)
    env_id = f"swarm/{name.capitalize()}-v0"
    if env_id not in gymnasium.registry:
        source = config.mission_file(name)
        gymnasium.register(
            id=env_id,
            entry_point="swarm.envs:SwarmEnv",
            vector_entry_point="swarm.envs:SwarmVectorEnv",
            kwargs={"mission": name if source is None else str(source)},  # a file: so that other processes find it
        )
    return env_id


for _mission in IDS:
    register(_mission)
