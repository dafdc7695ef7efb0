"""How healthy a real-time run is: the figures the live view, ``swarm status --json`` and each episode's summary
give, computed here once.

- **late**: the share of ticks at whose deadline some robot's command was missing;
- **command age** p50 and p99: the latency from the world's odometry to the command it brought back, over the
  robots (and, for an episode, over its ticks);
- **closest** approach, safety **breaches** (robot-pair steps inside the safety distance) and **contacts**
  (steps a robot was stopped at another's body or at a wall).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

HEALTH_WINDOW = 1.0  # s of wall time the live late share is measured over
HEALTH_SETTLE = 0.5  # s of ticks seen before their late share is told (a run's first tick or two were "100 % late")
UNHEALTHY_LATE = 0.5  # share of late ticks from which the machine is not holding real time
STRAINED_LATE = 0.2  # ... and from which it is holding it only just (the live view's health line turns yellow)


def strained(late: float) -> bool:
    """Whether a late share holds real time only just (the live view warns before it is lost)."""
    return STRAINED_LATE <= late < UNHEALTHY_LATE


def late_share(late: int, ticks: int) -> float:
    """The share of ``ticks`` that were late (0 for no ticks)."""
    return late / ticks if ticks > 0 else 0.0


def command_ages(ages: ArrayLike) -> dict[str, float]:
    """Command ages' median and 99th percentile, s (0 for none heard)."""
    a = np.asarray(ages, dtype=float).ravel()
    if a.size == 0:
        return {"command_age_p50": 0.0, "command_age_p99": 0.0}
    return {"command_age_p50": float(np.median(a)), "command_age_p99": float(np.percentile(a, 99))}


def figures(late: float, ages: ArrayLike, env: dict) -> dict[str, float | int]:
    """The health figures, from a late share, command ages and the world's latest environment message."""
    return {
        "late": late,
        **command_ages(ages),
        "closest": env["min_separation"],
        "breaches": env["collisions"],
        "contacts": env["contacts"],
    }


def holding(late: float) -> bool:
    """Whether a late share still counts as holding real time."""
    return late < UNHEALTHY_LATE
