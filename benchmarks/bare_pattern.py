"""Benchmark: the emulator's lockstep message pattern with nothing of swarm in it (issue 29's bare program).

    python benchmarks/bare_pattern.py [--robots 5] [--neighbours 4] [--seconds 8] [--relay] [--forward] [--inline]

The same layout as ``swarm up --clock lockstep`` with one robot a process: a router in
this process, and as peers that met there a world, a coordinator and one process per
robot. Each tick carries the emulator's messages, msgpack maps of about their sizes:

* the world puts each robot's odometry (``robot/<i>/odom``), waits for every robot's
  command, then puts the environment (``env``);
* the coordinator, once it has a tick's environment and every command, puts the next
  tick's parameters (``params``) — heard by the robots, or with ``--relay`` by the world,
  which carries them in the next odometry (a design with a message less a robot-tick);
* a robot puts its state (``robot/<i>/state``) when its odometry comes, and its command
  (``robot/<i>/cmd``, heard by the world and the coordinator) once it has the tick's
  odometry, parameters and its ``--neighbours`` neighbours' states (the next ones on a
  ring: 4 of 5 is a formation's complete graph);
* with ``--forward`` the coordinator hears no command: the world carries the tick's
  energy shares in the environment (a design with N messages less a tick at the
  coordinator).

Every process receives as the emulator's do: zenoh calls back on its own thread
(``handlers.Callback(..., indirect=False)``), which only copies the payload and
queues it; one Python thread takes the queue, decodes and acts. Nothing is computed.
With ``--inline`` a robot acts in zenoh's callback itself, under a lock (no hand-off
to a Python thread; its own state is not delivered back to it).

Prints one JSON line: ticks/s, and the CPU (user + system, all threads, psutil) of the
robot processes per robot-tick, of the world and the coordinator per tick, over the
window after a warm-up.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import queue
import subprocess
import sys
import threading
import time

import msgpack
import psutil
import zenoh

BLOCK = zenoh.CongestionControl.BLOCK
WARMUP = 1.0  # s before the measured window
RELAY = os.environ.get("BARE_RELAY") == "1"  # --relay: the world carries the parameters in the odometry
FORWARD = os.environ.get("BARE_FORWARD") == "1"  # --forward: the world carries the shares in the environment
INLINE = os.environ.get("BARE_INLINE") == "1"  # --inline: a robot acts in zenoh's callback, no Python thread
KEEP = os.environ.get("BARE_KEEP_THREAD_STATE", "1") == "1"  # 0: zenoh-python's default GIL hand-off per message


def _session(endpoint: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


KEPT: set[int] = set()


def _inbox(session: zenoh.Session, keys: list[str]) -> tuple[queue.SimpleQueue, list]:
    """Subscriptions whose zenoh-thread callbacks only queue (key, payload). Each zenoh thread keeps its Python
    thread state (one PyGILState_Ensure never released: see swarm.net.session.keep_thread_state), as the emulator's
    do — the best use of the library this program knows, so that it is a floor."""
    box: queue.SimpleQueue = queue.SimpleQueue()
    return box, _subscribe(session, keys, lambda key, payload: box.put((key, payload)))


def _subscribe(session: zenoh.Session, keys: list[str], act, origin=zenoh.Locality.ANY) -> list:
    """Subscriptions that call ``act(key, payload)`` on zenoh's own thread (which keeps its Python thread state)."""

    def arrived(sample: zenoh.Sample) -> None:
        if KEEP and threading.get_ident() not in KEPT:
            KEPT.add(threading.get_ident())
            ctypes.pythonapi.PyGILState_Ensure()
        act(str(sample.key_expr), sample.payload.to_bytes())

    callback = zenoh.handlers.Callback(arrived, indirect=False)
    return [session.declare_subscriber(k, callback, allowed_origin=origin) for k in keys]


def robot(endpoint: str, ns: str, i: int, n: int, neighbours: int) -> None:
    session = _session(endpoint)
    reads = {(i + k) % n for k in range(1, neighbours + 1)}
    heard_keys = [f"{ns}/robot/{i}/odom", f"{ns}/robot/*/state", f"{ns}/stop"] + ([] if RELAY else [f"{ns}/params"])
    state = session.declare_publisher(f"{ns}/robot/{i}/state", congestion_control=BLOCK)
    cmd = session.declare_publisher(f"{ns}/robot/{i}/cmd", congestion_control=BLOCK)
    odom_tick = -1
    params: set[int] = set()
    heard: dict[int, set[int]] = {}
    done = -1
    stopped, lock = threading.Event(), threading.Lock()

    def handle(key: str, payload: bytes) -> None:
        nonlocal odom_tick, heard, done
        if key.endswith("/stop"):
            stopped.set()
            return
        msg = msgpack.unpackb(payload)
        k = msg["tick"]
        if key.endswith("/odom"):
            odom_tick = k
            if RELAY:
                params.add(k)
            state.put(msgpack.packb({"tick": k, "epoch": 0, "robot": i, "point": msg["pose"][:2], "pose": msg["pose"]}))
        elif key.endswith("/params"):
            params.add(k)
        elif msg["robot"] in reads:
            heard.setdefault(k, set()).add(msg["robot"])
        if odom_tick > done and odom_tick in params and heard.get(odom_tick, set()) >= reads:
            k = odom_tick
            cmd.put(msgpack.packb({"tick": k, "epoch": 0, "robot": i, "v": 0.1, "omega": 0.0, "share": 0.5}))
            done = k
            params.discard(k)
            heard = {t: r for t, r in heard.items() if t > k}

    if INLINE:  # (its own state, put inside the callback, is not delivered back into it: the lock is held)

        def inline(key: str, payload: bytes) -> None:
            with lock:
                handle(key, payload)

        subs = _subscribe(session, heard_keys, inline, zenoh.Locality.REMOTE)
    else:
        box, subs = _inbox(session, heard_keys)
    token = session.liveliness().declare_token(f"{ns}/alive/robot/{i}")
    while not stopped.is_set():
        if INLINE:
            stopped.wait()
        else:
            handle(*box.get())
    del token, subs
    session.close()


def world(endpoint: str, ns: str, n: int, seconds: float) -> None:
    session = _session(endpoint)
    box, subs = _inbox(session, [f"{ns}/robot/*/cmd"] + ([f"{ns}/params"] if RELAY else []))
    relayed: dict[int, dict] = {}
    odoms = [session.declare_publisher(f"{ns}/robot/{i}/odom", congestion_control=BLOCK) for i in range(n)]
    env = session.declare_publisher(f"{ns}/env", congestion_control=BLOCK)
    while len(list(session.liveliness().get(f"{ns}/alive/**", timeout=1.0))) < n + 1:
        time.sleep(0.05)
    me = psutil.Process()
    tick, start, window = 0, time.monotonic(), None
    poses = [[0.1 * i, 0.2, 0.0] for i in range(n)]
    shares = [0.0] * n
    while time.monotonic() - start < WARMUP + seconds:
        if window is None and time.monotonic() - start >= WARMUP:
            window = (tick, time.monotonic(), me.cpu_times())
        while RELAY and tick not in relayed:  # the coordinator's parameters for the tick, to carry
            key, payload = box.get()
            if key.endswith("/params"):
                msg = msgpack.unpackb(payload)
                relayed[msg["tick"]] = msg
        carried = relayed.pop(tick, None)
        for i, pub in enumerate(odoms):
            odom = {"tick": tick, "robot": i, "pose": poses[i], "ids": [], "centres": [], "lag": 0}
            pub.put(msgpack.packb(odom if carried is None else {**odom, "params": carried}))
        answered: set[int] = set()
        while len(answered) < n:
            try:
                _, payload = box.get(timeout=0.5)
            except queue.Empty:  # (a subscription not yet in place at the start: again)
                for i, pub in enumerate(odoms):
                    odom = {"tick": tick, "robot": i, "pose": poses[i], "ids": [], "centres": [], "lag": 0}
                    pub.put(msgpack.packb(odom if carried is None else {**odom, "params": carried}))
                continue
            msg = msgpack.unpackb(payload)
            if "theta" in msg:  # parameters for a later tick
                relayed[msg["tick"]] = msg
                continue
            if msg["tick"] == tick:
                answered.add(msg["robot"])
                shares[msg["robot"]] = msg["share"]
        carry = {"shares": shares} if FORWARD else {}
        env.put(msgpack.packb({"tick": tick, "episode": 0, "step": tick, "poses": poses, "ended": False, **carry}))
        tick += 1
    assert window is not None
    ticks, began, cpu = tick - window[0], window[1], window[2]
    now = me.cpu_times()
    print(
        json.dumps(
            {
                "ticks": ticks,
                "seconds": time.monotonic() - began,
                "world_cpu": now.user + now.system - cpu.user - cpu.system,
            }
        ),
        flush=True,
    )
    session.put(f"{ns}/stop", b"stop")
    del subs
    session.close()


def coordinator(endpoint: str, ns: str, n: int) -> None:
    session = _session(endpoint)
    box, subs = _inbox(session, [f"{ns}/env", f"{ns}/stop"] + ([] if FORWARD else [f"{ns}/robot/*/cmd"]))
    params = session.declare_publisher(f"{ns}/params", congestion_control=BLOCK)
    token = session.liveliness().declare_token(f"{ns}/alive/coordinator")
    envs: set[int] = set()
    cmds: dict[int, set[int]] = {}
    tick = 0
    params.put(msgpack.packb({"tick": 0, "epoch": 0, "theta": 0.4, "phi": [0.0, 0.0]}))
    while True:
        try:
            key, payload = box.get(timeout=0.5)
        except queue.Empty:  # (a subscription not yet in place at the start: again)
            params.put(msgpack.packb({"tick": tick, "epoch": 0, "theta": 0.4, "phi": [0.0, 0.0]}))
            continue
        if key.endswith("/stop"):
            break
        msg = msgpack.unpackb(payload)
        if key.endswith("/env"):
            envs.add(msg["tick"])
        else:
            cmds.setdefault(msg["tick"], set()).add(msg["robot"])
        while tick in envs and (FORWARD or len(cmds.get(tick, ())) == n):
            envs.discard(tick)
            cmds.pop(tick, None)
            tick += 1
            params.put(msgpack.packb({"tick": tick, "epoch": 0, "theta": 0.4, "phi": [0.0, 0.0]}))
    del token, subs
    session.close()


def measure(n: int, neighbours: int, seconds: float) -> dict:
    port = _free_port()
    endpoint, ns = f"tcp/127.0.0.1:{port}", f"bare{os.getpid()}"
    config = zenoh.Config()
    config.insert_json5("mode", '"router"')
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    me = [sys.executable, __file__]
    with zenoh.open(config):
        robots = [subprocess.Popen([*me, "robot", endpoint, ns, str(i), str(n), str(neighbours)]) for i in range(n)]
        coord = subprocess.Popen([*me, "coordinator", endpoint, ns, str(n)])
        watched = [psutil.Process(p.pid) for p in robots]
        coord_ps = psutil.Process(coord.pid)
        w = subprocess.Popen([*me, "world", endpoint, ns, str(n), str(seconds)], stdout=subprocess.PIPE, text=True)
        time.sleep(WARMUP)  # (the world's own warm-up runs meanwhile; its window is what counts)
        before = [sum(q.cpu_times()[:2]) for q in watched], sum(coord_ps.cpu_times()[:2])
        out, _ = w.communicate(timeout=seconds + 120)
        after = [sum(q.cpu_times()[:2]) for q in watched], sum(coord_ps.cpu_times()[:2])
        for p in [*robots, coord]:
            p.wait(timeout=30)
    got = json.loads(out.strip().splitlines()[-1])
    ticks = got["ticks"]
    robot_cpu = sum(a - b for a, b in zip(after[0], before[0]))
    return {
        "robots": n,
        "neighbours": neighbours,
        "ticks_per_s": round(ticks / got["seconds"], 1),
        "robot_ms_per_robot_tick": round(1e3 * robot_cpu / (ticks * n), 3),
        "world_ms_per_tick": round(1e3 * got["world_cpu"] / ticks, 3),
        "coordinator_ms_per_tick": round(1e3 * (after[1] - before[1]) / ticks, 3),
    }


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] in ("robot", "world", "coordinator"):
        role, endpoint, ns, *rest = sys.argv[1:]
        if role == "robot":
            robot(endpoint, ns, int(rest[0]), int(rest[1]), int(rest[2]))
        elif role == "world":
            world(endpoint, ns, int(rest[0]), float(rest[1]))
        else:
            coordinator(endpoint, ns, int(rest[0]))
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[5])
    parser.add_argument("--neighbours", type=int, default=None, help="states a robot reads (default: all the others)")
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--relay", action="store_true", help="the world carries the parameters in the odometry")
    parser.add_argument("--forward", action="store_true", help="the world carries the shares in the environment")
    parser.add_argument("--inline", action="store_true", help="a robot acts in zenoh's callback, no Python thread")
    args = parser.parse_args()
    for flag in ("relay", "forward", "inline"):  # (for the processes it starts)
        os.environ[f"BARE_{flag.upper()}"] = "1" if getattr(args, flag) else "0"
    for n in args.robots:
        got = measure(n, n - 1 if args.neighbours is None else args.neighbours, args.seconds)
        design = {"relay": args.relay, "forward": args.forward, "inline": args.inline}
        print(json.dumps({**got, **design, "kept_thread_state": KEEP}), flush=True)


if __name__ == "__main__":
    main()
