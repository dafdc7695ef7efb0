"""Whether two Zenoh peers still hear each other after one of them was stopped past its lease: zenoh alone.

    python benchmarks/zenoh_split.py [--peers 6] [--rounds 10] [--strategy always greater-zid]

Nothing of swarm's but the layout it runs in: a router (as `swarm up` opens one) and
``--peers`` peer processes that connect to it, listen on a free loopback port and
find each other by gossip, as the world, the coordinator and the robot processes
do, with a 2 s lease. Each peer puts a counter on ``split/<id>`` every 20 ms and
follows ``split/*``. Each round SIGSTOPs one peer for 5 s (past the lease: the
others drop their links to it), SIGCONTs it, gives the peers 8 s to find each other
again, and then counts the pairs (sender → receiver) in which nothing arrived during
the last 2 s: a split that did not heal. Run once per gossip ``autoconnect_strategy``
for peers (zenoh's default ``always``: two peers dial each other; ``greater-zid``:
only one does). Prints one JSON line per strategy.

The split it looks for is zenoh's eclipse-zenoh/zenoh#2806 ("Mutual dialing +
one-sided lease expiry leaves a permanently split unicast session"), met once in
swarm's SIGSTOP test (1 of 13 runs beside 3 CPU hogs) as a lockstep run waiting for
ever on one robot's command: the stopped and resumed world and robot 3 never heard
each other again while both heard everyone else, and a put of the same odometry
through the router reached robot 3 at once. This bare layout has not split here
yet: 0 of 27 rounds with ``always`` (12 on an idle machine, 15 beside 3 CPU hogs),
0 of 27 with ``greater-zid``; swarm now runs ``greater-zid`` (ZenohOptions.config).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PEER = r"""
import json, sys, threading, time, zenoh
me, router, strategy, out = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4]
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("connect/endpoints", json.dumps([router]))
conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
conf.insert_json5("transport/link/tx/lease", "2000")
strategies = {"peer": {"to_router": "always", "to_peer": strategy}}
conf.insert_json5("scouting/gossip/autoconnect_strategy", json.dumps(strategies))
session = zenoh.open(conf)
heard = {}
def on(sample):
    heard[str(sample.key_expr).rsplit("/", 1)[1]] = time.time()
sub = session.declare_subscriber("split/*", on)
pub = session.declare_publisher(f"split/{me}")
k = 0
while True:
    pub.put(str(k).encode())
    k += 1
    if k % 25 == 0:
        Path = __import__("pathlib").Path
        tmp = Path(out + ".tmp")
        tmp.write_text(json.dumps(heard))
        tmp.replace(out)
    time.sleep(0.02)
"""

ROUTER = r"""
import json, sys, time, zenoh
conf = zenoh.Config()
conf.insert_json5("mode", '"router"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("listen/endpoints", json.dumps([sys.argv[1]]))
conf.insert_json5("transport/link/tx/lease", "2000")
session = zenoh.open(conf)
print("up", flush=True)
while True:
    time.sleep(1)
"""


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.1)
    return False


def heard_by(files: list[Path]) -> list[dict]:
    out = []
    for f in files:
        try:
            out.append(json.loads(f.read_text()))
        except (OSError, ValueError):
            out.append({})
    return out


def silent_pairs(files: list[Path], within: float = 2.0) -> list[tuple[int, int]]:
    """(sender, receiver) pairs with nothing heard in the last ``within`` s."""
    now, n = time.time(), len(files)
    views = heard_by(files)
    return [(a, b) for b in range(n) for a in range(n) if a != b and now - views[b].get(str(a), 0.0) > within]


def trial(peers: int, rounds: int, strategy: str) -> dict:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    where = Path(tempfile.mkdtemp(prefix="split-"))
    files = [where / f"peer{i}.json" for i in range(peers)]
    router = subprocess.Popen([sys.executable, "-c", ROUTER, endpoint], stdout=subprocess.PIPE, text=True)
    procs: list[subprocess.Popen] = []
    result = {"strategy": strategy, "peers": peers, "rounds": rounds, "splits": 0, "rounds_split": 0, "pairs": []}
    try:
        assert router.stdout is not None and router.stdout.readline().strip() == "up"
        procs = [
            subprocess.Popen([sys.executable, "-c", PEER, str(i), endpoint, strategy, str(f)])
            for i, f in enumerate(files)
        ]
        if not wait_for(lambda: not silent_pairs(files), 30):
            result["error"] = f"never all connected: {silent_pairs(files)}"
            return result
        for r in range(rounds):
            victim = procs[r % peers]
            os.kill(victim.pid, signal.SIGSTOP)
            time.sleep(5.0)  # the fault: stopped past the 2 s lease
            os.kill(victim.pid, signal.SIGCONT)
            healed = wait_for(lambda: not silent_pairs(files), 8.0)
            if not healed:
                pairs = silent_pairs(files)
                result["splits"] += len(pairs)
                result["rounds_split"] += 1
                result["pairs"].append({"round": r, "stopped": r % peers, "silent": pairs})
                # Restart the split peers so the next round starts whole.
                for i in sorted({x for pair in pairs for x in pair}):
                    procs[i].kill()
                    procs[i].wait()
                    files[i].unlink(missing_ok=True)
                    procs[i] = subprocess.Popen([sys.executable, "-c", PEER, str(i), endpoint, strategy, str(files[i])])
                if not wait_for(lambda: not silent_pairs(files), 30):
                    result["error"] = f"never whole again after round {r}"
                    return result
        return result
    finally:
        for p in [*procs, router]:
            p.kill()
            p.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--peers", type=int, default=6)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--strategy", nargs="+", default=["always", "greater-zid"])
    args = parser.parse_args()
    for strategy in args.strategy:
        print(json.dumps(trial(args.peers, args.rounds, strategy)), flush=True)


if __name__ == "__main__":
    main()
