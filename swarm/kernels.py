"""The laws of a control tick, compiled: scalar loops that numba turns into machine code.

At the sizes of a team (a handful to a few dozen robots) a numpy law is its call overhead: a
robot's safe speeds were ~60 array operations on arrays of a few elements. Here each law is one
call that loops over teams, robots and neighbours, so the batched engine and a robot process pay
one call per tick, whatever the team.

These functions are *the* laws: the engine, the bus and every robot process call them (through
:func:`swarm.model.robot_command`), so they agree bit for bit by construction. Every operation is
IEEE double arithmetic in a fixed order (numba compiles without fast-math: no reassociation, no
fused multiply-add), so results do not depend on which SIMD units the CPU has, as numpy's
vectorised complex products do. A complex product is written out (:func:`_cmul`) as numpy's
scalar loop computes it.

Compiled code is cached beside this file (numba's ``cache=True``): the first run on an install
compiles (about 2 s of CPU), later ones load it. Arguments must be C-contiguous with the dtypes
the wrappers pass, so that one compiled version serves every caller.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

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


@njit(cache=True, inline="always")
def _cmul(ar: float, ai: float, br: float, bi: float) -> tuple[float, float]:
    """``(ar + i·ai)(br + i·bi)``."""
    return ar * br - ai * bi, ar * bi + ai * br


@njit(cache=True)
def unicycle_speeds(
    u: np.ndarray,
    centre: np.ndarray,
    head: np.ndarray,
    diff: np.ndarray,
    dist2: np.ndarray,
    sensed: np.ndarray,
    closest2: np.ndarray,
    p: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Unicycle speeds ``(v, ω)`` ``(B, R)`` of robots from their single-integrator commands ``u`` ``(B, R)``.

    Per robot: the command saturated to the robot's speed; if collision avoidance is on and the team has a pair
    within the binding distance or a robot near a wall, steered around the sensed robots and along the walls
    (:mod:`swarm.barrier`'s stage 1) and its forward speed clipped to the safe interval (stage 2); mapped through
    the near-identity map; limited at the wheels. ``centre``/``head`` ``(B, R)``; ``diff``/``dist2``/``sensed``
    ``(B, S, R)`` relate each robot ``i`` (axis 2) to the ``S`` centres it may sense (axis 1; its own slot has
    ``dist2`` 0); ``closest2`` ``(B,)`` each team's smallest squared pair distance; ``p`` the parameters.
    """
    teams, sources, rows = diff.shape
    vmax, ahead, axle, rim = p[MAX_SPEED], p[PROJECTION], p[AXLE], p[RIM]
    x_lo, y_lo, x_hi, y_hi = p[WALL_X_LO], p[WALL_Y_LO], p[WALL_X_HI], p[WALL_Y_HI]
    gain, safety2, wall_gain = p[GAIN], p[SAFETY2], p[WALL_GAIN]
    passes, avoid = int(p[PASSES]), p[AVOID] > 0.0
    v, omega = np.empty((teams, rows)), np.empty((teams, rows))
    ur, ui = np.empty(rows), np.empty(rows)
    inv = np.zeros((sources, rows))  # 1/‖c_i - c_j‖ for each sensed pair within range, else 0
    for b in range(teams):
        # Constraints too far to bind change nothing (bit for bit: they add zeros and clip nothing), so a team with
        # no pair within the binding distance skips the pairs, and one with no robot near a wall too skips both.
        pairs = closest2[b] < p[BINDING2]
        need = avoid and pairs
        for i in range(rows):
            a, c = u[b, i].real, u[b, i].imag
            scale = min(1.0, vmax / max(math.hypot(a, c), 1e-300))
            ur[i], ui[i] = _cmul(a, c, scale, 0.0)
            # Near a wall: outside the arena shrunk by the robot's radius and the distance a wall's push may take.
            off_x = abs(centre[b, i].real - p[MIDDLE_X]) - p[NEAR_X]
            off_y = abs(centre[b, i].imag - p[MIDDLE_Y]) - p[NEAR_Y]
            need = need or (avoid and (off_x > 0.0 or off_y > 0.0))
        if need:
            _steer(b, ur, ui, centre, diff, dist2, sensed, inv, pairs, p, passes)
        for i in range(rows):
            hr, hi = head[b, i].real, head[b, i].imag
            forward, side = _cmul(hr, -hi, ur[i], ui[i])  # conj(e^{iψ})·u = v + i·l·ω
            omega[b, i] = side / ahead
            if need:
                lo, hi_ = _safe_speeds(
                    b, i, centre, head, diff, dist2, inv, pairs, x_lo, y_lo, x_hi, y_hi, gain, safety2, wall_gain
                )
                forward = min(max(forward, lo), hi_)
            # The wheels: each clipped to its rim speed, which moves v toward 0, never past it.
            spin = (0.5 * axle) * omega[b, i]
            left = min(max(forward - spin, -rim), rim)
            right = min(max(forward + spin, -rim), rim)
            v[b, i] = 0.5 * (left + right)
            omega[b, i] = (right - left) / axle
    return v, omega


@njit(cache=True)
def _steer(
    b: int,
    ur: np.ndarray,
    ui: np.ndarray,
    centre: np.ndarray,
    diff: np.ndarray,
    dist2: np.ndarray,
    sensed: np.ndarray,
    inv: np.ndarray,
    pairs: bool,
    p: np.ndarray,
    passes: int,
) -> None:
    """Team ``b``'s commands ``(ur, ui)`` moved toward the barrier QP's solution, in place (stage 1); fills ``inv``.

    Each pass removes, at once, the part of each command that breaks a pairwise constraint and turns as much of it
    to the right, then the part that runs into a wall, so that a robot pressed against a wall slides along it.
    """
    _, sources, rows = diff.shape
    gain, safety2, wall_gain, range2 = p[GAIN], p[SAFETY2], p[WALL_GAIN], p[RANGE2]
    if pairs:
        for j in range(sources):
            for i in range(rows):
                d2 = dist2[b, j, i]
                inv[j, i] = 1.0 / math.sqrt(d2) if (d2 > 0.0 and d2 < range2 and sensed[b, j, i]) else 0.0
    turn_r, turn_i = -1.0, p[RIGHT_HAND]  # -(1 - i·right_hand): veer right, so robots meeting head-on pass
    for _ in range(passes):
        for i in range(rows):
            if pairs:
                # With n = -diff/‖diff‖: n·u ≥ c  ⇔  (g + diff·u)/‖diff‖ ≤ 0, g = -γ h / 4.
                acc_r, acc_i = 0.0, 0.0
                for j in range(sources):
                    dr, di = diff[b, j, i].real, diff[b, j, i].imag
                    slack = (-0.25 * gain) * (dist2[b, j, i] - safety2)
                    short = max(slack + (dr * ur[i] + di * ui[i]), 0.0) * (inv[j, i] * inv[j, i])
                    acc_r += short * dr
                    acc_i += short * di
                tr, ti = _cmul(turn_r, turn_i, acc_r, acc_i)
                ur[i] += tr
                ui[i] += ti
            # Per axis: -γ_w·(c - lo) ≤ u ≤ γ_w·(hi - c).
            cr, ci = centre[b, i].real, centre[b, i].imag
            ur[i] = min(max(ur[i], -wall_gain * (cr - p[WALL_X_LO])), wall_gain * (p[WALL_X_HI] - cr))
            ui[i] = min(max(ui[i], -wall_gain * (ci - p[WALL_Y_LO])), wall_gain * (p[WALL_Y_HI] - ci))


@njit(cache=True)
def _safe_speeds(
    b: int,
    i: int,
    centre: np.ndarray,
    head: np.ndarray,
    diff: np.ndarray,
    dist2: np.ndarray,
    inv: np.ndarray,
    pairs: bool,
    x_lo: float,
    y_lo: float,
    x_hi: float,
    y_hi: float,
    gain: float,
    safety2: float,
    wall_gain: float,
) -> tuple[float, float]:
    """The interval of forward speeds that keeps robot ``i`` of team ``b`` safe (stage 2): from the walls (the one
    ahead caps v, the one behind bounds it below) and from the sensed robots (``inv`` > 0)."""
    cr, ci = centre[b, i].real, centre[b, i].imag
    hr, hi = head[b, i].real, head[b, i].imag
    # A centre at or past its margin counts as clearance 0⁺: v may not close it, and is never pushed. A heading
    # square to an axis meets neither of its walls: dividing by ~0 gives ~∞.
    ahead_x, ahead_y = max(x_hi - cr, 0.0), max(y_hi - ci, 0.0)
    behind_x, behind_y = max(cr - x_lo, 0.0), max(ci - y_lo, 0.0)
    rate_x, rate_y = wall_gain / max(abs(hr), 1e-300), wall_gain / max(abs(hi), 1e-300)
    lo = max(-rate_x * (behind_x if hr > 0.0 else ahead_x), -rate_y * (behind_y if hi > 0.0 else ahead_y))
    high = min(rate_x * (ahead_x if hr > 0.0 else behind_x), rate_y * (ahead_y if hi > 0.0 else behind_y))
    if pairs:
        # Pairs: a·v ≥ b with a = 2 (c_i - c_j)·e^{iψ} and b = -γ h / 2 ≤ 0 (h ≥ 0 while safe). With t = a / |b|,
        # a > 0 bounds v below by -1/t and a < 0 above by 1/|t|: the tightest come from the largest and smallest t.
        # (A pair at or inside the safety distance counts as h = 0⁺: v may not close it at all.)
        t_max, t_min = -math.inf, math.inf
        for j in range(diff.shape[1]):
            if inv[j, i] > 0.0:
                d = diff[b, j, i]
                t = (d.real * hr + d.imag * hi) * ((-4.0 / gain) / max(dist2[b, j, i] - safety2, 1e-300))
            else:
                t = 0.0
            t_max, t_min = max(t_max, t), min(t_min, t)
        lo = max(lo, -1.0 / max(t_max, 1e-300))
        high = min(high, 1.0 / max(-t_min, 1e-300))
    return lo, high


@njit(cache=True)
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
    radius: np.ndarray,
    members: np.ndarray,
    gains: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The single-integrator command ``u`` and energy share ``(B, R)`` of robots ``rows`` of each team under its
    behavior (SPEC §1), from the control points ``x`` ``(B, N)`` (only a row's neighbours are read).

    A weighted-consensus behavior: ``u_i = Σ_j w_ij (x_j - x_i)`` with ``w_ij = a_ji (‖x_j - x_i‖² - θ²d_ji²) /
    θ²d_ji²`` (``adjacency``/``lengths2`` laid out ``[b, j, i]``), share ``⅛ Σ_j w_ij (‖x_j - x_i‖² - θ²d_ji²)``
    (half of each incident edge's energy); plus a leader's goal term ``k_l (φ - x_l)``, energy ``½ k_l ‖x_l - φ‖²``
    (``leader_gain``), and a sweep's pull of the centroid of ``members``, ``k (φ - x̄)``, share ``½ k ‖x̄ - φ‖²``
    (``centroid_gain``). Cyclic pursuit (``cyclic``) about φ on the cycle ``prev``/``nxt`` at ``radius``
    ``(B,)``: ``u = k_ρ (r - ρ) ê_ρ + min(ρ, r) [ω₀ + k_ψ (g_i - g_{i-1})] ê_ψ``, share
    ``½(ρ - r)² + ¼ r² [(g_i - 2π/M)² + (g_{i-1} - 2π/M)²]`` with ``M`` the cycle's size; ``gains`` is
    ``[k_ρ, k_ψ, ω₀]``.
    """
    teams = x.shape[0]
    count = rows.size
    u = np.zeros((teams, count), dtype=np.complex128)
    share = np.zeros((teams, count))
    radial_gain, angular_gain, rotation = gains[0], gains[1], gains[2]
    even = 2.0 * math.pi / members.size
    for b in range(teams):
        p = phi[b]
        if cyclic[b]:
            r = radius[b]
            for k in range(count):
                i = rows[k]
                rel = x[b, i] - p
                gap_next = _cycle_gap(rel, x[b, nxt[b, i]] - p)
                gap_prev = _cycle_gap(x[b, prev[b, i]] - p, rel)
                rho = math.hypot(rel.real, rel.imag)
                # SPEC's tangential speed is ρ·[…]; beyond the circle we use min(ρ, r)·[…] (the same law on the
                # circle). With ρ it grows with the distance and, saturated, makes a far robot orbit at full speed
                # instead of coming in: 72 % of runs converged at θ = 0.2 instead of 100 %.
                radial = radial_gain * (r - rho)
                tangential = min(rho, r) * (rotation + angular_gain * (gap_next - gap_prev))
                scale = 1.0 / max(rho, 1e-12)
                er, ei = rel.real * scale, rel.imag * scale
                u[b, k] = complex(radial * er - tangential * ei, radial * ei + tangential * er)
                share[b, k] = 0.5 * (rho - r) ** 2 + 0.25 * r * r * ((gap_next - even) ** 2 + (gap_prev - even) ** 2)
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
                    mean, mean_known = total / members.size, True
                gr, gi = p.real - mean.real, p.imag - mean.imag
                ur += gain * gr
                ui += gain * gi
                energy += 0.5 * gain * (gr * gr + gi * gi)
            u[b, k] = complex(ur, ui)
            share[b, k] = energy
    return u, share


@njit(cache=True, inline="always")
def _cycle_gap(rel_from: complex, rel_to: complex) -> float:
    """Counter-clockwise angle in [0, 2π) about φ from one robot to another (positions relative to φ)."""
    # rel_to · conj(rel_from)
    gap = math.atan2(
        rel_to.imag * rel_from.real - rel_to.real * rel_from.imag,
        rel_to.real * rel_from.real + rel_to.imag * rel_from.imag,
    )
    return gap + 2.0 * math.pi if gap < 0.0 else gap


def warm() -> None:
    """Compile every kernel for the argument types the laws' wrappers pass, or load it from the cache: about 0.6 s
    of CPU (numba's own start) when cached, ~4 s when not. A robot process calls this before it joins, so that its
    first tick is not late by it; the launcher before it starts any, so that they load what it compiled instead of
    each compiling it at once."""
    teams, robots = 1, 2
    x = np.array([[0j, 1 + 0j]])
    index = np.arange(robots, dtype=np.int64)
    square, line = np.ones((teams, robots, robots)), np.zeros((teams, robots))
    team_law(
        x,
        index,
        square,
        square,
        line,
        line,
        np.zeros(teams, dtype=bool),
        np.tile(index, (teams, 1)),
        np.tile(index, (teams, 1)),
        np.ones(teams),
        np.zeros(teams, dtype=complex),
        np.ones(teams),
        index,
        np.zeros(3),
    )
    pairs = np.zeros((teams, robots, robots), dtype=complex)
    sensed = np.ones(square.shape, dtype=bool)
    unicycle_speeds(x, x, x + 1.0, pairs, square, sensed, np.ones(teams), np.ones(PARAMETERS))
