"""A mission's file, a user's code, imported with a bound on its time (a file that never finishes is one line)."""

from __future__ import annotations

import signal

from swarm import config
from swarm.errors import SwarmError
from swarm.missions import mission_class

IMPORT_TIMEOUT = 10.0  # s a mission's file may take to import: a file that never finishes is one line, not a hang


def import_mission(ref: str, timeout: float | None = None) -> None:
    """A mission's file ``ref`` made known (:func:`swarm.config.use_mission`) and imported here, once, within
    ``timeout`` s (default :data:`IMPORT_TIMEOUT`; its module's top level is a user's code, which may never end):
    the rest of the process finds it loaded. Raises :class:`SwarmError` naming the file if it takes longer."""
    limit = IMPORT_TIMEOUT if timeout is None else timeout
    name = config.use_mission(ref)

    def too_long(signum: int, frame: object) -> None:
        raise SwarmError(f"mission file {ref}: importing it did not finish within {limit:g} s")

    previous = signal.signal(signal.SIGALRM, too_long)
    signal.setitimer(signal.ITIMER_REAL, limit)
    try:
        mission_class(name)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)
