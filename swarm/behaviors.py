"""The library of coordinated behaviors: controllers, energies, energy shares.

A behavior ``B = (w, Θ, v, Φ, G)`` (paper, Definition 1). Four of the five are
weighted-consensus gradient laws on a graph with normalised edge weights
``w_ij = (‖x_i - x_j‖² - d_ij²) / d_ij²`` and edge energies
``(‖x_i - x_j‖² - d_ij²)² / (4 d_ij²)``, ``d_ij = θ·δ_ij``, plus a leader term
``k_l (φ - x_l)`` for the led ones. The fifth, cyclic pursuit, is the radius and
spacing law of SPEC §1.

Every law is written for *rows*: the robots being computed, ``x_self`` (complex
points, shape ``(...)``), against the team ``x_team`` of shape ``(..., N)`` with an
adjacency row ``(..., N)`` saying which of them are neighbours. The engine passes
every robot of every episode at once; a robot process passes itself and the states
its neighbours sent (zeros elsewhere). The same code runs both ways.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from os import PathLike

import numpy as np

from swarm import graphs, kernels, user_files
from swarm.config import Table
from swarm.errors import SwarmError
from swarm.robot import Arena

BEHAVIORS = ("static_formation", "formation_with_leader", "cyclic_pursuit", "leader_follower", "triangulation_coverage")
# Behaviors past the paper's five, which a mission may add to its library.
EXTRA_BEHAVIORS = ("sweep",)
ORDERINGS = ("around_centroid", "around_phi", "led", "along_axis")  # how robots take slots (slot_order)


@dataclass(frozen=True)
class Behavior:
    """One behavior of the library, for a team of ``N`` robots.

    ``adjacency`` and ``lengths`` (δ_ij, per unit θ) define the consensus graph
    over template *slots*; ``leader_gain`` is ``k_l`` at the leader's slot (slot 0) and 0 elsewhere;
    ``template`` is the equilibrium shape at θ = 1; ``cyclic`` marks cyclic pursuit;
    ``follows_phi`` says the equilibrium centroid moves with φ, ``led`` that it sits
    at φ plus the team's current offset from its leader (φ is the leader's goal).
    ``ordering`` names how robots take slots when the behavior starts (see
    :func:`slot_order`). ``sweeps`` marks a behavior whose φ is not tuned but runs
    along the library's sweep lanes over Φ (:meth:`Library.sweep_point`), every robot
    pulling the team's centroid to it (:func:`centroid_terms`). ``hangs`` marks a
    formation that hangs from its leader at φ (the leader at one vertex), whose far
    side lies a diameter from the goal: its Θ is fitted to that (:func:`parameter_sets`).
    ``theta``, if given, is the behavior's own Θ = [θ_lo, θ_hi] (m), in place of the
    library's fitted one: a behavior from a user's file may declare it (docs/behaviors.md).
    """

    name: str
    adjacency: np.ndarray
    lengths: np.ndarray
    leader_gain: np.ndarray
    template: np.ndarray
    cyclic: bool
    follows_phi: bool
    led: bool
    ordering: str
    sweeps: bool = False
    hangs: bool = False
    theta: tuple[float, float] | None = None

    @property
    def spread(self) -> float:
        """Mean distance of the robots from their centroid at equilibrium, per unit θ."""
        return float(np.mean(np.abs(self.template - self.template.mean())))


def use_behavior(ref: str) -> str:
    """The name of the behavior a user's Python file ``ref`` defines (docs/behaviors.md), made known by it from
    then on in this process; a run's description carries its hash to the others, each with its own copy."""
    if not str(ref).endswith(".py"):
        raise SwarmError(f"--behavior {ref}: give a behavior's .py file (docs/behaviors.md)")
    return user_files.use("behavior", str(ref), BEHAVIORS + EXTRA_BEHAVIORS)


def use_behaviors(refs: Iterable[str | PathLike[str]]) -> tuple[str, ...]:
    """The names of the behaviors the users' files ``refs`` define, each made known (:func:`use_behavior`)."""
    return tuple(use_behavior(str(ref)) for ref in refs)


def behavior_from_file(name: str, n: int, leader_gain: float) -> Behavior:
    """The behavior of the user's file called ``name`` for a team of ``n``: what its ``BEHAVIOR(n, leader_gain)``
    makes, checked (:func:`checked_behavior`)."""
    module = user_files.module("behavior", name)
    make = getattr(module, "BEHAVIOR", None)
    where = f"behavior file {user_files.file_of('behavior', name)}"
    if not callable(make):
        raise SwarmError(f"{where}: it must set BEHAVIOR to a function (n, leader_gain) -> swarm.behaviors.Behavior")
    made = user_files.calling("behavior", name, make, n, leader_gain)
    if not isinstance(made, Behavior):
        raise SwarmError(f"{where}: BEHAVIOR({n}, {leader_gain:g}) gave {made!r:.60}, not a swarm.behaviors.Behavior")
    return checked_behavior(made, name, n, where)


def checked_behavior(b: Behavior, name: str, n: int, where: str) -> Behavior:
    """``b`` as the laws need it for ``n`` robots, its arrays made exact (float, complex), or a one-line error
    saying ``where`` what is wrong: named ``name``; a symmetric 0/1 adjacency without loops, connected unless it is
    cyclic pursuit (whose cycle is made when it starts); positive finite edge lengths; finite non-negative leader
    gains; a finite template; a known ordering; a Θ inside (0, ∞) if it gives one."""

    def bad(what: str) -> SwarmError:
        return SwarmError(f"{where}: {what} (for {n} robots)")

    if b.name != name:
        raise bad(f"its behavior is named {b.name!r}, not the file's {name!r}")
    try:
        adj = np.asarray(b.adjacency, dtype=float)
        lengths = np.asarray(b.lengths, dtype=float)
        gain = np.asarray(b.leader_gain, dtype=float)
        template = np.asarray(b.template, dtype=complex)
    except (TypeError, ValueError) as exc:
        raise bad(f"an array of it is not numbers ({exc})") from None
    for array, label, shape in ((adj, "adjacency", (n, n)), (lengths, "lengths", (n, n))):
        if array.shape != shape:
            raise bad(f"its {label} has shape {array.shape}, not {shape}")
    for array, label in ((gain, "leader_gain"), (template, "template")):
        if array.shape != (n,):
            raise bad(f"its {label} has shape {array.shape}, not ({n},)")
    if not (np.isin(adj, (0.0, 1.0)).all() and (adj == adj.T).all() and not adj.diagonal().any()):
        raise bad("its adjacency must be symmetric, of 0s and 1s, with no robot its own neighbour")
    if not b.cyclic and not _connected(adj):
        raise bad("its graph is not connected: some robots would never agree with the others")
    if not (np.isfinite(lengths).all() and (lengths > 0).all()):
        raise bad("its lengths must be finite and positive (1 where there is no edge)")
    if not (np.isfinite(gain).all() and (gain >= 0).all()):
        raise bad("its leader_gain must be finite and not negative")
    if not np.isfinite(template).all():
        raise bad("its template has a point that is not finite")
    if b.ordering not in ORDERINGS:
        raise bad(f"its ordering {b.ordering!r} is none of {', '.join(ORDERINGS)}")
    theta = b.theta
    if theta is not None:
        lo, hi = (float(v) for v in theta)
        if not (math.isfinite(hi) and 0.0 < lo <= hi):
            raise bad(f"its theta {theta!r} must be [low, high] with 0 < low <= high, finite")
        theta = (lo, hi)
    return replace(
        b,
        adjacency=adj,
        lengths=lengths,
        leader_gain=gain,
        template=template,
        theta=theta,
        cyclic=bool(b.cyclic),
        follows_phi=bool(b.follows_phi),
        led=bool(b.led),
        sweeps=bool(b.sweeps),
        hangs=bool(b.hangs),
    )


def _connected(adjacency: np.ndarray) -> bool:
    """Whether every robot is reached from robot 0 along the graph's edges."""
    reached = np.zeros(adjacency.shape[0], dtype=bool)
    reached[0] = True
    for _ in range(adjacency.shape[0]):
        reached = reached | (adjacency[reached].sum(axis=0) > 0)
    return bool(reached.all())


def make_behavior(name: str, n: int, leader_gain: float) -> Behavior:
    """The behavior called ``name`` for a team of ``n`` robots: one of the library's, or a user's file's."""
    if user_files.file_of("behavior", name) is not None:
        return behavior_from_file(name, n, leader_gain)
    gain = np.zeros(n)
    gain[0] = leader_gain  # at slot 0: the robot that takes it when the behavior starts leads
    none = np.zeros(n)
    if name in ("static_formation", "formation_with_leader", "sweep"):
        # The sweep is the formation with leader whose leader's goal φ runs along the sweep lanes.
        adj, template = graphs.complete(n), graphs.polygon(n)
        led = name != "static_formation"
        lengths = graphs.edge_lengths(adj, template)
        if name == "sweep":
            # Every robot pulls the team's centroid to φ: a led formation's centroid moves at only k_l/N times
            # its leader's lag (the consensus terms sum to zero over the team) and sits off the lane by the
            # leader's offset. The gain is set by the library (``sweep.gain``), zero here.
            return Behavior(name, adj, lengths, none, template, False, True, False, "around_centroid", True)
        if led:
            return Behavior(name, adj, lengths, gain, template, False, True, True, "led", hangs=True)
        return Behavior(name, adj, lengths, none, template, False, False, False, "around_centroid")
    if name == "cyclic_pursuit":
        # No consensus edges: the directed cycle is fixed when the behavior starts.
        return Behavior(
            name, np.zeros((n, n)), np.ones((n, n)), none, graphs.polygon(n), True, True, False, "around_phi"
        )
    if name == "leader_follower":
        adj, template = graphs.chain(n), graphs.line(n)
        return Behavior(name, adj, graphs.edge_lengths(adj, template), gain, template, False, True, True, "led")
    if name == "triangulation_coverage":
        adj, template = graphs.triangle_strip(n), graphs.strip(n)
        lengths = graphs.edge_lengths(adj, template)
        return Behavior(name, adj, lengths, none, template, False, False, False, "along_axis")
    known = ", ".join(BEHAVIORS + EXTRA_BEHAVIORS + user_files.given("behavior"))
    raise SwarmError(f"unknown behavior '{name}' (choose from: {known}, or give a behavior's file with --behavior)")


@dataclass(frozen=True)
class Library:
    """The behaviors a team can run, stacked into arrays indexed by behavior id.

    Also holds each behavior's parameter set Θ (``theta_lo``, ``theta_hi``, one per
    behavior: the paper's Definition 1 gives each its own) and the common Φ
    (``phi_lo``, ``phi_hi``, corners of a rectangle), the cyclic-pursuit gains and
    the switching rule of each behavior (threshold ε, dwell limit, in steps).
    """

    behaviors: tuple[Behavior, ...]
    n: int
    leader_gain: float
    theta_lo: np.ndarray
    theta_hi: np.ndarray
    phi_lo: complex
    phi_hi: complex
    radial_gain: float
    angular_gain: float
    rotation: float
    energy_threshold: np.ndarray
    dwell_steps: np.ndarray
    min_dwell_steps: int
    sweep_lanes: np.ndarray  # the sweep's path over Φ: vertices of its lanes (complex)
    sweep_speed: float  # m/s along it
    sweep_gain: float  # 1/s: how hard each robot of a sweep pulls the team's centroid to its waypoint

    def __post_init__(self) -> None:
        # Stacked once: the engine gathers rows by behavior id every step.
        b = self.behaviors
        object.__setattr__(self, "cyclic", np.array([x.cyclic for x in b]))
        object.__setattr__(self, "follows_phi", np.array([x.follows_phi for x in b]))
        object.__setattr__(self, "led", np.array([x.led for x in b]))
        object.__setattr__(self, "spreads", np.array([x.spread for x in b]))
        object.__setattr__(self, "sweeps", np.array([x.sweeps for x in b]))
        # What the compiled laws read (swarm.kernels): team_law's gains, tuning_steps' per-behavior rows and box.
        object.__setattr__(self, "cyclic_gains", np.array([self.radial_gain, self.angular_gain, self.rotation]))
        table = np.array([self.led, self.follows_phi, self.spreads, self.theta_lo, self.theta_hi], dtype=float)
        object.__setattr__(self, "tuning_table", table)
        corners = [self.phi_lo.real, self.phi_lo.imag, self.phi_hi.real, self.phi_hi.imag]
        object.__setattr__(self, "phi_box", np.array(corners))

    cyclic: np.ndarray = field(init=False, repr=False)
    follows_phi: np.ndarray = field(init=False, repr=False)
    led: np.ndarray = field(init=False, repr=False)
    spreads: np.ndarray = field(init=False, repr=False)
    sweeps: np.ndarray = field(init=False, repr=False)
    cyclic_gains: np.ndarray = field(init=False, repr=False)  # [k_ρ, k_ψ, ω₀]
    tuning_table: np.ndarray = field(init=False, repr=False)  # (5, M): led, follows φ, spread rate, θ_min, θ_max
    phi_box: np.ndarray = field(init=False, repr=False)  # [x_lo, y_lo, x_hi, y_hi] of Φ

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(x.name for x in self.behaviors)

    def index(self, name: str) -> int:
        """Id of the behavior called ``name``."""
        if name not in self.names:
            raise SwarmError(f"unknown behavior '{name}' (choose from: {', '.join(self.names)})")
        return self.names.index(name)

    def sweep_point(self, step: np.ndarray, dt: float) -> np.ndarray:
        """Where a sweeping behavior's φ is at episode step ``step`` ``(B,)``: along the lanes at the sweep's
        speed from the episode's start, to their end and back."""
        return along(self.sweep_lanes, self.sweep_speed * dt * np.asarray(step, dtype=float))


def team_library(library: Library, members: np.ndarray) -> Library:
    """The library for the robots ``members`` (ascending ids) of a team that carries on without the others.

    Its behaviors are made for that many robots (templates, graphs, the cycle's
    spacing) with Θ, Φ and the switching rule unchanged; robot ``k`` of it is robot
    ``members[k]`` of the team. A led behavior's leader is chosen among them when it
    starts, as in a whole team (:func:`slot_order`).
    """
    graphs.check_team(members.size)
    behaviors = tuple(make_behavior(b.name, members.size, library.leader_gain) for b in library.behaviors)
    return replace(library, behaviors=behaviors, n=int(members.size))


def sweep_path(lo: complex, hi: complex, lane: float) -> np.ndarray:
    """A boustrophedon over the rectangle ``lo``–``hi``: lanes along x at most ``lane`` apart, its vertices."""
    lanes = max(1, int(np.ceil((hi.imag - lo.imag) / lane - 1e-9)))
    ys = lo.imag + (np.arange(lanes) + 0.5) * (hi.imag - lo.imag) / lanes
    points = []
    for k, y in enumerate(ys):
        ends = (lo.real, hi.real) if k % 2 == 0 else (hi.real, lo.real)
        points += [complex(ends[0], y), complex(ends[1], y)]
    return np.array(points)


def along(path: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points at arc length ``s`` ``(B,)`` along ``path``, to its end and back again (ping-pong)."""
    legs = np.abs(np.diff(path))
    ends = np.concatenate(([0.0], np.cumsum(legs)))
    total = ends[-1]
    if total <= 0.0:
        return np.full(np.shape(s), path[0])
    s = np.mod(s, 2.0 * total)
    s = np.where(s > total, 2.0 * total - s, s)
    k = np.clip(np.searchsorted(ends, s, side="right") - 1, 0, legs.size - 1)
    return path[k] + (path[k + 1] - path[k]) * ((s - ends[k]) / np.maximum(legs[k], 1e-12))


def parameter_sets(
    table: Table, behaviors: tuple[Behavior, ...], arena: Arena
) -> tuple[np.ndarray, np.ndarray, complex, complex]:
    """Each behavior's Θ (lower and upper ends) and the common Φ (as corners of a rectangle) for a team of ``n``:
    SPEC §1's fitted sets, or the paper's.

    Fitted, Θ's upper end keeps a polygon of side θ within ``library.circumradius_max`` of its centre — for a
    formation that hangs from its leader at φ (:attr:`Behavior.hangs`), within ``library.led_circumradius_max``:
    its far side is a diameter from the goal, and must fit between a goal at the arena's centre and a wall.
    """
    lib, m = table["library"], len(behaviors)
    if lib["parameter_sets"] == "paper":
        theta_lo, theta_hi, phi_lo, phi_hi = np.full(m, 0.05), np.full(m, 1.1), complex(-1.0, -1.0), complex(1.0, 1.0)
    else:
        n = int(table["mission"]["robots"])
        room = np.array([lib["led_circumradius_max" if b.hangs else "circumradius_max"] for b in behaviors])
        upper = np.minimum(lib["theta_max"], 2.0 * room * np.sin(np.pi / n))
        # Past ~16 robots no formation of side θ_min fits the arena (it grows, hold_team): Θ collapses to θ_min.
        theta_lo, theta_hi = np.full(m, lib["theta_min"]), np.maximum(lib["theta_min"], upper)
        phi_lo, phi_hi = arena.shrunk(lib["phi_margin"], "library.phi_margin")
    for k, b in enumerate(behaviors):
        if b.theta is not None:  # its own (a user's file)
            theta_lo[k], theta_hi[k] = b.theta
    return theta_lo, theta_hi, phi_lo, phi_hi


def build_library(table: Table) -> Library:
    """The library named by a configuration, for its team size."""
    n = int(table["mission"]["robots"])
    lib = table["library"]
    graphs.check_team(n)
    if not lib["behaviors"]:
        raise SwarmError("config library.behaviors is empty")
    behaviors = tuple(make_behavior(str(name), n, lib["leader_gain"]) for name in lib["behaviors"])
    if len(set(lib["behaviors"])) != len(behaviors):
        raise SwarmError("config library.behaviors names a behavior twice")
    theta_lo, theta_hi, phi_lo, phi_hi = parameter_sets(table, behaviors, Arena.from_config(table))
    dt = table["robot"]["time_step"]
    sw = table["switching"]
    m = len(behaviors)
    cp = table["cyclic_pursuit"]
    sweep = table["sweep"]
    return Library(
        behaviors=behaviors,
        n=n,
        leader_gain=float(lib["leader_gain"]),
        theta_lo=theta_lo,
        theta_hi=theta_hi,
        phi_lo=phi_lo,
        phi_hi=phi_hi,
        radial_gain=cp["radial_gain"],
        angular_gain=cp["angular_gain"],
        rotation=cp["rotation"],
        energy_threshold=np.full(m, sw["energy_threshold"]),
        dwell_steps=np.full(m, max(1, int(round(sw["dwell_limit"] / dt)))),
        min_dwell_steps=max(1, int(round(sw["min_dwell"] / dt))),
        sweep_lanes=sweep_path(phi_lo, phi_hi, sweep["lane"]),
        sweep_speed=float(sweep["speed"]),
        sweep_gain=float(sweep["gain"]),
    )


@dataclass(frozen=True)
class TeamGraph:
    """A behavior's graph as fixed for one team when the behavior starts.

    Robot ``i`` has taken template slot ``slot[i]``; ``adjacency`` and ``lengths2``
    (squared desired lengths per unit θ²) are indexed by robots. ``prev``/``nxt``
    are the cyclic-pursuit cycle (each robot's own index otherwise). ``members``
    are the robots the graph spans: the whole team, or those left when a run
    carries on without some (:func:`embed`); the others have no edges.
    ``centroid_gain`` is a sweep's pull of the members' centroid to φ, at each
    member (0 elsewhere, and for every other behavior).
    """

    slot: np.ndarray
    adjacency: np.ndarray
    lengths2: np.ndarray
    leader_gain: np.ndarray
    prev: np.ndarray
    nxt: np.ndarray
    members: np.ndarray
    centroid_gain: np.ndarray


def slot_order(behavior: Behavior, x: np.ndarray, theta: float, phi: complex) -> np.ndarray:
    """Robot indices in the order they take the template's slots, from their positions ``x`` now.

    The polygons take them in the order the robots already stand, counter-clockwise
    about the centroid (about φ for the ring). The strip and the led behaviors take
    them by the least total squared travel to where the behavior will settle
    (:func:`placements`): slot by slot the nearest robots, so that few paths cross —
    collision avoidance forbids robots to pass through each other, which jams a
    tight formation (a strip taken in order along its axis folded in 40 % of starts at
    8 robots) — and for a led behavior the robot that takes slot 0, at φ, leads: no
    robot of its own team stands between it and its goal (a fixed leader's own chain
    blocked it in a quarter of starts).
    """
    if behavior.ordering in ("around_centroid", "around_phi"):
        return graphs.ccw_order(x, x.mean() if behavior.ordering == "around_centroid" else phi)
    travels = [least_travel(x, goals) for goals in placements(behavior, x, theta, phi)]
    return min(travels, key=lambda travel: travel[0])[1]


def placements(behavior: Behavior, x: np.ndarray, theta: float, phi: complex) -> list[np.ndarray]:
    """The template's slots at side ``theta`` where the behavior will settle from ``x``, in each mirror image.

    A led behavior's: its leader's slot on φ and the rest trailing toward the team's
    centroid. The strip's: about the team's centroid along its principal axis.
    """
    t = behavior.template
    if behavior.led:
        shape = (t - t[0]) / unit(t.mean() - t[0])  # slot 0 at the origin, the rest along +x
        toward = unit(x.mean() - phi)
        return [phi + theta * shape * toward, phi + theta * np.conj(shape) * toward]
    centroid = x.mean()
    rel = x - centroid
    axis = np.exp(0.5j * np.angle(np.sum(rel * rel)))  # principal direction: half the angle of Σ(x - x̄)²
    return [centroid + theta * mirrored * axis for mirrored in (t, -t, np.conj(t), -np.conj(t))]


def least_travel(x: np.ndarray, goals: np.ndarray) -> tuple[float, np.ndarray]:
    """The robots at ``x`` given to the slots at ``goals`` with the least total squared distance (the Hungarian
    method, :func:`swarm.kernels.least_assignment`): that total, and the robot of each slot."""
    cost = np.abs(x[:, None] - goals[None, :]) ** 2
    order = kernels.least_assignment(np.ascontiguousarray(cost))
    robots = np.arange(x.size)
    slot = np.empty_like(order)
    slot[order] = robots
    return float(cost[robots, slot].sum()), order  # (summed robot by robot)


def unit(z: complex) -> complex:
    """``z`` scaled to length 1 (1 for ``z`` = 0)."""
    size = abs(z)
    return z / size if size > 1e-12 else 1.0 + 0.0j


def start_graph(library: Library, m: int, x: np.ndarray, theta: float, phi: complex) -> TeamGraph:
    """The graph of behavior ``m`` with parameters ``(theta, phi)`` for a team at control points ``x`` ``(N,)``,
    as it starts."""
    behavior = library.behaviors[m]
    order = slot_order(behavior, x, theta, phi)
    slot = np.empty_like(order)
    slot[order] = np.arange(order.size)
    if behavior.cyclic:
        prev, nxt = graphs.cycle_neighbours(order)
    else:
        prev = nxt = np.arange(order.size)
    return TeamGraph(
        slot=slot,
        adjacency=behavior.adjacency[np.ix_(slot, slot)],
        lengths2=behavior.lengths[np.ix_(slot, slot)] ** 2,
        leader_gain=behavior.leader_gain[slot],
        prev=prev,
        nxt=nxt,
        members=np.arange(order.size),
        centroid_gain=np.full(order.size, library.sweep_gain if behavior.sweeps else 0.0),
    )


def embed(graph: TeamGraph, members: np.ndarray, n: int) -> TeamGraph:
    """The graph of the robots ``members`` (built on :func:`team_library`) as a graph of the whole team of ``n``.

    Robot ``k`` of the subteam is robot ``members[k]`` of the team; the robots left
    out have no edges, no leader term, no slot (-1) and are their own neighbours on
    the cycle.
    """
    among = np.ix_(members, members)
    adjacency, lengths2 = np.zeros((n, n)), np.ones((n, n))
    adjacency[among], lengths2[among] = graph.adjacency, graph.lengths2
    leader_gain, centroid_gain, slot = np.zeros(n), np.zeros(n), np.full(n, -1)
    leader_gain[members], centroid_gain[members], slot[members] = graph.leader_gain, graph.centroid_gain, graph.slot
    prev, nxt = np.arange(n), np.arange(n)
    prev[members], nxt[members] = members[graph.prev], members[graph.nxt]
    return TeamGraph(slot, adjacency, lengths2, leader_gain, prev, nxt, members.copy(), centroid_gain)


# --- where a behavior settles (the laws themselves: swarm.kernels.team_law) -----------


def equilibrium_centroid(
    library: Library, behavior: np.ndarray, x: np.ndarray, phi: np.ndarray, leader: np.ndarray
) -> np.ndarray:
    """Where each team's centroid settles under its behavior (:func:`swarm.kernels.equilibria`): unled formations
    keep their centroid; cyclic pursuit centres on φ; led ones bring the leader to φ with the team at its current
    offset from the leader. ``behavior`` ``(B,)``, ``x`` ``(B, N)``, ``phi`` ``(B,)``, ``leader`` ``(B,)``: the
    column of ``x`` that leads (any, for a team whose behavior is not led).
    """
    return kernels.equilibria(
        np.ascontiguousarray(x, dtype=complex),
        np.ascontiguousarray(behavior, dtype=np.int64),
        np.ascontiguousarray(phi, dtype=complex),
        np.ascontiguousarray(leader, dtype=np.int64),
        library.led,
        library.follows_phi,
    )
