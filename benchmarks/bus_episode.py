"""How long one lockstep episode takes on the in-memory bus, beside the engine's batch of one, and whether the
two are equal bit for bit.

Trains a policy briefly (seed 3; 300 episodes for the box, 60 for the convoy, as the tests do), then runs episode 0
of seed 7 on the bus (every node of the swarm, its messages encoded and checked)
and in the engine, ``--repeat`` times each, alternating; prints the best and median
wall time of each, per tick and per robot-tick, and the equality.

    python benchmarks/bus_episode.py [--mission box|convoy] [--repeat 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from swarm import config
from swarm.engine import EVAL_STREAM, Engine, Job, episode_seed
from swarm.model import Model
from swarm.nodes.bus import Bus
from swarm.run import RunSpec
from swarm.training import train


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", default="box", choices=["box", "convoy"])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    model = Model.from_config(config.load(args.mission))
    policy, _ = train(model, episodes=300 if args.mission == "box" else 60, seed=3)
    spec = RunSpec(model.table, 7, EVAL_STREAM, 1, "lockstep")
    bus_times, engine_times, equal = [], [], True
    for _ in range(args.repeat):
        ticks: list[dict] = []
        t = time.perf_counter()
        Bus(spec, policy, on_env=ticks.append).run()
        bus_times.append(time.perf_counter() - t)
        t = time.perf_counter()
        engine = Engine(model, batch=1, record=True)
        engine.run([Job(episode_seed(7, EVAL_STREAM, 0), policy.episode, 0)])
        engine_times.append(time.perf_counter() - t)
        equal &= bool(np.array_equal(np.array([m["poses"] for m in ticks]), np.array(engine.traces[0].poses)))
    n_ticks = len(ticks)
    for name, times in (("bus", bus_times), ("engine", engine_times)):
        best, median = min(times), float(np.median(times))
        print(
            f"{name:7s} best {best:6.3f} s  median {median:6.3f} s  "
            f"{median / n_ticks * 1e3:6.3f} ms/tick  {median / n_ticks / model.n * 1e3:6.3f} ms/robot-tick"
        )
    print(f"{args.mission}: {n_ticks} ticks, {model.n} robots; bus == engine bit for bit: {equal}")


if __name__ == "__main__":
    main()
