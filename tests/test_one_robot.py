"""What one robot computes from its neighbours alone equals the engine's batched rows, bit for bit.

This is the law a robot process will run (issue 3): it sees only its own state and
the states its graph neighbours send, and what it senses for collision avoidance.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import make_model
from swarm.behaviors import BEHAVIORS, EXTRA_BEHAVIORS, start_graph
from swarm.model import (
    TeamGraphs,
    robot_command,
    robot_control,
    robot_speeds,
    robots_control,
    robots_speeds,
    team_control,
    team_graphs,
)
from swarm.robot import control_points, heading


def _teams(model, batch, rng, spread):
    centre = rng.uniform(-spread, spread, (batch, model.n)) + 1j * rng.uniform(
        -spread * 0.6, spread * 0.6, (batch, model.n)
    )
    psi = rng.uniform(-np.pi, np.pi, (batch, model.n))
    return centre, psi


@pytest.mark.parametrize("name", BEHAVIORS + EXTRA_BEHAVIORS)
@pytest.mark.parametrize("robots", [3, 5, 8, 20])
def test_robot_control_from_neighbours_equals_the_engine(name, robots):
    model = make_model("search" if name in EXTRA_BEHAVIORS else "convoy", robots=robots)
    lib, m = model.library, model.library.index(name)
    rng = np.random.default_rng(robots)
    batch = 12
    centre, psi = _teams(model, batch, rng, 1.2)
    x = control_points(centre, heading(psi), model.robot.projection_distance)
    theta = rng.uniform(lib.theta_lo[m], lib.theta_hi[m], batch)
    phi = rng.uniform(-1, 1, batch) + 1j * rng.uniform(-0.8, 0.8, batch)
    graphs, per_team = TeamGraphs.empty(batch, robots), []
    for b in range(batch):
        graph = start_graph(lib, m, x[b], theta[b], phi[b])
        graphs.set(b, graph, bool(lib.cyclic[m]))
        per_team.append(graph)
    u, share = team_control(lib, x, graphs, theta, phi)
    for b in range(batch):
        graph = per_team[b]
        for i in range(robots):
            # Robot i hears from its graph neighbours only; everything else is zero.
            if lib.cyclic[m]:
                heard = np.isin(np.arange(robots), [i, graph.prev[i], graph.nxt[i]])
            else:
                heard = (graph.adjacency[:, i] > 0) | (np.arange(robots) == i)
            known = np.where(heard, x[b], 0.0)
            one = team_graphs(graph, bool(lib.cyclic[m]))
            u_i, share_i = robot_control(lib, i, known, one, float(theta[b]), complex(phi[b]), graph.members)
            # The same operations in the same order: the very same bits.
            assert u_i == u[b, i] and share_i == share[b, i]
        # Robots that share a process, computed together from what they heard together: the same bits again.
        for _ in range(3):
            rows = np.sort(rng.choice(robots, int(rng.integers(2, robots + 1)), replace=False))
            reads = np.zeros(robots, dtype=bool)
            for i in rows.tolist():
                reads[[i, graph.prev[i], graph.nxt[i]] if lib.cyclic[m] else graph.adjacency[:, i] > 0] = True
                reads[i] = True
            known = np.where(reads, x[b], 0.0)
            u_k, share_k = robots_control(lib, rows, known, one, float(theta[b]), complex(phi[b]), graph.members)
            assert (u_k == u[b, rows]).all() and (share_k == share[b, rows]).all()


def test_robot_command_from_what_it_senses_equals_the_engine():
    model = make_model("box", robots=6)
    rng = np.random.default_rng(4)
    batch = 200
    centre, psi = _teams(model, batch, rng, 0.5)  # crowded: barriers bind
    head = heading(psi)
    u = rng.normal(0, 0.3, (batch, 6)) + 1j * rng.normal(0, 0.3, (batch, 6))
    v, omega, _ = robot_command(model, u, centre, head)
    sensing2 = model.barrier.sensing_range**2
    for b in range(batch):
        for i in range(6):
            # Robot i senses the centres within range (the world's sensed message); zeros elsewhere.
            near = np.abs(centre[b] - centre[b, i]) ** 2 < sensing2
            seen = np.where(near, centre[b], 0.0)
            v_i, omega_i = robot_speeds(
                model, complex(u[b, i]), complex(centre[b, i]), complex(head[b, i]), seen, near & (np.arange(6) != i)
            )
            assert v_i == v[b, i] and omega_i == omega[b, i]
        # Robots that share a process, in one call: each column what that robot senses (some near, some far).
        rows = np.sort(rng.choice(6, int(rng.integers(2, 7)), replace=False))
        near = np.abs(centre[b][:, None] - centre[b, rows]) ** 2 < sensing2
        seen = np.where(near, centre[b][:, None], 0.0)
        sensed = near & (np.arange(6)[:, None] != rows)
        v_k, omega_k = robots_speeds(model, u[b, rows], centre[b, rows], head[b, rows], seen, sensed)
        assert (v_k == v[b, rows]).all() and (omega_k == omega[b, rows]).all()


@pytest.mark.parametrize("name", BEHAVIORS)
@pytest.mark.parametrize("lost", [[3], [0, 4], [1, 2, 3]])
def test_the_robots_left_run_the_smaller_teams_laws(name, lost):
    """A team of 5 carrying on without ``lost`` (``--degrade``): each robot left, from its neighbours on the
    rebuilt graph, computes what the engine computes for a team of that many robots standing where they stand
    (templates, graph, the cycle's spacing all made for the smaller team, a led behavior's leader chosen among
    them); the lost ones have no edges."""
    from swarm.behaviors import embed, team_library

    full = make_model("convoy", robots=5)
    members = np.setdiff1d(np.arange(5), lost)
    small = make_model("convoy", robots=members.size)
    lib, m = team_library(full.library, members), full.library.index(name)
    assert lib.n == members.size
    rng = np.random.default_rng(len(lost))
    for _ in range(6):
        centre, psi = _teams(full, 1, rng, 1.2)
        x = control_points(centre, heading(psi), full.robot.projection_distance)[0]
        theta = float(rng.uniform(lib.theta_lo[m], lib.theta_hi[m]))
        phi = complex(rng.uniform(-1, 1), rng.uniform(-0.8, 0.8))
        sub = start_graph(lib, m, x[members], theta, phi)
        graph = embed(sub, members, 5)
        graphs = TeamGraphs.empty(1, members.size)
        graphs.set(0, sub, bool(lib.cyclic[m]))
        xs = x[members][None]
        u, share = team_control(small.library, xs, graphs, np.array([theta]), np.array([phi]))
        for k, i in enumerate(members):
            known = np.zeros(5, dtype=complex)
            heard = [i, graph.prev[i], graph.nxt[i]] if lib.cyclic[m] else [i, *np.flatnonzero(graph.adjacency[:, i])]
            known[heard] = x[heard]
            assert set(heard) <= set(members.tolist())
            one = team_graphs(graph, bool(lib.cyclic[m]))
            u_i, share_i = robot_control(full.library, i, known, one, theta, phi, graph.members)
            assert np.isclose(u_i, u[0, k], rtol=1e-12, atol=1e-12) and np.isclose(
                share_i, share[0, k], rtol=1e-12, atol=1e-12
            )
        for i in lost:
            assert not graph.adjacency[i].any() and not graph.adjacency[:, i].any() and graph.leader_gain[i] == 0
            assert graph.prev[i] == graph.nxt[i] == i and graph.slot[i] == -1


@pytest.mark.parametrize("lag", [0, 2])
def test_robots_computed_together_command_what_each_would_alone(lag):
    """Robots of one process, in one call of the safety filter, anywhere in the arena (some near a wall or a
    neighbour, some free; a real-time robot's lag inflating its margins): each the bits it computes alone."""
    from swarm.model import aged

    model = aged(make_model("box", robots=6), lag)
    arena, radius = model.arena, model.robot.radius
    rng = np.random.default_rng(lag)
    sensing2 = model.barrier.sensing_range**2
    for _ in range(300):
        centre = rng.uniform(arena.x_min + radius, arena.x_max - radius, 6) + 1j * rng.uniform(
            arena.y_min + radius, arena.y_max - radius, 6
        )
        head = heading(rng.uniform(-np.pi, np.pi, 6))
        u = rng.normal(0, 0.3, 6) + 1j * rng.normal(0, 0.3, 6)
        rows = np.sort(rng.choice(6, int(rng.integers(2, 7)), replace=False))
        near = np.abs(centre[:, None] - centre[rows]) ** 2 < sensing2
        seen = np.where(near, centre[:, None], 0.0)
        sensed = near & (np.arange(6)[:, None] != rows)
        v_k, omega_k = robots_speeds(model, u[rows], centre[rows], head[rows], seen, sensed)
        for k, i in enumerate(rows.tolist()):
            alone = robot_speeds(model, complex(u[i]), complex(centre[i]), complex(head[i]), seen[:, k], sensed[:, k])
            assert (v_k[k], omega_k[k]) == alone
