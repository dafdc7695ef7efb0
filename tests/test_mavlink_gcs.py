"""`swarm bridge gcs` against MAVSDK (4.x, from PyPI) as the ground station: a program not written here.

A real swarm runs in real time; the bridge speaks MAVLink 2 over loopback UDP to a
MAVSDK instance configured as a ground station. MAVSDK must see every robot as its
own system, read the emulator's positions, reach the right robot with arm and
disarm, and see a robot whose process is stopped disconnect and come back.
"""

from __future__ import annotations

import signal
import socket
import time

import msgpack
import numpy as np
import pytest
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action.action import Action
from mavsdk.plugins.mission_raw.mission_raw import MissionRaw
from mavsdk.plugins.telemetry.telemetry import Telemetry

from conftest import SWARM, Children, SwarmWatch, free_udp_port, leftovers, namespace, stop_swarm, until
from swarm.net.session import Keys, ZenohOptions, free_tcp_port

pytestmark = pytest.mark.process

BASE = 11  # system id of robot 0
LEASE = 1.0


def test_a_ground_station_sees_every_robot_and_commands_the_right_one(policies):
    ns, port, udp = namespace(), free_tcp_port(), free_udp_port()
    endpoint, keys = f"tcp/127.0.0.1:{port}", Keys(ns)
    common = ["--mode", "peer", "--connect", endpoint, "--namespace", ns, "--lease", str(LEASE)]
    station = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    station.add_any_connection(f"udpin://127.0.0.1:{udp}")
    with ZenohOptions("router", (), (endpoint,), lease=LEASE).open() as router, Children() as children:
        watch = SwarmWatch(router, keys)
        overrides: dict[int, dict] = {}
        sub = router.declare_subscriber(
            keys.all_robots("override"),
            lambda s: overrides.__setitem__(int(str(s.key_expr).split("/")[-2]), msgpack.unpackb(s.payload.to_bytes())),
        )
        children.start([*SWARM, "coordinator", "--policy", str(policies["convoy"]), *common])
        children.start([*SWARM, "world", *common])
        robots = [children.start([*SWARM, "agent", "--ids", str(i), *common]) for i in range(5)]
        bridge = children.start(
            [
                *SWARM,
                "bridge",
                "gcs",
                "--mavlink",
                f"udpout:127.0.0.1:{udp}",
                "--sysid-base",
                str(BASE),
                "--origin",
                "47.397742,8.545594,488",
                *common,
            ]
        )
        stopped = None
        try:
            systems = until(
                lambda: (lambda s: s if len(s) == 5 else None)(station.get_systems()),
                30,
                "MAVSDK did not see 5 systems",
            )
            by_robot = {s.get_system_id() - BASE: s for s in systems}
            assert sorted(by_robot) == [0, 1, 2, 3, 4]
            telemetry = {i: Telemetry(s) for i, s in by_robot.items()}
            until(lambda: all(s.is_connected() for s in systems), 30, "not every system connected")
            until(lambda: all(t.armed() for t in telemetry.values()), 30, "MAVSDK never heard every robot armed")

            # Positions: MAVSDK's NED against the world's poses at the same moment (robots move < 0.2 m/s), once
            # MAVSDK has heard every robot's position.
            watch.wait_for(lambda w: len(w.envs) > 10, 30)

            def agree() -> bool:
                poses = np.array(watch.envs[-1][1]["poses"])
                neds = {i: t.position_velocity_ned().position for i, t in telemetry.items()}
                return all(
                    abs(n.north_m - poses[i, 1]) < 0.1 and abs(n.east_m - poses[i, 0]) < 0.1 for i, n in neds.items()
                )

            until(agree, 30, "MAVSDK's positions never agreed with the world's poses")

            # Its mission list is empty (answered: a download of nothing; MAVSDK raises on a timeout).
            assert MissionRaw(by_robot[1]).download_mission() == []

            # Disarm robot 2 through MAVSDK: robot 2, and no other, is held; armed again, it moves again.
            Action(by_robot[2]).disarm()
            until(lambda: overrides.get(2, {}).get("armed") is False, 30, "robot 2's override never said disarmed")
            until(lambda: not telemetry[2].armed(), 30, "MAVSDK never saw robot 2 disarmed")
            assert all(overrides.get(i, {}).get("armed", True) for i in (0, 1, 3, 4))
            assert all(telemetry[i].armed() for i in (0, 1, 3, 4))
            start = len(watch.envs) + 15  # past what was in flight when the override was seen
            watch.wait_for(lambda w: len(w.envs) >= start + 60, 60)  # two seconds of ticks
            moves = np.array([m["poses"] for _, m in watch.envs[start:]])
            travelled = np.abs(moves[-1, :, :2] - moves[0, :, :2]).sum(axis=1)
            assert travelled[2] == 0.0, travelled
            assert (travelled[[0, 1, 3, 4]] > 0.0).all(), travelled
            Action(by_robot[2]).arm()
            until(lambda: overrides[2]["armed"] and telemetry[2].armed(), 30, "robot 2 never armed again")

            # A robot whose process stops (SIGSTOP) is reported disconnected, and connected again (SIGCONT).
            stopped = robots[3]
            stopped.send_signal(signal.SIGSTOP)
            until(lambda: not by_robot[3].is_connected(), 30, "MAVSDK never saw robot 3 disconnect")
            assert all(by_robot[i].is_connected() for i in (0, 1, 2, 4))
            stopped.send_signal(signal.SIGCONT)
            stopped = None
            until(lambda: by_robot[3].is_connected(), 30, "robot 3 never came back")
        finally:
            if stopped is not None:
                stopped.send_signal(signal.SIGCONT)
            sub.undeclare()
            watch.close()
            station.destroy()
            stop_swarm(router, keys, children.procs)
    assert bridge.returncode == 0
    assert leftovers(ns) == []


def test_guided_velocity_drives_one_robot_bad_input_is_counted_and_silence_returns_it_to_hold(policies):
    """pymavlink as a bare ground station: GUIDED with velocity setpoints drives robot 1 north; 3 s without a
    setpoint put it in HOLD. Garbage bytes, a command for a system that is none of the robots, a NaN setpoint and
    one far over the robot's speed are dropped or clipped, counted on the bridge's status, and crash nothing."""
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    mav = mavutil.mavlink
    ns, port, udp = namespace(), free_tcp_port(), free_udp_port()
    endpoint, keys = f"tcp/127.0.0.1:{port}", Keys(ns)
    common = ["--mode", "peer", "--connect", endpoint, "--namespace", ns]
    gcs = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{udp}", source_system=255, source_component=190, dialect="ardupilotmega"
    )
    with ZenohOptions("router", (), (endpoint,)).open() as router, Children() as children:
        watch = SwarmWatch(router, keys)
        bridge_status: dict = {}
        sub = router.declare_subscriber(
            keys.bridge_status("gcs"), lambda s: bridge_status.update(msgpack.unpackb(s.payload.to_bytes()))
        )
        children.start([*SWARM, "coordinator", "--policy", str(policies["convoy"]), *common])
        children.start([*SWARM, "world", *common])
        for i in range(5):
            children.start([*SWARM, "agent", "--ids", str(i), *common])
        bridge = children.start(
            [*SWARM, "bridge", "gcs", "--mavlink", f"udpout:127.0.0.1:{udp}", "--sysid-base", str(BASE), *common]
        )
        heartbeats: dict[int, object] = {}

        def pump(seconds: float) -> None:
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline:
                msg = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.05)
                if msg is not None:
                    heartbeats[msg.get_srcSystem()] = msg

        try:
            until(lambda: pump(0.2) or len(heartbeats) == 5, 30, "no heartbeat from every robot")
            assert sorted(heartbeats) == list(range(BASE, BASE + 5))
            raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            rng = np.random.default_rng(5)
            for _ in range(200):
                raw.sendto(rng.bytes(int(rng.integers(1, 280))), next(iter(gcs.clients)))  # the bridge's address
            raw.close()
            gcs.mav.command_long_send(99, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
            # No parameters: a PARAM_VALUE that counts 0.
            gcs.mav.param_request_list_send(BASE + 4, 1)
            counted = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
            assert counted is not None and counted.get_srcSystem() == BASE + 4 and counted.param_count == 0
            # Its AUTOPILOT_VERSION: MAVLink 2, and a uid of its own.
            uids = set()
            for i in (0, 1):
                gcs.mav.command_long_send(
                    BASE + i, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0
                )
                version = gcs.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=5)
                assert version is not None and version.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                uids.add((version.get_srcSystem(), version.uid))
            assert len({uid for _, uid in uids}) == 2 and {s for s, _ in uids} == {BASE, BASE + 1}

            robot = 1
            gcs.mav.set_mode_send(BASE + robot, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15)  # GUIDED
            until(lambda: pump(0.2) or heartbeats[BASE + robot].custom_mode == 15, 30, "robot 1 never in GUIDED")
            velocity_only = 0b110111000111  # ignore position, acceleration, yaw and yaw rate
            setpoint = lambda vx, vy: gcs.mav.set_position_target_local_ned_send(  # noqa: E731
                0, BASE + robot, 1, mav.MAV_FRAME_LOCAL_NED, velocity_only, 0, 0, 0, vx, vy, 0, 0, 0, 0, 0, 0
            )
            setpoint(float("nan"), 0.0)
            setpoint(5.0, 0.0)  # 5 m/s north: clipped to the robot's speed
            before = np.array(watch.envs[-1][1]["poses"][robot])
            for _ in range(15):  # 3 s at 5 Hz
                setpoint(0.1, 0.0)
                silent_from = time.monotonic()  # the last setpoint's send: the timeout runs from its arrival
                pump(0.2)
            after = np.array(watch.envs[-1][1]["poses"][robot])
            assert after[1] - before[1] > 0.1, (before, after)  # north
            assert abs(after[0] - before[0]) < 0.1, (before, after)
            until(lambda: pump(0.1) or heartbeats[BASE + robot].custom_mode == 4, 60, "robot 1 never went to HOLD")
            assert time.monotonic() - silent_from >= 3.0  # not before the setpoint timeout (3 s) ran out
            assert all(heartbeats[BASE + i].custom_mode == 10 for i in (0, 2, 3, 4))  # the others: AUTO
            until(
                lambda: bridge_status.get("rejected", {}).get("setpoint timeout"), 30, "the timeout was never counted"
            )
            counts = bridge_status["rejected"]
            assert counts.get("wrong target") == 1 and counts.get("not finite") == 1, counts
            assert counts.get("clipped") == 1 and counts.get("setpoint timeout") == 1, counts
            assert counts.get("not mavlink", 0) >= 100, counts
            assert bridge.poll() is None
        finally:
            sub.undeclare()
            watch.close()
            stop_swarm(router, keys, children.procs)
            gcs.close()
    assert bridge.returncode == 0
    assert leftovers(ns) == []
