"""Engine speed: steps/s and robot-steps/s, collision avoidance on (a script, not a test).

Runs convoy episodes under a policy that tunes online (the training path: every
law of a step is exercised), best of ``--repeat`` runs, and prints a markdown table.

    python benchmarks/engine_speed.py [--robots 5 20 50] [--batch 1 64] [--seconds 20]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from swarm import config
from swarm.engine import Engine, Job, episode_seed
from swarm.model import Model
from swarm.policies import ParameterStore, TrainedPolicy


def measure(robots: int, batch: int, seconds: float, repeat: int) -> tuple[float, float]:
    """Best steps/s over ``repeat`` runs of ``batch`` episodes of ``seconds`` simulated time."""
    table = config.load("convoy", robots=robots)
    table["mission"]["duration"] = seconds
    model = Model.from_config(table)
    rng = np.random.default_rng(0)
    # An untrained table: ties broken at random, so every behavior runs, with tuning on.
    policy = TrainedPolicy(
        np.zeros((model.mission.n_states, len(model.library.behaviors))), ParameterStore.uniform(model.library, rng)
    )
    best = 0.0
    for r in range(repeat):
        jobs = [Job(episode_seed(r, 9, i), policy.episode, i) for i in range(batch)]
        engine = Engine(model, batch)
        start = time.perf_counter()
        results = engine.run(jobs)
        elapsed = time.perf_counter() - start
        steps = max(res.steps for res in results)
        best = max(best, steps / elapsed)
    return best, best * batch * robots


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[5, 20, 50])
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 64])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per episode")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    print("| robots | batch | steps/s | robot-steps/s |")
    print("|---:|---:|---:|---:|")
    for n in args.robots:
        for b in args.batch:
            steps, robot_steps = measure(n, b, args.seconds, args.repeat)
            print(f"| {n} | {b} | {steps:,.0f} | {robot_steps:,.0f} |", flush=True)


if __name__ == "__main__":
    main()
