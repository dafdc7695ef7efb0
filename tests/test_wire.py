"""Payloads: what goes out comes back the same, and garbage is refused with a reason."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from swarm import wire
from swarm.nodes.coordinator import EpisodeSummary
from swarm.wire import Context, RejectCounter, Rejected, decode, encode

CTX = Context(robots=3)

GOOD = {
    "odom": dict(
        tick=4, robot=0, pose=[0.1, -0.2, 3.0], ids=[1, 2], centres=[[0.3, 0.1], [-0.5, 0.2]], lag=1, sights=[]
    ),
    "state": dict(tick=4, epoch=1, robot=1, point=[0.2, 0.3], pose=[0.15, 0.3, 0.0]),
    "cmd": dict(
        tick=4, epoch=1, robot=1, linear=0.1, angular=-2.0, share=0.002, rejected=0, horizon=2, sights=[[0.4, 0.5]]
    ),
    "behavior": dict(
        tick=4,
        epoch=2,
        behavior="cyclic_pursuit",
        theta=0.4,
        phi=[0.0, 0.1],
        cyclic=True,
        adjacency=[[0.0] * 3] * 3,
        lengths2=[[1.0] * 3] * 3,
        leader_gain=[0.0, 0.0, 0.0],
        centroid_gain=[0.0, 0.0, 0.0],
        prev=[2, 0, 1],
        next=[1, 2, 0],
        members=[0, 1, 2],
    ),
    "params": dict(tick=5, epoch=2, theta=0.41, phi=[0.1, 0.0]),
    "env": dict(
        tick=4,
        episode=0,
        step=4,
        mission="box",
        point=[0.7, -0.3],
        poses=[[0.0, 0.0, 0.0]] * 3,
        ended=False,
        reached=False,
        collisions=0,
        contacts=0,
        min_separation=0.3,
        late=0,
        rejected=0,
        ages=[0.001] * 3,
        paused=0.0,
    ),
    "status": dict(
        tick=4,
        episode=0,
        behavior="cyclic_pursuit",
        epoch=2,
        theta=0.4,
        phi=[0.0, 0.1],
        energy=0.01,
        threshold=0.001,
        shares=[0.0, 0.005, 0.005],
        q=[[0.0, 1.0]],
        episodes=[EpisodeSummary(0, -3.0, 300, True, 0, 0.21, 2).as_dict(0.033)],
        switches=[{"tick": 3, "episode": 0, "behavior": "cyclic_pursuit", "theta": 0.4, "state": 1}],
        rejected={"not msgpack": 1},
        done=False,
        alive={"world": True, "robots": [0, 1, 2]},
        lost=[{"role": "agent", "id": "1", "at": 1.0}],
        waiting=["robot 2"],
        team=[0, 1, 2],
        overrides=[{"robot": 1, "override": "hold", "session": "unknown", "bridge": "bridge/gcs"}],
        known={"found": True, "box": [0.4, -0.2]},
    ),
    "stop": dict(tick=9, reason="done"),
    "run": dict(
        tick=0,
        config="{}",
        mission_file="rally.py",
        mission_hash="ab" * 32,
        behavior_files=["wedge.py"],
        behavior_hashes=["cd" * 32],
        seed=0,
        stream=1,
        episodes=3,
        first=1,
        clock="lockstep",
        speed=1.0,
        drop=0.0,
        delay=0.0,
        jitter=0.0,
        degrade=False,
        decentralized=True,
    ),
    "learn": dict(
        tick=7,
        round=3,
        update=True,
        state=1,
        action=4,
        reward=-2.5,
        next_state=2,
        terminal=False,
        alpha=0.1,
        ask=True,
        ask_state=2,
        learners=[0, 2],
    ),
    "table": dict(tick=7, round=3, robot=2, q=[[0.0, -1.5], [2.0, 3.25]]),
    "vote": dict(tick=7, round=3, robot=1, action=4),
}

for _batch, _item in wire.BATCHES.items():  # robots 0 and 2, each as it would be put alone
    GOOD[_batch] = dict(items=[encode(_item, **dict(GOOD[_item], robot=r, tick=5 - r // 2)) for r in (0, 2)])


@pytest.mark.parametrize("kind", sorted(GOOD))
def test_round_trip(kind):
    """What goes out comes back; a batch as its items, each decoded as it would be alone."""
    expected = {k: _lists(v) for k, v in GOOD[kind].items()}
    if kind in wire.BATCHES:
        expected = {"items": [decode(wire.BATCHES[kind], item, CTX) for item in GOOD[kind]["items"]]}
    assert decode(kind, encode(kind, **GOOD[kind]), CTX) == expected


@pytest.mark.parametrize("kind", sorted(GOOD))
def test_a_payload_is_the_bytes_msgpack_makes_of_it(kind):
    """The wire encodes with msgspec, the bytes any msgpack library makes of the same map (a watcher outside the
    project decodes them with msgpack-python); numpy's numbers as the Python numbers they hold."""
    fields = {"v": wire.SCHEMA_VERSION, "k": kind, **GOOD[kind]}
    assert encode(kind, **GOOD[kind]) == msgpack.packb(fields, use_bin_type=True)
    numpy_fields = dict(GOOD["cmd"], linear=np.float64(0.1), tick=np.int64(4))
    assert encode("cmd", **numpy_fields) == encode("cmd", **GOOD["cmd"])


def _lists(value):
    return [_lists(v) for v in value] if isinstance(value, (list, tuple)) else value


def _raw(**fields) -> bytes:
    return msgpack.packb(fields, use_bin_type=True)


def _odom(**changes) -> bytes:
    fields = {"v": wire.SCHEMA_VERSION, "k": "odom", **GOOD["odom"], **changes}
    return _raw(**{k: v for k, v in fields.items() if v is not ...})


@pytest.mark.parametrize(
    "payload,reason",
    [
        (b"\xc1\xc1\xc1", "not msgpack"),
        (b"", "not msgpack"),
        (msgpack.packb([1, 2, 3]), "not a map"),
        (_odom(v=wire.SCHEMA_VERSION - 1), "wrong version"),
        (_odom(sights=[[0.1]]), "wrong shape"),
        (_odom(k="cmd"), "wrong kind"),
        (_odom(pose=...), "missing field"),
        (_odom(tick="4"), "wrong type"),
        (_odom(tick=True), "wrong type"),
        (_odom(tick=-1), "out of range"),
        (_odom(pose=[0.1, "x", 0.0]), "wrong type"),
        (_odom(pose=[0.1, 0.2]), "wrong shape"),
        (_odom(pose=[0.1, math.nan, 0.0]), "not finite"),
        (_odom(pose=[math.inf, 0.0, 0.0]), "not finite"),
        (_odom(robot=3), "unknown robot"),
        (_odom(robot=-1), "unknown robot"),
        (_odom(ids=[1]), "wrong shape"),
        (b"\x00" * (wire.MAX_PAYLOAD + 1), "oversized"),
    ],
)
def test_garbage_is_rejected_with_its_reason(payload, reason):
    with pytest.raises(Rejected) as caught:
        decode("odom", payload, CTX)
    assert caught.value.reason == reason


@pytest.mark.parametrize("kind", sorted(wire.BATCHES))
def test_a_batch_is_its_robots_messages_each_checked_and_its_shape_too(kind):
    """A process's ``states``, ``cmds`` or the world's ``odoms``: its robots' payloads as each would be put alone
    (a watcher splits it with any msgpack library), robots ascending, 1 to team-size of them, each checked as its
    own message (the first bad one's reason is the batch's), and the key names the first robot."""
    item = wire.BATCHES[kind]
    one = lambda robot, **changes: encode(item, **(GOOD[item] | {"robot": robot} | changes))  # noqa: E731
    batch = decode(kind, wire.batch(kind, [one(0), one(2)]), CTX)
    assert batch["items"] == [decode(item, one(0), CTX), decode(item, one(2), CTX)]
    assert msgpack.unpackb(wire.batch(kind, [one(1)]))["items"] == [one(1)]
    assert wire.keyed_robot(kind, batch) == 0 and wire.keyed_robot(item, GOOD[item]) == GOOD[item]["robot"]
    wrong_kind = encode("params", **GOOD["params"])
    for payloads, reason in (
        ([one(2), one(0)], "wrong shape"),
        ([one(0), one(0)], "wrong shape"),
        ([], "wrong shape"),
        ([one(0)] * 4, "wrong shape"),  # more than the team
        ([one(0), b"\xc1"], "not msgpack"),
        ([one(0), wrong_kind], "wrong kind"),
        ([one(0), one(2)[:-1]], "not msgpack"),
        ([one(0), one(2, tick=-1)], "out of range"),
    ):
        with pytest.raises(Rejected) as caught:
            decode(kind, wire.batch(kind, payloads), CTX)
        assert caught.value.reason == reason, payloads
    with pytest.raises(Rejected) as caught:
        decode(kind, _raw(v=wire.SCHEMA_VERSION, k=kind, items=[one(0), _raw(**(GOOD[item] | {"robot": 7}))]), CTX)
    assert caught.value.reason == "wrong version"  # (an item without its version and kind is not one)


def test_behavior_tables_must_fit_the_team():
    bad = dict(GOOD["behavior"], prev=[2, 0])
    with pytest.raises(Rejected, match="wrong shape"):
        decode("behavior", encode("behavior", **bad), CTX)
    bad = dict(GOOD["behavior"], next=[1, 2, 7])
    with pytest.raises(Rejected, match="unknown robot"):
        decode("behavior", encode("behavior", **bad), CTX)
    for members in ([1], [2, 0], [0, 0, 1], [0, 3]):  # fewer than 2, not ascending, repeated, past the team
        with pytest.raises(Rejected):
            decode("behavior", encode("behavior", **dict(GOOD["behavior"], members=members)), CTX)


def test_encode_refuses_a_payload_that_does_not_fit_its_schema():
    with pytest.raises(ValueError):
        encode("cmd", tick=1, epoch=0, robot=0, linear=0.1)
    with pytest.raises(KeyError):
        encode("dance", tick=1)


def test_the_reject_counter():
    counter = RejectCounter()
    assert counter.add("not msgpack") is True
    assert counter.add("not msgpack") is False
    counter.add("unknown robot")
    assert counter.total == 3 and counter.counts["not msgpack"] == 2


def test_a_behavior_for_a_large_team_fits_and_one_past_its_size_does_not():
    """A behavior's tables grow with the team's square: 100 robots' (~180 kB) pass; past the room for them, and any
    other kind past 64 kB, is oversized."""
    n = 100
    ctx = Context(n)
    table = [[1.0] * n for _ in range(n)]
    big = dict(
        GOOD["behavior"], adjacency=table, lengths2=table, leader_gain=[0.0] * n, centroid_gain=[0.0] * n,
        prev=list(range(n)), next=list(range(n)), members=list(range(n)),
    )  # fmt: skip
    payload = encode("behavior", **big)
    assert len(payload) > wire.MAX_PAYLOAD
    assert decode("behavior", payload, ctx)["adjacency"] == table
    with pytest.raises(Rejected, match="oversized"):
        decode("behavior", payload + b"\x00" * wire.max_payload("behavior", ctx), ctx)
    with pytest.raises(Rejected, match="oversized"):
        decode("state", b"\x00" * (wire.MAX_PAYLOAD + 1), ctx)
