"""Real Zenoh sessions on loopback: payloads cross, garbage is dropped and counted, namespaces stay apart."""

from __future__ import annotations

import math
import threading
import time

import msgpack
import pytest
import zenoh

from conftest import subscribed
from swarm import wire
from swarm.errors import SwarmError
from swarm.net.session import Keys, Mailbox, Received, ZenohOptions, free_tcp_port
from swarm.wire import Context, encode

CTX = Context(robots=3)


@pytest.fixture
def endpoint():
    return f"tcp/127.0.0.1:{free_tcp_port()}"


def _wait_for(inbox: Mailbox, count: int, timeout: float = 5.0) -> list[tuple[str, dict]]:
    got, deadline = [], time.monotonic() + timeout
    while len(got) < count and time.monotonic() < deadline:
        item = inbox.get(deadline - time.monotonic())
        if item is not None:
            got.append((item.key, item.msg))
    return got


def _cmd(robot: int, tick: int) -> bytes:
    return encode(
        "cmd", tick=tick, epoch=0, robot=robot, linear=0.1, angular=0.0, share=0.0, rejected=0, horizon=0, sights=[]
    )


def test_payloads_cross_and_garbage_is_counted(endpoint):
    router = ZenohOptions(mode="router", listen=(endpoint,))
    peer = ZenohOptions(mode="peer", connect=(endpoint,))
    keys = Keys("t1")
    inbox = Mailbox(CTX)
    with router.open(), peer.open() as sender, peer.open() as receiver:
        sub = inbox.subscribe(receiver, keys.all_robots("cmd"), "cmd")
        subscribed(sender, keys.robot(0, "cmd"))
        garbage = [
            b"\xc1not msgpack",
            msgpack.packb(
                {
                    "v": wire.SCHEMA_VERSION,
                    "k": "cmd",
                    "tick": 1,
                    "epoch": 0,
                    "robot": 1,
                    "linear": math.nan,
                    "angular": 0.0,
                    "share": 0.0,
                    "rejected": 0,
                    "horizon": 0,
                    "sights": [],
                }
            ),
            _cmd(0, 1)[:-3],
            msgpack.packb(
                {
                    "v": wire.SCHEMA_VERSION,
                    "k": "cmd",
                    "tick": 1,
                    "epoch": 0,
                    "robot": 7,
                    "linear": 0.0,
                    "angular": 0.0,
                    "share": 0.0,
                    "rejected": 0,
                    "horizon": 0,
                    "sights": [],
                }
            ),
            b"\x00" * 70_000,
        ]
        block = zenoh.CongestionControl.BLOCK  # the default, DROP, may lose samples under load
        for tick in range(5):
            sender.put(keys.robot(tick % 3, "cmd"), _cmd(tick % 3, tick), congestion_control=block)
            sender.put(keys.robot(1, "cmd"), garbage[tick], congestion_control=block)
        got = _wait_for(inbox, 5)
        deadline = time.monotonic() + 5.0  # the last garbage is sent after the last good one
        while inbox.rejected.total < 5 and time.monotonic() < deadline:
            inbox.get(0.05)
        sub.undeclare()
    assert [msg["tick"] for _, msg in got] == [0, 1, 2, 3, 4]
    assert [key for key, _ in got] == [keys.robot(t % 3, "cmd") for t in range(5)]
    assert inbox.rejected.total == 5
    assert set(inbox.rejected.counts) == {"not msgpack", "not finite", "unknown robot", "oversized"}


def test_two_namespaces_never_see_each_other(endpoint):
    router = ZenohOptions(mode="router", listen=(endpoint,))
    peer = ZenohOptions(mode="peer", connect=(endpoint,))
    mine, theirs = Mailbox(CTX), Mailbox(CTX)
    with router.open(), peer.open() as a, peer.open() as b:
        mine.subscribe(a, Keys("red").all_robots("cmd"), "cmd")
        theirs.subscribe(b, Keys("blue").all_robots("cmd"), "cmd")
        subscribed(b, Keys("red").robot(1, "cmd"))
        subscribed(a, Keys("blue").robot(0, "cmd"))
        block = zenoh.CongestionControl.BLOCK
        for tick in range(4):
            a.put(Keys("blue").robot(0, "cmd"), _cmd(0, tick), congestion_control=block)
            b.put(Keys("red").robot(1, "cmd"), _cmd(1, tick), congestion_control=block)
        # Last, each session speaks on its own swarm's key, after what it sent the other's: a message of the other
        # swarm's that reached a mailbox would be there before this one, delivered in order.
        a.put(Keys("red").robot(2, "cmd"), _cmd(2, 99), congestion_control=block)
        b.put(Keys("blue").robot(2, "cmd"), _cmd(2, 99), congestion_control=block)
        for box, key, sender in ((mine, Keys("red"), 1), (theirs, Keys("blue"), 0)):
            got = _wait_for(box, 5)
            expected = [(key.robot(sender, "cmd"), tick) for tick in range(4)] + [(key.robot(2, "cmd"), 99)]
            assert sorted((k, msg["tick"]) for k, msg in got) == sorted(expected)
        assert mine.get(0.0) is None and theirs.get(0.0) is None  # nothing of the other swarm's


def test_a_served_mailbox_hands_good_messages_over_as_they_arrive(endpoint):
    """After serve(), the handler gets each good message on the mailbox's thread; a robot speaking on
    another robot's key is refused like any bad payload."""
    router = ZenohOptions(mode="router", listen=(endpoint,))
    peer = ZenohOptions(mode="peer", connect=(endpoint,))
    keys, box, got = Keys("t3"), Mailbox(CTX), []
    done = threading.Event()

    def handler(received: Received) -> None:
        got.append((received.key, received.msg["tick"]))
        if len(got) == 3:
            done.set()

    box.serve(handler)
    with router.open(), peer.open() as sender, peer.open() as receiver:
        sub = box.subscribe(receiver, keys.all_robots("cmd"), "cmd")
        subscribed(sender, keys.robot(0, "cmd"))
        block = zenoh.CongestionControl.BLOCK
        sender.put(keys.robot(1, "cmd"), _cmd(2, 0), congestion_control=block)  # robot 2 on robot 1's key
        for tick in range(3):
            sender.put(keys.robot(tick, "cmd"), _cmd(tick, tick), congestion_control=block)
        assert done.wait(5.0)
        sub.undeclare()
    assert got == [(keys.robot(t, "cmd"), t) for t in range(3)]
    assert dict(box.rejected.counts) == {"wrong key": 1}


def test_bad_options_are_one_line_errors(tmp_path):
    with pytest.raises(SwarmError, match="unknown zenoh mode"):
        ZenohOptions(mode="mesh").config()
    with pytest.raises(SwarmError, match="wildcards"):
        ZenohOptions(namespace="a/*").config()
    bad = tmp_path / "z.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(SwarmError, match="zenoh config"):
        ZenohOptions(config_file=bad).config()


def test_a_process_hears_exactly_the_states_its_robots_read(endpoint):
    """A batch of states goes out on a key naming each of its robots; the two key expressions of robot j hear every
    batch that holds j's state and no other; a batch whose key names other robots than it holds is refused."""
    keys = Keys("t4")
    assert keys.states([0, 1, 2]) == "t4/robot/0/states/1/2" and keys.states([3]) == "t4/robot/3/states"
    batches = [[3], [0, 1, 2, 3, 4], [0, 1, 2], [3, 4], [13]]
    for j in (0, 3, 4, 13):
        heard = [b for b in batches if any(zenoh.KeyExpr(e).intersects(keys.states(b)) for e in keys.states_of(j))]
        assert heard == [b for b in batches if j in b], j
    everyone = keys.states_of("*")
    assert all(zenoh.KeyExpr(everyone[0]).intersects(keys.states(b)) for b in batches)
    state = dict(tick=1, epoch=0, point=[0.0, 0.0], pose=[0.0, 0.0, 0.0])
    router = ZenohOptions(mode="router", listen=(endpoint,))
    peer = ZenohOptions(mode="peer", connect=(endpoint,))
    box, got, done = Mailbox(CTX), [], threading.Event()

    def handler(received: Received) -> None:
        got.append((received.key, received.msg["robots"]))
        done.set()

    box.serve(handler)
    with router.open(), peer.open() as sender, peer.open() as receiver:
        sub = box.subscribe(receiver, everyone[0], "states")
        subscribed(sender, keys.states([0]))
        block = zenoh.CongestionControl.BLOCK
        two = wire.states([dict(state, robot=0), dict(state, robot=2)])
        sender.put(keys.states([0, 1]), two, congestion_control=block)  # robots 0 and 2 under 0 and 1's key
        sender.put(keys.states([0, 2]), two, congestion_control=block)
        assert done.wait(5.0)
        sub.undeclare()
    assert got == [(keys.states([0, 2]), [0, 2])]
    assert dict(box.rejected.counts) == {"wrong key": 1}
