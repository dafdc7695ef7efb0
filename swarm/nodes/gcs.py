"""The ground-station bridge as a pure state machine: MAVLink from ground stations and the swarm's environment in,
MAVLink for them and the operators' overrides out (``swarm bridge gcs``; the shell is ``swarm.bridge.gcs``).

Every robot ``i`` is system ``sysid_base + i``: while its token is up it sends HEARTBEAT every second and its
telemetry at the default rate or the one a ground station asked for, from the world's environment messages. It
answers AUTOPILOT_VERSION, message-interval and message requests, and empty parameter and mission lists. Arming,
modes (AUTO: back to the swarm; HOLD; GUIDED: velocity setpoints drive it, HOLD again after 3 s without one) become
the robot's ``override``. What it cannot take is counted, by reason, in :attr:`GroundStationNode.counts`.

No socket, no clock, no thread: the shell parses MAVLink, feeds :meth:`GroundStationNode.handle`,
:meth:`GroundStationNode.env`, :meth:`GroundStationNode.alive` and :meth:`GroundStationNode.tend`, and sends (with
robot ``i``'s encoder) or puts what they return.
"""

from __future__ import annotations

import hashlib
import math
from collections import Counter

import numpy as np
from pymavlink import mavutil

from swarm import wire
from swarm.mavlink import (
    ROVER_MODE_NAMES,
    ROVER_MODES,
    Operator,
    Origin,
    clip_speed,
    global_position,
    local_ned,
    refusal,
    setpoint_velocity,
    velocity_ned,
)
from swarm.nodes.effects import Effect, Put, Send
from swarm.nodes.team import Liveliness
from swarm.run import RunSpec

mav = mavutil.mavlink
TELEMETRY = (
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mav.MAVLINK_MSG_ID_ATTITUDE,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mav.MAVLINK_MSG_ID_SYS_STATUS,
)
HEARTBEAT_PERIOD = 1.0  # s
OVERRIDE_REFRESH = 0.5  # s: overrides are put again this often (a robot that joins late hears them)
BODY_FRAMES = {mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED, mav.MAV_FRAME_BODY_FRD}
LOCAL_FRAMES = {mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_OFFSET_NED}
# SET_POSITION_TARGET_LOCAL_NED type mask: bits 3–5 ignore vx, vy, vz.
IGNORE_VELOCITY = 0b111000


def robot_uid(namespace: str, robot: int) -> int:
    """AUTOPILOT_VERSION's 64-bit uid of a robot: its own, stable for a namespace."""
    return int.from_bytes(hashlib.sha256(f"{namespace}/{robot}".encode()).digest()[:8], "little") >> 1


class GroundStationNode:
    """The ground-station side of one swarm (see the module docstring)."""

    def __init__(self, spec: RunSpec, namespace: str, sysid_base: int, origin: Origin, rate: float, now: float):
        self.spec, self.origin, self.namespace = spec, origin, namespace
        self.model = spec.model()
        n = self.model.n
        self.n, self.base = n, sysid_base
        self.operators = [Operator() for _ in range(n)]
        self.published: list[tuple | None] = [None] * n
        self.published_at = np.full(n, -math.inf)
        self.default_interval = 1.0 / rate
        self.intervals = [{m: self.default_interval for m in TELEMETRY} for _ in range(n)]
        self.due = [{m: 0.0 for m in (*TELEMETRY, mav.MAVLINK_MSG_ID_HEARTBEAT)} for _ in range(n)]
        self.poses: np.ndarray | None = None
        self.velocity = (np.zeros(n), np.zeros(n))
        self.env_tick = -1
        self.counts: Counter = Counter()
        self.started = now
        self.tokens = Liveliness()  # the robots'

    # --- the swarm's side ------------------------------------------------------------

    def alive(self, role: str, ident: str, up: bool) -> None:
        """A robot's liveliness token appeared (``up``) or dropped."""
        self.tokens.alive(role, ident, up)

    def env(self, msg: dict) -> None:
        """The world's environment message of a tick: every robot's pose (and, from the last, its velocity)."""
        poses, tick = np.array(msg["poses"]), msg["tick"]
        if self.poses is not None and tick > self.env_tick and msg["step"] > 0:
            self.velocity = velocity_ned(self.poses, poses, (tick - self.env_tick) * self.model.dt)
        elif msg["step"] == 0:
            self.velocity = (np.zeros(self.n), np.zeros(self.n))
        if tick > self.env_tick:
            self.poses, self.env_tick = poses, tick

    def _publish_override(self, i: int, now: float, out: list[Effect]) -> None:
        op = self.operators[i]
        mode, velocity = op.command()
        said = (op.armed, op.mode, mode, velocity)
        if said == self.published[i] and now - self.published_at[i] < OVERRIDE_REFRESH:
            return
        self.published[i], self.published_at[i] = said, now
        override = wire.encode(
            "override",
            tick=max(self.env_tick, 0),
            robot=i,
            mode=mode if op.armed else "hold",
            armed=op.armed,
            velocity=[velocity.real, velocity.imag],
        )
        out.append(Put("override", i, override))  # put with the bridge's session named: robots log who overrode them

    # --- the ground station's side ---------------------------------------------------

    def _robot(self, msg, changes: bool) -> int | None:
        """The robot a message is for, or None (counted when it is none of ours)."""
        target = getattr(msg, "target_system", None)
        if target == 0 and not changes:
            return -1  # a request to every system
        i = (target or 0) - self.base
        if not 0 <= i < self.n:
            self.counts["wrong target" if target else "no target"] += 1
            return None
        return i

    def handle(self, msg, now: float) -> list[Effect]:
        """One message from a ground station: what to send back, and the overrides it changes."""
        out: list[Effect] = []
        self._handle(msg, now, out)
        return out

    def _handle(self, msg, now: float, out: list[Effect]) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.counts[refusal(msg)] += 1
            return
        if kind == "HEARTBEAT":
            return
        if kind == "COMMAND_LONG" or kind == "COMMAND_INT":
            self._command(msg, now, out)
        elif kind == "SET_MODE":
            i = self._robot(msg, True)
            if i is not None:
                self._set_mode(i, msg.custom_mode, now, out)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            i = self._robot(msg, True)
            if i is not None:
                self._setpoint(i, msg, now, out)
        elif kind == "MISSION_REQUEST_LIST":
            for i in self._robots_of(msg):
                count = mav.MAVLink_mission_count_message(
                    msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
                )
                out.append(Send(i, count))
        elif kind == "PARAM_REQUEST_LIST":
            for i in self._robots_of(msg):  # no parameters: a count of 0 (index 65535: no parameter in it)
                out.append(Send(i, mav.MAVLink_param_value_message(b"", 0.0, mav.MAV_PARAM_TYPE_REAL32, 0, 65535)))
        else:
            self.counts["ignored"] += 1

    def _robots_of(self, msg) -> list[int]:
        i = self._robot(msg, False)
        return [] if i is None else (list(range(self.n)) if i < 0 else [i])

    def _set_mode(self, i: int, custom_mode: float, now: float, out: list[Effect]) -> bool:
        name = ROVER_MODE_NAMES.get(int(custom_mode)) if math.isfinite(custom_mode) else None
        if name not in ("auto", "hold", "guided"):
            self.counts["unsupported mode"] += 1
            return False
        self.operators[i].set_mode(name, now)
        self._publish_override(i, now, out)
        return True

    def _command(self, msg, now: float, out: list[Effect]) -> None:
        c = msg.command
        changes = c in (mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_DO_SET_MODE)
        robot = self._robot(msg, changes)
        if robot is None:
            return
        robots = list(range(self.n)) if robot == -1 else [robot]
        for i in robots:
            result = self._run_command(i, msg, now, out)
            out.append(
                Send(i, mav.MAVLink_command_ack_message(c, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
            )

    def _run_command(self, i: int, msg, now: float, out: list[Effect]) -> int:
        c = msg.command
        if c == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 not in (0.0, 1.0):
                self.counts["bad parameter"] += 1
                return mav.MAV_RESULT_DENIED
            self.operators[i].armed = msg.param1 == 1.0
            self._publish_override(i, now, out)
            return mav.MAV_RESULT_ACCEPTED
        if c == mav.MAV_CMD_DO_SET_MODE:
            return mav.MAV_RESULT_ACCEPTED if self._set_mode(i, msg.param2, now, out) else mav.MAV_RESULT_DENIED
        if c == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            wanted, interval = int(msg.param1), msg.param2
            if wanted not in TELEMETRY or not math.isfinite(interval):
                return mav.MAV_RESULT_UNSUPPORTED
            self.intervals[i][wanted] = (
                math.inf if interval < 0 else (self.default_interval if interval == 0 else interval * 1e-6)
            )
            self.due[i][wanted] = now
            return mav.MAV_RESULT_ACCEPTED
        if c in (mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            wanted = mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION if c != mav.MAV_CMD_REQUEST_MESSAGE else int(msg.param1)
            if wanted == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                out.append(Send(i, self._autopilot_version(i)))
            elif wanted in TELEMETRY:
                self.due[i][wanted] = now
            else:
                return mav.MAV_RESULT_UNSUPPORTED
            return mav.MAV_RESULT_ACCEPTED
        self.counts["unsupported command"] += 1
        return mav.MAV_RESULT_UNSUPPORTED

    def _setpoint(self, i: int, msg, now: float, out: list[Effect]) -> None:
        op = self.operators[i]
        if msg.type_mask & IGNORE_VELOCITY == IGNORE_VELOCITY or msg.coordinate_frame not in BODY_FRAMES | LOCAL_FRAMES:
            self.counts["not a velocity setpoint"] += 1
            return
        if not (math.isfinite(msg.vx) and math.isfinite(msg.vy)):
            self.counts["not finite"] += 1
            return
        if op.mode != "guided":
            self.counts["setpoint outside guided"] += 1
            return
        psi = float(self.poses[i, 2]) if self.poses is not None else 0.0
        velocity = setpoint_velocity(msg.vx, msg.vy, msg.coordinate_frame in BODY_FRAMES, psi)
        velocity, clipped = clip_speed(velocity, self.model.robot.max_linear_speed)
        if clipped:
            self.counts["clipped"] += 1
        op.drive(velocity, now)
        self._publish_override(i, now, out)

    # --- what each robot sends -------------------------------------------------------

    def _autopilot_version(self, i: int):
        caps = (
            mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        )
        uid = robot_uid(self.namespace, i)
        return mav.MAVLink_autopilot_version_message(
            caps, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid, list(uid.to_bytes(8, "little")) + [0] * 10
        )

    def _heartbeat(self, i: int):
        op = self.operators[i]
        custom = ROVER_MODES[op.mode]
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if op.armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        if op.mode == "guided":
            base |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
        elif op.mode == "auto":
            base |= mav.MAV_MODE_FLAG_AUTO_ENABLED
        state = mav.MAV_STATE_ACTIVE if op.armed else mav.MAV_STATE_STANDBY
        return mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_GROUND_ROVER, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base, custom, state, 3
        )

    def _telemetry(self, i: int, which: int, now: float):
        boot_ms = int((now - self.started) * 1e3) & 0xFFFFFFFF
        if which == mav.MAVLINK_MSG_ID_SYS_STATUS:
            return mav.MAVLink_sys_status_message(0, 0, 0, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0)
        if self.poses is None:
            return None
        north, east, yaw = (float(a) for a in local_ned(self.poses[i]))
        v_north, v_east = float(self.velocity[0][i]), float(self.velocity[1][i])
        if which == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return mav.MAVLink_local_position_ned_message(boot_ms, north, east, 0.0, v_north, v_east, 0.0)
        elif which == mav.MAVLINK_MSG_ID_ATTITUDE:
            return mav.MAVLink_attitude_message(boot_ms, 0.0, 0.0, yaw, 0.0, 0.0, 0.0)
        lat, lon = global_position(self.origin, north, east)
        heading = int(round(math.degrees(yaw) % 360.0 * 100)) % 36000
        return mav.MAVLink_global_position_int_message(
            boot_ms,
            int(round(float(lat) * 1e7)),
            int(round(float(lon) * 1e7)),
            int(round(self.origin.alt * 1e3)),
            0,
            int(round(v_north * 100)),
            int(round(v_east * 100)),
            0,
            heading,
        )

    def tend(self, now: float) -> list[Effect]:
        """Every message whose time has come, of every robot whose process is up, and the overrides to put."""
        out: list[Effect] = []
        for i in range(self.n):
            if not self.tokens.up("agent", str(i)):
                continue  # a robot that is gone sends nothing: ground stations see it disconnect
            due = self.due[i]
            if now >= due[mav.MAVLINK_MSG_ID_HEARTBEAT]:
                due[mav.MAVLINK_MSG_ID_HEARTBEAT] = now + HEARTBEAT_PERIOD
                out.append(Send(i, self._heartbeat(i)))
            for which in TELEMETRY:
                if now >= due[which]:
                    due[which] = now + self.intervals[i][which]
                    message = self._telemetry(i, which, now)
                    if message is not None:
                        out.append(Send(i, message))
            if self.operators[i].expire(now):
                self.counts["setpoint timeout"] += 1
            self._publish_override(i, now, out)
        return out

    def status(self) -> bytes:
        return wire.encode(
            "bridge",
            tick=max(self.env_tick, 0),
            rejected=dict(self.counts),
            vehicles=[
                {"robot": i, "system": self.base + i, "armed": op.armed, "mode": op.mode}
                for i, op in enumerate(self.operators)
            ],
        )
