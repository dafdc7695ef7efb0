"""The run's description travels to every process and back whole; robot id lists parse or are refused."""

from __future__ import annotations

import json

import msgpack
import pytest

from swarm import config, wire
from swarm.errors import SwarmError
from swarm.launcher.mains import parse_ids
from swarm.run import RunSpec


def test_a_run_description_crosses_whole():
    table = config.load("convoy", robots=7)
    spec = RunSpec(
        table,
        seed=3,
        stream=1,
        episodes=4,
        clock="realtime",
        speed=2.5,
        first=2,
        drop=0.1,
        delay=0.03,
        jitter=0.01,
        degrade=True,
    )
    back = RunSpec.decode(spec.encode())
    assert back == spec and back.model().n == 7


@pytest.mark.parametrize(
    "change, message",
    [
        ({"config": "{not json"}, "run description is bad"),
        ({"config": json.dumps({"robot": {}})}, "has no mission"),
        ({"config": json.dumps({"mission": {"kind": "warehouse"}})}, "unknown mission 'warehouse'"),
        ({"config": json.dumps({"mission": {"kind": "box", "robots": 1}})}, "mission.robots"),
        ({"clock": "sundial"}, "unknown clock 'sundial'"),
        ({"speed": -1.0}, "--speed must be above 0"),
        ({"seed": -1}, "run description is bad"),
        ({"episodes": 3, "first": 3}, "first episode 3 is not before its last"),
        ({"drop": 1.0}, "--drop must be a probability"),
        ({"delay": 0.05, "clock": "lockstep"}, "impair real-time links"),
    ],
)
def test_a_bad_run_description_is_a_one_line_error(change, message):
    fields = dict(
        tick=0,
        config=json.dumps(config.load("box")),
        mission_file="",
        mission_hash="",
        behavior_files=[],
        behavior_hashes=[],
        seed=0,
        stream=1,
        episodes=0,
        first=0,
        drop=0.0,
        delay=0.0,
        jitter=0.0,
        degrade=False,
        decentralized=False,
        clock="realtime",
        speed=1.0,
    )
    fields.update(change)
    payload = msgpack.packb({"v": wire.SCHEMA_VERSION, "k": "run", **fields})
    with pytest.raises(SwarmError, match=message):
        RunSpec.decode(payload)


def test_robot_ids_parse():
    assert parse_ids("3") == [3]
    assert parse_ids("0-4") == [0, 1, 2, 3, 4]
    assert parse_ids("1,4,6-8") == [1, 4, 6, 7, 8]
    assert parse_ids("2, 2,1") == [1, 2]


@pytest.mark.parametrize("text", ["", "a", "1-", "-3", "4-2", "1;2"])
def test_bad_robot_ids_are_refused(text):
    with pytest.raises(SwarmError):
        parse_ids(text)
