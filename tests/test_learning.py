"""Algorithm 1's pieces: the ε schedule, the Q update, greedy choice, and online tuning."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import make_model
from swarm.behaviors import BEHAVIORS
from swarm.learning import epsilon_greedy, exploration_rate, greedy, q_update, tuning_cost, tuning_step
from swarm.missions import sample_team
from swarm.robot import control_points, heading


def test_exploration_rate_decays_exponentially_from_start_to_end():
    eps = exploration_rate(np.arange(1000), 1000, 1.0, 0.02)
    assert eps[0] == pytest.approx(1.0)
    assert eps[-1] == pytest.approx(0.02)
    assert np.all(np.diff(eps) < 0)
    ratios = eps[1:] / eps[:-1]
    assert np.allclose(ratios, ratios[0])  # a constant factor per episode: exponential
    assert exploration_rate(5, 1, 0.7, 0.1) == pytest.approx(0.7)


def test_q_update_moves_toward_the_target_by_alpha():
    q = np.array([[0.0, -2.0], [-1.0, -3.0]])
    q_update(q, 0, 1, reward=-4.0, s_next=1, terminal=False, alpha=0.5, gamma=0.9)
    # target = -4 + 0.9 * max(-1, -3) = -4.9; -2 + 0.5 * (-4.9 + 2) = -3.45
    assert q[0, 1] == pytest.approx(-3.45)
    q_update(q, 1, 0, reward=-2.0, s_next=0, terminal=True, alpha=0.25, gamma=1.0)
    # terminal: no future; -1 + 0.25 * (-2 + 1) = -1.25
    assert q[1, 0] == pytest.approx(-1.25)
    assert q[0, 0] == 0.0 and q[1, 1] == -3.0  # nothing else moved


def test_greedy_breaks_ties_at_random_and_otherwise_takes_the_best():
    rng = np.random.default_rng(0)
    picks = {greedy(np.array([-1.0, 0.0, 0.0, -5.0]), rng) for _ in range(200)}
    assert picks == {1, 2}
    assert all(greedy(np.array([-1.0, -0.5, -3.0]), rng) == 1 for _ in range(50))


def test_epsilon_greedy_explores_with_probability_epsilon():
    rng = np.random.default_rng(1)
    row = np.array([0.0, -1.0, -1.0, -1.0])
    picks = np.array([epsilon_greedy(row, 0.4, rng) for _ in range(20000)])
    # P(not best) = ε · 3/4
    assert np.mean(picks != 0) == pytest.approx(0.4 * 0.75, abs=0.015)
    assert all(epsilon_greedy(row, 0.0, rng) == 0 for _ in range(100))


@pytest.mark.parametrize("mission", ["convoy", "box"])
@pytest.mark.parametrize("name", BEHAVIORS)
def test_tuning_lowers_the_cost_and_stays_inside_the_parameter_sets(mission, name):
    model = make_model(mission)
    lib, m = model.library, model.library.index(name)
    rng = np.random.default_rng(7)
    batch = 32
    teams = [sample_team(rng, model.n, model.arena, model.barrier) for _ in range(batch)]
    centre = np.array([t[0] for t in teams])
    x = control_points(centre, heading(np.array([t[1] for t in teams])), model.robot.projection_distance)
    env = model.mission.empty_env(batch)
    for b in range(batch):
        for key, value in model.mission.sample_env(rng, x[b]).items():
            env[key][b] = value
    behavior = np.full(batch, m)
    theta = rng.uniform(lib.theta_lo[m], lib.theta_hi[m], batch)
    leader = rng.integers(model.n, size=batch)  # any robot may lead a led behavior: the one that took slot 0
    phi = rng.uniform(lib.phi_lo.real, lib.phi_hi.real, batch) + 1j * rng.uniform(
        lib.phi_lo.imag, lib.phi_hi.imag, batch
    )
    target = model.mission.tuning_target(x, env)
    cost = tuning_cost(lib, behavior, theta, phi, x, leader, target)
    start = cost.copy()
    for _ in range(300):
        theta, phi = tuning_step(lib, behavior, theta, phi, x, leader, target, model.tuning_rate * model.dt)
        new = tuning_cost(lib, behavior, theta, phi, x, leader, target)
        assert np.all(new <= cost + 1e-12)
        cost = new
        assert np.all((theta >= lib.theta_lo[m]) & (theta <= lib.theta_hi[m]))
        assert np.all((phi.real >= lib.phi_lo.real) & (phi.real <= lib.phi_hi.real))
        assert np.all((phi.imag >= lib.phi_lo.imag) & (phi.imag <= lib.phi_hi.imag))
    # Something must be learnable for each behavior: θ always, φ where it moves the equilibrium.
    assert np.mean(cost < start - 1e-6) > 0.5
