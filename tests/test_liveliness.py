"""Liveliness (issue 4, first part): a killed robot is seen gone within 1 s, a hung one within the lease.

The coordinator follows every process's liveliness token and publishes who is
up, and whose token dropped when, in its status. Robots are real processes of a
real swarm; the test kills one with SIGKILL and stops another with SIGSTOP.
"""

from __future__ import annotations

import signal
import threading
import time

import msgpack

from conftest import SWARM, Children, leftovers, namespace
from net.session import Keys, ZenohOptions, free_tcp_port
from swarm import wire

LEASE = 2.0  # s, the default of --lease


class StatusWatch:
    """The coordinator's latest status, from a client session of our own."""

    def __init__(self, session, keys: Keys):
        self.latest: dict | None = None
        self.changed = threading.Condition()
        self._sub = session.declare_subscriber(keys.status, self._on)

    def _on(self, sample) -> None:
        with self.changed:
            self.latest = msgpack.unpackb(sample.payload.to_bytes())
            self.changed.notify_all()

    def wait_for(self, test, timeout: float) -> dict:
        with self.changed:
            assert self.changed.wait_for(lambda: self.latest is not None and test(self.latest), timeout), self.latest
            return self.latest


def _lost_at(status: dict, robot: int) -> float:
    return max(e["at"] for e in status["lost"] if e["role"] == "agent" and e["id"] == str(robot))


def test_a_killed_robot_is_seen_gone_within_a_second_and_a_hung_one_within_the_lease(policies):
    ns, port = namespace(), free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    keys = Keys(ns)
    common = ["--mode", "peer", "--connect", endpoint, "--namespace", ns, "--lease", str(LEASE)]
    stopped = None
    with ZenohOptions("router", (), (endpoint,), lease=LEASE).open() as router, Children() as children:
        watch = StatusWatch(router, keys)
        children.start([*SWARM, "coordinator", "--policy", str(policies["convoy"]), *common])
        children.start([*SWARM, "world", *common])
        robots = [children.start([*SWARM, "agent", "--ids", str(i), *common]) for i in range(5)]
        try:
            watch.wait_for(lambda s: s["alive"]["robots"] == [0, 1, 2, 3, 4] and s["alive"]["world"], 60)

            killed_at = time.time()
            robots[2].send_signal(signal.SIGKILL)
            status = watch.wait_for(lambda s: 2 not in s["alive"]["robots"], 5)
            assert _lost_at(status, 2) - killed_at <= 1.0  # seen gone within 1 s

            stopped = robots[3]
            stopped_at = time.time()
            stopped.send_signal(signal.SIGSTOP)
            status = watch.wait_for(lambda s: 3 not in s["alive"]["robots"], 3 * LEASE)
            seen = _lost_at(status, 3) - stopped_at
            assert 0.5 * LEASE <= seen <= LEASE + 1.0  # gone by the lease, not at once: it is only silent
            assert status["alive"]["robots"] == [0, 1, 4]
        finally:
            if stopped is not None:
                stopped.send_signal(signal.SIGCONT)
                stopped.send_signal(signal.SIGTERM)  # its links were dropped: it may not hear the stop message
            router.put(keys.stop, wire.encode("stop", tick=0, reason="test"))
            for child in children.procs:
                child.communicate(timeout=30)
    assert leftovers(ns) == []
