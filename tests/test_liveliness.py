"""Liveliness (issue 4, first part): a killed robot is seen gone at once, a hung one after the lease.

The coordinator follows every process's liveliness token and publishes who is
up, and whose token dropped when, in its status. Robots are real processes of a
real swarm; the test kills one with SIGKILL and stops another with SIGSTOP. The lease is long here (10 s), so the
two ways of going are told apart without timing anything closely on a busy machine: a killed robot is gone well
before its lease could have run out (its token dropped), a hung one not before the lease's half has passed.
"""

from __future__ import annotations

import signal
import threading
import time

import msgpack
import pytest

from conftest import SWARM, Children, SwarmWatch, leftovers, namespace, stop_swarm, until
from swarm.net.session import Keys, ZenohOptions, free_tcp_port

pytestmark = pytest.mark.process

LEASE = 2.0  # s, the default of --lease
LONG_LEASE = 10.0  # s: long enough that a token's drop and a lease's end cannot be taken for each other


def _lost_at(status: dict, robot: int) -> float:
    return max(e["at"] for e in status["lost"] if e["role"] == "agent" and e["id"] == str(robot))


def test_a_killed_robot_is_seen_gone_at_once_and_a_hung_one_after_the_lease(policies):
    ns, port = namespace(), free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    keys = Keys(ns)
    common = ["--mode", "peer", "--connect", endpoint, "--namespace", ns, "--lease", str(LONG_LEASE)]
    stopped = None
    with ZenohOptions("router", (), (endpoint,), lease=LONG_LEASE).open() as router, Children() as children:
        watch = SwarmWatch(router, keys)
        children.start([*SWARM, "coordinator", "--policy", str(policies["convoy"]), *common])
        children.start([*SWARM, "world", *common])
        robots = [children.start([*SWARM, "agent", "--ids", str(i), *common]) for i in range(5)]
        try:
            watch.wait_for_status(lambda s: s["alive"]["robots"] == [0, 1, 2, 3, 4] and s["alive"]["world"], 60)

            killed_at = time.time()
            robots[2].send_signal(signal.SIGKILL)
            status = watch.wait_for_status(lambda s: 2 not in s["alive"]["robots"], 0.5 * LONG_LEASE)
            print(f"\nkilled robot seen gone after {_lost_at(status, 2) - killed_at:.3f} s")  # its token dropped

            stopped = robots[3]
            stopped_at = time.time()
            stopped.send_signal(signal.SIGSTOP)
            status = watch.wait_for_status(lambda s: 3 not in s["alive"]["robots"], 6 * LONG_LEASE)
            seen = _lost_at(status, 3) - stopped_at
            print(f"hung robot seen gone after {seen:.3f} s (lease {LONG_LEASE} s)")
            assert seen >= 0.5 * LONG_LEASE  # gone by the lease, not at once: it is only silent
            assert status["alive"]["robots"] == [0, 1, 4]
        finally:
            if stopped is not None:
                stopped.send_signal(signal.SIGCONT)
                stopped.send_signal(signal.SIGTERM)  # its links were dropped: it may not hear the stop message
            watch.close()
            logs = stop_swarm(router, keys, children.procs)
    log = logs[children.procs.index(stopped)]
    assert stopped.returncode == 0, f"the resumed robot did not leave as told (its log):\n{log}"
    assert leftovers(ns) == []


class Commands:
    """When each robot's commands arrive, from a session of our own."""

    def __init__(self, session, keys: Keys):
        self.at: list[tuple[float, int, int]] = []  # (arrival, robot, tick)
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(keys.all_robots("cmd"), self._on)

    def _on(self, sample) -> None:
        cmd = msgpack.unpackb(sample.payload.to_bytes())
        with self._lock:
            self.at.append((time.monotonic(), cmd["robot"], cmd["tick"]))

    def after(self, t: float) -> list[tuple[float, int, int]]:
        with self._lock:
            return [c for c in self.at if c[0] > t]


def _swarm(children: Children, policy, endpoint: str, ns: str) -> list:
    common = ["--mode", "peer", "--connect", endpoint, "--namespace", ns, "--lease", str(LEASE)]
    return [
        children.start([*SWARM, "coordinator", "--policy", str(policy), *common]),
        children.start([*SWARM, "world", *common]),
        *[children.start([*SWARM, "agent", "--ids", str(i), *common]) for i in range(5)],
    ]


def test_robots_stop_commanding_when_the_coordinator_dies_and_the_world_pauses(policies):
    """The robots hold (no parameters come, and the coordinator's token is gone); the world pauses the
    episode: no tick after the token dropped."""
    ns, port = namespace(), free_tcp_port()
    endpoint, keys = f"tcp/127.0.0.1:{port}", Keys(ns)
    with ZenohOptions("router", (), (endpoint,), lease=LEASE).open() as router, Children() as children:
        watch, commands = SwarmWatch(router, keys), Commands(router, keys)
        coordinator, *_ = procs = _swarm(children, policies["convoy"], endpoint, ns)
        try:
            watch.wait_for_status(lambda s: s["alive"]["robots"] == [0, 1, 2, 3, 4] and s["tick"] > 30, 60)
            now = time.monotonic()
            until(lambda: commands.after(now), 30, "the robots were not commanding")
            coordinator.send_signal(signal.SIGKILL)
            killed = time.monotonic()
            time.sleep(2.0)  # a window to see nothing come (an absence is watched for a while, not waited on)
            late = commands.after(killed + 0.5)  # a token drops in milliseconds; allow what was in flight
            assert late == [], f"robots commanded after the coordinator died: {late[:5]}"
            after = [m["tick"] for t, m in watch.envs if t > killed + 0.5]
            assert after == [], f"the world went on without the coordinator: ticks {after[:5]}"
        finally:
            watch.close()
            stop_swarm(router, keys, procs)
    assert leftovers(ns) == []


def test_robots_stop_commanding_when_the_world_dies_even_with_odometry_from_elsewhere(policies):
    """Odometry a vehicle bridge could send goes on reaching robot 0; without the world it does not command."""
    ns, port = namespace(), free_tcp_port()
    endpoint, keys = f"tcp/127.0.0.1:{port}", Keys(ns)
    with ZenohOptions("router", (), (endpoint,), lease=LEASE).open() as router, Children() as children:
        watch, commands = SwarmWatch(router, keys), Commands(router, keys)
        last_odom: list[dict] = []
        odom_sub = router.declare_subscriber(
            keys.robot(0, "odom"), lambda s: last_odom.append(msgpack.unpackb(s.payload.to_bytes()))
        )
        _, world, *_ = procs = _swarm(children, policies["convoy"], endpoint, ns)
        try:
            watch.wait_for_status(lambda s: s["alive"]["robots"] == [0, 1, 2, 3, 4] and s["tick"] > 30, 60)
            world.send_signal(signal.SIGKILL)
            watch.wait_for_status(lambda s: not s["alive"]["world"], 5)
            seen = time.monotonic()
            odom = dict(last_odom[-1])
            for _ in range(1, 31):
                odom["tick"] += 1
                router.put(keys.robot(0, "odom"), msgpack.packb(odom))
                time.sleep(0.033)  # a world's pace: one tick's odometry every period, for a second
            late = [c for c in commands.after(seen) if c[1] == 0]
            assert late == [], f"robot 0 commanded without the world: {late[:5]}"
        finally:
            odom_sub.undeclare()
            watch.close()
            stop_swarm(router, keys, procs)
    assert leftovers(ns) == []


def test_a_degraded_run_keeps_its_team_from_the_tokens_and_waits_only_below_two_robots():
    """Presence, over real tokens: a robot whose token drops leaves the team at once; back, it rejoins only once
    it has answered; the run waits for robots only when fewer than two are left (or always, not degraded)."""
    from swarm.net.session import Presence

    ns, port = namespace(), free_tcp_port()
    keys = Keys(ns)
    endpoint = f"tcp/127.0.0.1:{port}"
    with (
        ZenohOptions("router", (), (endpoint,)).open() as router,
        ZenohOptions("client", (endpoint,)).open(wait=10) as member,
    ):
        tokens = {i: member.liveliness().declare_token(keys.alive("agent", i)) for i in range(3)}
        world = member.liveliness().declare_token(keys.alive("world", 0))
        presence = Presence(router, keys)

        def settle(test) -> None:
            until(test, 30, "the tokens never told it")

        settle(lambda: presence.ids("agent") == ["0", "1", "2"] and presence.up("world", "0"))
        presence.enlist(3)
        assert presence.team().tolist() == [0, 1, 2] and presence.missing(3, "world", degrade=True) == []
        tokens.pop(1).undeclare()
        settle(lambda: presence.team().tolist() == [0, 2])
        assert presence.missing(3, "world", degrade=True) == []
        assert presence.missing(3, "world") == ["robot 1"]
        presence.answered(1)  # a command still on its way from the robot that died: not taken back in
        assert presence.team().tolist() == [0, 2]
        tokens[1] = member.liveliness().declare_token(keys.alive("agent", 1))
        settle(lambda: presence.up("agent", "1"))
        assert presence.team().tolist() == [0, 2]  # back, but not yet answering
        presence.answered(1)
        assert presence.team().tolist() == [0, 1, 2]
        tokens.pop(0).undeclare()
        tokens.pop(2).undeclare()
        settle(lambda: presence.team().tolist() == [1])
        assert presence.missing(3, "world", degrade=True) == ["robot 0", "robot 2"]  # one left: wait
        world.undeclare()
        settle(lambda: not presence.up("world", "0"))
        assert presence.missing(3, "world", degrade=True) == ["robot 0", "robot 2", "the world"]
        for token in tokens.values():
            token.undeclare()


def test_the_world_leaves_as_soon_as_the_coordinator_is_gone_after_its_episodes():
    """A world whose episodes are done stays only until the coordinator says stop or is gone: here the test is
    the coordinator (and holds the robots' tokens), its one real-time episode lasts 0.1 s, and once its token
    drops the world exits at once (issue 12: it waited the whole 20 s lockstep timeout)."""
    from swarm import config
    from swarm.run import RunSpec

    table = config.merge(config.load("box"), {"mission": {"duration": 0.1}}, "test")
    spec = RunSpec(table, episodes=1, clock="realtime")
    ns, port = namespace(), free_tcp_port()
    endpoint, keys = f"tcp/127.0.0.1:{port}", Keys(ns)
    ended = threading.Event()
    with ZenohOptions("router", (), (endpoint,)).open() as router, Children() as children:
        run = router.declare_queryable(keys.run, lambda q: q.reply(keys.run, spec.encode()))
        tokens = [router.liveliness().declare_token(keys.alive("agent", i)) for i in range(5)]
        coordinator = router.liveliness().declare_token(keys.alive("coordinator", 0))
        sub = router.declare_subscriber(
            keys.env, lambda s: msgpack.unpackb(s.payload.to_bytes())["ended"] and ended.set()
        )
        world = children.start([*SWARM, "world", "--mode", "peer", "--connect", endpoint, "--namespace", ns])
        assert ended.wait(60), "the world's episode never ended"
        time.sleep(0.5)  # a window to see it not leave (an absence is watched for a while, not waited on)
        assert world.poll() is None, "the world left while the coordinator was still there"
        coordinator.undeclare()
        # Well before the 20 s lockstep timeout it once waited out, however busy the machine.
        world.communicate(timeout=15)
        sub.undeclare()
        run.undeclare()
        for token in tokens:
            token.undeclare()
    assert world.returncode == 0
    assert leftovers(ns) == []
