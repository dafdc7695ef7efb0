"""Interaction graphs and their shape templates.

A graph is an ``(N, N)`` symmetric 0/1 adjacency matrix with, beside it, an
``(N, N)`` matrix of desired edge lengths per unit ``θ`` (1 where there is no
edge, so that divisions stay finite). A template is the shape ``(N,)`` (complex
points) the graph's energy is zero on, at ``θ = 1``, centred on the origin.
"""

from __future__ import annotations

import numpy as np

from swarm.errors import SwarmError

MIN_TEAM = 2  # robots a graph needs: the fewest a run can carry on with when it loses some


def polygon(n: int) -> np.ndarray:
    """Vertices of the regular ``n``-gon of unit side, centred, counter-clockwise."""
    circumradius = 0.5 / np.sin(np.pi / n)
    return circumradius * np.exp(2j * np.pi * np.arange(n) / n)


def line(n: int) -> np.ndarray:
    """``n`` points one unit apart on a line, centred."""
    pts = np.arange(n, dtype=complex)
    return pts - pts.mean()


def strip(n: int) -> np.ndarray:
    """``n`` points of a strip of unit equilateral triangles (zig-zag), centred."""
    pts = 0.5 * np.arange(n) + 1j * (np.arange(n) % 2) * np.sqrt(3.0) / 2.0
    return pts - pts.mean()


def distances(points: np.ndarray) -> np.ndarray:
    """Pairwise distances of ``(N,)`` complex points."""
    return np.abs(points[:, None] - points[None, :])


def complete(n: int) -> np.ndarray:
    """Adjacency of the complete graph."""
    return 1.0 - np.eye(n)


def chain(n: int) -> np.ndarray:
    """Adjacency of the path 0-1-…-(n-1)."""
    adj = np.zeros((n, n))
    idx = np.arange(n - 1)
    adj[idx, idx + 1] = adj[idx + 1, idx] = 1.0
    return adj


def triangle_strip(n: int) -> np.ndarray:
    """Adjacency of the triangle strip: edges (i, i+1), (i, i+2) and (i, i+3)."""
    adj = np.zeros((n, n))
    for hop in (1, 2, 3):  # a loop over three hop lengths, not over robots
        idx = np.arange(max(n - hop, 0))
        adj[idx, idx + hop] = adj[idx + hop, idx] = 1.0
    return adj


def edge_lengths(adjacency: np.ndarray, template: np.ndarray) -> np.ndarray:
    """Desired lengths per unit θ: the template's distances on edges, 1 elsewhere."""
    return np.where(adjacency > 0, distances(template), 1.0)


def ccw_order(points: np.ndarray, centre: np.ndarray | complex) -> np.ndarray:
    """Robot indices in counter-clockwise order of their angle about ``centre``.

    ``points`` ``(..., N)``, ``centre`` ``(...)`` (complex) → ``(..., N)`` indices.
    """
    return np.argsort(np.angle(points - np.asarray(centre)[..., None]), axis=-1, kind="stable")


def cycle_neighbours(order: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Previous and next robot of each robot along a directed cycle given as an order."""
    nxt = np.empty_like(order)
    prv = np.empty_like(order)
    rolled = np.roll(order, -1, axis=-1)
    np.put_along_axis(nxt, order, rolled, axis=-1)
    np.put_along_axis(prv, rolled, order, axis=-1)
    return prv, nxt


def check_team(n: int) -> None:
    """Raise a one-line error when a team of ``n`` cannot carry the library's graphs."""
    if n < MIN_TEAM:
        raise SwarmError(f"a team needs at least {MIN_TEAM} robots, got {n}")
