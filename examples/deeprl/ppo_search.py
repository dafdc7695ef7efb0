"""Stable-Baselines3's PPO learns which behavior the search team runs next, on ``swarm/Search-v0``'s features.

The environment is the paper's decision problem, one step per switching interval (docs/gymnasium.md); the
observation is ``observation="features"``: the discrete state and eight numbers (the team's centroid and spread,
where it knows the box to be, the goal, the energy at the last switch). PPO trains on the training episodes
(``episodes="train"``, as ``swarm train``), in one batched engine of ``--envs`` teams, then plays the evaluation
episodes ``swarm eval --mission search --seed 0`` plays, greedily. Its figures print as JSON on the last line.

    python examples/deeprl/ppo_search.py --timesteps 60000 --out ppo_search.zip

Set-up, results and the Q-table's figures on the same episodes: docs/gymnasium.md, "A deep-RL agent".
"""

from __future__ import annotations

import argparse
import json
import time
from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv

import swarm.envs  # noqa: F401  (registers the ids)


class BatchedTeams(VecEnv):
    """Stable-Baselines3's vector interface over ``swarm.envs.SwarmVectorEnv``: every team a slot of one batched
    engine. Both reset an ended episode at once; SB3 wants the ended one's last observation in its info."""

    def __init__(self, envs: gym.vector.VectorEnv, seed: int):
        self.envs, self.first_seed = envs, seed  # (before VecEnv's own: it asks for the render mode)
        super().__init__(envs.num_envs, envs.single_observation_space, envs.single_action_space)
        self.actions: np.ndarray | None = None

    def reset(self) -> Any:
        observations, _ = self.envs.reset(seed=self.first_seed)
        return observations

    def step_async(self, actions: np.ndarray) -> None:
        self.actions = actions

    def step_wait(self) -> Any:
        observations, rewards, terminated, truncated, info = self.envs.step(self.actions)
        done = terminated | truncated
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(done):
            last = info["final_obs"]
            infos[i]["terminal_observation"] = {k: v[i] for k, v in last.items()} if isinstance(last, dict) else last[i]
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return observations, rewards.astype(np.float32), done, infos

    def close(self) -> None:
        self.envs.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self.envs, attr_name, None)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self.envs, attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
        return [getattr(self.envs, method_name)(*args, **kwargs)] * self.num_envs

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * self.num_envs


def evaluate(model: PPO, store: Any, seed: int, episodes: int) -> dict[str, float]:
    """The greedy agent on evaluation episodes 0..``episodes``-1 of ``seed`` (those ``swarm eval --seed`` plays),
    the behaviors' parameters as its training left them."""
    env = gym.make("swarm/Search-v0", observation="features")
    returns, reached = [], []
    for k in range(episodes):
        observation, _ = env.reset(seed=seed if k == 0 else None)
        if k == 0:
            env.unwrapped.store = deepcopy(store)  # type: ignore[attr-defined]
        total, done, terminated = 0.0, False, False
        while not done:
            action, _ = model.predict(observation, deterministic=True)
            observation, reward, terminated, truncated, _ = env.step(int(action))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
        reached.append(bool(terminated))
    r = np.array(returns)
    return {
        "mean_return": float(r.mean()),
        "std_return": float(r.std(ddof=1)),
        "stderr": float(r.std(ddof=1) / np.sqrt(r.size)),
        "success_rate": float(np.mean(reached)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=60_000, help="decisions to train on (switching intervals)")
    parser.add_argument("--envs", type=int, default=32, help="teams trained at once, one batched engine")
    parser.add_argument("--seed", type=int, default=0, help="training seed (the agent's, and the training episodes')")
    parser.add_argument("--eval-seed", type=int, default=0, help="evaluation seed: swarm eval --seed's episodes")
    parser.add_argument("--eval-episodes", type=int, default=50, help="evaluation episodes (swarm eval's default)")
    parser.add_argument("--out", default=None, help="where to save the trained agent (.zip)")
    args = parser.parse_args()
    if args.timesteps < 1 or args.envs < 1 or args.eval_episodes < 2:
        parser.error("--timesteps and --envs must be at least 1, --eval-episodes at least 2")

    envs = gym.make_vec(
        "swarm/Search-v0",
        num_envs=args.envs,
        vectorization_mode="vector_entry_point",
        observation="features",
        episodes="train",
    )
    teams = BatchedTeams(envs, args.seed)
    n_steps = max(16, 2048 // args.envs)  # a rollout of about 2,048 decisions
    model = PPO("MultiInputPolicy", teams, n_steps=n_steps, batch_size=256, seed=args.seed, verbose=0, device="cpu")
    started = time.perf_counter()
    model.learn(total_timesteps=args.timesteps)
    trained_in = time.perf_counter() - started
    if args.out:
        model.save(args.out)
    store = envs.unwrapped.teams.stores[0]  # type: ignore[attr-defined]  (team 0's tuned θ, φ)
    figures = evaluate(model, store, args.eval_seed, args.eval_episodes)
    report = {"timesteps": args.timesteps, "envs": args.envs, "seed": args.seed, "train_seconds": trained_in}
    print(json.dumps(report | {"eval_seed": args.eval_seed, "episodes": args.eval_episodes} | figures))


if __name__ == "__main__":
    main()
