"""``swarm bridge vehicles``: real vehicles stand in for emulated robots.

For each ``--vehicle I=ENDPOINT`` the vehicle's LOCAL_POSITION_NED and ATTITUDE
become robot ``I``'s pose on the robot's ``vehicle`` key (the world then uses it
in place of simulating the robot), and the robot's command becomes a velocity
setpoint, sent as each command arrives (and at least at :data:`SETPOINT_RATE`):

- ArduPilot Rover: GUIDED (mode 15) and SET_POSITION_TARGET_LOCAL_NED with the
  velocity and yaw-rate fields;
- PX4: the same setpoints, streaming :data:`swarm.mavlink.OFFBOARD_LEAD` before
  the switch to OFFBOARD (main mode 6), as PX4 demands.

The bridge sends its own HEARTBEAT as an onboard controller. A vehicle with no
heartbeat for :data:`swarm.mavlink.VEHICLE_TIMEOUT` is lost (on the bridge's
status) and gets nothing until it is back. The bridge never arms a vehicle: an
operator does. Stale controller input — no command from the robot for
``emulator.command_timeout``, or the robot's token down — means zero velocity and
HOLD (ArduPilot HOLD; PX4 AUTO_LOITER).
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from functools import partial
from typing import Any

from pymavlink import mavutil

from swarm import wire
from swarm.bridge.link import open_link, receiving
from swarm.mavlink import (
    OFFBOARD_LEAD,
    VEHICLE_TIMEOUT,
    body_setpoint,
    drive_and_hold,
    pose_of,
    refusal,
    set_mode_parameters,
    yaw_of,
)
from swarm.net.process import Participant
from swarm.net.session import Presence, Received
from swarm.run import RunSpec

mav = mavutil.mavlink
SETPOINT_RATE = 10.0  # Hz: ArduPilot wants ≥ 5, PX4 > 2
HEARTBEAT_PERIOD = 1.0  # s
MODE_RETRY = 1.0  # s between mode requests the vehicle has not yet followed
STATUS_PERIOD = 0.5  # s
# SET_POSITION_TARGET_LOCAL_NED type mask: use vx, vy, vz and yaw rate; ignore position, acceleration, yaw.
VELOCITY_AND_YAW_RATE = 0b010111000111
AUTOPILOTS = ("ardupilot", "px4")


@dataclass
class Vehicle:
    """One real vehicle and what the bridge knows of it."""

    robot: int
    conn: Any  # pymavlink's connection and encoder (untyped)
    encoder: Any = None
    system: int = 0  # the vehicle's system id, from its heartbeat
    component: int = 1
    heard_at: float = -math.inf  # its latest heartbeat (monotonic s)
    armed: bool = False
    custom_mode: int = -1
    north: float | None = None
    east: float | None = None
    yaw: float = 0.0
    streaming_since: float | None = None  # when the current run of fresh setpoints began
    mode_asked_at: float = -math.inf
    setpoints: int = 0
    setpoint_at: float = -math.inf
    counts: Counter[str] = field(default_factory=Counter)

    def lost(self, now: float) -> bool:
        return now - self.heard_at > VEHICLE_TIMEOUT


class VehicleBridge:
    """The vehicles side of one swarm (see the module docstring)."""

    def __init__(
        self,
        participant: Participant,
        spec: RunSpec,
        endpoints: dict[int, str],
        autopilot: str,
        signing_key: bytes | None = None,
    ):
        self.p, self.spec, self.autopilot = participant, spec, autopilot
        self.model = spec.model()
        self.command_timeout = self.model.table["emulator"]["command_timeout"] / spec.speed
        self.vehicles: dict[int, Vehicle] = {}
        for robot, url in endpoints.items():
            conn = open_link(url, 1, mav.MAV_COMP_ID_ONBOARD_COMPUTER, signing_key)
            self.vehicles[robot] = Vehicle(robot, conn, conn.mav)
        self.commands: dict[int, tuple[float, float, float]] = {}  # robot -> (v, ω, arrival)
        self.lock = threading.Lock()
        self.started = time.monotonic()
        self.presence = Presence(participant.session, participant.keys, roles=("agent",))
        box, keys = participant.mailbox, participant.keys
        box.serve(self._on_cmd)
        for robot in self.vehicles:
            box.subscribe(participant.session, keys.robot(robot, "cmd"), "cmd")
        participant.announce()

    # --- the swarm's side ------------------------------------------------------------

    def _on_cmd(self, got: Received) -> None:
        """A robot's command: on to its vehicle at once (the loop only keeps the stream up)."""
        robot = got.msg["robot"]
        with self.lock:
            self.commands[robot] = (got.msg["linear"], got.msg["angular"], got.at)
            self.drive(self.vehicles[robot], time.monotonic())

    def fresh_command(self, robot: int, now: float) -> tuple[float, float] | None:
        """The robot's command if it is fresh and the robot is up; None means stale: stop and hold."""
        command = self.commands.get(robot)
        if command is None or now - command[2] > self.command_timeout or not self.presence.up("agent", str(robot)):
            return None
        return command[0], command[1]

    # --- the vehicle's side ----------------------------------------------------------

    def handle(self, vehicle: Vehicle, msg, now: float) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            vehicle.counts[refusal(msg)] += 1
            return
        if vehicle.system and msg.get_srcSystem() != vehicle.system:
            vehicle.counts["another system"] += 1
            return
        if kind == "HEARTBEAT":
            if msg.type in (mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER):
                return  # not the vehicle
            if not vehicle.system:
                vehicle.system, vehicle.component = msg.get_srcSystem(), msg.get_srcComponent()
                vehicle.encoder.srcSystem = vehicle.system  # an onboard controller shares its vehicle's id
            vehicle.heard_at = now
            vehicle.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            vehicle.custom_mode = msg.custom_mode
        elif kind == "LOCAL_POSITION_NED":
            if not (math.isfinite(msg.x) and math.isfinite(msg.y)):
                vehicle.counts["not finite"] += 1
                return
            vehicle.north, vehicle.east = msg.x, msg.y
            self._publish_pose(vehicle)
        elif kind == "ATTITUDE":
            if not math.isfinite(msg.yaw):
                vehicle.counts["not finite"] += 1
                return
            vehicle.yaw = msg.yaw

    def _publish_pose(self, vehicle: Vehicle) -> None:
        assert vehicle.north is not None and vehicle.east is not None, "a pose once the vehicle gave its position"
        self.p.out.put(
            self.p.keys.robot(vehicle.robot, "vehicle"),
            wire.encode("vehicle", tick=0, robot=vehicle.robot, pose=pose_of(vehicle.north, vehicle.east, vehicle.yaw)),
        )

    def _ask_mode(self, vehicle: Vehicle, mode: int, now: float) -> None:
        """MAV_CMD_DO_SET_MODE, again every :data:`MODE_RETRY` until the vehicle reports it."""
        if vehicle.custom_mode == mode or now - vehicle.mode_asked_at < MODE_RETRY:
            return
        vehicle.mode_asked_at = now
        main, sub = set_mode_parameters(self.autopilot, mode)
        vehicle.encoder.command_long_send(
            vehicle.system,
            vehicle.component,
            mav.MAV_CMD_DO_SET_MODE,
            0,
            mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            main,
            sub,
            0,
            0,
            0,
            0,
        )

    def _setpoint(self, vehicle: Vehicle, linear: float, angular: float) -> None:
        psi = float(yaw_of(vehicle.yaw))  # the map between yaw and heading is its own inverse
        v_north, v_east, yaw_rate = body_setpoint(linear, angular, psi)
        boot_ms = int((time.monotonic() - self.started) * 1e3) & 0xFFFFFFFF
        vehicle.encoder.set_position_target_local_ned_send(
            boot_ms,
            vehicle.system,
            vehicle.component,
            mav.MAV_FRAME_LOCAL_NED,
            VELOCITY_AND_YAW_RATE,
            0,
            0,
            0,
            v_north,
            v_east,
            0,
            0,
            0,
            0,
            0,
            yaw_rate,
        )
        vehicle.setpoints += 1
        vehicle.setpoint_at = time.monotonic()

    def drive(self, vehicle: Vehicle, now: float) -> None:
        """One setpoint period of one vehicle: the robot's command, or zero and HOLD when it is stale."""
        if not vehicle.system or vehicle.lost(now):
            vehicle.streaming_since = None
            return
        drive_mode, hold_mode = drive_and_hold(self.autopilot)
        command = self.fresh_command(vehicle.robot, now)
        if command is None:
            vehicle.streaming_since = None
            self._setpoint(vehicle, 0.0, 0.0)
            self._ask_mode(vehicle, hold_mode, now)
            return
        if vehicle.streaming_since is None:
            vehicle.streaming_since = now
        self._setpoint(vehicle, *command)
        # PX4 takes OFFBOARD only once setpoints have been streaming; ArduPilot takes GUIDED at once.
        if vehicle.armed and (self.autopilot != "px4" or now - vehicle.streaming_since >= OFFBOARD_LEAD):
            self._ask_mode(vehicle, drive_mode, now)

    def status(self, now: float) -> bytes:
        counts: Counter[str] = Counter()
        for v in self.vehicles.values():
            counts.update(v.counts)
        return wire.encode(
            "bridge",
            tick=0,
            rejected=dict(counts),
            vehicles=[
                {
                    "robot": v.robot,
                    "system": v.system,
                    "armed": v.armed,
                    "mode": v.custom_mode,
                    "lost": v.lost(now),
                    "setpoints": v.setpoints,
                }
                for v in self.vehicles.values()
            ],
        )

    # --- the loops -------------------------------------------------------------------

    def run(self) -> None:
        threads = [
            receiving(v.conn, self.p.stop, self.lock, partial(self.handle, v), f"vehicle-{v.robot}")
            for v in self.vehicles.values()
        ]
        next_heartbeat = next_status = 0.0
        period = 1.0 / SETPOINT_RATE
        next_setpoint = time.monotonic()
        try:
            while not self.p.stop.is_set():
                next_setpoint += period
                self.p.stop.wait(max(next_setpoint - time.monotonic(), 0.0))
                now = time.monotonic()
                with self.lock:
                    for vehicle in self.vehicles.values():
                        if now >= next_heartbeat:
                            vehicle.encoder.heartbeat_send(
                                mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE
                            )
                        if now - vehicle.setpoint_at >= 0.9 * period:
                            self.drive(vehicle, now)
                    if now >= next_heartbeat:
                        next_heartbeat = now + HEARTBEAT_PERIOD
                    if now >= next_status:
                        next_status = now + STATUS_PERIOD
                        self.p.out.put(self.p.keys.bridge_status("vehicles"), self.status(now))
        finally:
            for t in threads:
                t.join(timeout=1.0)
            for vehicle in self.vehicles.values():
                vehicle.conn.close()
