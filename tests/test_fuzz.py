"""Fuzzing (issue 4): 10,000 random and malformed payloads on every key of a running swarm.

No process dies, the mission completes, the episode is still the engine's tick
for tick, and every payload is counted once by every process that listens on its
key. The swarm runs one behavior only (cyclic pursuit: each robot's states key
then has exactly two listeners, the robots before and after it on the cycle), so
the count is exact on the states keys too.
"""

from __future__ import annotations

import math
import threading
import time

import msgpack
import numpy as np
import pytest
import zenoh

from conftest import Children, assert_the_engines_episode, engine_episode, last_json, leftovers, lockstep_box, namespace
from swarm import policy_file, wire
from swarm.net.session import Keys, ZenohOptions, free_tcp_port

pytestmark = pytest.mark.process

N = 5
PAYLOADS = 10_000
QUERIES = 300
ODD_VALUES = [math.nan, math.inf, -math.inf, "text", None, [], {}, -1, True, [[1.0, 2.0]], b"\x00", 1e308 * 10]


def well_formed(kind: str, rng: np.random.Generator, robot: int) -> dict:
    """A message of ``kind`` that would pass the checks (the fuzz starts from it and breaks it)."""
    pose = [float(v) for v in rng.normal(size=3)]
    cmd = lambda robot: dict(  # noqa: E731
        tick=3, epoch=0, robot=robot, linear=0.1, angular=0.0, share=0.5, rejected=0, horizon=0, sights=[]
    )
    fields = {
        "odom": dict(tick=3, robot=robot, pose=pose, ids=[1], centres=[[0.1, 0.2]], lag=0, sights=[]),
        "state": dict(tick=3, epoch=0, robot=robot, point=[0.1, 0.2], pose=pose),  # (an item of a states batch)
        "states": dict(items=[wire.encode("state", tick=3, epoch=0, robot=robot, point=[0.1, 0.2], pose=pose)]),
        "cmd": cmd(robot),
        "behavior": dict(
            tick=3,
            epoch=0,
            behavior="cyclic_pursuit",
            theta=0.3,
            phi=[0.0, 0.0],
            cyclic=True,
            adjacency=[[0.0] * N] * N,
            lengths2=[[1.0] * N] * N,
            leader_gain=[0.0] * N,
            centroid_gain=[0.0] * N,
            prev=list(range(N)),
            next=list(range(N)),
            members=list(range(N)),
        ),
        "params": dict(tick=3, epoch=0, theta=0.3, phi=[0.0, 0.0]),
        "cmds": dict(items=[wire.encode("cmd", **cmd(robot)), wire.encode("cmd", **cmd(robot + 1))]),
        "env": dict(
            tick=3,
            episode=0,
            step=3,
            mission="box",
            point=[0.0, 0.0],
            poses=[pose] * N,
            ended=False,
            reached=False,
            collisions=0,
            contacts=0,
            min_separation=1.0,
            late=0,
            rejected=0,
            ages=[0.0] * N,
            paused=0.0,
        ),
        "status": dict(
            tick=3,
            episode=0,
            behavior="cyclic_pursuit",
            epoch=0,
            theta=0.3,
            phi=[0.0, 0.0],
            energy=1.0,
            threshold=0.1,
            shares=[0.0] * N,
            q=[],
            episodes=[],
            switches=[],
            rejected={},
            done=False,
            alive={},
            lost=[],
            waiting=[],
            team=list(range(N)),
            overrides=[],
        ),
        "stop": dict(tick=0, reason="fuzz"),
        "override": dict(tick=3, robot=robot, mode="guided", armed=True, velocity=[0.1, 0.0]),
        "vehicle": dict(tick=0, robot=robot, pose=pose),
    }[kind]
    return {"v": wire.SCHEMA_VERSION, "k": kind, **fields}


def broken(kind: str, rng: np.random.Generator, robot: int) -> bytes:
    """One random bad payload for a key of ``kind``: random bytes, a cut or mutated message, a wrong shape."""
    how = rng.integers(9)
    msg = well_formed(kind, rng, robot)
    if kind in wire.BATCHES and rng.random() < 0.5:  # a batch with one bad item in it: all of it is refused
        msg["items"][-1] = broken(wire.BATCHES[kind], rng, robot)
        return msgpack.packb(msg)
    if how == 0:
        return rng.bytes(int(rng.integers(0, 300)))
    if how == 1:
        packed = msgpack.packb(msg)
        return packed[: int(rng.integers(0, len(packed)))]
    if how == 2:
        return msgpack.packb([msg, 1] if rng.random() < 0.5 else str(msg))
    if how == 3:  # oversized: a few only, each is 64 kB on the wire
        return rng.bytes(wire.MAX_PAYLOAD + 1 if rng.random() < 0.05 else int(rng.integers(1, 40)))
    name = str(rng.choice([k for k in msg if k not in ("v", "k")]))
    if how == 4:
        del msg[name]
    elif how == 5:
        msg[name] = ODD_VALUES[int(rng.integers(len(ODD_VALUES)))]
    elif how == 6:
        msg["v" if rng.random() < 0.5 else "k"] = int(rng.integers(2, 99))
    elif how == 7 and isinstance(msg[name], list):
        msg[name] = msg[name] + msg[name][:1] if rng.random() < 0.5 else msg[name][:-1]
    elif "robot" in msg:
        msg["robot"] = int(rng.choice([N, N + 7, -2]))
    else:
        msg[name] = [msg[name]] * 3
    return msgpack.packb(msg, default=repr)


def fuzz(keys: Keys, rng: np.random.Generator) -> list[tuple[str, str, bytes]]:
    """``PAYLOADS`` bad payloads, each checked to be refused by the stateless checks: (key, kind, payload)."""
    targets = [
        (keys.robot(i, part), part, i) for i in range(N) for part in ("odom", "states", "cmd", "override", "vehicle")
    ]
    targets += [(keys.batch("cmds", [i, i + 1]), "cmds", i) for i in range(N - 1)]
    targets += [
        (keys.robot(N + 2, "cmd"), "cmd", N + 2),
        (keys.behavior, "behavior", 0),
        (keys.params, "params", 0),
        (keys.env, "env", 0),
        (keys.status, "status", 0),
        (keys.stop, "stop", 0),
    ]
    context = wire.Context(N)
    out = []
    while len(out) < PAYLOADS:
        key, kind, robot = targets[int(rng.integers(len(targets)))]
        payload = broken(kind, rng, robot)
        try:
            wire.decode(kind, payload, context)
        except wire.Rejected:
            out.append((key, kind, payload))
    return out


# Who listens on each kind of key in `swarm up --record` with a robot a process: the world and the coordinator
# hear commands; a robot its odometry; the robots that read a robot (its two neighbours on the cycle) its states;
# every robot behaviors and parameters; the coordinator and the recording launcher the environment; the launcher
# the status; all eight participants the stop key; a robot and the coordinator its operator's overrides; the world
# the vehicles' poses.
LISTENERS = {
    "odom": 1,
    "states": 2,
    "cmd": 2,
    "cmds": 2,
    "behavior": N,
    "params": N,
    "env": 2,
    "status": 1,
    "stop": N + 3,
    "override": 2,
    "vehicle": 1,
}


# An episode the cyclic pursuit runs as one interval (592 ticks): its ring, and so who listens to whose state,
# is built once. (Seed 9's was, until a trained policy drew each episode's place: now its ring runs to the dwell
# limit and is chosen again.)
SEED = 17


@pytest.fixture
def cyclic_only(policies, tmp_path):
    """The box policy, told to choose cyclic pursuit in every state."""
    loaded, model = policy_file.load(policies["box"])
    m = model.library.names.index("cyclic_pursuit")
    loaded.policy.q[:, m] = loaded.policy.q.max() + 10.0
    path = tmp_path / "cyclic.json"
    policy_file.save(path, loaded, model)
    return path


def test_ten_thousand_bad_payloads_on_every_key_are_counted_and_change_nothing(cyclic_only, tmp_path):
    ns, port = namespace(), free_tcp_port()
    endpoint, keys = f"tcp/127.0.0.1:{port}", Keys(ns)
    record = tmp_path / "ticks.jsonl"
    payloads = fuzz(keys, np.random.default_rng(2026))
    with Children() as children:
        proc = children.start(
            lockstep_box(ns, cyclic_only, SEED, "--listen", endpoint, "--json", "--record", str(record))
        )
        with ZenohOptions("client", (endpoint,)).open(wait=30) as session:
            ticks: list[int] = []
            rings: set[tuple] = set()
            started = threading.Event()

            def real(kind: str, sample) -> dict | None:  # our own session hears the fuzz too
                try:
                    return wire.decode(kind, sample.payload.to_bytes(), wire.Context(N))
                except wire.Rejected:
                    return None

            def on_env(sample) -> None:
                if (msg := real("env", sample)) is not None:
                    ticks.append(msg["tick"])
                    if ticks[-1] >= 5:
                        started.set()

            def on_behavior(sample) -> None:
                if (msg := real("behavior", sample)) is not None:
                    rings.add((tuple(msg["prev"]), tuple(msg["next"])))

            subs = [
                session.declare_subscriber(keys.env, on_env),
                session.declare_subscriber(keys.behavior, on_behavior),
            ]
            assert started.wait(60), "the swarm never started ticking"
            for a in range(0, len(payloads), 500):
                for key, _, payload in payloads[a : a + 500]:
                    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
                for q in range(QUERIES * 500 // PAYLOADS):  # queries with garbage in them, to every queryable
                    key = [keys.run, keys.behavior, keys.robot(q % N, "state")][q % 3]
                    session.get(key, lambda reply: None, payload=payloads[a + q][2], timeout=2.0)
                time.sleep(0.02)  # the sender's pace: bursts of 500 over the run's ticks, not a wait
            fuzzed_until = ticks[-1]
            # Keep the session open until the run is over: closing it may drop puts still queued.
            out, err = proc.communicate(timeout=600)
            for sub in subs:
                sub.undeclare()
    assert proc.returncode == 0, err
    assert ticks[-1] - fuzzed_until > 50, "the episode ended before the robots could report what they dropped"
    assert len(rings) == 1, f"the cycle changed order ({len(rings)} orders): the state keys' listeners moved"
    summary = last_json(out)
    assert summary["episodes"] == 1 and summary["successes"] == 1
    assert summary["rejected_messages"] == sum(LISTENERS[kind] for _, kind, _ in payloads)
    assert_the_engines_episode(record, cyclic_only, SEED)
    assert leftovers(ns) == []


def hostile(keys: Keys, env: dict, behavior: dict) -> list[tuple[str, bytes, int]]:
    """Well-formed messages that did harm (issue 28's table), made from the running tick's `env` and the running
    `behavior` as a stranger on the router sees them: (key, payload, how many processes drop it)."""
    t, epoch = env["tick"], behavior["epoch"]
    bare = lambda msg: {k: v for k, v in msg.items() if k not in ("v", "k")}  # noqa: E731
    env, behavior = bare(env), bare(behavior)
    cmd = dict(tick=t, epoch=epoch, robot=1, linear=0.0, angular=0.0, share=1e9, rejected=0, horizon=0, sights=[])
    state = dict(tick=t + 1000, epoch=epoch, robot=1, point=[0.0, 0.0], pose=[0.0, 0.0, 0.0])
    odom = dict(tick=t + 1000, robot=0, pose=[0.0, 0.0, 0.0], ids=[], centres=[], lag=0, sights=[])
    out = [  # an env stream that ends episodes (the coordinator), far-future ticks and epochs (robots)
        (keys.env, wire.encode("env", **(env | {"tick": k, "ended": True, "reached": True})), 1)
        for k in range(t + 30, t + 3001, 5)
    ]
    out += [
        # dropped by the robots that read robot 1: its two neighbours on the cycle
        (keys.batch("states", [1]), wire.batch("states", [wire.encode("state", **state)]), 2),
        (keys.robot(0, "odom"), wire.encode("odom", **odom), 1),
        (keys.params, wire.encode("params", tick=t + 1000, epoch=epoch, theta=0.9, phi=[0.0, 0.0]), N),
        (keys.behavior, wire.encode("behavior", **(behavior | {"epoch": epoch + 1000})), N),
        (keys.robot(1, "cmd"), wire.encode("cmd", **(cmd | {"rejected": 2**63})), 2),  # killed the coordinator
        (keys.robot(1, "cmd").replace("/1/", "/²/"), wire.encode("cmd", **cmd), 2),  # a launcher traceback
    ]
    out += [(keys.robot(1, "cmd"), wire.encode("cmd", **(cmd | {"tick": t + 10_000 + k})), 2) for k in range(2000)]
    return out


def test_a_stream_of_every_hostile_well_formed_kind_changes_nothing(cyclic_only):
    """One lockstep run under every well-formed hostile kind of issue 28 at once (a far-future env stream that ends
    episodes, far-future state, odometry, parameters and behavior, a 2**63 count, a key in other digits, 2000
    far-future commands, a status saying done): rc 0, the episode's return the engine's to the last bit, and each
    payload counted by every process that hears it."""
    ns, port = namespace(), free_tcp_port()
    endpoint, keys = f"tcp/127.0.0.1:{port}", Keys(ns)
    with Children() as children:
        proc = children.start(lockstep_box(ns, cyclic_only, SEED, "--listen", endpoint, "--json"))
        with ZenohOptions("client", (endpoint,)).open(wait=30) as session:
            latest: dict[str, dict] = {}
            ready = threading.Event()

            def keep(kind: str):
                def on(sample) -> None:
                    msg = msgpack.unpackb(sample.payload.to_bytes())
                    if kind not in latest or msg["tick"] >= latest[kind]["tick"]:
                        latest[kind] = msg
                    if "env" in latest and "behavior" in latest and "status" in latest and latest["env"]["tick"] >= 20:
                        ready.set()

                return on

            subs = [
                session.declare_subscriber(getattr(keys, kind), keep(kind)) for kind in ("env", "behavior", "status")
            ]
            assert ready.wait(60), "the swarm never started ticking"
            for sub in subs:
                sub.undeclare()
            payloads = hostile(keys, latest["env"], latest["behavior"])
            status = {k: v for k, v in latest["status"].items() if k not in ("v", "k")} | {"done": True}
            session.put(keys.status, wire.encode("status", **status))  # it stopped the run: rc 1
            for key, payload, _ in payloads:
                session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            out, err = proc.communicate(timeout=600)  # the session stays open: its puts all go out
    assert proc.returncode == 0, err
    summary = last_json(out)
    _, engine_return = engine_episode(cyclic_only, SEED)
    assert summary["episodes"] == 1 and summary["returns"] == [engine_return]
    assert summary["rejected_messages"] == sum(listeners for _, _, listeners in payloads)
    assert leftovers(ns) == []
