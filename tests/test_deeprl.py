"""The deep-RL example (issue 32): Stable-Baselines3's PPO trains on swarm/Search-v0's features and plays `swarm
eval`'s episodes. An opt-in tier: it brings torch, which the test install does not (docs/gymnasium.md, "A deep-RL
agent", sets up its venv); run it there with `pytest -m deeprl`."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import swarm.envs  # noqa: F401  (registers the ids)

pytestmark = pytest.mark.deeprl
EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "deeprl" / "ppo_search.py"


def test_the_search_environment_is_one_stable_baselines3_takes():
    checker = pytest.importorskip("stable_baselines3.common.env_checker")
    checker.check_env(gym.make("swarm/Search-v0", observation="features").unwrapped, warn=False)


def test_the_example_trains_saves_and_plays_swarm_evals_episodes(tmp_path):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    out = tmp_path / "agent.zip"
    args = ["--timesteps", "256", "--envs", "8", "--eval-episodes", "3", "--out", str(out)]
    done = subprocess.run([sys.executable, str(EXAMPLE), *args], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["episodes"] == 3 and 0.0 <= report["success_rate"] <= 1.0
    assert np.isfinite([report["mean_return"], report["stderr"]]).all() and report["mean_return"] < 0
    agent = PPO.load(out, device="cpu")
    observation, _ = gym.make("swarm/Search-v0", observation="features").reset(seed=0)
    action, _ = agent.predict(observation, deterministic=True)
    assert 0 <= int(action) < 6  # the search's library: the paper's five and the sweep
