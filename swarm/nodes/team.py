"""Who holds a liveliness token, as a node hears of it, and the team a degrading run works with.

Pure: fed each token that appears or drops (:meth:`Liveliness.alive`) and each
robot that commands (:meth:`Liveliness.answered`). The team is the robots enlisted
at the start, less those whose tokens dropped, plus those that came back and have
answered since: a robot back is taken in only once it shows it runs.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from swarm.graphs import MIN_TEAM
from swarm.wire import number


def natural(text: str) -> tuple:
    """A sort key that puts ``2`` before ``10`` and numbers before names."""
    value = number(text)
    return (0, value) if value is not None else (1, text)


class Liveliness:
    """The tokens up and down, by ``(role, id)``, and the team (see the module docstring)."""

    def __init__(self) -> None:
        self.tokens: dict[tuple[str, str], bool] = {}
        self._answering: set[int] = set()

    def alive(self, role: str, ident: str, up: bool) -> None:
        """Token ``role``/``ident`` appeared (``up``) or dropped; a robot whose token drops leaves the team."""
        self.tokens[(role, ident)] = up
        robot = number(ident)
        if not up and role == "agent" and robot is not None:
            self._answering.discard(robot)

    def processes(self, robots: int) -> list[tuple[int, ...]]:
        """The robot processes up, each as the robots it serves (its ``process`` token: ``0/1/2``), ascending; a
        token that names no robot of the team, or names robots out of order, is not one, and two that claim the same
        robot are both left out (one of them is not what it says): their robots are sent to alone."""
        groups = []
        for (role, ident), up in self.tokens.items():
            if role == "process" and up:
                parts = ident.split("/")
                ids = [i for part in parts if (i := number(part)) is not None and i < robots]
                if len(ids) == len(parts) and ids == sorted(set(ids)):
                    groups.append(tuple(ids))
        claimed = Counter(i for group in groups for i in group)
        return sorted(group for group in groups if all(claimed[i] == 1 for i in group))

    def up(self, role: str, ident: str) -> bool:
        """Whether ``role``/``ident`` holds its token now (one dictionary read: cheap enough for every message)."""
        return self.tokens.get((role, ident), False)

    def ids(self, role: str) -> list[str]:
        """The ids of ``role`` whose tokens are up, in natural order."""
        return sorted((i for (r, i), up in self.tokens.items() if r == role and up), key=natural)

    def missing(self, robots: int, peer: str, degrade: bool = False) -> list[str]:
        """Whom a run waits for: its robots ``0..robots-1`` and the process ``peer`` (``world`` or
        ``coordinator``) whose tokens are down, as the status names them (``robot 3``, ``the world``).

        A run that carries on without lost robots (``degrade``) waits for them only when fewer than
        :data:`swarm.graphs.MIN_TEAM` are left."""
        gone = [f"robot {i}" for i in range(robots) if not self.up("agent", str(i))]
        if degrade and robots - len(gone) >= MIN_TEAM:
            gone = []
        return gone if self.up(peer, "0") else [*gone, f"the {peer}"]

    def enlist(self, robots: int) -> None:
        """The run starts with robots ``0..robots-1`` in its team."""
        self._answering = set(range(robots))

    def answered(self, robot: int) -> None:
        """Robot ``robot`` sent a command: it is in the team again, if its token is up."""
        if robot not in self._answering and self.up("agent", str(robot)):
            self._answering.add(robot)

    def team(self) -> np.ndarray:
        """The robots of the team now (ascending): enlisted or answered since their token came back, token up."""
        return np.array(sorted(i for i in self._answering if self.up("agent", str(i))), dtype=int)
