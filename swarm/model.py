"""A whole model built from one configuration, and the per-tick laws both runtimes share.

:class:`Model` gathers the robot, arena, barrier, behavior library and mission of
a configuration. :func:`team_control` and :func:`robot_command` are the two halves
of a control tick — what a behavior asks of each robot, and what the robot then
does within its safety and wheel limits — written over arrays so the batched
engine and a single robot's process call the very same code.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np

from swarm.barrier import (
    BarrierSpec,
    binding_distance,
    filter_speed,
    near_walls,
    pair_weights,
    relative,
    safe_speed_interval,
    steer,
)
from swarm.behaviors import (
    Library,
    TeamGraph,
    build_library,
    centroid_terms,
    consensus_terms,
    cycle_gap,
    cyclic_terms,
    leader_terms,
)
from swarm.config import Table
from swarm.learning import LearningSpec
from swarm.missions import Mission, build_mission, start_separation
from swarm.robot import Arena, RobotSpec, centroid, limit_wheels, near_identity, saturate


@dataclass(frozen=True)
class Model:
    """Everything the laws need, from one validated configuration."""

    table: Table
    robot: RobotSpec
    arena: Arena
    barrier: BarrierSpec
    library: Library
    mission: Mission
    learning: LearningSpec

    @classmethod
    def from_config(cls, table: Table) -> Model:
        robot, arena, barrier = RobotSpec.from_config(table), Arena.from_config(table), BarrierSpec.from_config(table)
        start_separation(int(table["mission"]["robots"]), arena, barrier)  # refuses a team that cannot fit
        return cls(
            table=table,
            robot=robot,
            arena=arena,
            barrier=barrier,
            library=build_library(table),
            mission=build_mission(table, robot, arena),
            learning=LearningSpec.from_config(table),
        )

    @property
    def n(self) -> int:
        return self.library.n

    @property
    def dt(self) -> float:
        return self.robot.time_step

    @property
    def tuning_rate(self) -> float:
        return float(self.table["tuning"]["rate"])


def team_control(
    library: Library,
    x: np.ndarray,
    diff: np.ndarray | None,
    dist2: np.ndarray | None,
    graph: TeamGraphs,
    theta: np.ndarray,
    phi: np.ndarray,
    rows: slice | np.ndarray = slice(None),
    members: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The single-integrator command and energy share of robots ``rows`` of each team under its behavior: the one
    law, for the engine (every robot of every team) and for a robot process (its robot, from what it heard).

    ``x`` ``(B, N)`` control points (a robot process: its own and the states it heard, zeros elsewhere: only
    neighbours enter the law) with ``diff``/``dist2`` ``(B, N, R)`` of the ``R`` rows against the team
    (:func:`swarm.barrier.relative`; None will do when every team runs cyclic pursuit, which reads neither);
    ``graph`` each team's graph as its behavior started; ``theta``, ``phi`` ``(B,)``; ``members`` the robots the
    graph spans, when not the whole team (a degraded run: the cycle's spacing and a sweep's centroid are theirs).
    Returns ``u`` and shares ``(B, R)``.

    A robot process passes its one robot twice (``rows = [i, i]``): numpy then sums over the neighbours one by
    one, in the engine's order, instead of pairwise along a contiguous axis (which moves the last bit).
    """
    x_rows = x[:, rows]
    cyclic = graph.cyclic
    some_cyclic = cyclic.any()
    all_cyclic = some_cyclic and cyclic.all()
    if not all_cyclic:  # skip what no team runs (a batch of one, mostly)
        assert diff is not None and dist2 is not None, "the consensus laws need the rows' geometry"
        lengths2 = (theta * theta)[:, None, None] * graph.lengths2[:, :, rows]
        u, share = consensus_terms(diff, dist2, graph.adjacency[:, :, rows], lengths2)
        if graph.led.any():
            u_lead, share_lead = leader_terms(x_rows, phi[:, None], graph.leader_gain[:, rows])
            u, share = u + u_lead, share + share_lead
        if graph.tracks.any():
            mean = centroid(x if members is None else x[:, members])[:, None]
            u_mean, share_mean = centroid_terms(mean, phi[:, None], graph.centroid_gain[:, rows])
            u, share = u + u_mean, share + share_mean
    if some_cyclic:
        rel = x - phi[:, None]
        rel_rows = rel[:, rows]
        if isinstance(rows, slice):  # every robot: the previous robot's gap ends at i
            gap_next = cycle_gap(rel, rel.ravel()[graph.next_flat()])
            gap_prev = gap_next.ravel()[graph.prev_flat()]
        else:
            at = rel.shape[1] * np.arange(rel.shape[0])[:, None]  # each team's offset in the flattened team array
            flat = rel.ravel()
            gap_next = cycle_gap(rel_rows, flat[graph.nxt[:, rows] + at])
            gap_prev = cycle_gap(flat[graph.prev[:, rows] + at], rel_rows)
        size = None if members is None else members.size  # the cycle: the whole team, or the robots left
        radius = library.cycle_radius(theta, size)[:, None]
        u_cyc, share_cyc = cyclic_terms(x_rows, gap_next, gap_prev, phi[:, None], radius, library, size)
        if all_cyclic:
            return u_cyc, share_cyc
        u = np.where(cyclic[:, None], u_cyc, u)
        share = np.where(cyclic[:, None], share_cyc, share)
    return u, share


@dataclass
class TeamGraphs:
    """The graphs of a batch of teams, stacked: ``(B, N, N)``, ``(B, N)`` and ``(B,)`` arrays."""

    adjacency: np.ndarray
    lengths2: np.ndarray
    leader_gain: np.ndarray
    cyclic: np.ndarray
    prev: np.ndarray
    nxt: np.ndarray
    led: np.ndarray
    centroid_gain: np.ndarray
    tracks: np.ndarray  # whether each team's behavior pulls its centroid (a sweep)

    @classmethod
    def empty(cls, batch: int, n: int) -> TeamGraphs:
        index = np.tile(np.arange(n), (batch, 1))
        return cls(
            adjacency=np.zeros((batch, n, n)),
            lengths2=np.ones((batch, n, n)),
            leader_gain=np.zeros((batch, n)),
            cyclic=np.zeros(batch, dtype=bool),
            prev=index,
            nxt=index.copy(),
            led=np.zeros(batch, dtype=bool),
            centroid_gain=np.zeros((batch, n)),
            tracks=np.zeros(batch, dtype=bool),
        )

    def set(self, b: int, graph: TeamGraph, cyclic: bool) -> None:
        """Put one team's graph in row ``b``."""
        self.adjacency[b], self.lengths2[b], self.leader_gain[b] = graph.adjacency, graph.lengths2, graph.leader_gain
        self.prev[b], self.nxt[b], self.cyclic[b] = graph.prev, graph.nxt, cyclic
        self.led[b] = bool(np.any(graph.leader_gain))
        self.centroid_gain[b] = graph.centroid_gain
        self.tracks[b] = bool(np.any(graph.centroid_gain))

    def prev_flat(self) -> np.ndarray:
        """``prev`` as indices into the flattened ``(B·N,)`` team array."""
        return self.prev + self.prev.shape[1] * np.arange(self.prev.shape[0])[:, None]

    def next_flat(self) -> np.ndarray:
        """``nxt`` as indices into the flattened ``(B·N,)`` team array."""
        return self.nxt + self.nxt.shape[1] * np.arange(self.nxt.shape[0])[:, None]

    def neighbours(self, b: int, i: int) -> np.ndarray:
        """Robot ``i``'s neighbours in team ``b``'s graph (:func:`linked`)."""
        return linked(self.adjacency[b], self.prev[b], self.nxt[b], i, bool(self.cyclic[b]))

    def edges(self, b: int, members: Iterable[int]) -> list[tuple[int, int]]:
        """Team ``b``'s graph's edges among ``members`` (:func:`edges`)."""
        return edges(self.adjacency[b], self.prev[b], self.nxt[b], members, bool(self.cyclic[b]))

    def rows(self, rows: np.ndarray) -> TeamGraphs:
        fields = ("adjacency", "lengths2", "leader_gain", "cyclic", "prev", "nxt", "led", "centroid_gain", "tracks")
        return TeamGraphs(*(getattr(self, f)[rows] for f in fields))


def robot_command(
    model: Model,
    u: np.ndarray,
    centre: np.ndarray,
    head: np.ndarray,
    diff: np.ndarray,
    dist2: np.ndarray,
    sensed: np.ndarray | bool,
    avoid_collisions: bool = True,
    closest2: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Unicycle speeds ``(v, ω)`` of robots given their commands ``u``.

    The command is saturated to the robot's speed, steered around the sensed
    robots, mapped through the near-identity map, clipped to the barrier's safe
    speeds, and limited at the wheels. ``diff``/``dist2`` relate each robot's
    centre to the sensed centres; ``sensed`` masks which of those are real;
    ``closest2``, if known, is the smallest of the ``dist2``.
    """
    robot, barrier = model.robot, model.barrier
    u = saturate(u, robot.max_linear_speed)
    if not avoid_collisions:
        return limit_wheels(*near_identity(u, head, robot.projection_distance), robot)
    # Constraints too far to bind change nothing: skip them, per team (the result is the same,
    # bit for bit, and most teams most of the time have no robot or wall within reach).
    speed = 1.01 * robot.max_linear_speed
    if closest2 is None:
        closest2 = np.asarray(np.min(np.where(dist2 > 0.0, dist2, np.inf), axis=(-1, -2)) if dist2.size else np.inf)
    pairs_bind = np.asarray(closest2 < binding_distance(barrier, speed) ** 2)
    need = pairs_bind | near_walls(centre, model.arena, robot.radius + speed / barrier.wall_gain)
    v, omega = near_identity(u, head, robot.projection_distance)
    if need.any():
        rows = slice(None) if need.all() else np.flatnonzero(need)
        c, h, d, d2 = centre[rows], head[rows], diff[rows], dist2[rows]
        inv_dist = (
            pair_weights(d2, sensed if isinstance(sensed, bool) else sensed[rows], barrier)
            if pairs_bind.any()
            else None
        )
        steered = steer(u[rows], c, d, d2, inv_dist, model.arena, robot.radius, barrier)
        v_rows, omega[rows] = near_identity(steered, h, robot.projection_distance)
        lo, hi = safe_speed_interval(c, h, d, d2, inv_dist, model.arena, robot.radius, barrier)
        v[rows] = filter_speed(v_rows, lo, hi)
    return limit_wheels(v, omega, robot)


def aged(model: Model, lag: int) -> Model:
    """The model a robot's safety laws use when what it knows is ``lag`` steps old (real time, late messages).

    In ``lag`` steps every other robot may have come up to ``δ = v_max·dt·lag`` nearer, and the robot itself may
    be ``δ`` from where its odometry put it: the safety distance between centres grows by ``2δ``, and the robot's
    radius (what keeps it off the walls) by ``δ``. A barrier that holds for the inflated figures on the old picture
    holds for the true ones on the new. ``lag`` 0 is ``model`` itself: lockstep is the engine's, bit for bit.
    """
    if lag == 0:
        return model
    delta = model.robot.max_linear_speed * model.dt * lag
    barrier = replace(model.barrier, safety_distance=model.barrier.safety_distance + 2.0 * delta)
    robot = replace(model.robot, diameter=model.robot.diameter + 2.0 * delta)
    return replace(model, barrier=barrier, robot=robot)


def robots_control(
    library: Library,
    rows: np.ndarray,
    x_team: np.ndarray,
    graph: TeamGraphs,
    theta: float,
    phi: complex,
    members: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The commands and energy shares ``(K,)`` of robots ``rows`` (ascending, distinct) of one team from what they
    know together (``x_team`` ``(N,)``: their own states and their neighbours', zeros elsewhere):
    :func:`team_control`'s rows of it, on their graph as a batch of one (:func:`team_graphs`). The robots of a
    process are computed in one call, each robot bit for bit what it would compute alone."""
    count = rows.size
    # One robot twice: numpy then sums over the neighbours in the engine's order (see team_control); two or more
    # distinct rows already do.
    pick = np.repeat(rows, 2) if count == 1 else rows
    diff = dist2 = None
    if not graph.cyclic[0]:  # (cyclic pursuit reads no pairwise geometry)
        diff, dist2 = (a[None] for a in relative(x_team[pick], x_team[:, None]))
    spans = None if members.size == x_team.size else members
    theta_, phi_ = np.array([theta]), np.array([phi])
    u, share = team_control(library, x_team[None], diff, dist2, graph, theta_, phi_, pick, spans)
    return u[0, :count], share[0, :count]


def robot_control(
    library: Library, i: int, x_team: np.ndarray, graph: TeamGraphs, theta: float, phi: complex, members: np.ndarray
) -> tuple[complex, float]:
    """Robot ``i``'s command and energy share from what it knows, itself and its neighbours (``x_team`` ``(N,)``,
    zeros elsewhere): :func:`robots_control` of it alone."""
    u, share = robots_control(library, np.array([i]), x_team, graph, theta, phi, members)
    return complex(u[0]), float(share[0])


def team_graphs(graph: TeamGraph, cyclic: bool) -> TeamGraphs:
    """One team's graph as a batch of one, as :func:`team_control` takes it."""
    graphs = TeamGraphs.empty(1, graph.adjacency.shape[0])
    graphs.set(0, graph, cyclic)
    return graphs


def neighbours(graph: TeamGraph, i: int, cyclic: bool) -> np.ndarray:
    """The robots whose states robot ``i``'s law reads under ``graph``: whom it must hear from (:func:`linked`)."""
    return linked(graph.adjacency, graph.prev, graph.nxt, i, cyclic)


def linked(adjacency: np.ndarray, prev: np.ndarray, nxt: np.ndarray, i: int, cyclic: bool) -> np.ndarray:
    """The robots whose states robot ``i``'s law reads, in a graph of ``adjacency`` ``(N, N)`` and cycle
    ``prev``/``nxt`` ``(N,)``: in cyclic pursuit, the robots before and after it on the cycle; otherwise those with
    a weight in its column of the adjacency."""
    if cyclic:
        return np.unique(np.array([prev[i], nxt[i]]))
    return np.flatnonzero(adjacency[:, i])


def edges(
    adjacency: np.ndarray, prev: np.ndarray, nxt: np.ndarray, members: Iterable[int], cyclic: bool
) -> list[tuple[int, int]]:
    """A graph's edges among ``members``, each pair once and ascending: who reads whom (:func:`linked`), what a
    view draws of the running behavior."""
    pairs = {
        (min(i, int(j)), max(i, int(j)))
        for i in members
        for j in linked(adjacency, prev, nxt, int(i), cyclic)
        if int(j) != i
    }
    return sorted(pairs)


def robots_speeds(
    model: Model,
    u: np.ndarray,
    centre: np.ndarray,
    head: np.ndarray,
    seen: np.ndarray,
    sensed: np.ndarray,
    avoid_collisions: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Robots' ``(v, ω)`` ``(K,)`` from their commands ``u``, centres and headings ``(K,)`` and the centres each
    senses: :func:`robot_command` for robots that share a process, in one call, each bit for bit what it would
    compute alone while it stands in the arena, as a lockstep robot always does (and what the engine computes, when it
    senses what the engine's robot does). Out of it a wall can push faster than the speed far pairs are skipped for,
    and a robot computed beside one whose pairs bind counts its far pairs too: only more careful.

    Column ``k`` of ``seen`` ``(N, K)`` holds the centres robot ``k`` senses and its own (zeros elsewhere), of
    ``sensed`` ``(N, K)`` which of them it senses.
    """
    # Each robot a team of its own, twice over, as two columns (the engine's summation order, see robots_control):
    # whether far constraints can be skipped is then decided for each robot as it would decide alone.
    twice = lambda a: np.repeat(a[:, None], 2, axis=1)  # noqa: E731
    d, d2 = relative(twice(centre), seen.T[:, :, None])
    closest2 = np.min(np.where(sensed.T, d2[:, :, 0], np.inf), axis=1)
    sensed2 = np.repeat(sensed.T[:, :, None], 2, axis=2)
    v, omega = robot_command(model, twice(u), twice(centre), twice(head), d, d2, sensed2, avoid_collisions, closest2)
    return v[:, 0], omega[:, 0]


def robot_speeds(
    model: Model,
    u: complex,
    centre: complex,
    head: complex,
    seen: np.ndarray,
    sensed: np.ndarray,
    avoid_collisions: bool = True,
) -> tuple[float, float]:
    """Robot ``(v, ω)`` from its command ``u`` and the centres it senses (``seen`` ``(N,)`` the sensed robots'
    centres and its own, zeros elsewhere; ``sensed`` ``(N,)`` which): :func:`robots_speeds` of it alone."""
    v, omega = robots_speeds(
        model, np.array([u]), np.array([centre]), np.array([head]), seen[:, None], sensed[:, None], avoid_collisions
    )
    return float(v[0]), float(omega[0])
