"""The bridge's pure part: frames, the flat-earth origin, the operator's modes and timeout."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm import wire
from swarm.errors import SwarmError
from swarm.mavlink import (
    EARTH_RADIUS,
    SETPOINT_TIMEOUT,
    Operator,
    Origin,
    clip_speed,
    global_position,
    local_ned,
    setpoint_velocity,
    velocity_ned,
    yaw_of,
)


def test_arena_poses_become_north_east_and_clockwise_yaw():
    poses = np.array([[1.0, 2.0, 0.0], [-0.5, 0.3, 0.5 * np.pi], [0.0, 0.0, np.pi], [0.0, 0.0, -0.5 * np.pi]])
    north, east, yaw = local_ned(poses)
    assert north.tolist() == [2.0, 0.3, 0.0, 0.0] and east.tolist() == [1.0, -0.5, 0.0, 0.0]
    # facing east is yaw 90°, north 0°, west -90°, south 180°
    assert np.allclose(yaw, [0.5 * np.pi, 0.0, -0.5 * np.pi, np.pi])
    assert np.all((yaw > -np.pi) & (yaw <= np.pi)) and np.isclose(yaw_of(2 * np.pi + 0.5 * np.pi), 0.0)
    v_north, v_east = velocity_ned(poses[:1], poses[:1] + [0.1, -0.2, 0.0], 0.5)
    assert np.allclose(v_north, -0.4) and np.allclose(v_east, 0.2)


def test_global_positions_are_laid_on_a_flat_earth_at_the_origin():
    origin = Origin.parse("47.397742,8.545594,488")
    lat, lon = global_position(origin, np.array([0.0, 111.0]), np.array([0.0, 75.0]))
    assert lat[0] == origin.lat and lon[0] == origin.lon
    assert math.isclose((lat[1] - origin.lat) * math.pi / 180 * EARTH_RADIUS, 111.0, rel_tol=1e-9)
    assert math.isclose(
        (lon[1] - origin.lon) * math.pi / 180 * EARTH_RADIUS * math.cos(math.radians(origin.lat)), 75.0, rel_tol=1e-9
    )


@pytest.mark.parametrize("text", ["47,8", "a,b,c", "95,0,0", "0,200,0", "0,0,nan", ""])
def test_a_bad_origin_is_a_one_line_error(text):
    with pytest.raises(SwarmError, match="--origin"):
        Origin.parse(text)


def test_setpoints_in_the_local_and_the_body_frame():
    assert setpoint_velocity(0.1, 0.2, False, 1.0) == complex(0.2, 0.1)  # north 0.1, east 0.2
    facing_north = 0.5 * math.pi
    forward = setpoint_velocity(0.1, 0.0, True, facing_north)  # forward, facing north: north
    right = setpoint_velocity(0.0, 0.1, True, facing_north)  # to the right, facing north: east
    assert abs(forward - 0.1j) < 1e-12 and abs(right - 0.1) < 1e-12
    assert clip_speed(0.3 + 0.4j, 0.2) == (pytest.approx(0.12 + 0.16j), True)
    assert clip_speed(0.1j, 0.2) == (0.1j, False)


def test_the_operator_holds_guides_and_times_out_to_hold():
    op = Operator()
    assert op.command() == ("auto", 0j)  # the swarm drives it
    op.set_mode("guided", now=10.0)
    assert op.command() == ("hold", 0j)  # guided, but no setpoint yet: still
    op.drive(0.1 + 0j, now=11.0)
    assert op.command() == ("guided", 0.1 + 0j)
    assert not op.expire(11.0 + SETPOINT_TIMEOUT)
    assert op.expire(11.0 + SETPOINT_TIMEOUT + 0.01) and op.mode == "hold" and op.command() == ("hold", 0j)
    op.set_mode("guided", now=20.0)
    assert op.expire(20.0 + SETPOINT_TIMEOUT + 0.01)  # no setpoint at all after the switch: HOLD too
    op.set_mode("auto", now=30.0)
    op.armed = False
    assert op.command() == ("hold", 0j)  # disarmed: still, in any mode
    with pytest.raises(ValueError):
        op.set_mode("rtl", now=0.0)


def test_an_override_with_an_unknown_mode_is_rejected():
    good = dict(tick=0, robot=1, mode="guided", armed=True, velocity=[0.1, 0.0])
    ctx = wire.Context(robots=3)
    assert wire.decode("override", wire.encode("override", **good), ctx)["mode"] == "guided"
    with pytest.raises(wire.Rejected, match="out of range"):
        wire.decode("override", wire.encode("override", **dict(good, mode="rtl")), ctx)
    with pytest.raises(wire.Rejected, match="not finite"):
        wire.decode("override", wire.encode("override", **dict(good, velocity=[math.nan, 0.0])), ctx)


def test_the_modes_a_bridged_vehicle_is_driven_and_held_in():
    from swarm.mavlink import drive_and_hold, set_mode_parameters

    assert drive_and_hold("ardupilot") == (15, 4) and set_mode_parameters("ardupilot", 15) == (15, 0)
    drive, hold = drive_and_hold("px4")
    assert set_mode_parameters("px4", drive) == (6, 0)  # OFFBOARD
    assert set_mode_parameters("px4", hold) == (4, 3)  # AUTO, LOITER
