"""A pymavlink vehicle for the vehicles bridge's tests: an ArduPilot Rover or a PX4 rover, as far as the bridge sees.

It streams HEARTBEAT (1 Hz), LOCAL_POSITION_NED and ATTITUDE (10 Hz), follows
MAV_CMD_DO_SET_MODE and SET_MODE (PX4: OFFBOARD only while setpoints stream), moves
at the velocity setpoints it gets while armed in its driving mode, and records
every setpoint, mode change and arm request it receives. It is the test's
stand-in for a real rover, as the issue allows ("pymavlink vehicles").
"""

from __future__ import annotations

import math
import os
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

mav = mavutil.mavlink
GUIDED, HOLD = 15, 4
PX4_OFFBOARD = 6 << 16
PX4_LOITER = (4 << 16) | (3 << 24)


class FakeVehicle:
    def __init__(
        self,
        port: int,
        autopilot: str = "ardupilot",
        system: int = 7,
        north: float = 0.3,
        east: float = -0.2,
        yaw: float = 0.0,
        armed: bool = True,
    ):
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=system, source_component=1, dialect="ardupilotmega"
        )
        self.autopilot = autopilot
        self.north, self.east, self.yaw = north, east, yaw
        self.armed = armed
        self.custom_mode = HOLD if autopilot == "ardupilot" else PX4_LOITER
        self.drive_mode = GUIDED if autopilot == "ardupilot" else PX4_OFFBOARD
        self.setpoints: list[tuple[float, float, float, float, int, int]] = []  # (at, vn, ve, yaw rate, mask, frame)
        self.modes: list[tuple[float, int]] = []  # (at, custom_mode) it switched to
        self.setpoint_boot_ms: list[int] = []  # each setpoint's time_boot_ms: when the bridge sent it, on its clock
        self.setpoints_before_mode: list[int] = []  # for each mode change, how many setpoints had come before it
        self.arm_requests = 0
        self.refused_offboard = 0
        self.heartbeats = True  # False: silent (the bridge's watchdog should notice)
        self.heartbeat_at = 0.0  # when it sent its latest
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> FakeVehicle:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.conn.close()

    def pose(self) -> tuple[float, float, float]:
        with self.lock:
            return self.north, self.east, self.yaw

    def _set_mode(self, custom: int, now: float) -> int:
        if self.autopilot == "px4" and custom == PX4_OFFBOARD:
            recent = [s for s in self.setpoints if now - s[0] < 1.0]
            if len(recent) < 3:  # PX4 refuses OFFBOARD unless setpoints stream (> 2 Hz)
                self.refused_offboard += 1
                return mav.MAV_RESULT_DENIED
        if custom != self.custom_mode:
            self.custom_mode = custom
            self.modes.append((now, custom))
            self.setpoints_before_mode.append(len(self.setpoints))
        return mav.MAV_RESULT_ACCEPTED

    def _handle(self, msg, now: float) -> None:
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.setpoints.append((now, msg.vx, msg.vy, msg.yaw_rate, msg.type_mask, msg.coordinate_frame))
            self.setpoint_boot_ms.append(msg.time_boot_ms)
        elif kind == "COMMAND_LONG":
            result = mav.MAV_RESULT_UNSUPPORTED
            if msg.command == mav.MAV_CMD_DO_SET_MODE:
                custom = (
                    int(msg.param2)
                    if self.autopilot == "ardupilot"
                    else (int(msg.param2) << 16) | (int(msg.param3) << 24)
                )
                result = self._set_mode(custom, now)
            elif msg.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                self.arm_requests += 1
            self.conn.mav.command_ack_send(msg.command, result)
        elif kind == "SET_MODE":
            self._set_mode(msg.custom_mode, now)

    def _run(self) -> None:
        next_heartbeat = next_position = 0.0
        last = time.monotonic()
        autopilot = mav.MAV_AUTOPILOT_ARDUPILOTMEGA if self.autopilot == "ardupilot" else mav.MAV_AUTOPILOT_PX4
        while not self._stop.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.01)
            now = time.monotonic()
            with self.lock:
                while msg is not None:
                    self._handle(msg, now)
                    msg = self.conn.recv_match(blocking=False)
                dt, last = now - last, now
                fresh = self.setpoints and now - self.setpoints[-1][0] < 0.5
                if self.armed and self.custom_mode == self.drive_mode and fresh:
                    _, vn, ve, yaw_rate, _, _ = self.setpoints[-1]
                    self.north += vn * dt
                    self.east += ve * dt
                    self.yaw = math.remainder(self.yaw + yaw_rate * dt, 2 * math.pi)
                if now >= next_heartbeat and self.heartbeats:
                    next_heartbeat = now + 1.0
                    self.heartbeat_at = now
                    base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                    self.conn.mav.heartbeat_send(
                        mav.MAV_TYPE_GROUND_ROVER, autopilot, base, self.custom_mode, mav.MAV_STATE_ACTIVE
                    )
                if now >= next_position:
                    next_position = now + 0.1
                    boot = int(now * 1e3) & 0xFFFFFFFF
                    self.conn.mav.local_position_ned_send(boot, self.north, self.east, 0.0, 0.0, 0.0, 0.0)
                    self.conn.mav.attitude_send(boot, 0.0, 0.0, self.yaw, 0.0, 0.0, 0.0)
