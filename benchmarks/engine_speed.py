"""Engine speed: steps/s and robot-steps/s, collision avoidance on (a script, not a test).

Runs convoy episodes under a policy that tunes online (the training path: every
law of a step is exercised), best of ``--repeat`` runs, and prints a markdown table.
With ``--robotarium`` it runs, in the same run, the Robotarium's Python simulator
(``pip install robotarium_python_simulator cvxopt``) on its own loop for the same
simulated time: a consensus formation through its unicycle barrier certificate with
the arena's boundary (a QP per step, cvxopt) and its integrator — the closest it has
to one of our steps, which also tunes, switches and rewards.

    python benchmarks/engine_speed.py [--robots 5 20 50] [--batch 1 64] [--seconds 20] [--robotarium]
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
        np.zeros((model.mission.n_states, len(model.library.behaviors))),
        ParameterStore.uniform(model.library, rng),
        model.library,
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


def robotarium(robots: int, seconds: float, repeat: int) -> float:
    """Best steps/s of the Robotarium simulator's loop over ``repeat`` runs of ``seconds`` simulated time."""
    from rps import robotarium as rps  # noqa: PLC0415  (only with --robotarium)
    from rps.utilities.barrier_certificates import create_unicycle_barrier_certificate_with_boundary
    from rps.utilities.graph import completeGL
    from rps.utilities.transformations import create_si_to_uni_mapping

    best = 0.0
    for r in range(repeat):
        rng = np.random.default_rng(r)
        start = np.vstack([rng.uniform(-a, a, robots) for a in (1.3, 0.8, 3.0)])
        sim = rps.Robotarium(robots, show_figure=False, sim_in_real_time=False, initial_conditions=start)
        safe = create_unicycle_barrier_certificate_with_boundary()
        si_to_uni, uni_to_si = create_si_to_uni_mapping()
        laplacian = completeGL(robots)
        steps = int(round(seconds / sim.time_step))
        begin = time.perf_counter()
        for _ in range(steps):
            x = sim.get_poses()
            xi = uni_to_si(x)
            dxi = -xi @ laplacian.T  # consensus toward the team's centroid
            dxu = safe(si_to_uni(dxi, x), x)
            sim.set_velocities(np.arange(robots), dxu)
            sim.step()
        best = max(best, steps / (time.perf_counter() - begin))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[5, 20, 50])
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 64])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per episode")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--robotarium", action="store_true", help="also the Robotarium simulator, side by side")
    args = parser.parse_args()
    if args.robotarium:
        try:
            import rps  # noqa: F401, PLC0415
        except ImportError:
            parser.exit(2, "engine_speed.py: --robotarium needs: pip install robotarium_python_simulator cvxopt\n")
    theirs_head = " Robotarium steps/s | robot-steps/s ÷ the Robotarium's |"
    print("| robots | batch | steps/s | robot-steps/s |" + theirs_head * args.robotarium)
    print("|---:|---:|---:|---:|" + "---:|---:|" * args.robotarium)
    for n in args.robots:
        theirs = robotarium(n, args.seconds, args.repeat) if args.robotarium else 0.0
        for b in args.batch:
            steps, robot_steps = measure(n, b, args.seconds, args.repeat)
            row = f"| {n} | {b} | {steps:,.0f} | {robot_steps:,.0f} |"
            if args.robotarium:  # robot-steps/s against theirs, which steps one team
                row += f" {theirs:,.0f} | {robot_steps / (theirs * n):,.1f}× |"
            print(row, flush=True)


if __name__ == "__main__":
    main()
