"""The vehicles bridge's translation on its pure node (issue 12): a vehicle's MAVLink, the robots' commands and the
time in, setpoints, mode requests and poses out. The links and real autopilots are tested in
tests/test_mavlink_vehicles.py."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from swarm import config
from swarm.mavlink import OFFBOARD_LEAD, drive_and_hold, set_mode_parameters
from swarm.nodes.effects import Put, Send
from swarm.nodes.vehicles import MODE_RETRY, VehicleNode
from swarm.run import RunSpec

mav = mavutil.mavlink
SYSTEM = 7


def heartbeat(armed: bool, custom_mode: int = 0):
    base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    msg = mav.MAVLink_heartbeat_message(
        mav.MAV_TYPE_GROUND_ROVER, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base, custom_mode, 4, 3
    )
    msg._header = mav.MAVLink_header(msg.id, srcSystem=SYSTEM, srcComponent=1)
    return msg


def cmd(linear: float, angular: float) -> dict:
    return {"tick": 1, "epoch": 0, "robot": 0, "linear": linear, "angular": angular, "share": 0.0, "rejected": 0}


def node(autopilot: str) -> VehicleNode:
    n = VehicleNode(RunSpec(config.load("box")), [0], autopilot, now=0.0)
    n.alive("agent", "0", True)
    n.handle(0, heartbeat(armed=True), 0.0)
    return n


def modes_asked(effects) -> list[int]:
    return [int(e.message.param2) for e in effects if isinstance(e, Send) and e.message.get_type() == "COMMAND_LONG"]


def setpoints(effects) -> list:
    return [
        e.message for e in effects if isinstance(e, Send) and e.message.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    ]


def test_an_ardupilot_rover_is_driven_in_guided_and_held_when_the_robot_goes_quiet():
    n = node("ardupilot")
    guided, hold = (set_mode_parameters("ardupilot", m)[0] for m in drive_and_hold("ardupilot"))
    out = n.command(cmd(0.1, 0.0), 0.1)
    (setpoint,) = setpoints(out)
    assert (
        setpoint.target_system == SYSTEM and abs(setpoint.vx - 0.1) < 1e-9 and abs(setpoint.vy) < 1e-9
    )  # yaw 0: north
    assert modes_asked(out) == [guided]
    # no command for longer than the timeout (and a mode asked at most once a second: MODE_RETRY)
    quiet = n.tend(0.1 + max(n.command_timeout, MODE_RETRY) + 0.05)
    assert [(s.vx, s.vy, s.yaw_rate) for s in setpoints(quiet)] == [(0.0, 0.0, 0.0)] and modes_asked(quiet) == [hold]


def test_px4_gets_a_second_of_setpoints_before_offboard():
    n = node("px4")
    offboard = set_mode_parameters("px4", drive_and_hold("px4")[0])[0]
    asked = []
    for k in range(16):  # 1.5 s of commands at 10 Hz
        t = 0.1 * k
        asked += [(t, m) for m in modes_asked(n.command(cmd(0.1, 0.0), t) + n.tend(t))]
    assert asked and asked[0][1] == offboard and asked[0][0] >= OFFBOARD_LEAD - 1e-9


def test_a_pose_comes_from_the_vehicle_and_another_system_is_counted():
    n = node("ardupilot")
    position = mav.MAVLink_local_position_ned_message(0, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0)
    position._header = mav.MAVLink_header(position.id, srcSystem=SYSTEM, srcComponent=1)
    (put,) = n.handle(0, position, 0.2)
    assert isinstance(put, Put) and put.topic == "vehicle" and put.robot == 0
    stranger = heartbeat(armed=False)
    stranger._header = mav.MAVLink_header(stranger.id, srcSystem=SYSTEM + 1, srcComponent=1)
    assert n.handle(0, stranger, 0.3) == [] and n.vehicles[0].counts["another system"] == 1
