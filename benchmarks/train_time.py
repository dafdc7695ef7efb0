"""Wall time of `swarm train --mission convoy --episodes 1000` (a script, not a test).

Runs the real command in a subprocess ``--repeat`` times and prints each wall time
and the best, the way a user would see it (interpreter start and imports included).

    python benchmarks/train_time.py [--mission convoy] [--episodes 1000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission", default="convoy")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    times = []
    with tempfile.TemporaryDirectory() as where:
        for k in range(args.repeat):
            command = [
                sys.executable,
                "-m",
                "swarm.cli",
                "train",
                "--mission",
                args.mission,
                "--episodes",
                str(args.episodes),
                "--out",
                str(Path(where) / f"policy.{k}.json"),  # train refuses an --out that exists
            ]
            start = time.perf_counter()
            subprocess.run(command, check=True, capture_output=True)
            times.append(time.perf_counter() - start)
    print(
        f"swarm train --mission {args.mission} --episodes {args.episodes}: "
        + ", ".join(f"{t:.1f} s" for t in times)
        + f" (best {min(times):.1f} s)"
    )


if __name__ == "__main__":
    main()
