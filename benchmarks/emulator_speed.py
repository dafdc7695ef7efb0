"""Benchmark: the emulator's lockstep ticks/s beside a bare Zenoh barrier, and real-time lateness.

    python benchmarks/emulator_speed.py                  # N = 5, 20, 50, both clocks
    python benchmarks/emulator_speed.py --robots 5 20 --seconds 20

For each N it measures, in the same run and the same topology (a router in the
launching process, every other process a peer that met the others there):

* the bare barrier: a world process puts a tick to N robot processes, each puts
  it back at once (no computation), and the world waits for all N;
* the same with the emulator's extra hop: each robot first puts the tick on its
  state key and waits for its two ring neighbours' before answering (the ceiling
  of any design where robots hear from neighbours, not from the world);
* lockstep: ``swarm up --clock lockstep`` (full controllers, collision avoidance,
  the coordinator), ticks/s measured from the world's environment messages;
* real time: ``swarm up --clock realtime`` at the 0.033 s step: the fraction of
  late ticks (a robot's command for the tick not in when the world integrated it)
  and the command latency (odometry out → command in, at the world) p50/p99.

Robots are packed ``--per-process`` to a process (default: ``swarm up``'s own rule, one each up to 20
robots, then shared by 20 processes), and the bare barrier packs them the same way. The swarm runs the
convoy policy trained briefly for N (the behaviors it picks at N ≥ 20 are mostly formations, whose
complete graphs make every robot hear every other: N² states a tick), or with ``--behavior NAME`` that
behavior alone in every state (``cyclic_pursuit``: two neighbours a robot, however large the team).
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from swarm.net.session import ZenohOptions, free_tcp_port

BLOCK = zenoh.CongestionControl.BLOCK  # and not express: as the emulator's publishers (swarm.net.session.Outbox)


MODE = "SWARM_BENCH_MODE"  # how the barrier's processes join: as swarm up's children would, for this N


def _client(endpoint: str) -> zenoh.Session:
    """A session like the emulator's children: a peer that met the others at the router (or, past
    ``emulator.mesh_robots``, a client of the router)."""
    return ZenohOptions(os.environ.get(MODE, "peer"), (endpoint,)).open()


# --- the bare barrier ---------------------------------------------------------------------


def echo(endpoint: str, ids: list[int], ns: str, n: int, exchange: bool) -> None:
    """Robot processes of the barrier: a tick in, the same tick out, nothing computed.

    With ``exchange``, each first puts the tick on its own state key and waits for
    the states of its two neighbours on a ring (the emulator's extra hop).
    """
    sessions = [_client(endpoint) for _ in ids]
    inbox: queue.SimpleQueue[tuple[str, int, bytes]] = queue.SimpleQueue()
    pubs, states, subs = {}, {}, []
    for s, i in zip(sessions, ids):
        pubs[i] = s.declare_publisher(f"{ns}/robot/{i}/cmd", congestion_control=BLOCK)
        states[i] = s.declare_publisher(f"{ns}/robot/{i}/state", congestion_control=BLOCK)
        subs.append(
            s.declare_subscriber(
                f"{ns}/robot/{i}/odom", lambda sample, i=i: inbox.put(("odom", i, sample.payload.to_bytes()))
            )
        )
        if exchange:
            for j in ((i - 1) % n, (i + 1) % n):
                subs.append(
                    s.declare_subscriber(
                        f"{ns}/robot/{j}/state", lambda sample, i=i: inbox.put(("state", i, sample.payload.to_bytes()))
                    )
                )
    tokens = [s.liveliness().declare_token(f"{ns}/alive/echo/{i}") for s, i in zip(sessions, ids)]
    heard: dict[tuple[int, bytes], int] = {}
    try:
        while True:
            kind, i, payload = inbox.get()
            if payload == b"stop":
                break
            if not exchange:
                pubs[i].put(payload)
                continue
            if kind == "odom":
                states[i].put(payload)
            count = heard.get((i, payload), 0) + (kind == "state")
            heard[(i, payload)] = count
            if count == 2:
                del heard[(i, payload)]
                pubs[i].put(payload)
    finally:
        del tokens
        for s in sessions:
            s.close()


def barrier_world(endpoint: str, n: int, ns: str, seconds: float) -> None:
    """The world of the barrier: prints ticks/s over ``seconds``."""
    with _client(endpoint) as s:
        pubs = [s.declare_publisher(f"{ns}/robot/{i}/odom", congestion_control=BLOCK) for i in range(n)]
        inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
        sub = s.declare_subscriber(
            f"{ns}/robot/*/cmd", lambda sample: inbox.put((str(sample.key_expr), sample.payload.to_bytes()))
        )
        deadline = time.monotonic() + 60
        while len(list(s.liveliness().get(f"{ns}/alive/echo/*", timeout=1.0))) < n:
            if time.monotonic() > deadline:
                raise SystemExit("echo processes did not appear")
            time.sleep(0.05)
        ticks, start = 0, time.monotonic()
        while time.monotonic() - start < seconds:
            payload = ticks.to_bytes(8, "little")
            for p in pubs:
                p.put(payload)
            answered: set[str] = set()
            while len(answered) < n:
                try:
                    key, got = inbox.get(timeout=0.5)
                except queue.Empty:  # a subscription not yet in place when the tick went out: again
                    for p in pubs:
                        p.put(payload)
                    continue
                if got == payload:
                    answered.add(key)
            ticks += 1
        rate = ticks / (time.monotonic() - start)
        for p in pubs:
            p.put(b"stop")
        sub.undeclare()
        print(json.dumps({"ticks_per_s": rate}))


def _groups(n: int, per: int) -> list[list[int]]:
    return [list(range(a, min(a + per, n))) for a in range(0, n, per)]


def bare_barrier(n: int, per: int, seconds: float, mode: str, exchange: bool = False) -> float:
    endpoint, ns = f"tcp/127.0.0.1:{free_tcp_port()}", f"bench{os.getpid()}"
    me = [sys.executable, __file__]
    env = {**os.environ, MODE: mode}
    with ZenohOptions("router", (), (endpoint,)).open():
        echoes = [
            subprocess.Popen([*me, "echo", endpoint, ns, ",".join(map(str, g)), str(n), str(int(exchange))], env=env)
            for g in _groups(n, per)
        ]
        try:
            out = subprocess.run(
                [*me, "barrier-world", endpoint, ns, str(n), str(seconds)],
                capture_output=True,
                text=True,
                timeout=seconds + 120,
                env=env,
            )
        finally:
            for p in echoes:
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
    if out.returncode != 0:
        raise SystemExit(out.stderr)
    return json.loads(out.stdout.strip().splitlines()[-1])["ticks_per_s"]


# --- the emulator -------------------------------------------------------------------------------


def emulator(n: int, per: int, clock: str, seconds: float, policy: Path) -> dict:
    """Run ``swarm up`` for about ``seconds`` and measure what its world publishes."""
    endpoint, ns = f"tcp/127.0.0.1:{free_tcp_port()}", f"bench{os.getpid()}{clock}"
    argv = [
        sys.executable,
        "-P",
        "-m",
        "swarm",
        "up",
        "--mission",
        "convoy",
        "--policy",
        str(policy),
        "--clock",
        clock,
        "--namespace",
        ns,
        "--listen",
        endpoint,
        "--robots-per-process",
        str(per),
        "--json",
    ]
    launched = time.monotonic()
    up = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    arrivals: list[tuple[float, dict]] = []
    lock = threading.Lock()
    try:
        time.sleep(1.0)
        with _client(endpoint) as s:
            import msgpack

            def take(sample) -> None:
                msg = msgpack.unpackb(sample.payload.to_bytes())
                with lock:
                    arrivals.append((time.monotonic(), msg))

            sub = s.declare_subscriber(f"{ns}/world/env", take)
            deadline = time.monotonic() + 120
            while not arrivals and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(seconds)
            sub.undeclare()
    finally:
        up.send_signal(2)
        try:
            up.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            up.kill()
            up.communicate()
    with lock:
        got = list(arrivals)
    if not got:
        return {"ticks_per_s": 0.0, "ticks": 0, "start_s": float("nan")}
    start = got[0][0] - launched  # swarm up started → the world's first tick (the policy is given: no training)
    skip = len(got) // 10  # the first ticks include the processes warming up
    window = got[skip:]
    if len(window) < 2 or window[-1][0] <= window[0][0]:  # it did not tick (or once) in the window
        return {"ticks_per_s": 0.0, "ticks": len(window), "start_s": start, "late_fraction": float("nan")}
    (t0, m0), (t1, m1) = window[0], window[-1]
    result = {"ticks_per_s": (m1["tick"] - m0["tick"]) / (t1 - t0), "ticks": m1["tick"] - m0["tick"], "start_s": start}
    if clock == "realtime":
        result["late_fraction"] = (m1["late"] - m0["late"]) / max(m1["tick"] - m0["tick"], 1)
        ages = np.concatenate([np.asarray(m["ages"]) for _, m in window if "ages" in m])
        ages = ages[ages > 0]
        if not ages.size:
            return result
        result["age_p50_ms"] = float(np.percentile(ages, 50) * 1e3)
        result["age_p99_ms"] = float(np.percentile(ages, 99) * 1e3)
    return result


def one_behavior(model, name: str):
    """A policy that runs behavior ``name`` in every state (a policy file holds a Q-table: one whose greedy column is
    that behavior's, at the paper's switching rule), tuning from parameters drawn once."""
    import numpy as np

    from swarm.policies import ParameterStore, TrainedPolicy, columns

    scales = model.learning.switch_scales
    q = np.zeros((model.mission.n_states, columns(model.library, model.learning)))
    q[:, model.library.index(name) * len(scales)] = 1.0
    store = ParameterStore.uniform(model.library, np.random.default_rng(0))
    return TrainedPolicy(q, store, model.library, scales)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[5, 20, 50, 100])
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--per-process", type=int, default=None)
    parser.add_argument("--clocks", nargs="+", default=["lockstep", "realtime"])
    parser.add_argument("--behavior", default=None, help="run this behavior alone in every state")
    args = parser.parse_args()
    from swarm import config, policy_file
    from swarm.launcher.up import robots_per_process
    from swarm.model import Model
    from swarm.policy_file import PolicyFile
    from swarm.training import train

    print(
        f"{'N':>3} {'per':>3} {'bare ticks/s':>12} {'bare+exchange':>13} {'lockstep':>9} {'÷ exch':>6} "
        f"{'late %':>7} {'p50 ms':>7} {'p99 ms':>7}"
    )
    with tempfile.TemporaryDirectory() as work:
        for n in args.robots:
            model = Model.from_config(config.load("convoy", robots=n))
            policy = one_behavior(model, args.behavior) if args.behavior else train(model, episodes=50, seed=0)[0]
            path = Path(work) / f"convoy{n}.json"
            policy_file.save(path, PolicyFile("convoy", model.table, policy, 0, 50), model)
            per = args.per_process or robots_per_process(n, model.table["emulator"])
            mode = "client" if n > model.table["emulator"]["mesh_robots"] else "peer"
            bare = bare_barrier(n, per, args.seconds, mode)
            exchange = bare_barrier(n, per, args.seconds, mode, exchange=True)
            row = {"robots": n, "per_process": per, "mode": mode, "behavior": args.behavior}
            row |= {"bare": bare, "bare_exchange": exchange}
            if "lockstep" in args.clocks:
                row["lockstep"] = emulator(n, per, "lockstep", args.seconds, path)
            if "realtime" in args.clocks:
                row["realtime"] = emulator(n, per, "realtime", args.seconds, path)
            lock = row.get("lockstep", {}).get("ticks_per_s", float("nan"))
            rt = row.get("realtime", {})
            print(
                f"{n:>3} {per:>3} {bare:>12.0f} {exchange:>13.0f} {lock:>9.0f} {lock / exchange:>6.2f} "
                f"{100 * rt.get('late_fraction', float('nan')):>7.2f} {rt.get('age_p50_ms', float('nan')):>7.2f} "
                f"{rt.get('age_p99_ms', float('nan')):>7.2f}",
                flush=True,
            )
            print(json.dumps(row), file=sys.stderr)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "echo":
        echo(sys.argv[2], [int(i) for i in sys.argv[4].split(",")], sys.argv[3], int(sys.argv[5]), sys.argv[6] == "1")
    elif len(sys.argv) > 1 and sys.argv[1] == "barrier-world":
        barrier_world(sys.argv[2], int(sys.argv[4]), sys.argv[3], float(sys.argv[5]))
    else:
        main()
