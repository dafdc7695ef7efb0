"""Collision avoidance and wheel limits: never closer than the safety distance, never over a wheel limit."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import make_model
from swarm.barrier import min_separation
from swarm.engine import EVAL_STREAM, Engine, Job, episode_seed
from swarm.model import robot_command
from swarm.policies import RandomPolicy
from swarm.robot import heading, unicycle_step, wheel_speeds


def _drive(model, centre, psi, targets_of, steps):
    """Drive robots (batch, N) toward moving targets with the real command path; yield every state."""
    for k in range(steps):
        head = heading(psi)
        x = centre + model.robot.projection_distance * head
        u = 2.0 * (targets_of(k) - x)  # straight at the target, through whoever is in the way
        v, omega, _ = robot_command(model, u, centre, head)
        left, right = wheel_speeds(v, omega, model.robot)
        assert np.max(np.abs(left)) <= model.robot.max_wheel_speed * (1 + 1e-12)
        assert np.max(np.abs(right)) <= model.robot.max_wheel_speed * (1 + 1e-12)
        centre, psi = unicycle_step(centre, psi, head, v, omega, model.dt)
        yield centre


def test_robots_sent_through_each_other_never_collide():
    model = make_model("box", robots=8)
    n, batch = 8, 16
    rng = np.random.default_rng(3)
    angles = 2 * np.pi * np.arange(n) / n + rng.uniform(0, 0.3, (batch, 1))
    radius = rng.uniform(0.5, 0.8, (batch, 1))
    centre = radius * np.exp(1j * angles)
    psi = angles + np.pi  # everyone faces the middle
    targets = -centre  # ... and wants the antipodal point
    safety = model.barrier.safety_distance
    for state in _drive(model, centre, psi, lambda k: targets, 900):
        assert np.min(min_separation(state)) >= safety * (1 - 1e-9)


def test_head_on_pair_never_collides():
    model = make_model("box", robots=2)
    centre = np.array([[-0.5 + 0j, 0.5 + 0j]])
    psi = np.array([[0.0, np.pi]])
    for state in _drive(model, centre, psi, lambda k: np.array([[0.6 + 0j, -0.6 + 0j]]), 600):
        assert min_separation(state)[0] >= model.barrier.safety_distance * (1 - 1e-9)


def test_crowd_chasing_random_targets_stays_apart_and_inside():
    model = make_model("box", robots=12)
    rng = np.random.default_rng(11)
    batch, n = 8, 12
    # Start on a loose grid (0.3 m apart) in a corner, chase targets that jump every second.
    grid = (np.arange(n) % 4) * 0.3 + 1j * (np.arange(n) // 4) * 0.3 - 1.4 - 0.8j
    centre = np.tile(grid, (batch, 1))
    psi = rng.uniform(-np.pi, np.pi, (batch, n))
    goals = rng.uniform(-1.7, 1.7, (40, batch, n)) + 1j * rng.uniform(-1.1, 1.1, (40, batch, n))
    arena, r = model.arena, model.robot.radius
    for state in _drive(model, centre, psi, lambda k: goals[k // 30], 1200):
        assert np.min(min_separation(state)) >= model.barrier.safety_distance * (1 - 1e-9)
        assert np.all(state.real >= arena.x_min + r - 1e-9) and np.all(state.real <= arena.x_max - r + 1e-9)
        assert np.all(state.imag >= arena.y_min + r - 1e-9) and np.all(state.imag <= arena.y_max - r + 1e-9)


def test_one_step_keeps_each_pair_barrier_above_its_decay():
    """The discrete guarantee: h(k+1) ≥ (1 - γ dt) h(k) for every pair, from any safe state."""
    model = make_model("box", robots=2)
    rng = np.random.default_rng(5)
    batch = 20000
    gap = model.barrier.safety_distance + rng.exponential(0.05, batch)
    direction = np.exp(1j * rng.uniform(-np.pi, np.pi, batch))
    centre = np.stack((np.zeros(batch), gap * direction), axis=-1).astype(complex)
    psi = rng.uniform(-np.pi, np.pi, (batch, 2))
    u = rng.normal(0, 0.3, (batch, 2)) + 1j * rng.normal(0, 0.3, (batch, 2))
    head = heading(psi)
    v, omega, _ = robot_command(model, u, centre, head)
    after, _ = unicycle_step(centre, psi, head, v, omega, model.dt)
    ds2 = model.barrier.safety_distance**2
    h0 = np.abs(centre[:, 0] - centre[:, 1]) ** 2 - ds2
    h1 = np.abs(after[:, 0] - after[:, 1]) ** 2 - ds2
    assert np.all(h1 >= (1 - model.barrier.gain * model.dt) * h0 - 1e-12)


@pytest.mark.parametrize("mission,robots", [("box", 5), ("convoy", 5), ("box", 9)])
def test_random_episodes_have_no_collision_and_no_wheel_breach(mission, robots):
    model = make_model(mission, robots=robots)
    policy = RandomPolicy(model.library)
    jobs = [Job(episode_seed(21, EVAL_STREAM, i), policy.episode, i) for i in range(40)]
    results = Engine(model, batch=40).run(jobs)
    assert len(results) == 40
    assert sum(r.collisions for r in results) == 0
    assert sum(r.wheel_breaches for r in results) == 0
    assert min(r.min_separation for r in results) >= model.barrier.safety_distance * (1 - 1e-9)


def test_a_robot_inside_its_inflated_wall_margin_is_never_driven_toward_anyone():
    """Real time inflates a robot's radius by what it may have moved since its odometry (`swarm.model.aged`), so
    a robot resting against a wall can find itself *inside* its wall margin. The speed interval must still
    contain 0 and never push it: before the fix, a heading parallel to that wall gave the bound ``rate ×
    clearance`` with ``rate ≈ ∞`` and a negative clearance, i.e. full speed backwards (found as a real-time
    breach: a robot at the bottom wall reversed into its neighbour)."""
    from swarm.model import aged

    model = make_model("box", robots=2)
    late = aged(model, 3)
    arena, r = model.arena, model.robot.radius
    # Robot 0 resting on the bottom wall (its true margin), heading along it; robot 1 just behind it, at the
    # safety distance.
    for psi0 in (0.0, 1e-9, -1e-9, np.pi, 0.3, -0.3):
        centre = np.array(
            [[0.0 + 1j * (arena.y_min + r), -model.barrier.safety_distance - 1e-3 + 1j * (arena.y_min + r)]]
        )
        psi = np.array([[psi0, 0.0]])
        head = heading(psi)
        for u in (0j, -0.3 + 0j, 0.3 + 0j, 0.3j, -0.3j):
            v, _, _ = robot_command(late, np.array([[u, 0j]]), centre, head)
            moved = v[0, 0] * head[0, 0]
            assert moved.imag >= -1e-12, (psi0, u, v)  # not into the wall
            assert moved.real * (centre[0, 1] - centre[0, 0]).real <= 1e-12, (psi0, u, v)  # not toward robot 1
