"""The laws of a control tick, compiled: scalar loops that numba turns into machine code.

At the sizes of a team (a handful to a few dozen robots) a numpy law is its call overhead: a
robot's safe speeds were ~60 array operations on arrays of a few elements. Here each law is one
call that loops over teams, robots and neighbours, so the batched engine and a robot process pay
one call per tick, whatever the team.

These functions are *the* laws: the engine, the bus and every process call them (through
:func:`swarm.model.team_control`, :func:`swarm.model.robot_command`, :class:`swarm.physics.World`
and :func:`swarm.learning.tuning_step`), so they agree bit for bit by construction. Every operation
is IEEE double arithmetic in a fixed order (numba compiles without fast-math: no reassociation, no
fused multiply-add), so results do not depend on which SIMD units the CPU has, as numpy's
vectorised complex products do.

The same functions also run as plain Python, with the very same results, in a process started with
``SWARM_LAWS=interpreted`` (what the launcher gives a robot process of a small team: numba's start
costs a process ~0.7 s of CPU, more than such a process saves in a run). For that they avoid what
CPython and numba compute differently in the last bit: ``math.hypot``, complex division, ``**``;
``tests/test_kernels.py`` checks both ways on every law.

Compiled code is cached beside this file (numba's ``cache=True``): the first run on an install
compiles (about 5 s of CPU, :func:`warm`), later ones load it. Arguments must be C-contiguous with
the dtypes the wrappers pass, so that one compiled version serves every caller.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

INTERPRETED = "SWARM_LAWS"  # = "interpreted": this process runs the laws as plain Python (no numba), bit for bit


_LAWS: dict[str, tuple[Callable[..., Any], dict[str, Any]]] = {}  # every law of this module, by name, with its options


def _compile() -> None:
    """Put numba's dispatcher of every law in this module's namespace, where the laws call each other (numba reads
    a callee from it when it compiles its caller): numba is imported here, at the first call of a law, not with the
    module, so that a command that only checks its options or reads a file does not pay its 0.23 s."""
    from numba import njit

    for name, (function, options) in _LAWS.items():
        if isinstance(globals()[name], _Deferred):
            globals()[name] = njit(**options)(function)


class _Deferred:
    """A law before :func:`_compile`: the first call (or look at its attributes) compiles every law, then goes to
    numba's dispatcher. The wrappers look a law up in the module at each call, so they reach the dispatcher."""

    def __init__(self, name: str) -> None:
        self.name = name

    def _law(self) -> Any:
        _compile()
        return globals()[self.name]

    def __call__(self, *args: Any) -> Any:
        return self._law()(*args)

    def __getattr__(self, attribute: str) -> Any:
        return getattr(self._law(), attribute)


def law(**options: Any) -> Callable[[Callable[..., Any]], Any]:
    """Mark a law, compiled by numba with ``options`` — or, with ``SWARM_LAWS=interpreted``, left as it is."""

    def mark(function: Callable[..., Any]) -> Any:
        if os.environ.get(INTERPRETED) == "interpreted":
            return function
        _LAWS[function.__name__] = (function, options)
        return _Deferred(function.__name__)

    return mark


# Indices into the parameter vector of :func:`unicycle_speeds` (built once per model, swarm.model.speed_parameters).
(
    MAX_SPEED,
    PROJECTION,
    BINDING2,
    WALL_X_LO,
    WALL_Y_LO,
    WALL_X_HI,
    WALL_Y_HI,
    MIDDLE_X,
    MIDDLE_Y,
    NEAR_X,
    NEAR_Y,
    GAIN,
    SAFETY2,
    WALL_GAIN,
    RANGE2,
    RIGHT_HAND,
    AXLE,
    RIM,
    PASSES,
    AVOID,
) = range(20)
PARAMETERS = 20


@law(cache=True, inline="always")
def _cmul(ar: float, ai: float, br: float, bi: float) -> tuple[float, float]:
    """``(ar + i·ai)(br + i·bi)``."""
    return ar * br - ai * bi, ar * bi + ai * br


@law(cache=True)
def unicycle_speeds(
    u: np.ndarray,
    centre: np.ndarray,
    head: np.ndarray,
    seen: np.ndarray,
    sensed: np.ndarray,
    live: np.ndarray,
    p: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unicycle speeds ``(v, ω)`` ``(B, R)`` of robots from their single-integrator commands ``u`` ``(B, R)``.

    Per robot: the command saturated to the robot's speed; if collision avoidance is on and the team has a sensed
    pair within the binding distance or a robot near a wall, steered around the sensed robots and along the walls
    (:mod:`swarm.barrier`'s stage 1) and its forward speed clipped to the safe interval (stage 2); mapped through
    the near-identity map; limited at the wheels. ``centre``/``head`` ``(B, R)`` the robots'; ``seen`` ``(B, S)``
    the centres they may sense (a robot's own among them is ignored: it is at distance 0), ``sensed`` ``(B, S, R)``
    which of those robot ``i`` senses; ``live`` ``(B,)`` the teams to compute (the others get 0 and inf); ``p`` the
    parameters. Also returns each team's smallest squared distance of a sensed pair ``(B,)`` (inf: none).
    """
    teams, sources, rows = sensed.shape
    vmax, ahead, axle, rim = p[MAX_SPEED], p[PROJECTION], p[AXLE], p[RIM]
    passes, avoid = int(p[PASSES]), p[AVOID] > 0.0
    v, omega, closest2 = np.zeros((teams, rows)), np.zeros((teams, rows)), np.full(teams, math.inf)
    ur, ui = np.empty(rows), np.empty(rows)
    # Each team's pairs in turn: c_j - c_i and its squared length, j on axis 0 (the sensed), i on axis 1.
    dx, dy, d2 = np.empty((sources, rows)), np.empty((sources, rows)), np.empty((sources, rows))
    inv = np.zeros((sources, rows))  # 1/‖c_j - c_i‖ for each sensed pair within range, else 0
    for b in range(teams):
        if not live[b]:
            continue
        nearest = math.inf
        for j in range(sources):
            for i in range(rows):
                dx[j, i], dy[j, i] = seen[b, j].real - centre[b, i].real, seen[b, j].imag - centre[b, i].imag
                d2[j, i] = dx[j, i] * dx[j, i] + dy[j, i] * dy[j, i]
                if sensed[b, j, i] and d2[j, i] > 0.0:
                    nearest = min(nearest, d2[j, i])
        closest2[b] = nearest
        # Constraints too far to bind change nothing (bit for bit: they add zeros and clip nothing), so a team with
        # no pair within the binding distance skips the pairs, and one with no robot near a wall too skips both.
        pairs = nearest < p[BINDING2]
        need = avoid and pairs
        for i in range(rows):
            a, c = u[b, i].real, u[b, i].imag
            scale = min(1.0, vmax / max(math.sqrt(a * a + c * c), 1e-300))
            ur[i], ui[i] = a * scale, c * scale
            # Near a wall: outside the arena shrunk by the robot's radius and the distance a wall's push may take.
            off_x = abs(centre[b, i].real - p[MIDDLE_X]) - p[NEAR_X]
            off_y = abs(centre[b, i].imag - p[MIDDLE_Y]) - p[NEAR_Y]
            need = need or (avoid and (off_x > 0.0 or off_y > 0.0))
        if need:
            if pairs:
                for j in range(sources):
                    for i in range(rows):
                        near = sensed[b, j, i] and d2[j, i] > 0.0 and d2[j, i] < p[RANGE2]
                        inv[j, i] = 1.0 / math.sqrt(d2[j, i]) if near else 0.0
            _steer(ur, ui, centre[b], dx, dy, d2, inv, pairs, p, passes)
        for i in range(rows):
            hr, hi = head[b, i].real, head[b, i].imag
            forward, side = _cmul(hr, -hi, ur[i], ui[i])  # conj(e^{iψ})·u = v + i·l·ω
            omega[b, i] = side / ahead
            if need:
                lo, high = _safe_speeds(i, centre[b, i], hr, hi, dx, dy, d2, inv, pairs, p)
                forward = min(max(forward, lo), high)
            # The wheels: each clipped to its rim speed, which moves v toward 0, never past it.
            spin = (0.5 * axle) * omega[b, i]
            left = min(max(forward - spin, -rim), rim)
            right = min(max(forward + spin, -rim), rim)
            v[b, i] = 0.5 * (left + right)
            omega[b, i] = (right - left) / axle
    return v, omega, closest2


@law(cache=True)
def _steer(
    ur: np.ndarray,
    ui: np.ndarray,
    centre: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    d2: np.ndarray,
    inv: np.ndarray,
    pairs: bool,
    p: np.ndarray,
    passes: int,
) -> None:
    """A team's commands ``(ur, ui)`` moved toward the barrier QP's solution, in place (stage 1).

    Each pass removes, at once, the part of each command that breaks a pairwise constraint and turns as much of it
    to the right, then the part that runs into a wall, so that a robot pressed against a wall slides along it.
    """
    sources, rows = d2.shape
    gain, safety2, wall_gain = p[GAIN], p[SAFETY2], p[WALL_GAIN]
    turn_r, turn_i = -1.0, p[RIGHT_HAND]  # -(1 - i·right_hand): veer right, so robots meeting head-on pass
    for _ in range(passes):
        for i in range(rows):
            if pairs:
                # With n = -diff/‖diff‖: n·u ≥ c  ⇔  (g + diff·u)/‖diff‖ ≤ 0, g = -γ h / 4.
                acc_x, acc_y = 0.0, 0.0
                for j in range(sources):
                    if inv[j, i] > 0.0:
                        slack = (-0.25 * gain) * (d2[j, i] - safety2)
                        short = max(slack + (dx[j, i] * ur[i] + dy[j, i] * ui[i]), 0.0) * (inv[j, i] * inv[j, i])
                        acc_x += short * dx[j, i]
                        acc_y += short * dy[j, i]
                turned_x, turned_y = _cmul(turn_r, turn_i, acc_x, acc_y)
                ur[i] += turned_x
                ui[i] += turned_y
            # Per axis: -γ_w·(c - lo) ≤ u ≤ γ_w·(hi - c).
            cx, cy = centre[i].real, centre[i].imag
            ur[i] = min(max(ur[i], -wall_gain * (cx - p[WALL_X_LO])), wall_gain * (p[WALL_X_HI] - cx))
            ui[i] = min(max(ui[i], -wall_gain * (cy - p[WALL_Y_LO])), wall_gain * (p[WALL_Y_HI] - cy))


@law(cache=True)
def _safe_speeds(
    i: int,
    centre: complex,
    hr: float,
    hi: float,
    dx: np.ndarray,
    dy: np.ndarray,
    d2: np.ndarray,
    inv: np.ndarray,
    pairs: bool,
    p: np.ndarray,
) -> tuple[float, float]:
    """The interval of forward speeds that keeps robot ``i`` (its centre, its heading ``hr + i·hi``) safe (stage 2):
    from the walls (the one ahead caps v, the one behind bounds it below) and from the sensed robots (``inv`` > 0)."""
    gain, safety2, wall_gain = p[GAIN], p[SAFETY2], p[WALL_GAIN]
    cx, cy = centre.real, centre.imag
    # A centre at or past its margin counts as clearance 0⁺: v may not close it, and is never pushed. A heading
    # square to an axis meets neither of its walls: dividing by ~0 gives ~∞.
    ahead_x, ahead_y = max(p[WALL_X_HI] - cx, 0.0), max(p[WALL_Y_HI] - cy, 0.0)
    behind_x, behind_y = max(cx - p[WALL_X_LO], 0.0), max(cy - p[WALL_Y_LO], 0.0)
    rate_x, rate_y = wall_gain / max(abs(hr), 1e-300), wall_gain / max(abs(hi), 1e-300)
    lo = max(-rate_x * (behind_x if hr > 0.0 else ahead_x), -rate_y * (behind_y if hi > 0.0 else ahead_y))
    high = min(rate_x * (ahead_x if hr > 0.0 else behind_x), rate_y * (ahead_y if hi > 0.0 else behind_y))
    if pairs:
        # Pairs: a·v ≥ b with a = 2 (c_i - c_j)·e^{iψ} and b = -γ h / 2 ≤ 0 (h ≥ 0 while safe). With t = a / |b|,
        # a > 0 bounds v below by -1/t and a < 0 above by 1/|t|: the tightest come from the largest and smallest t.
        # (A pair at or inside the safety distance counts as h = 0⁺: v may not close it at all.)
        t_max, t_min = 0.0, 0.0  # (a robot's own slot, and any pair that does not count)
        for j in range(d2.shape[0]):
            if inv[j, i] > 0.0:
                t = (dx[j, i] * hr + dy[j, i] * hi) * ((-4.0 / gain) / max(d2[j, i] - safety2, 1e-300))
                t_max, t_min = max(t_max, t), min(t_min, t)
        lo = max(lo, -1.0 / max(t_max, 1e-300))
        high = min(high, 1.0 / max(-t_min, 1e-300))
    return lo, high


@law(cache=True)
def team_law(
    x: np.ndarray,
    rows: np.ndarray,
    adjacency: np.ndarray,
    lengths2: np.ndarray,
    leader_gain: np.ndarray,
    centroid_gain: np.ndarray,
    cyclic: np.ndarray,
    prev: np.ndarray,
    nxt: np.ndarray,
    theta: np.ndarray,
    phi: np.ndarray,
    members: np.ndarray,
    gains: np.ndarray,
    live: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The single-integrator command ``u`` and energy share ``(B, R)`` of robots ``rows`` of each team under its
    behavior (SPEC §1), from the control points ``x`` ``(B, N)`` (only a row's neighbours are read).

    A weighted-consensus behavior: ``u_i = Σ_j w_ij (x_j - x_i)`` with ``w_ij = a_ji (‖x_j - x_i‖² - θ²d_ji²) /
    θ²d_ji²`` (``adjacency``/``lengths2`` laid out ``[b, j, i]``), share ``⅛ Σ_j w_ij (‖x_j - x_i‖² - θ²d_ji²)``
    (half of each incident edge's energy); plus a leader's goal term ``k_l (φ - x_l)``, energy ``½ k_l ‖x_l - φ‖²``
    (``leader_gain``), and a sweep's pull of the centroid of ``members``, ``k (φ - x̄)``, share ``½ k ‖x̄ - φ‖²``
    (``centroid_gain``). Cyclic pursuit (``cyclic``) about φ on the cycle ``prev``/``nxt`` at the radius
    :func:`cycle_radius`: ``u = k_ρ (r - ρ) ê_ρ + min(ρ, r) [ω₀ + k_ψ (g_i - g_{i-1})] ê_ψ``, share
    ``½(ρ - r)² + ¼ r² [(g_i - 2π/M)² + (g_{i-1} - 2π/M)²]`` with ``M`` the cycle's size; ``gains`` is
    ``[k_ρ, k_ψ, ω₀]``; ``live`` ``(B,)`` the teams to compute (the others get 0).
    """
    teams = x.shape[0]
    count = rows.size
    u = np.zeros((teams, count), dtype=np.complex128)
    share = np.zeros((teams, count))
    radial_gain, angular_gain, rotation = gains[0], gains[1], gains[2]
    even = 2.0 * math.pi / members.size
    for b in range(teams):
        if not live[b]:
            continue
        p = phi[b]
        if cyclic[b]:
            r = cycle_radius(theta[b], members.size)
            for k in range(count):
                i = rows[k]
                rel = x[b, i] - p
                gap_next = _cycle_gap(rel, x[b, nxt[b, i]] - p)
                gap_prev = _cycle_gap(x[b, prev[b, i]] - p, rel)
                rho = math.sqrt(rel.real * rel.real + rel.imag * rel.imag)
                # SPEC's tangential speed is ρ·[…]; beyond the circle we use min(ρ, r)·[…] (the same law on the
                # circle). With ρ it grows with the distance and, saturated, makes a far robot orbit at full speed
                # instead of coming in: 72 % of runs converged at θ = 0.2 instead of 100 %.
                radial = radial_gain * (r - rho)
                tangential = min(rho, r) * (rotation + angular_gain * (gap_next - gap_prev))
                scale = 1.0 / max(rho, 1e-12)
                er, ei = rel.real * scale, rel.imag * scale
                u[b, k] = complex(radial * er - tangential * ei, radial * ei + tangential * er)
                off, ahead, behind = rho - r, gap_next - even, gap_prev - even
                share[b, k] = 0.5 * (off * off) + 0.25 * r * r * (ahead * ahead + behind * behind)
            continue
        t2 = theta[b] * theta[b]
        mean = 0j
        mean_known = False
        for k in range(count):
            i = rows[k]
            xi = x[b, i]
            ur, ui, energy = 0.0, 0.0, 0.0
            for j in range(x.shape[1]):
                a = adjacency[b, j, i]
                if a == 0.0:
                    continue
                dr, di = x[b, j].real - xi.real, x[b, j].imag - xi.imag
                want2 = t2 * lengths2[b, j, i]
                err = (dr * dr + di * di) - want2
                weight = a * err / want2
                ur += weight * dr
                ui += weight * di
                energy += weight * err
            energy *= 0.125
            gain = leader_gain[b, i]
            if gain != 0.0:
                gr, gi = p.real - xi.real, p.imag - xi.imag
                ur += gain * gr
                ui += gain * gi
                energy += 0.5 * gain * (gr * gr + gi * gi)
            gain = centroid_gain[b, i]
            if gain != 0.0:
                if not mean_known:
                    total = 0j
                    for m in range(members.size):
                        total += x[b, members[m]]
                    mean, mean_known = complex(total.real / members.size, total.imag / members.size), True
                gr, gi = p.real - mean.real, p.imag - mean.imag
                ur += gain * gr
                ui += gain * gi
                energy += 0.5 * gain * (gr * gr + gi * gi)
            u[b, k] = complex(ur, ui)
            share[b, k] = energy
    return u, share


@law(cache=True)
def cycle_radius(theta: float, size: int) -> float:
    """Cyclic pursuit's radius ``r = θ / (2 sin(π/M))`` on a cycle of ``size`` robots (θ is the chord)."""
    return theta / (2.0 * math.sin(math.pi / size))


@law(cache=True, inline="always")
def _cycle_gap(rel_from: complex, rel_to: complex) -> float:
    """Counter-clockwise angle in [0, 2π) about φ from one robot to another (positions relative to φ)."""
    # rel_to · conj(rel_from)
    gap = math.atan2(
        rel_to.imag * rel_from.real - rel_to.real * rel_from.imag,
        rel_to.real * rel_from.real + rel_to.imag * rel_from.imag,
    )
    return gap + 2.0 * math.pi if gap < 0.0 else gap


@law(cache=True, inline="always")
def _unicycle(centre: complex, psi: float, head: complex, v: float, omega: float, dt: float) -> tuple[complex, float]:
    """One forward-Euler step of the unicycle: the centre moves ``dt·v`` along its heading ``e^{iψ}``, the heading
    turns ``dt·ω`` (wrapped to (-π, π])."""
    step = dt * v
    turned = math.pi - (math.pi - (psi + dt * omega)) % (2.0 * math.pi)
    return complex(centre.real + step * head.real, centre.imag + step * head.imag), turned


@law(cache=True)
def unicycle_steps(
    centre: np.ndarray, psi: np.ndarray, head: np.ndarray, v: np.ndarray, omega: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_unicycle` of every robot ``(B, N)``: new centres and headings."""
    moved, turned = np.empty_like(centre), np.empty_like(psi)
    for b in range(centre.shape[0]):
        for i in range(centre.shape[1]):
            moved[b, i], turned[b, i] = _unicycle(centre[b, i], psi[b, i], head[b, i], v[b, i], omega[b, i], dt)
    return moved, turned


@law(cache=True)
def move_bodies(
    centre: np.ndarray,
    psi: np.ndarray,
    head: np.ndarray,
    v: np.ndarray,
    omega: np.ndarray,
    closest2: np.ndarray,
    live: np.ndarray,
    p: np.ndarray,
    min_sep2: np.ndarray,
    collisions: np.ndarray,
    breaches: np.ndarray,
    wall_contacts: np.ndarray,
    pair_contacts: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The world's physics for one tick of the ``live`` teams (the others stay where they are): each robot moves
    by :func:`_unicycle`; a centre that would leave the arena (less the robot's radius) stops at the wall it
    crosses; robots whose step brings their bodies into contact (centres closer than a diameter, and closing) stay
    where they were (again, until no step does: one stopped robot may stop the next). Counts each in
    ``wall_contacts`` ``(B,)`` and ``pair_contacts`` ``(B, N, N)``, in place.

    ``closest2`` ``(B,)`` each team's smallest squared centre distance before the step (pairs cannot touch if it is
    past ``p[3]``). ``p``: ``[dt, half axle, rim speed limit, near², contact², x_lo, y_lo, x_hi, y_hi, safety²,
    projection distance]``. The safety record of a live team, in place: ``min_sep2`` takes in ``closest2``,
    ``collisions`` counts a ``closest2`` under safety², ``breaches`` a step that asked a wheel past its rim speed.
    Returns the new centres and headings ψ, the headings as ``e^{iψ}`` and the control points made of them (the
    bits of :func:`swarm.robot.heading` and :func:`swarm.robot.control_points`), and which teams were under
    safety² (their pairs to count).
    """
    teams, n = centre.shape
    dt, half_axle, rim_limit, near2, contact2 = p[0], p[1], p[2], p[3], p[4]
    x_lo, y_lo, x_hi, y_hi, safety2, ahead = p[5], p[6], p[7], p[8], p[9], p[10]
    moved, turned = centre.copy(), psi.copy()
    breached = np.zeros(teams, dtype=np.bool_)
    stopped = np.zeros(n, dtype=np.bool_)
    stop = np.zeros(n, dtype=np.bool_)
    for b in range(teams):
        if not live[b]:
            continue
        min_sep2[b] = min(min_sep2[b], closest2[b])
        if closest2[b] < safety2:
            breached[b] = True
            collisions[b] += 1
        over = False
        for i in range(n):
            # The faster wheel turns at (|v| + |ω|·L/2)/R.
            over = over or abs(v[b, i]) + half_axle * abs(omega[b, i]) > rim_limit
            c, turned[b, i] = _unicycle(centre[b, i], psi[b, i], head[b, i], v[b, i], omega[b, i], dt)
            cx, cy = c.real, c.imag
            if cx < x_lo or cx > x_hi or cy < y_lo or cy > y_hi:
                wall_contacts[b] += 1
                c = complex(min(max(cx, x_lo), x_hi), min(max(cy, y_lo), y_hi))
            moved[b, i] = c
        if over:
            breaches[b] += 1
        if closest2[b] >= near2:
            continue
        stopped[:] = False
        for _ in range(n):
            stop[:] = False
            touching = False
            for i in range(n):
                for j in range(n):
                    if j == i or (stopped[i] and stopped[j]):  # a pair both stopped cannot close
                        continue
                    d = moved[b, j] - moved[b, i]
                    w = centre[b, j] - centre[b, i]
                    now2, was2 = d.real * d.real + d.imag * d.imag, w.real * w.real + w.imag * w.imag
                    if now2 < contact2 and now2 < was2:
                        pair_contacts[b, j, i] += 1
                        touching = True
                        stop[i] = stop[i] or not stopped[i]
            if not touching:
                break
            for i in range(n):
                if stop[i]:
                    stopped[i] = True
                    moved[b, i] = centre[b, i]
    # e^{iψ} as cos ψ + i sin ψ: the bits of numpy's complex exp of an imaginary number (libm's sin and cos).
    head_next, ahead_of = np.empty_like(head), np.empty_like(centre)
    for b in range(teams):
        for i in range(n):
            h = complex(math.cos(turned[b, i]), math.sin(turned[b, i]))
            head_next[b, i] = h
            ahead_of[b, i] = complex(moved[b, i].real + ahead * h.real, moved[b, i].imag + ahead * h.imag)
    return moved, turned, head_next, ahead_of, breached


@law(cache=True, inline="always")
def _equilibrium(x: np.ndarray, b: int, led: bool, follows: bool, phi: complex, leader: int) -> complex:
    """Where team ``b``'s centroid settles under its behavior: an unled formation keeps its centroid, cyclic
    pursuit centres on φ, a led one brings its leader (column ``leader``) to φ with the team at its current offset
    from the leader."""
    n = x.shape[1]
    total = 0j
    for i in range(n):
        total += x[b, i]
    mean = complex(total.real / n, total.imag / n)
    if not follows:
        return mean
    if led:
        return complex(phi.real + (mean.real - x[b, leader].real), phi.imag + (mean.imag - x[b, leader].imag))
    return phi


@law(cache=True)
def equilibria(
    x: np.ndarray, behavior: np.ndarray, phi: np.ndarray, leader: np.ndarray, led: np.ndarray, follows: np.ndarray
) -> np.ndarray:
    """:func:`_equilibrium` of every team ``(B,)`` (``led``/``follows`` per behavior)."""
    out = np.empty(x.shape[0], dtype=np.complex128)
    for b in range(x.shape[0]):
        m = behavior[b]
        out[b] = _equilibrium(x, b, led[m], follows[m], phi[b], leader[b])
    return out


@law(cache=True)
def tuning_steps(
    x: np.ndarray,
    behavior: np.ndarray,
    theta: np.ndarray,
    phi: np.ndarray,
    leader: np.ndarray,
    tuned: np.ndarray,
    target: np.ndarray,
    weights: np.ndarray,
    library: np.ndarray,
    box: np.ndarray,
    step: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One projected gradient step of length ``step`` on the tuning cost
    ``C = ½ w_c ‖c_eq(θ, φ) + offset - centroid‖² + ½ w_s (s·θ - spread)² + ½ w_θ (θ - θ_min)²`` of each ``tuned``
    team (the others keep theirs): ``θ`` clipped to the behavior's ``[θ_min, θ_max]``, ``φ`` to the box.

    ``target`` ``(3, B)`` complex: the centroid, offset and spread asked of each team; ``weights`` ``(3, B)``:
    ``w_c``, ``w_s``, ``w_θ``; ``library`` ``(5, M)`` per behavior: led, follows φ, spread rate ``s``, θ_min,
    θ_max; ``box`` ``[x_lo, y_lo, x_hi, y_hi]`` of φ.
    """
    theta_next, phi_next = theta.copy(), phi.copy()
    for b in range(x.shape[0]):
        if not tuned[b]:
            continue
        m = behavior[b]
        led, follows, rate, lo, hi = (
            library[0, m] > 0.0,
            library[1, m] > 0.0,
            library[2, m],
            library[3, m],
            library[4, m],
        )
        d_theta = weights[1, b] * rate * (rate * theta[b] - target[2, b].real) + weights[2, b] * (theta[b] - lo)
        theta_next[b] = min(max(theta[b] - step * d_theta, lo), hi)
        if follows:  # ∂C/∂φ = w_c · miss (the equilibrium moves with φ one for one)
            miss = _equilibrium(x, b, led, follows, phi[b], leader[b]) + target[1, b] - target[0, b]
            moved_x = phi[b].real - step * (weights[0, b] * miss.real)
            moved_y = phi[b].imag - step * (weights[0, b] * miss.imag)
            phi_next[b] = complex(min(max(moved_x, box[0]), box[2]), min(max(moved_y, box[1]), box[3]))
        else:
            phi_next[b] = complex(min(max(phi[b].real, box[0]), box[2]), min(max(phi[b].imag, box[1]), box[3]))
    return theta_next, phi_next


@law(cache=True)
def intervals_due(
    energy: np.ndarray,
    step: np.ndarray,
    ended: np.ndarray,
    start: np.ndarray,
    threshold: np.ndarray,
    dwell_limit: np.ndarray,
    min_dwell: int,
    risen: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Which teams' intervals end at this tick, and which of those converged (the rule of
    :meth:`swarm.coordination.Coordinator.due`): a team's energy above its ``threshold`` ε marks it ``risen``, in
    place; it converges when its energy is at most ε once risen, past the least dwell ``min_dwell``; its interval
    also ends with its episode (``ended``) and at its ``dwell_limit``."""
    teams = energy.shape[0]
    due, converged = np.zeros(teams, dtype=np.bool_), np.zeros(teams, dtype=np.bool_)
    for b in range(teams):
        dwell = step[b] - start[b]
        if energy[b] > threshold[b]:
            risen[b] = True
        converged[b] = energy[b] <= threshold[b] and risen[b] and dwell >= min_dwell
        due[b] = converged[b] or ended[b] or dwell >= dwell_limit[b]
    return due, converged


@law(cache=True)
def accrue_rewards(
    reward: np.ndarray, dt: float, live: np.ndarray, interval_reward: np.ndarray, ret: np.ndarray
) -> None:
    """Add a tick's ``reward × dt`` (0 for the teams not ``live``) to each team's interval reward and return, in
    place."""
    for b in range(reward.shape[0]):
        earned = reward[b] * dt if live[b] else 0.0
        interval_reward[b] += earned
        ret[b] += earned


@law(cache=True)
def least_assignment(cost: np.ndarray) -> np.ndarray:
    """The assignment of ``n`` robots (rows) to ``n`` slots (columns) of least total ``cost`` (the Hungarian method,
    as shortest augmenting paths with potentials): the robot of each slot. Only sums, differences and comparisons
    of the costs, so compiled and interpreted agree to the bit; of several least assignments, the one the first
    least column found at each step leads to."""
    n = cost.shape[0]
    u, v = np.zeros(n + 1), np.zeros(n + 1)  # the rows' and the columns' potentials (index 0: the free start)
    owner = np.zeros(n + 1, dtype=np.int64)  # the row (1-based) holding each column; 0: none yet
    way = np.zeros(n + 1, dtype=np.int64)  # the column before each on the path found
    for row in range(1, n + 1):
        owner[0] = row
        column = 0
        least = np.full(n + 1, np.inf)
        used = np.zeros(n + 1, dtype=np.bool_)
        while True:  # grow the tree of tight edges from the new row until it reaches a free column
            used[column] = True
            here, delta, step_to = owner[column], np.inf, 0
            for j in range(1, n + 1):
                if not used[j]:
                    reduced = cost[here - 1, j - 1] - u[here] - v[j]
                    if reduced < least[j]:
                        least[j], way[j] = reduced, column
                    if least[j] < delta:
                        delta, step_to = least[j], j
            for j in range(n + 1):
                if used[j]:
                    u[owner[j]] += delta
                    v[j] -= delta
                else:
                    least[j] -= delta
            column = step_to
            if owner[column] == 0:
                break
        while column != 0:  # the augmenting path, back to the start: each column to the row before it
            before = way[column]
            owner[column] = owner[before]
            column = before
    return owner[1:] - 1


ROLES = {
    "robot": ("team_law", "unicycle_speeds"),
    "world": ("move_bodies",),
    "coordinator": ("tuning_steps", "intervals_due", "accrue_rewards", "least_assignment"),
}


def _role_laws(role: str) -> list[str]:
    """The laws a process of ``role`` calls (``all``: every one the processes call), by name."""
    return [name for each, names in ROLES.items() if role in (each, "all") for name in names]


def _samples() -> dict[str, tuple]:
    """Arguments for each law the processes call, of the types its wrapper passes (a team of two robots)."""
    teams, robots = 1, 2
    x = np.array([[0j, 1 + 0j]])
    psi, live = np.zeros((teams, robots)), np.ones(teams, dtype=bool)
    square, line = np.ones((teams, robots, robots)), np.zeros((teams, robots))
    index = np.arange(robots, dtype=np.int64)
    cycle = np.tile(index, (teams, 1))
    behavior = np.zeros(teams, dtype=np.int64)
    return {
        "team_law": (x, index, square, square, line, line, ~live, cycle, cycle, psi[:, 0] + 1.0, x[:, 0].copy())
        + (index, np.zeros(3), live),
        "unicycle_speeds": (x, x, x + 1.0, x, np.ones(square.shape, dtype=bool), live, np.ones(PARAMETERS)),
        "move_bodies": (x, psi, x + 1.0, psi, psi, np.ones(teams), live, np.ones(11), np.ones(teams))
        + (behavior.copy(), behavior.copy(), behavior.copy(), np.zeros((teams, robots, robots), dtype=np.int64)),
        "tuning_steps": (x, behavior, psi[:, 0].copy(), x[:, 0].copy(), behavior, live)
        + (np.zeros((3, teams), dtype=complex), np.ones((3, teams)), np.ones((5, 1)), np.ones(4), 0.1),
        "intervals_due": (np.ones(teams), behavior, ~live, behavior, np.ones(teams), behavior, 1, ~live),
        "accrue_rewards": (np.ones(teams), 0.1, live, np.zeros(teams), np.zeros(teams)),
        "least_assignment": (np.ones((robots, robots)),),
    }


def warm(role: str = "all") -> None:
    """Compile the laws a process of ``role`` calls (``robot``, ``world``, ``coordinator``; ``all``: every one the
    processes call) for the argument types the laws' wrappers pass, or load them from the cache: 0.5-1 s of CPU
    (numba's own start) when cached, up to ~4 s when not. Each process calls this before it joins, so that its first
    tick is not late by it; the launcher has them compiled before it starts any (:func:`compiled`)."""
    samples = _samples()
    for name in _role_laws(role):
        globals()[name](*samples[name])


def interpreted_for(robots: int, team: int, limit: int) -> bool:
    """Whether a process that computes for ``robots`` of a team of ``team`` runs the laws interpreted: while robots ×
    team is at most ``limit`` (``emulator.interpreted_laws``) its ticks' laws cost less than numba's start (the world
    and the coordinator compute for the whole team)."""
    return robots * team <= limit


def interpret() -> None:
    """Run every law not compiled yet in this process as plain Python from now on (bit for bit the same; what
    ``SWARM_LAWS=interpreted`` does from the start)."""
    for name, (function, _) in _LAWS.items():
        if isinstance(globals()[name], _Deferred):
            globals()[name] = function


def prepare(role: str, robots: int, team: int, limit: int) -> None:
    """Ready the laws a process of ``role`` calls, before its first tick: interpreted when
    :func:`interpreted_for` says so (no numba to start), else compiled or loaded from the cache (:func:`warm`)."""
    if interpreted_for(robots, team, limit):
        interpret()
    else:
        warm(role)


def compiled() -> bool:
    """Whether every law the processes call has a compiled copy in numba's cache newer than this file (what a
    fresh install lacks: its first run compiles them)."""
    source = Path(__file__).stat().st_mtime
    for name in _role_laws("all"):
        try:
            index = Path(globals()[name]._cache._cache_file._index_path)  # numba's index of the cached copies
        except AttributeError:  # interpreted, or another numba: say not, and have them compiled once more
            return False
        if not index.is_file() or index.stat().st_mtime < source:
            return False
    return True
