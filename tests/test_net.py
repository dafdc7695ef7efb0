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
from swarm.net.session import Batches, Keys, Mailbox, Received, ZenohOptions, free_tcp_port
from swarm.nodes.team import Liveliness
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


def test_a_process_hears_exactly_the_batches_of_the_robots_it_reads(endpoint):
    """A batch (states, odometry, commands) goes out on a key naming each of its robots; the two key expressions of
    robot j hear every batch that holds j's and no other; a batch whose key names other robots than it holds is
    refused; a good one reaches the handler as its robots' messages, each as if put alone."""
    keys = Keys("t4")
    assert keys.batch("states", [0, 1, 2]) == "t4/robot/0/states/1/2" and keys.batch("odoms", [3]) == "t4/robot/3/odoms"
    batches = [[3], [0, 1, 2, 3, 4], [0, 1, 2], [3, 4], [13]]
    for kind in wire.BATCHES:
        for j in (0, 3, 4, 13):
            expressions = [zenoh.KeyExpr(e) for e in keys.batches_of(kind, j)]
            heard = [b for b in batches if any(e.intersects(keys.batch(kind, b)) for e in expressions)]
            assert heard == [b for b in batches if j in b], (kind, j)
        everyone = keys.batches_of(kind, "*")
        assert all(zenoh.KeyExpr(everyone[0]).intersects(keys.batch(kind, b)) for b in batches)
        assert not zenoh.KeyExpr(everyone[0]).intersects(keys.robot(3, wire.BATCHES[kind]))  # one alone: not a batch
    state = dict(tick=1, epoch=0, point=[0.0, 0.0], pose=[0.0, 0.0, 0.0])
    router = ZenohOptions(mode="router", listen=(endpoint,))
    peer = ZenohOptions(mode="peer", connect=(endpoint,))
    box, got, done = Mailbox(CTX), [], threading.Event()

    def handler(received: Received) -> None:
        got.append((received.kind, received.key, received.msg["robot"]))
        if len(got) == 2:
            done.set()

    box.serve(handler)
    with router.open(), peer.open() as sender, peer.open() as receiver:
        sub = box.subscribe(receiver, keys.batches_of("states", "*")[0], "states")
        subscribed(sender, keys.batch("states", [0]))
        block = zenoh.CongestionControl.BLOCK
        two = wire.batch("states", [wire.encode("state", **state, robot=r) for r in (0, 2)])
        sender.put(keys.batch("states", [0, 1]), two, congestion_control=block)  # robots 0 and 2 under 0 and 1's key
        sender.put(keys.batch("states", [0, 2]), two, congestion_control=block)
        assert done.wait(5.0)
        sub.undeclare()
    assert got == [("state", keys.batch("states", [0, 2]), 0), ("state", keys.batch("states", [0, 2]), 2)]
    assert dict(box.rejected.counts) == {"wrong key": 1}


def test_the_world_batches_odometry_for_each_robot_process_and_believes_no_two_that_claim_one_robot():
    """A robot process's token names the robots it serves; the world puts their odometry as one batch on the key of
    all of them. A token naming a robot outside the team or out of order is no process; two that claim the same
    robot (a stranger's token beside the real one) are both disbelieved, so their robots are sent to alone, on keys
    they always hear: a forged token costs the batching, never a robot its odometry."""
    view = Liveliness()
    for ident in ("0/1/2", "3/4", "5", "7/6", "8/99", "8/x", "²"):
        view.alive("process", ident, True)
    assert view.processes(10) == [(0, 1, 2), (3, 4), (5,)]
    view.alive("process", "4/9", True)  # claims robot 4 too
    assert view.processes(10) == [(0, 1, 2), (5,)]
    view.alive("process", "4/9", False)
    view.alive("process", "0/1/2", False)
    assert view.processes(10) == [(3, 4), (5,)]


class _Recorded:
    """An outbox that keeps what is put, in order (what a Batches puts, read back)."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, list[int]]] = []

    def put(self, key: str, payload: bytes, sourced: bool = False) -> None:
        msg = msgpack.unpackb(payload)
        robots = [msgpack.unpackb(p)["robot"] for p in msg["items"]] if "items" in msg else [msg["robot"]]
        self.sent.append((key, robots))


def test_a_burst_of_robots_payloads_goes_out_as_one_batch_per_process_and_none_is_replaced():
    """What a burst made goes out at its end: a process's robots' commands as one batch naming them all, a robot
    alone on its own key; the world's odometry a batch per robot process whose robots all have one, the rest alone;
    a robot's second payload in one burst sends the first out before it (none is lost); a state alone is still a
    batch (its readers hear only batches)."""
    keys, out = Keys("t5"), _Recorded()
    cmd = lambda robot: _cmd(robot, 1)  # noqa: E731
    commands = Batches(out, keys, "cmd")  # type: ignore[arg-type]
    for robot in (2, 0, 1):
        commands.add(robot, cmd(robot))
    assert commands.put() == [0, 1, 2] and out.sent == [(keys.batch("cmds", [0, 1, 2]), [0, 1, 2])]
    out.sent.clear()
    commands.add(3, cmd(3))
    commands.add(4, cmd(4))
    commands.add(3, cmd(3))  # again in the same burst: the first two go out first
    commands.put()
    assert out.sent == [(keys.batch("cmds", [3, 4]), [3, 4]), (keys.robot(3, "cmd"), [3])]
    out.sent.clear()
    odometry = Batches(out, keys, "odom")  # type: ignore[arg-type]
    odom = lambda robot: wire.encode("odom", tick=1, robot=robot, pose=[0.0] * 3, ids=[], centres=[], lag=0, sights=[])  # noqa: E731
    for robot in range(6):
        odometry.add(robot, odom(robot))
    odometry.put([(0, 1, 2), (3,), (4, 5, 6)])  # robot 6 has none pending: 4 and 5 go alone
    assert out.sent == [(keys.batch("odoms", [0, 1, 2]), [0, 1, 2])] + [(keys.robot(r, "odom"), [r]) for r in (3, 4, 5)]
    out.sent.clear()
    states = Batches(out, keys, "state")  # type: ignore[arg-type]
    states.add(7, wire.encode("state", tick=1, epoch=0, robot=7, point=[0.0, 0.0], pose=[0.0] * 3))
    states.put()
    assert out.sent == [(keys.batch("states", [7]), [7])]


def test_a_token_heard_dropped_while_it_is_up_is_taken_back_and_one_truly_dropped_stays_down(endpoint):
    """A token's drop over one link and its return over another can be heard out of order: a robot believed the
    coordinator gone after it had come back, and never commanded again. The view asks which tokens are up every
    ``recheck`` s and corrects what it has had wrong twice running (told on, as a change, in order); a token that
    truly drops is not brought back."""
    from conftest import until
    from swarm.net.session import Presence

    every = 0.5  # s between two looks (RECHECK, shorter)
    keys, changes = Keys("t6"), []
    router = ZenohOptions(mode="router", listen=(endpoint,))
    peer = ZenohOptions(mode="peer", connect=(endpoint,))
    with router.open(), peer.open() as holder, peer.open() as watcher:
        token = holder.liveliness().declare_token(keys.alive("coordinator", 0))
        presence = Presence(watcher, keys, on_change=lambda *change: changes.append(change), recheck=every)
        until(lambda: presence.up("coordinator", "0"), 10, "the token heard")
        presence._change("coordinator", "0", False)  # the drop heard last, out of order: it is up
        until(lambda: presence.up("coordinator", "0"), 20 * every, "the view corrected")
        assert changes == [("coordinator", "0", True), ("coordinator", "0", False), ("coordinator", "0", True)]
        token.undeclare()
        until(lambda: not presence.up("coordinator", "0"), 10, "the drop heard")
        deadline = time.monotonic() + 4 * every  # (three looks: none may bring it back)
        while time.monotonic() < deadline:
            assert not presence.up("coordinator", "0")
            time.sleep(0.1)  # how often to look


def test_a_token_back_that_only_the_router_passes_on_is_seen_through_the_witness(endpoint, tmp_path):
    """Issue 28's stall: the world stopped past the lease came back, its link to robot 0 was never dialled again,
    and the router, believing the pair linked, did not pass robot 0's token on: the world waited for ever on a
    robot whose commands it kept getting. Here that split is made on purpose (no gossip, so no peer dials another;
    no failover brokering at the router): the watcher hears robot 0's token over a direct link, hears it drop,
    and never hears its return through the router — its own look agrees with its view. A view with a witness (a
    client session on the router) sees it up again, and down once it truly drops; a view without one never does."""
    from conftest import until
    from swarm.net.session import Presence, alive_ids

    every, keys = 0.3, Keys("t28")  # s between two looks (RECHECK, shorter)
    alone = tmp_path / "alone.json5"
    alone.write_text("{scouting: {gossip: {enabled: false}}, routing: {router: {peers_failover_brokering: false}}}")
    direct = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = ZenohOptions("router", listen=(endpoint,), config_file=alone)
    watching = ZenohOptions("peer", connect=(endpoint,), listen=(direct,), config_file=alone)
    assert watching.witness() == ZenohOptions("client", connect=(endpoint,), config_file=alone)
    with router.open() as hub, watching.open() as watcher:
        witnessed = Presence(watcher, keys, roles=("agent",), recheck=every, witness=watching.witness())
        plain = Presence(watcher, keys, roles=("agent",), recheck=every)
        with ZenohOptions("peer", connect=(direct,), config_file=alone).open() as first:  # linked to the watcher
            token = first.liveliness().declare_token(keys.alive("agent", 0))
            until(lambda: witnessed.up("agent", "0") and plain.up("agent", "0"), 10, "the token heard")
            token.undeclare()
        until(lambda: not witnessed.up("agent", "0") and not plain.up("agent", "0"), 10, "the drop heard")
        with ZenohOptions("peer", connect=(endpoint,), config_file=alone).open() as back:  # linked to the router
            token = back.liveliness().declare_token(keys.alive("agent", 0))
            until(lambda: "0" in alive_ids(hub, keys, "agent"), 10, "the router holding the token")
            assert "0" not in alive_ids(watcher, keys, "agent")  # the split: the watcher's own look misses it
            until(lambda: witnessed.up("agent", "0"), 20 * every, "the witnessed view corrected")
            assert not plain.up("agent", "0") and "0" not in alive_ids(watcher, keys, "agent")
            deadline = time.monotonic() + 6 * every  # (five looks more: the correction holds, it does not flap)
            while time.monotonic() < deadline:
                assert witnessed.up("agent", "0"), "the witnessed view took the token down again"
                time.sleep(0.05)  # how often to look
            token.undeclare()
            until(lambda: not witnessed.up("agent", "0"), 20 * every, "the true drop seen")


def test_a_peer_reachable_only_through_the_router_is_heard_and_answered_through_it(endpoint, tmp_path):
    """The split of the test above, with messages: a coordinator stopped past the lease in real time came back
    hearing the world's environment never again — its witness saw the world's token, but the router, believing the
    pair linked, passed on no more of its messages than of its token — and the world ran both episodes to their end
    without it. Once the witness has seen a token its own look misses, twice running, the process hears and puts
    through the witness's session too: here the peer's puts reach the watcher's mailbox, and the watcher's reach
    the peer, which neither did before."""
    from conftest import until
    from swarm.net.session import Mailbox, Outbox, Presence

    every, keys = 0.3, Keys("t28b")
    alone = tmp_path / "alone.json5"
    alone.write_text("{scouting: {gossip: {enabled: false}}, routing: {router: {peers_failover_brokering: false}}}")
    direct = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = ZenohOptions("router", listen=(endpoint,), config_file=alone)
    watching = ZenohOptions("peer", connect=(endpoint,), listen=(direct,), config_file=alone)
    params = [wire.encode("params", tick=k, epoch=0, theta=0.4, phi=[0.0, 0.0]) for k in range(40)]
    with router.open(), watching.open() as watcher:
        box, out = Mailbox(wire.Context(5)), Outbox(watcher)
        box.subscribe(watcher, keys.params, "params")
        heard_back: list[bytes] = []
        bypassed = threading.Event()

        def bypass(session: zenoh.Session) -> None:  # what a process's presence does (Participant.bypass)
            box.bypass(session)
            out.bypass(session)
            bypassed.set()

        presence = Presence(watcher, keys, roles=("agent",), recheck=every, witness=watching.witness(), on_split=bypass)
        with ZenohOptions("peer", connect=(direct,), config_file=alone).open() as first:
            token = first.liveliness().declare_token(keys.alive("agent", 0))
            until(lambda: presence.up("agent", "0"), 10, "the token heard")
            token.undeclare()
        until(lambda: not presence.up("agent", "0"), 10, "the drop heard")
        with ZenohOptions("peer", connect=(endpoint,), config_file=alone).open() as back:  # linked to the router
            sub = back.declare_subscriber(keys.status, lambda s: heard_back.append(s.payload.to_bytes()))
            token = back.liveliness().declare_token(keys.alive("agent", 0))
            back.put(keys.params, params[0])
            out.put(keys.status, b"before")
            assert box.get(1.0) is None and heard_back == []  # the split: neither way
            until(bypassed.is_set, 20 * every, "the bypass")
            assert presence.up("agent", "0")
            until(lambda: back.put(keys.params, params[1]) or box.get(0.2) is not None, 10, "a put heard through it")
            out.put(keys.status, b"after")
            until(lambda: b"after" in heard_back, 10, "a put answered through it")
            assert b"before" not in heard_back
            sub.undeclare()
            token.undeclare()


STUCK = """
import threading
from swarm.net import process
process.LEAVE_GRACE = 1.0  # (15 s in a swarm)
stop = threading.Event()
process.supervise(stop)
held = threading.Lock()
held.acquire()
print("ready", flush=True)
def stuck_in_a_call():
    held.acquire()  # never given back: SIGTERM sets the flag, and the main thread waits on here
stuck_in_a_call()
"""


def test_a_process_told_to_stop_leaves_within_its_grace_whatever_holds_it_and_logs_what_did():
    """A process stuck in a call no flag reaches (a CI run once saw a robot stay 30 s past SIGTERM) still leaves, with
    every thread's stack in its log: the one that held it names the call."""
    import signal
    import sys

    from conftest import Children

    with Children() as children:
        child = children.start([sys.executable, "-c", STUCK])
        assert child.stdout is not None and child.stdout.readline() == "ready\n"
        child.send_signal(signal.SIGTERM)
        _, err = child.communicate(timeout=30)
    assert child.returncode == 1, err
    assert "swarm: still here 1 s after being told to stop: leaving at once; its threads were:" in err
    assert "stuck_in_a_call" in err, err
