"""`swarm bridge vehicles`: a vehicle (a pymavlink rover, tests/fake_vehicle.py) stands in for robot 0.

A real swarm runs in real time; the vehicle's positions become robot 0's pose in the
world, robot 0's commands reach the vehicle as velocity setpoints, the bridge puts
it in its driving mode (ArduPilot GUIDED at once; PX4 OFFBOARD only after a second of
setpoints), holds it when robot 0 goes quiet, marks it lost when its heartbeats
stop, and never arms it.
"""

from __future__ import annotations

import signal
import socket
import time

import msgpack
import numpy as np
import pytest
from fake_vehicle import GUIDED, HOLD, PX4_LOITER, PX4_OFFBOARD, FakeVehicle

from conftest import (
    SWARM,
    Children,
    SwarmWatch,
    assert_refused,
    free_udp_port,
    leftovers,
    namespace,
    stop_swarm,
    swarm_here,
    until,
)
from swarm.mavlink import OFFBOARD_LEAD
from swarm.net.session import Keys, ZenohOptions, free_tcp_port


def start_swarm(children: Children, policies, common: list[str]) -> list:
    children.start([*SWARM, "coordinator", "--policy", str(policies["convoy"]), *common])
    children.start([*SWARM, "world", *common])
    return [children.start([*SWARM, "agent", "--ids", str(i), *common]) for i in range(5)]


class BridgeStatus:
    """The vehicles bridge's latest status, and how many have come (one every 0.5 s while it runs)."""

    def __init__(self) -> None:
        self.latest: dict = {}
        self.count = 0

    def heard(self, sample) -> None:
        self.latest.update(msgpack.unpackb(sample.payload.to_bytes()))
        self.count += 1

    def watch(self, count: int) -> None:
        """A window for watching an absence, of the bridge's own pace: ``count`` more of its statuses (the first may
        come at once, the rest 0.5 s apart), not a fixed time."""
        start = self.count
        until(lambda: self.count >= start + count, 30, "the bridge's status stopped coming")


def rate(times: list[float], since: float, until_: float) -> float:
    return sum(since <= t < until_ for t in times) / (until_ - since)


@pytest.mark.process
def test_an_ardupilot_rover_stands_in_for_robot_0(policies):
    ns, port, udp = namespace(), free_tcp_port(), free_udp_port()
    endpoint, keys = f"tcp/127.0.0.1:{port}", Keys(ns)
    common = ["--mode", "peer", "--connect", endpoint, "--namespace", ns]
    with (
        ZenohOptions("router", (), (endpoint,)).open() as router,
        Children() as children,
        FakeVehicle(udp, "ardupilot") as rover,
    ):
        watch = SwarmWatch(router, keys)
        bridge_status = BridgeStatus()
        status = bridge_status.latest
        sub = router.declare_subscriber(keys.bridge_status("vehicles"), bridge_status.heard)
        robots = start_swarm(children, policies, common)
        bridge = children.start([*SWARM, "bridge", "vehicles", "--vehicle", f"0=udpin:127.0.0.1:{udp}", *common])
        stopped = None
        try:
            until(lambda: rover.custom_mode == GUIDED, 30, "the rover was never put in GUIDED")

            # The world's robot 0 is where the rover says it is (once the world has heard it).
            def agrees() -> bool:
                north, east, _ = rover.pose()
                pose = watch.envs[-1][1]["poses"][0] if watch.envs else (np.inf, np.inf)
                return abs(pose[0] - east) < 0.05 and abs(pose[1] - north) < 0.05

            until(agrees, 30, "the world's robot 0 never stood where the rover is")
            # Setpoints: velocity and yaw rate in the local frame, at least one every 6 of the world's ticks (5 Hz
            # when the world keeps its 30 Hz; counted by the swarm's own ticks, so a busy machine slows both).
            tick, sent, t = len(watch.envs), len(rover.setpoints), time.monotonic()
            watch.wait_for(lambda w: len(w.envs) >= tick + 60, 60)
            assert len(rover.setpoints) - sent >= 10, (len(rover.setpoints) - sent, "setpoints in 60 ticks")
            print(f"\nsetpoints at {rate([s[0] for s in rover.setpoints], t, time.monotonic()):.1f} Hz")
            assert {s[4] for s in rover.setpoints} == {0b010111000111} and {s[5] for s in rover.setpoints} == {1}
            assert any(abs(s[1]) + abs(s[2]) + abs(s[3]) > 0 for s in rover.setpoints[-20:])

            # Robot 0 goes quiet (SIGSTOP): zero setpoints and HOLD; back (SIGCONT): GUIDED again.
            stopped = robots[0]
            stopped.send_signal(signal.SIGSTOP)
            until(lambda: rover.custom_mode == HOLD, 30, "the rover was not held when robot 0 went quiet")
            held_from = len(rover.setpoints)  # held: every setpoint from here on is a standstill
            until(lambda: len(rover.setpoints) >= held_from + 5, 30, "no setpoint while held")
            held = rover.setpoints[held_from:]  # the first may have been on its way as the mode changed
            assert all(s[1] == s[2] == s[3] == 0.0 for s in held[1:]), held
            stopped.send_signal(signal.SIGCONT)
            stopped = None
            until(lambda: rover.custom_mode == GUIDED, 30, "the rover was not driven again")

            # Bad bytes and a NaN position on the vehicle's link: counted; the bridge goes on.
            raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            rng = np.random.default_rng(3)
            for _ in range(100):
                raw.sendto(rng.bytes(int(rng.integers(1, 200))), ("127.0.0.1", udp))
            raw.close()
            with rover.lock:
                rover.conn.mav.local_position_ned_send(0, float("nan"), 0.0, 0.0, 0.0, 0.0, 0.0)
            until(lambda: status.get("rejected", {}).get("not finite") == 1, 30, "the NaN position was not counted")
            assert status["rejected"].get("not mavlink", 0) >= 50

            # Heartbeats stop: lost within 3–4.5 s, no setpoints while lost; the operator disarms meanwhile.
            rover.heartbeats = False
            until(lambda: status["vehicles"][0]["lost"], 30, "the vehicle was never marked lost")
            silent = time.monotonic() - rover.heartbeat_at  # since its last heartbeat (the status comes every 0.5 s)
            assert silent >= 3.0, silent  # not before its 3 s of silence (a busy machine only makes it later)
            print(f"lost {silent:.2f} s after the last heartbeat")
            lost_at = time.monotonic()
            rover.armed = False
            bridge_status.watch(3)  # a window to see none come: at least 1 s of the bridge's statuses
            assert not [s for s in rover.setpoints if s[0] > lost_at + 0.2]
            rover.heartbeats = True
            until(lambda: not status["vehicles"][0]["lost"], 30, "the vehicle was never back")
            bridge_status.watch(4)  # a window to see it not armed: at least 1.5 s of the bridge's statuses
            assert not rover.armed and rover.arm_requests == 0  # the bridge never arms it
            assert bridge.poll() is None
        finally:
            if stopped is not None:
                stopped.send_signal(signal.SIGCONT)
            sub.undeclare()
            watch.close()
            stop_swarm(router, keys, children.procs)
    assert bridge.returncode == 0
    assert leftovers(ns) == []


@pytest.mark.process
def test_a_px4_rover_gets_setpoints_a_second_before_offboard(policies):
    ns, port, udp = namespace(), free_tcp_port(), free_udp_port()
    endpoint, keys = f"tcp/127.0.0.1:{port}", Keys(ns)
    common = ["--mode", "peer", "--connect", endpoint, "--namespace", ns]
    with (
        ZenohOptions("router", (), (endpoint,)).open() as router,
        Children() as children,
        FakeVehicle(udp, "px4") as rover,
    ):
        start_swarm(children, policies, common)
        bridge = children.start(
            [*SWARM, "bridge", "vehicles", "--vehicle", f"0=udpin:127.0.0.1:{udp}", "--autopilot", "px4", *common]
        )
        try:
            until(lambda: rover.custom_mode == PX4_OFFBOARD, 30, "the rover never went OFFBOARD")
            switched = rover.modes[-1][0]
            # On the bridge's clock (each setpoint's time_boot_ms), not on the rover's: a first setpoint that reached
            # a busy rover late made the stream look shorter than it was (0.998 s, once).
            before = rover.setpoints_before_mode[-1]
            streamed_ms = rover.setpoint_boot_ms[before - 1] - rover.setpoint_boot_ms[0]
            assert streamed_ms >= OFFBOARD_LEAD * 1e3, streamed_ms
            received = switched - rover.setpoints[0][0]
            print(f"\nOFFBOARD after {streamed_ms} ms of setpoints ({received:.2f} s as the rover received them)")
            assert rover.refused_offboard == 0  # it never asked before the setpoints streamed
            streamed = sum(s[0] >= switched for s in rover.setpoints)
            until(lambda: sum(s[0] >= switched for s in rover.setpoints) >= streamed + 10, 30, "setpoints stopped")
            assert PX4_LOITER != rover.custom_mode and rover.arm_requests == 0
            assert bridge.poll() is None
        finally:
            stop_swarm(router, keys, children.procs)
    assert bridge.returncode == 0
    assert leftovers(ns) == []


@pytest.mark.parametrize(
    "args, expected",
    [
        (["--vehicle", "zero=udpin:127.0.0.1:1"], "expected ROBOT=ENDPOINT"),
        (["--vehicle", "0=udpin:127.0.0.1:1", "--vehicle", "0=udpin:127.0.0.1:2"], "robot 0 is given twice"),
        (["--vehicle", "0=udpin:127.0.0.1:1", "--autopilot", "inav"], "--autopilot 'inav'"),
    ],
)
def test_bad_vehicle_options_are_one_line_errors(args, expected):
    assert_refused(swarm_here("bridge", "vehicles", *args), expected)


@pytest.mark.process
def test_with_signing_an_unsigned_vehicle_is_not_taken_for_robot_0(policies, tmp_path):
    """`--signing-key`: the vehicle's unsigned positions are refused and counted (robot 0 stays simulated);
    signed with the key, they are robot 0's."""
    import hashlib

    ns, port, udp = namespace(), free_tcp_port(), free_udp_port()
    endpoint, keys = f"tcp/127.0.0.1:{port}", Keys(ns)
    common = ["--mode", "peer", "--connect", endpoint, "--namespace", ns]
    key_file = tmp_path / "signing.key"
    key_file.write_text("rover-passphrase\n")
    with (
        ZenohOptions("router", (), (endpoint,)).open() as router,
        Children() as children,
        FakeVehicle(udp, "ardupilot", north=1.1, east=-0.9) as rover,
    ):
        watch = SwarmWatch(router, keys)
        bridge_status = BridgeStatus()
        status = bridge_status.latest
        sub = router.declare_subscriber(keys.bridge_status("vehicles"), bridge_status.heard)
        start_swarm(children, policies, common)
        children.start(
            [
                *SWARM,
                "bridge",
                "vehicles",
                "--vehicle",
                f"0=udpin:127.0.0.1:{udp}",
                "--signing-key",
                str(key_file),
                *common,
            ]
        )
        try:
            until(lambda: status.get("rejected", {}).get("unsigned", 0) >= 20, 30, "unsigned positions not counted")
            pose = watch.envs[-1][1]["poses"][0]
            assert abs(pose[0] - -0.9) + abs(pose[1] - 1.1) > 0.05, pose  # not the vehicle's
            with rover.lock:
                rover.conn.setup_signing(hashlib.sha256(b"rover-passphrase").digest(), sign_outgoing=True)
            until(
                lambda: (lambda p: abs(p[0] - rover.pose()[1]) < 0.05 and abs(p[1] - rover.pose()[0]) < 0.05)(
                    watch.envs[-1][1]["poses"][0]
                ),
                10,
                "the signed vehicle was never robot 0",
            )
        finally:
            sub.undeclare()
            watch.close()
            stop_swarm(router, keys, children.procs)
    assert leftovers(ns) == []


@pytest.mark.process
def test_a_bridge_refuses_a_run_it_cannot_serve_in_one_line(policies):
    """Checked against the run the coordinator describes: vehicles need real time; 5 robots from system 252 would
    need ids past 255."""
    import subprocess

    ns, port = namespace(), free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    common = ["--mode", "peer", "--connect", endpoint, "--namespace", ns]
    with ZenohOptions("router", (), (endpoint,)).open(), Children() as children:
        children.start([*SWARM, "coordinator", "--policy", str(policies["convoy"]), "--clock", "lockstep", *common])
        for args, expected in (
            (["vehicles", "--vehicle", "0=udpin:127.0.0.1:1"], "real vehicles run in real time"),
            (["gcs", "--sysid-base", "252"], "need system ids up to 256, past 255"),
        ):
            done = subprocess.run(
                [*SWARM, "bridge", *args, *common], capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL
            )
            assert done.returncode == 2 and done.stderr.count("\n") == 1 and expected in done.stderr, done.stderr
    assert leftovers(ns) == []
