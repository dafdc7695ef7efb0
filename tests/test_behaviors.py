"""The five behaviors: controllers are energy gradients, shares add up to the energy."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import make_model
from swarm.behaviors import BEHAVIORS, EXTRA_BEHAVIORS, start_graph
from swarm.kernels import cycle_radius
from swarm.model import TeamGraphs, team_control

GRADIENT_BEHAVIORS = ("static_formation", "formation_with_leader", "leader_follower", "triangulation_coverage", "sweep")


def mission_of(name: str) -> str:
    """A mission whose library has behavior ``name`` (the sweep is search's)."""
    return "search" if name in EXTRA_BEHAVIORS else "convoy"


def _team(model, m: int, x: np.ndarray, theta: float, phi: complex):
    """Commands and shares of one team (batch of 1) under behavior m, graph fixed at x."""
    graphs = TeamGraphs.empty(1, model.n)
    graphs.set(0, start_graph(model.library, m, x, theta, phi), bool(model.library.cyclic[m]))

    def evaluate(points: np.ndarray):
        return team_control(model.library, points[None], graphs, np.array([theta]), np.array([phi]))

    return evaluate


def _edge_energy(model, m: int, x: np.ndarray, theta: float, phi: complex) -> float:
    """The behavior's energy written edge by edge, as in SPEC §1 (test-side reference)."""
    graph = start_graph(model.library, m, x, theta, phi)
    energy = 0.0
    n = model.n
    for i in range(n):
        for j in range(i + 1, n):
            if graph.adjacency[i, j]:
                d2 = theta**2 * graph.lengths2[i, j]
                energy += (abs(x[i] - x[j]) ** 2 - d2) ** 2 / (4 * d2)
    energy += 0.5 * float(np.sum(graph.leader_gain * np.abs(x - phi) ** 2))
    energy += 0.5 * float(np.sum(graph.centroid_gain)) * abs(x.mean() - phi) ** 2  # the sweep's: ½ k N ‖x̄ - φ‖²
    return energy


@pytest.mark.parametrize("name", GRADIENT_BEHAVIORS)
@pytest.mark.parametrize("robots", [3, 5, 8])
def test_controller_is_negative_energy_gradient(name, robots, rng):
    model = make_model(mission_of(name), robots=robots)
    m = model.library.index(name)
    for _ in range(5):
        x = rng.uniform(-1, 1, robots) + 1j * rng.uniform(-1, 1, robots)
        theta = rng.uniform(model.library.theta_lo[m], model.library.theta_hi[m])
        phi = complex(rng.uniform(-1, 1), rng.uniform(-1, 1))
        u, _ = _team(model, m, x, theta, phi)(x)
        step = 1e-6
        for i in range(robots):
            for direction in (1.0, 1j):
                plus, minus = x.copy(), x.copy()
                plus[i] += step * direction
                minus[i] -= step * direction
                slope = (_edge_energy(model, m, plus, theta, phi) - _edge_energy(model, m, minus, theta, phi)) / (
                    2 * step
                )
                component = (np.conj(direction) * u[0, i]).real
                assert component == pytest.approx(-slope, rel=1e-5, abs=1e-7)


@pytest.mark.parametrize("name", BEHAVIORS + EXTRA_BEHAVIORS)
def test_energy_shares_sum_to_the_energy(name, rng):
    model = make_model(mission_of(name))
    m = model.library.index(name)
    n = model.n
    for _ in range(10):
        x = rng.uniform(-1, 1, n) + 1j * rng.uniform(-1, 1, n)
        theta = rng.uniform(model.library.theta_lo[m], model.library.theta_hi[m])
        phi = complex(rng.uniform(-1, 1), rng.uniform(-1, 1))
        _, share = _team(model, m, x, theta, phi)(x)
        if name == "cyclic_pursuit":
            graph = start_graph(model.library, m, x, theta, phi)
            r = cycle_radius(theta, model.n)
            rho = np.abs(x - phi)
            gap = np.mod(np.angle(x[graph.nxt] - phi) - np.angle(x - phi), 2 * np.pi)
            expected = float(np.sum(0.5 * (rho - r) ** 2 + 0.5 * r**2 * (gap - 2 * np.pi / n) ** 2))
        else:
            expected = _edge_energy(model, m, x, theta, phi)
        assert share.sum() == pytest.approx(expected, rel=1e-9)
        assert np.all(share >= 0.0)


def test_cyclic_pursuit_energy_is_zero_on_the_rotating_circle():
    model = make_model("convoy")
    m = model.library.index("cyclic_pursuit")
    theta, phi = 0.5, 0.3 + 0.1j
    r = cycle_radius(theta, model.n)
    x = phi + r * np.exp(1j * (2 * np.pi * np.arange(model.n) / model.n + 0.4))
    u, share = _team(model, m, x, theta, phi)(x)
    assert share.sum() == pytest.approx(0.0, abs=1e-20)
    # The command is then a pure rotation at ω₀ about φ.
    assert np.allclose(u[0], 1j * model.library.rotation * (x - phi))
