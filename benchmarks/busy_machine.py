"""Safety and success on a machine made busy on purpose: `swarm up` in real time beside CPU hogs, for team sizes.

For each team size and number of CPU hogs (processes spinning for the cell's
whole run, on this 2-core machine), runs the box mission's episodes over Zenoh
with a briefly trained policy, links unimpaired, and prints the ticks inside the
safety distance (breaches), the contacts, the closest approach, the success
rate, the mean return, the median odometry → command latency and the share of
late ticks. The same cells as `degraded_links.py --hogs` with no delay and no
loss; that script crosses hogs with impaired links.

    python benchmarks/busy_machine.py [--robots 5,10,20] [--hogs 0,2,4] [--episodes 2] [--speed 1]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from degraded_links import HEADER, row, train_policy
from degraded_links import run as run_cell


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", default="5,10,20", help="team sizes")
    parser.add_argument("--hogs", default="0,2,4", help="CPU hogs beside the swarm")
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--speed", type=float, default=1.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        print(f"box, {args.episodes} episodes a cell, real time × {args.speed:g}, links unimpaired")
        print(HEADER)
        for robots in [int(n) for n in args.robots.split(",")]:
            policy = train_policy(robots, work)
            for hogs in [int(h) for h in args.hogs.split(",")]:
                print(row(robots, run_cell(policy, 0.0, 0.0, args.episodes, args.speed, hogs)), flush=True)


if __name__ == "__main__":
    main()
