"""How often each behavior converges from random starts, per team size and θ across its Θ, and, for the led
behaviors, what the failed starts look like at their end.

The starts, goals and rule are tests/test_convergence.py's (40 starts per θ, φ where the equilibrium fits the
arena, energy below ε within the dwell limit, collision avoidance on). For every failed start of a led behavior it
prints whether a robot other than the leader stands within ``--near`` of φ at the end, and how far the leader
stopped short of φ.

    python benchmarks/convergence.py [--robots 5 8] [--behaviors leader_follower ...] [--near 0.25]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from test_convergence import SEEDS, Hold, reachable_goal  # noqa: E402

from conftest import make_model  # noqa: E402  (the test's model, starts and goals)
from swarm.behaviors import BEHAVIORS, start_graph  # noqa: E402
from swarm.engine import CONVERGED, Engine, Job, episode_seed  # noqa: E402
from swarm.robot import control_points, heading  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[5, 8])
    ap.add_argument("--behaviors", nargs="+", default=list(BEHAVIORS), choices=BEHAVIORS)
    ap.add_argument("--near", type=float, default=0.25, help="m: a follower this near φ blocks the leader")
    args = ap.parse_args()
    for robots in args.robots:
        model = make_model("convoy", robots=robots, mission__duration=31.0)
        lib, lead = model.library, model.robot.projection_distance
        for name in args.behaviors:
            m = lib.index(name)
            rates, blocked, failed, short = [], 0, 0, []
            for theta in np.linspace(lib.theta_lo[m], lib.theta_hi[m], 4):
                goals = [reachable_goal(model, m, theta, np.random.default_rng(1000 + i)) for i in range(SEEDS)]
                jobs = [
                    Job(episode_seed(7, 5, i), (lambda rng, b=m, t=theta, p=goals[i]: Hold(b, t, p)), i)
                    for i in range(SEEDS)
                ]
                engine = Engine(model, SEEDS, record=bool(lib.led[m]))
                results = sorted(engine.run(jobs), key=lambda r: r.index)
                ok = [r.intervals[0].reason == CONVERGED for r in results]
                rates.append(100.0 * np.mean(ok))
                for i in np.flatnonzero(~np.array(ok)) if lib.led[m] else []:
                    poses = np.array(engine.traces[i].poses)
                    first = control_points(poses[0, :, 0] + 1j * poses[0, :, 1], heading(poses[0, :, 2]), lead)
                    leader = int(np.argmax(start_graph(lib, m, first, theta, goals[i]).leader_gain))
                    end = poses[results[i].intervals[0].end - 1]
                    x = control_points(end[:, 0] + 1j * end[:, 1], heading(end[:, 2]), lead)
                    others = np.abs(np.delete(x, leader) - goals[i])
                    failed += 1
                    blocked += bool(others.min() < args.near)
                    short.append(abs(x[leader] - goals[i]))
            thetas = np.linspace(lib.theta_lo[m], lib.theta_hi[m], 4)
            cells = "  ".join(f"θ={t:.2f}: {r:5.1f} %" for t, r in zip(thetas, rates))
            print(f"N={robots:2d}  {name:24s} {cells}")
            if failed:
                print(
                    f"      {failed} failed starts; a robot other than the leader within {args.near} m of φ in "
                    f"{blocked}; the leader short of φ by {min(short):.2f}–{max(short):.2f} m "
                    f"(median {np.median(short):.2f})"
                )


if __name__ == "__main__":
    main()
