"""The world as physics (issue 13): bodies never pass through each other or through the walls, whatever the robots
command; every contact is counted. With collision avoidance on nothing of it acts (the engine's trajectories are
the laws' own: the bit-for-bit tests)."""

from __future__ import annotations

import numpy as np

from conftest import make_model
from swarm.physics import World
from swarm.robot import control_points, from_pose, from_poses, from_xy, heading, to_xy


def head_on(model, gap: float) -> World:
    """Two robots of a team of two facing each other ``gap`` m apart (centre to centre) in the arena's middle."""
    world = World(model, 1)
    world.centre[0] = np.array([-gap / 2, gap / 2], dtype=complex)
    world.psi[0] = np.array([0.0, np.pi])
    return world


def drive(world: World, v: np.ndarray, steps: int) -> list[np.ndarray]:
    """``steps`` steps at speeds ``v`` (no turning); the centres after each."""
    model, seen = world.model, []
    live = np.ones(1, dtype=bool)
    for _ in range(steps):
        head = heading(world.psi)
        x = control_points(world.centre, head, model.robot.projection_distance)
        d = world.centre[0, 0] - world.centre[0, 1]
        closest2 = np.array([(d * d.conjugate()).real]) if model.n == 2 else np.array([0.0])
        world.advance(v, np.zeros_like(v), head, x, closest2, live, True)
        seen.append(world.centre[0].copy())
    return seen


def test_two_robots_driven_into_each_other_stop_at_contact_and_it_is_counted():
    model = make_model("box", robots=2)
    world = head_on(model, 0.5)
    seen = drive(world, np.full((1, 2), model.robot.max_linear_speed), 200)  # they would meet after ~30 steps
    gaps = [abs(c[0] - c[1]) for c in seen]
    assert min(gaps) >= model.robot.diameter * (1 - 1e-9)  # never through each other
    assert world.pair_contacts[0, 0, 1] > 100 and world.pair_contacts[0, 0, 1] == world.pair_contacts[0, 1, 0]
    assert world.contacts(0) == world.pair_contacts[0, 0, 1]
    assert world.pair_breaches[0, 0, 1] > 100  # inside the safety distance, every step it is


def test_a_robot_driven_at_a_wall_stops_at_it_and_never_leaves_the_arena():
    model = make_model("box", robots=2)
    world = head_on(model, 1.0)
    world.psi[0] = np.array([np.pi, 0.0])  # back to back: each drives at its wall
    seen = drive(world, np.full((1, 2), model.robot.max_linear_speed), 400)  # 2.6 m each: past the walls
    arena, r = model.arena, model.robot.radius
    xs = np.array([[c.real for c in s] for s in seen])
    assert xs.min() >= arena.x_min + r - 1e-12 and xs.max() <= arena.x_max - r + 1e-12
    assert world.wall_contacts[0] > 0 and np.isclose(xs[-1], [arena.x_min + r, arena.x_max - r]).all()


def test_the_worlds_new_headings_and_control_points_are_those_the_robots_make_of_its_poses():
    """The world's step hands back ``e^{iψ}`` and the control points of the poses it moved to: the very bits a robot
    makes of those poses (:func:`heading`, :func:`control_points`), at every heading, or lockstep would drift."""
    model = make_model("convoy", robots=8)
    rng = np.random.default_rng(3)
    world = World(model, 64)
    live = rng.random(64) < 0.8
    for _ in range(20):
        world.centre = rng.uniform(-1.0, 1.0, (64, 8)) + 1j * rng.uniform(-0.6, 0.6, (64, 8))
        world.psi = rng.uniform(-np.pi, np.pi, (64, 8))
        head = heading(world.psi)
        x = control_points(world.centre, head, model.robot.projection_distance)
        v, omega = rng.uniform(-0.2, 0.2, (64, 8)), rng.uniform(-4.0, 4.0, (64, 8))
        head_next, x_next = world.advance(v, omega, head, x, np.zeros(64), live, False)
        assert head_next.tobytes() == heading(world.psi).tobytes()
        assert x_next.tobytes() == control_points(world.centre, head_next, model.robot.projection_distance).tobytes()


def test_a_robots_state_of_its_one_pose_has_the_bits_of_the_teams():
    """A robot makes its centre, heading and control point of its own pose in Python's numbers
    (:func:`from_pose`): the very bits :func:`from_poses` makes of the team's poses, the world's and the engine's,
    at every heading and sign, or lockstep would drift."""
    rng = np.random.default_rng(5)
    poses = np.column_stack(
        [rng.uniform(-2.0, 2.0, 20_000), rng.uniform(-2.0, 2.0, 20_000), rng.uniform(-4, 4, 20_000)]
    )
    poses[:8] = [[0.0, -0.0, 0.0], [-0.0, 0.0, -0.0], [1.0, 2.0, np.pi], [1.0, 2.0, -np.pi], [0.0, 0.0, np.pi / 2]] + [
        [-1.5, 0.25, -np.pi / 2],
        [3e-17, -3e-17, 1e-300],
        [0.5, -0.5, 7.0],
    ]
    centre, head, x = from_poses(poses, 0.05)
    one = [from_pose(pose, 0.05) for pose in poses.tolist()]
    assert np.array([c for c, _, _ in one]).tobytes() == centre.tobytes()
    assert np.array([h for _, h, _ in one]).tobytes() == head.tobytes()
    assert np.array([p for _, _, p in one]).tobytes() == x.tobytes()


def test_points_sent_as_pairs_are_received_as_the_very_points():
    """The world sends the centres a robot senses as ``[x, y]`` pairs (:func:`to_xy`); the robot makes them points
    again (:func:`from_xy`) with every bit, signed zeros too (``x + 1j * y`` turns ``-0.0`` into ``0.0``)."""
    rng = np.random.default_rng(6)
    z = rng.normal(size=500) + 1j * rng.normal(size=500)
    z[:4] = [complex(-0.0, 0.0), complex(0.0, -0.0), complex(-0.0, -0.0), complex(1.5, -0.0)]
    assert from_xy(to_xy(z).tolist()).tobytes() == z.tobytes()
    assert from_xy(to_xy(z.reshape(5, 100))).tobytes() == z.tobytes()
