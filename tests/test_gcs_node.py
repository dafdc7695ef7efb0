"""The ground-station bridge's translation on its pure node (issue 12): parsed MAVLink and the time in, MAVLink to
send and overrides to put out. The bridge's link and its peers are tested with real MAVLink programs
(tests/test_mavlink_gcs.py, tests/test_mavproxy.py)."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from swarm import config
from swarm.mavlink import ROVER_MODES, Origin
from swarm.nodes.effects import Put, Send
from swarm.nodes.gcs import GroundStationNode
from swarm.run import RunSpec
from swarm.wire import Context, decode

mav = mavutil.mavlink
BASE = 10


def node() -> GroundStationNode:
    n = GroundStationNode(RunSpec(config.load("box")), "ns", BASE, Origin(47.0, 8.0, 400.0), 4.0, now=0.0)
    for i in range(5):
        n.alive("agent", str(i), True)
    n.env({"tick": 0, "step": 0, "poses": [[0.1 * i, 0.0, 0.0] for i in range(5)]})
    return n


def overrides(effects) -> list[dict]:
    return [decode("override", e.payload, Context(5)) for e in effects if isinstance(e, Put)]


def sent(effects) -> list[tuple[int, str]]:
    return [(e.robot, e.message.get_type()) for e in effects if isinstance(e, Send)]


def command(target: int, cmd: int, *params: float):
    return mav.MAVLink_command_long_message(target, 1, cmd, 0, *params, *[0.0] * (7 - len(params)))


def test_every_robot_up_beats_and_reports_and_a_lost_one_goes_silent():
    n = node()
    first = sent(n.tend(0.0))
    assert {robot for robot, _ in first} == set(range(5))
    assert {kind for _, kind in first} >= {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT"}
    n.alive("agent", "3", False)
    assert 3 not in {robot for robot, _ in sent(n.tend(1.0))}


def test_guided_setpoints_drive_one_robot_and_silence_returns_it_to_hold():
    n = node()
    n.tend(0.0)
    out = n.handle(mav.MAVLink_set_mode_message(BASE + 2, 1, ROVER_MODES["guided"]), 0.1)
    assert [o["mode"] for o in overrides(out)] == ["hold"]  # guided without a setpoint yet: stand still
    setpoint = mav.MAVLink_set_position_target_local_ned_message(
        0, BASE + 2, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0, 0.1, 0.05, 0, 0, 0, 0, 0, 0
    )
    (o,) = overrides(n.handle(setpoint, 0.2))
    assert o["robot"] == 2 and o["mode"] == "guided" and o["velocity"] == [0.05, 0.1]  # east, north
    late = overrides(n.tend(3.5))  # 3 s without a setpoint (every robot's override is put again now and then)
    assert n.counts["setpoint timeout"] == 1 and [o["mode"] for o in late if o["robot"] == 2] == ["hold"]
    assert {o["mode"] for o in late if o["robot"] != 2} == {"auto"}


def test_what_it_cannot_take_is_counted_and_answered_so():
    n = node()
    assert n.handle(command(BASE + 9, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0), 0.0) == []
    assert n.counts["wrong target"] == 1
    out = n.handle(command(BASE + 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.5), 0.0)
    assert n.counts["bad parameter"] == 1
    (ack,) = [e.message for e in out if isinstance(e, Send)]
    assert ack.get_type() == "COMMAND_ACK" and ack.result == mav.MAV_RESULT_DENIED
    huge = mav.MAVLink_set_position_target_local_ned_message(
        0, BASE + 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0, 9.0, 0, 0, 0, 0, 0, 0, 0
    )
    n.handle(mav.MAVLink_set_mode_message(BASE + 1, 1, ROVER_MODES["guided"]), 0.0)
    (o,) = overrides(n.handle(huge, 0.1))
    assert n.counts["clipped"] == 1 and abs(complex(*o["velocity"])) <= n.model.robot.max_linear_speed + 1e-12
