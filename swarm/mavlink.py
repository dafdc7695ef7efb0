"""What the MAVLink bridge computes, without MAVLink: frames, modes, and an operator's override.

Pure: the bridge shells (:mod:`bridge`) speak MAVLink 2 through pymavlink and
Zenoh; here are the numbers they put in and take out.

Frames. The arena is East-North (x east, y north, heading ψ counter-clockwise
from east); MAVLink's local frame is North-East-Down with yaw clockwise from
north. A ground robot has ``down = 0``. Global positions are the local ones laid
on a flat earth at ``--origin``: good to centimetres over an arena.

Modes. Emulated robots report ArduPilot Rover mode numbers. A robot the swarm
drives is armed in AUTO. An operator (a ground station) can disarm it or put it in
HOLD (it stops), or in GUIDED, where its velocity setpoints drive it; a GUIDED
robot that gets no setpoint for :data:`SETPOINT_TIMEOUT` goes to HOLD. AUTO gives
it back to the swarm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.errors import SwarmError

# ArduPilot Rover's mode numbers (custom_mode of HEARTBEAT, SET_MODE, MAV_CMD_DO_SET_MODE).
ROVER_MODES = {"manual": 0, "hold": 4, "auto": 10, "guided": 15}
ROVER_MODE_NAMES = {number: name for name, number in ROVER_MODES.items()}
# PX4's main modes sit in bits 16–23 of custom_mode.
PX4_MAIN_MODES = {"offboard": 6, "auto": 4}
PX4_HOLD_SUB_MODE = 3  # AUTO_LOITER: what a PX4 rover holds in
VEHICLE_TIMEOUT = 3.0  # s without a vehicle's heartbeat: it is lost
OFFBOARD_LEAD = 1.0  # s of setpoints PX4 wants before it takes OFFBOARD
OPERATOR_MODES = ("auto", "hold", "guided")  # what an override can ask of a robot
SETPOINT_TIMEOUT = 3.0  # s: a GUIDED robot with no newer setpoint goes to HOLD
EARTH_RADIUS = 6378137.0  # m (WGS-84 equatorial): the flat-earth scale at the origin


@dataclass(frozen=True)
class Origin:
    """Where the arena's (0, 0) lies on earth: latitude, longitude (degrees), altitude (m, above mean sea level)."""

    lat: float = 0.0
    lon: float = 0.0
    alt: float = 0.0

    @classmethod
    def parse(cls, text: str) -> Origin:
        """``LAT,LON,ALT`` as ``--origin`` takes it; a one-line error otherwise."""
        parts = text.split(",")
        try:
            lat, lon, alt = (float(p) for p in parts)
        except ValueError:
            raise SwarmError(f"--origin {text!r}: expected LAT,LON,ALT in degrees and metres") from None
        if not (math.isfinite(alt) and -90.0 < lat < 90.0 and -180.0 <= lon <= 180.0):
            raise SwarmError(f"--origin {text!r}: latitude must be in (-90, 90), longitude in [-180, 180]")
        return cls(lat, lon, alt)


def yaw_of(psi: np.ndarray | float) -> np.ndarray:
    """NED yaw (clockwise from north, in (-π, π]) of an arena heading (counter-clockwise from east); the map is
    its own inverse, so it also gives the heading of a yaw."""
    yaw = 0.5 * np.pi - np.asarray(psi, dtype=float)
    return np.angle(np.exp(1j * yaw))


def local_ned(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(north, east, yaw)`` of poses ``(..., 3)`` (x, y, ψ): a ground robot's LOCAL_POSITION_NED and ATTITUDE."""
    poses = np.asarray(poses, dtype=float)
    return poses[..., 1], poses[..., 0], yaw_of(poses[..., 2])


def velocity_ned(before: np.ndarray, after: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(v_north, v_east)`` between two sets of poses ``dt`` seconds apart."""
    step = (np.asarray(after, dtype=float) - np.asarray(before, dtype=float)) / dt
    return step[..., 1], step[..., 0]


def global_position(
    origin: Origin, north: np.ndarray | float, east: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray]:
    """Latitude and longitude (degrees) of local positions, on a flat earth at ``origin``."""
    lat = origin.lat + np.degrees(np.asarray(north) / EARTH_RADIUS)
    lon = origin.lon + np.degrees(np.asarray(east) / (EARTH_RADIUS * math.cos(math.radians(origin.lat))))
    return lat, lon


def setpoint_velocity(north: float, east: float, body: bool, psi: float) -> complex:
    """The arena velocity (east + i·north, m/s) a velocity setpoint asks for.

    ``body``: the setpoint is in the vehicle's frame (MAV_FRAME_BODY_NED and its
    kin: ``north`` forward, ``east`` to the right) rather than the local NED one.
    """
    if body:
        return complex(north, -east) * complex(math.cos(psi), math.sin(psi))
    return complex(east, north)


@dataclass
class Operator:
    """What a ground station has asked of one robot: armed or not, a mode, its latest velocity setpoint.

    ``setpoint`` is an arena velocity (east + i·north, m/s) received at ``setpoint_at``
    (monotonic s). :meth:`expire` applies the GUIDED setpoint timeout.
    """

    armed: bool = True
    mode: str = "auto"
    setpoint: complex | None = None
    setpoint_at: float = -math.inf

    def set_mode(self, mode: str, now: float) -> None:
        if mode not in OPERATOR_MODES:
            raise ValueError(f"mode {mode!r} is not one of {OPERATOR_MODES}")
        if mode == "guided" and self.mode != "guided":
            self.setpoint, self.setpoint_at = None, now  # the timeout runs from the switch
        self.mode = mode

    def drive(self, velocity: complex, now: float) -> None:
        """A velocity setpoint (only a GUIDED robot takes it)."""
        self.setpoint, self.setpoint_at = velocity, now

    def expire(self, now: float) -> bool:
        """GUIDED with no setpoint for :data:`SETPOINT_TIMEOUT`: go to HOLD. Whether it did."""
        if self.mode == "guided" and now - self.setpoint_at > SETPOINT_TIMEOUT:
            self.mode, self.setpoint = "hold", None
            return True
        return False

    def command(self) -> tuple[str, complex]:
        """What the robot is to do: ``("auto", 0)`` (the swarm drives it), ``("hold", 0)`` (stand still) or
        ``("guided", velocity)``."""
        setpoint = self.setpoint
        if not self.armed or self.mode == "hold" or (self.mode == "guided" and setpoint is None):
            return "hold", 0j
        if self.mode == "guided" and setpoint is not None:
            return "guided", setpoint
        return "auto", 0j


OVERRIDING_BRIDGE = "gcs"  # the bridge whose liveliness token an override needs (alive/bridge/gcs)


def in_force(override: dict | None, bridge_up: bool) -> bool:
    """Whether an ``override`` message takes its robot from the swarm: it holds it (disarmed or HOLD) or guides it,
    and the ground-station bridge that sends overrides holds its token (gone, the swarm drives the robot again)."""
    if override is None or (override["mode"] == "auto" and override["armed"]):
        return False
    return bridge_up


def override_mode(override: dict) -> str:
    """An override in force as the live view's robot mode: ``DISARMED``, ``GUIDED`` or ``HOLD``."""
    if not override["armed"]:
        return "DISARMED"
    return "GUIDED" if override["mode"] == "guided" else "HOLD"


def describe(override: dict) -> str:
    """An override in force, in a few words: ``hold``, ``hold (disarmed)``, ``guided at (0.10, 0.00) m/s``."""
    if not override["armed"]:
        return "hold (disarmed)"
    if override["mode"] == "guided":
        east, north = override["velocity"]
        return f"guided at ({east:.2f}, {north:.2f}) m/s"
    return override["mode"]


def pose_of(north: float, east: float, yaw: float) -> list[float]:
    """The arena pose ``[x, y, ψ]`` of a vehicle's local NED position and yaw (the inverse of :func:`local_ned`)."""
    return [east, north, float(yaw_of(yaw))]


def body_setpoint(linear: float, angular: float, psi: float) -> tuple[float, float, float]:
    """A unicycle command ``(v, ω)`` at heading ψ as a local NED velocity setpoint: ``(v_north, v_east, yaw_rate)``
    (yaw rate clockwise, as NED has it)."""
    return linear * math.sin(psi), linear * math.cos(psi), -angular


def drive_and_hold(autopilot: str) -> tuple[int, int]:
    """The custom_mode numbers of the mode a bridged vehicle is driven in and the one it holds in:
    ArduPilot Rover GUIDED and HOLD; PX4 OFFBOARD and AUTO_LOITER (main mode in bits 16–23, sub mode 24–31)."""
    if autopilot == "px4":
        return PX4_MAIN_MODES["offboard"] << 16, (PX4_MAIN_MODES["auto"] << 16) | (PX4_HOLD_SUB_MODE << 24)
    return ROVER_MODES["guided"], ROVER_MODES["hold"]


def set_mode_parameters(autopilot: str, custom_mode: int) -> tuple[int, int]:
    """MAV_CMD_DO_SET_MODE's param2 and param3 for a custom_mode: ArduPilot's mode number; PX4's main and sub mode."""
    if autopilot == "px4":
        return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    return custom_mode, 0


def clip_speed(velocity: complex, limit: float) -> tuple[complex, bool]:
    """``velocity`` with its speed clipped to ``limit``, and whether it was over."""
    speed = abs(velocity)
    if speed <= limit:
        return velocity, False
    return velocity * (limit / speed), True


def refusal(msg) -> str:
    """The counted reason of a BAD_DATA message: unsigned (or badly signed), or not MAVLink at all."""
    return "unsigned" if "signature" in str(getattr(msg, "reason", "")) else "not mavlink"
