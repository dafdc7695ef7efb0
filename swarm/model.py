"""A whole model built from one configuration, and the per-tick laws both runtimes share.

:class:`Model` gathers the robot, arena, barrier, behavior library and mission of
a configuration. :func:`team_control` and :func:`robot_command` are the two halves
of a control tick — what a behavior asks of each robot, and what the robot then
does within its safety and wheel limits — compiled in :mod:`swarm.kernels`, so
that the batched engine and a robot's process call the very same code.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np

from swarm import kernels
from swarm.barrier import BarrierSpec, binding_distance
from swarm.behaviors import Library, TeamGraph, build_library
from swarm.config import Table
from swarm.learning import LearningSpec
from swarm.missions import Mission, build_mission, start_separation
from swarm.robot import Arena, RobotSpec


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

    def speed_parameters(self, avoid_collisions: bool = True) -> np.ndarray:
        """The figures :func:`swarm.kernels.unicycle_speeds` reads, as its parameter vector (built once)."""
        cache = self.__dict__.setdefault("_speed_parameters", {})  # a frozen dataclass keeps a cache in its dict
        if avoid_collisions not in cache:
            cache[avoid_collisions] = speed_parameters(self.robot, self.arena, self.barrier, avoid_collisions)
        return cache[avoid_collisions]


@functools.cache
def every_team(batch: int) -> np.ndarray:
    """``live`` for a law that computes every one of ``batch`` teams (made once: a law never writes it)."""
    return np.ones(batch, dtype=bool)


@functools.cache
def every_robot(n: int) -> np.ndarray:
    """The ids ``0..n-1`` of a team's robots (made once, as :func:`every_team`)."""
    return np.arange(n, dtype=np.int64)


def team_control(
    library: Library,
    x: np.ndarray,
    graph: TeamGraphs,
    theta: np.ndarray,
    phi: np.ndarray,
    rows: slice | np.ndarray = slice(None),
    members: np.ndarray | None = None,
    live: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The single-integrator command and energy share of robots ``rows`` of each team under its behavior: the one
    law (:func:`swarm.kernels.team_law`), for the engine (every robot of every team) and for a robot process (its
    robots, from what they heard).

    ``x`` ``(B, N)`` control points (a robot process: its robots' own and the states they heard, zeros elsewhere:
    only neighbours enter the law); ``graph`` each team's graph as its behavior started; ``theta``, ``phi``
    ``(B,)``; ``members`` the robots the graph spans, when not the whole team (a degraded run: the cycle's spacing
    and a sweep's centroid are theirs); ``live`` ``(B,)`` the teams to compute (None: all; the others get 0).
    Returns ``u`` and shares ``(B, R)``.
    """
    n = x.shape[-1]
    if isinstance(rows, slice):
        picked = every_robot(n) if rows == slice(None) else every_robot(n)[rows]
    else:
        picked = np.asarray(rows, dtype=np.int64)
    spans = every_robot(n) if members is None else np.asarray(members, dtype=np.int64)
    return kernels.team_law(
        np.ascontiguousarray(x, dtype=complex),
        np.ascontiguousarray(picked, dtype=np.int64),
        graph.adjacency,
        graph.lengths2,
        graph.leader_gain,
        graph.centroid_gain,
        graph.cyclic,
        graph.prev,
        graph.nxt,
        np.ascontiguousarray(theta, dtype=float),
        np.ascontiguousarray(phi, dtype=complex),
        spans,
        library.cyclic_gains,
        every_team(x.shape[0]) if live is None else live,
    )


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
    leader: np.ndarray  # the robot that leads each team's behavior (0 for a team not led): read at every tuning step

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
            leader=np.zeros(batch, dtype=np.int64),
        )

    def set(self, b: int, graph: TeamGraph, cyclic: bool) -> None:
        """Put one team's graph in row ``b``."""
        self.adjacency[b], self.lengths2[b], self.leader_gain[b] = graph.adjacency, graph.lengths2, graph.leader_gain
        self.prev[b], self.nxt[b], self.cyclic[b] = graph.prev, graph.nxt, cyclic
        self.led[b] = bool(np.any(graph.leader_gain))
        self.centroid_gain[b] = graph.centroid_gain
        self.tracks[b] = bool(np.any(graph.centroid_gain))
        self.leader[b] = np.argmax(graph.leader_gain)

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
        fields = (
            "adjacency",
            "lengths2",
            "leader_gain",
            "cyclic",
            "prev",
            "nxt",
            "led",
            "centroid_gain",
            "tracks",
            "leader",
        )
        return TeamGraphs(*(getattr(self, f)[rows] for f in fields))


def speed_parameters(robot: RobotSpec, arena: Arena, barrier: BarrierSpec, avoid_collisions: bool) -> np.ndarray:
    """The parameter vector of :func:`swarm.kernels.unicycle_speeds` (its indices are named there)."""
    # A command of at most this speed (with a margin) is what the far constraints are skipped for.
    speed = 1.01 * robot.max_linear_speed
    near = robot.radius + speed / barrier.wall_gain  # a centre nearer a wall than this may be pushed by it
    p = np.zeros(kernels.PARAMETERS)
    p[kernels.MAX_SPEED], p[kernels.PROJECTION] = robot.max_linear_speed, robot.projection_distance
    p[kernels.BINDING2] = binding_distance(barrier, speed) ** 2
    p[kernels.WALL_X_LO], p[kernels.WALL_Y_LO] = arena.x_min + robot.radius, arena.y_min + robot.radius
    p[kernels.WALL_X_HI], p[kernels.WALL_Y_HI] = arena.x_max - robot.radius, arena.y_max - robot.radius
    p[kernels.MIDDLE_X], p[kernels.MIDDLE_Y] = (arena.x_min + arena.x_max) / 2.0, (arena.y_min + arena.y_max) / 2.0
    p[kernels.NEAR_X] = (arena.x_max - arena.x_min) / 2.0 - near
    p[kernels.NEAR_Y] = (arena.y_max - arena.y_min) / 2.0 - near
    p[kernels.GAIN], p[kernels.SAFETY2] = barrier.gain, barrier.safety_distance**2
    p[kernels.WALL_GAIN], p[kernels.RANGE2] = barrier.wall_gain, barrier.sensing_range**2
    p[kernels.RIGHT_HAND], p[kernels.AXLE], p[kernels.RIM] = barrier.right_hand, robot.axle_length, robot.rim_speed
    p[kernels.PASSES], p[kernels.AVOID] = barrier.steering_passes, float(avoid_collisions)
    return p


def robot_command(
    model: Model,
    u: np.ndarray,
    centre: np.ndarray,
    head: np.ndarray,
    seen: np.ndarray | None = None,
    sensed: np.ndarray | None = None,
    avoid_collisions: bool = True,
    live: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unicycle speeds ``(v, ω)`` ``(B, R)`` of robots given their commands ``u`` ``(B, R)``, and each team's
    smallest squared distance of a sensed pair ``(B,)``.

    The command is saturated to the robot's speed, steered around the sensed robots, mapped through the
    near-identity map, clipped to the barrier's safe speeds, and limited at the wheels
    (:func:`swarm.kernels.unicycle_speeds`). ``seen`` ``(B, S)`` the centres the robots may sense (None: their
    team's, ``centre`` itself); ``sensed`` ``(B, S, R)`` which of them robot ``i`` senses (None: all); ``live``
    ``(B,)`` the teams to compute (None: all; the others get 0 and inf).
    """
    seen = centre if seen is None else seen
    mask = np.ones((*seen.shape, u.shape[-1]), dtype=bool) if sensed is None else sensed
    return kernels.unicycle_speeds(
        np.ascontiguousarray(u, dtype=complex),
        np.ascontiguousarray(centre, dtype=complex),
        np.ascontiguousarray(head, dtype=complex),
        np.ascontiguousarray(seen, dtype=complex),
        np.ascontiguousarray(mask, dtype=bool),
        every_team(u.shape[0]) if live is None else live,
        model.speed_parameters(avoid_collisions),
    )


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
    spans = None if members.size == x_team.size else members
    u, share = team_control(library, x_team[None], graph, np.array([theta]), np.array([phi]), rows, spans)
    return u[0], share[0]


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
    senses: :func:`robot_command` for robots that share a process, in one call, each robot a team of its own, so
    each bit for bit what it computes alone (and what the engine computes, when it senses what the engine's robot
    does, while it stands in the arena: out of it a wall can push faster than the speed far pairs are skipped for).

    Column ``k`` of ``seen`` ``(N, K)`` holds the centres robot ``k`` senses and its own (zeros elsewhere), of
    ``sensed`` ``(N, K)`` which of them it senses.
    """
    # Each robot a team of its own, one row against the centres it senses: what it would compute alone.
    v, omega, _ = robot_command(
        model, u[:, None], centre[:, None], head[:, None], seen.T, sensed.T[:, :, None], avoid_collisions
    )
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
