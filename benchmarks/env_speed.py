"""Decisions per second of the Gymnasium environments: the single environment and the vector environment over
the batched engine, random actions (a script, not a test).

A decision is one step of one sub-environment: one switching interval of one team. Prints, per ``--envs``, the
decisions/s and the simulated seconds of team time per wall second.

    python benchmarks/env_speed.py [--mission box] [--envs 1 256] [--seconds 20]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import swarm.envs  # noqa: F401  (registers the ids)


def measure(env_id: str, envs: int, seconds: float) -> tuple[float, float]:
    """Decisions/s and team-seconds/s over about ``seconds`` of wall time (after one warm-up step)."""
    vec = gym.make_vec(env_id, num_envs=envs, vectorization_mode="vector_entry_point")
    rng = np.random.default_rng(0)
    vec.reset(seed=0)
    vec.step(rng.integers(0, vec.single_action_space.n, envs))  # imports and first decisions out of the timing
    decisions, simulated, start = 0, 0.0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        _, _, _, _, info = vec.step(rng.integers(0, vec.single_action_space.n, envs))
        decisions += envs
        simulated += float(np.sum(info["duration"]))
    elapsed = time.perf_counter() - start
    return decisions / elapsed, simulated / elapsed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", default="box", choices=sorted(swarm.envs.IDS))
    ap.add_argument("--envs", type=int, nargs="+", default=[1, 256])
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
    print("| environments | decisions/s | team-seconds/s |")
    print("|---:|---:|---:|")
    for envs in args.envs:
        rate, simulated = measure(swarm.envs.IDS[args.mission], envs, args.seconds)
        print(f"| {envs} | {rate:,.1f} | {simulated:,.0f} |", flush=True)


if __name__ == "__main__":
    main()
