"""The vehicles bridge as a pure state machine: real vehicles stand in for emulated robots (``swarm bridge
vehicles``; the shell is ``swarm.bridge.vehicles``).

For each vehicle its LOCAL_POSITION_NED and ATTITUDE become its robot's pose on the robot's ``vehicle`` key (the
world then uses it in place of simulating the robot), and the robot's command becomes a velocity setpoint, sent as
each command arrives (and at least at :data:`SETPOINT_RATE`):

- ArduPilot Rover: GUIDED (mode 15) and SET_POSITION_TARGET_LOCAL_NED with the velocity and yaw-rate fields;
- PX4: the same setpoints, streaming :data:`swarm.mavlink.OFFBOARD_LEAD` before the switch to OFFBOARD (main
  mode 6), as PX4 demands.

The bridge sends its own HEARTBEAT as an onboard controller. A vehicle with no heartbeat for
:data:`swarm.mavlink.VEHICLE_TIMEOUT` is lost (on the bridge's status) and gets nothing until it is back. The
bridge never arms a vehicle: an operator does. Stale controller input — no command from the robot for
``emulator.command_timeout``, or the robot's token down — means zero velocity and HOLD (ArduPilot HOLD; PX4
AUTO_LOITER).

No socket, no clock, no thread: the shell parses each vehicle's MAVLink and feeds
:meth:`VehicleNode.handle`, :meth:`VehicleNode.command`, :meth:`VehicleNode.alive` and
:meth:`VehicleNode.tend`, and sends (to the vehicle of the robot named) or puts what they return.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

from pymavlink import mavutil

from swarm import wire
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
from swarm.nodes.effects import Effect, Put, Send
from swarm.nodes.team import Liveliness
from swarm.run import RunSpec

mav = mavutil.mavlink
SETPOINT_RATE = 10.0  # Hz: ArduPilot wants ≥ 5, PX4 > 2
HEARTBEAT_PERIOD = 1.0  # s
MODE_RETRY = 1.0  # s between mode requests the vehicle has not yet followed
# SET_POSITION_TARGET_LOCAL_NED type mask: use vx, vy, vz and yaw rate; ignore position, acceleration, yaw.
VELOCITY_AND_YAW_RATE = 0b010111000111
AUTOPILOTS = ("ardupilot", "px4")


@dataclass
class Vehicle:
    """One real vehicle and what the bridge knows of it."""

    robot: int
    system: int = 0  # the vehicle's system id, from its heartbeat (the bridge speaks as it: an onboard controller)
    component: int = 1
    heard_at: float = -math.inf  # its latest heartbeat (s)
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


class VehicleNode:
    """The vehicles side of one swarm (see the module docstring): the vehicles standing in for ``robots``."""

    def __init__(self, spec: RunSpec, robots: list[int], autopilot: str, now: float):
        self.spec, self.autopilot = spec, autopilot
        self.model = spec.model()
        self.command_timeout = self.model.table["emulator"]["command_timeout"] / spec.speed
        self.vehicles = {robot: Vehicle(robot) for robot in robots}
        self.commands: dict[int, tuple[float, float, float]] = {}  # robot -> (v, ω, arrival)
        self.started = now
        self.heartbeat_at = now  # when the bridge's next heartbeat is due
        self.tokens = Liveliness()  # the robots'

    # --- the swarm's side ------------------------------------------------------------

    def alive(self, role: str, ident: str, up: bool) -> None:
        """A robot's liveliness token appeared (``up``) or dropped."""
        self.tokens.alive(role, ident, up)

    def command(self, msg: dict, now: float) -> list[Effect]:
        """A robot's command: on to its vehicle at once (:meth:`tend` only keeps the stream up)."""
        self.commands[msg["robot"]] = (msg["linear"], msg["angular"], now)
        return self.drive(self.vehicles[msg["robot"]], now)

    def fresh_command(self, robot: int, now: float) -> tuple[float, float] | None:
        """The robot's command if it is fresh and the robot is up; None means stale: stop and hold."""
        command = self.commands.get(robot)
        if command is None or now - command[2] > self.command_timeout or not self.tokens.up("agent", str(robot)):
            return None
        return command[0], command[1]

    # --- the vehicle's side ----------------------------------------------------------

    def handle(self, robot: int, msg, now: float) -> list[Effect]:
        """One message from robot ``robot``'s vehicle; its pose to put, when it gave one."""
        vehicle, kind = self.vehicles[robot], msg.get_type()
        if kind == "BAD_DATA":
            vehicle.counts[refusal(msg)] += 1
            return []
        if vehicle.system and msg.get_srcSystem() != vehicle.system:
            vehicle.counts["another system"] += 1
            return []
        if kind == "HEARTBEAT":
            if msg.type in (mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER):
                return []  # not the vehicle
            if not vehicle.system:
                vehicle.system, vehicle.component = msg.get_srcSystem(), msg.get_srcComponent()
            vehicle.heard_at = now
            vehicle.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            vehicle.custom_mode = msg.custom_mode
        elif kind == "LOCAL_POSITION_NED":
            if not (math.isfinite(msg.x) and math.isfinite(msg.y)):
                vehicle.counts["not finite"] += 1
                return []
            vehicle.north, vehicle.east = msg.x, msg.y
            pose = pose_of(vehicle.north, vehicle.east, vehicle.yaw)
            return [Put("vehicle", robot, wire.encode("vehicle", tick=0, robot=robot, pose=pose))]
        elif kind == "ATTITUDE":
            if not math.isfinite(msg.yaw):
                vehicle.counts["not finite"] += 1
                return []
            vehicle.yaw = msg.yaw
        return []

    def _ask_mode(self, vehicle: Vehicle, mode: int, now: float, out: list[Effect]) -> None:
        """MAV_CMD_DO_SET_MODE, again every :data:`MODE_RETRY` until the vehicle reports it."""
        if vehicle.custom_mode == mode or now - vehicle.mode_asked_at < MODE_RETRY:
            return
        vehicle.mode_asked_at = now
        main, sub = set_mode_parameters(self.autopilot, mode)
        ask = mav.MAVLink_command_long_message(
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
        out.append(Send(vehicle.robot, ask))

    def _setpoint(self, vehicle: Vehicle, linear: float, angular: float, now: float, out: list[Effect]) -> None:
        psi = float(yaw_of(vehicle.yaw))  # the map between yaw and heading is its own inverse
        v_north, v_east, yaw_rate = body_setpoint(linear, angular, psi)
        boot_ms = int((now - self.started) * 1e3) & 0xFFFFFFFF
        setpoint = mav.MAVLink_set_position_target_local_ned_message(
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
        out.append(Send(vehicle.robot, setpoint))
        vehicle.setpoints += 1
        vehicle.setpoint_at = now

    def drive(self, vehicle: Vehicle, now: float) -> list[Effect]:
        """One setpoint period of one vehicle: the robot's command, or zero and HOLD when it is stale."""
        out: list[Effect] = []
        if not vehicle.system or vehicle.lost(now):
            vehicle.streaming_since = None
            return out
        drive_mode, hold_mode = drive_and_hold(self.autopilot)
        command = self.fresh_command(vehicle.robot, now)
        if command is None:
            vehicle.streaming_since = None
            self._setpoint(vehicle, 0.0, 0.0, now, out)
            self._ask_mode(vehicle, hold_mode, now, out)
            return out
        if vehicle.streaming_since is None:
            vehicle.streaming_since = now
        self._setpoint(vehicle, *command, now, out)
        # PX4 takes OFFBOARD only once setpoints have been streaming; ArduPilot takes GUIDED at once.
        if vehicle.armed and (self.autopilot != "px4" or now - vehicle.streaming_since >= OFFBOARD_LEAD):
            self._ask_mode(vehicle, drive_mode, now, out)
        return out

    def tend(self, now: float) -> list[Effect]:
        """A setpoint period: the bridge's heartbeat to every vehicle when due, and a setpoint to each vehicle
        that has had none for most of a period."""
        out: list[Effect] = []
        beat = now >= self.heartbeat_at
        if beat:
            self.heartbeat_at = now + HEARTBEAT_PERIOD
        for vehicle in self.vehicles.values():
            if beat:
                heartbeat = mav.MAVLink_heartbeat_message(
                    mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3
                )
                out.append(Send(vehicle.robot, heartbeat))
            if now - vehicle.setpoint_at >= 0.9 / SETPOINT_RATE:
                out += self.drive(vehicle, now)
        return out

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
