"""The robots: differential-drive kinematics, wheel limits and the near-identity map.

Points of the plane are complex numbers ``x + iy`` throughout the core: a team
is a complex array ``(..., N)``, a heading is ``e^{iψ}``, a dot product is
``Re(conj(a)·b)``. This halves the array operations of every law.

Control is designed for the single integrator ``ẋ = u`` at the robot's *control
point* ``p = c + l·e^{iψ}``, a point ``l`` ahead of its centre ``c`` (``l`` = the
projection distance). The near-identity map turns ``u`` into unicycle speeds
``(v, ω)``; without wheel saturation the control point then moves exactly with
``u``. The centre is the robot's physical position: collisions, walls and
odometry refer to it.
"""

from __future__ import annotations

import cmath
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from swarm import kernels
from swarm.config import Table, section_spec
from swarm.errors import SwarmError


@dataclass(frozen=True)
class RobotSpec:
    """A robot model's physical figures (``[robot]`` of the robot file)."""

    diameter: float
    wheel_radius: float
    axle_length: float
    max_linear_speed: float
    max_wheel_speed: float
    projection_distance: float
    time_step: float

    @classmethod
    def from_config(cls, table: Table) -> RobotSpec:
        return section_spec(cls, table, "robot")

    @property
    def rim_speed(self) -> float:
        """The fastest a wheel's rim moves (m/s): its speed limit times its radius."""
        return self.max_wheel_speed * self.wheel_radius

    @property
    def radius(self) -> float:
        return 0.5 * self.diameter


@dataclass(frozen=True)
class Arena:
    """The rectangle the robots live in (``[arena]`` of the robot file)."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float
    start_margin: float

    @classmethod
    def from_config(cls, table: Table) -> Arena:
        return section_spec(cls, table, "arena")

    def shrunk(self, margin: float, what: str = "") -> tuple[complex, complex]:
        """Lower-left and upper-right corners of the arena shrunk by ``margin`` on every side.

        With ``what`` named, a margin that leaves no room is a one-line error about it.
        """
        lo = complex(self.x_min + margin, self.y_min + margin)
        hi = complex(self.x_max - margin, self.y_max - margin)
        if what and (lo.real >= hi.real or lo.imag >= hi.imag):
            raise SwarmError(f"{what}: a margin of {margin:g} m leaves no room in the arena")
        return lo, hi


def to_xy(z: np.ndarray) -> np.ndarray:
    """Complex points ``(...)`` as ``(..., 2)`` floats."""
    z = np.asarray(z)
    return np.stack((z.real, z.imag), axis=-1)


def from_xy(xy: list | np.ndarray) -> np.ndarray:
    """Complex points of ``(..., 2)`` floats, as on the wire: the inverse of :func:`to_xy` bit for bit (a view of
    the floats; ``x + 1j * y`` would lose a zero's sign), and a third of its cost on a list of pairs."""
    return np.array(xy, dtype=float).view(complex)[..., 0]


def clip_box(z: np.ndarray, lo: complex, hi: complex) -> np.ndarray:
    """Points clipped into the rectangle with corners ``lo`` and ``hi``."""
    xy = np.minimum(np.maximum(xy_view(z), (lo.real, lo.imag)), (hi.real, hi.imag))
    return xy[..., 0] + 1j * xy[..., 1]


def xy_view(z: np.ndarray) -> np.ndarray:
    """A float view ``(..., 2)`` of a complex array (no copy when it is contiguous)."""
    z = np.ascontiguousarray(z, dtype=complex)
    return z.view(np.float64).reshape(z.shape + (2,))


def centroid(x: np.ndarray) -> np.ndarray:
    """Mean of each team ``(..., N) -> (...)`` (``np.mean`` costs several times more on small arrays)."""
    return np.add.reduce(x, axis=-1) * (1.0 / x.shape[-1])


# numpy's C count, without the Python wrapper of np.count_nonzero (which costs 5× the count of a few teams' flags).
_count_nonzero = getattr(getattr(np, "_core", None), "multiarray", np).count_nonzero


def any_of(mask: np.ndarray) -> bool:
    """Whether any entry of a boolean array is set (``mask.any()`` costs 20× more on the few teams of a batch: a
    step of the engine asks about ten times)."""
    return bool(_count_nonzero(mask))


def all_of(mask: np.ndarray) -> bool:
    """Whether every entry of a boolean array is set (as :func:`any_of`, for ``mask.all()``)."""
    return bool(_count_nonzero(mask) == mask.size)


def heading(psi: np.ndarray) -> np.ndarray:
    """Unit heading ``e^{iψ}``."""
    return np.exp(1j * psi)


Points = TypeVar("Points", np.ndarray, complex)  # the team's, or one robot's in Python's numbers (from_pose)


def control_points(centre: Points, head: Points, projection_distance: float) -> Points:
    """The points ``l`` ahead of the centres, which follow the single-integrator command."""
    return centre + projection_distance * head


def from_poses(poses: np.ndarray | list, projection_distance: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres, headings ``e^{iψ}`` and control points of poses ``(..., 3)`` ``[x, y, ψ]`` (as on the wire)."""
    poses = np.asarray(poses, dtype=float)
    centre = poses[..., 0] + 1j * poses[..., 1]
    head = heading(poses[..., 2])
    return centre, head, control_points(centre, head, projection_distance)


def from_pose(pose: Sequence[float], projection_distance: float) -> tuple[complex, complex, complex]:
    """:func:`from_poses` of one pose, in Python's numbers: the same bits (Python's complex arithmetic and exp are
    numpy's, down to the sign of a zero: ``1j * -0.0`` is ``-0+0j`` in both) at a tenth of the cost — a robot makes
    its state of its own pose every tick, and on one pose numpy's calls cost the most."""
    centre = pose[0] + 1j * pose[1]
    head = cmath.exp(1j * pose[2])
    return centre, head, control_points(centre, head, projection_distance)


def wheel_speeds(v: np.ndarray, omega: np.ndarray, robot: RobotSpec) -> tuple[np.ndarray, np.ndarray]:
    """Left and right wheel speeds (rad/s) of unicycle speeds."""
    spin = 0.5 * robot.axle_length * omega
    return (v - spin) / robot.wheel_radius, (v + spin) / robot.wheel_radius


def unicycle_step(
    centre: np.ndarray, psi: np.ndarray, head: np.ndarray, v: np.ndarray, omega: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """One forward-Euler step of the unicycle: new centres and headings (wrapped to (-π, π])."""
    return kernels.unicycle_steps(centre, psi, head, v, omega, dt)
