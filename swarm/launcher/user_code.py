"""A user's file — a mission's, a behavior's — imported with a bound on its time (a file that never finishes is one
line)."""

from __future__ import annotations

import signal

from swarm import config, user_files
from swarm.behaviors import use_behavior
from swarm.errors import SwarmError
from swarm.missions import mission_class

IMPORT_TIMEOUT = 10.0  # s a user's file may take to import: a file that never finishes is one line, not a hang


def import_mission(ref: str, timeout: float | None = None) -> str:
    """A mission's file ``ref`` made known (:func:`swarm.config.use_mission`) and imported here, once, within
    ``timeout`` s (default :data:`IMPORT_TIMEOUT`): the rest of the process finds it loaded. Its name."""
    name = config.use_mission(ref)
    _within("mission", ref, timeout, lambda: mission_class(name))
    return name


def import_behavior(ref: str, timeout: float | None = None) -> str:
    """A behavior's file ``ref`` made known (:func:`swarm.behaviors.use_behavior`) and imported here, once, within
    ``timeout`` s, as a mission's is. Its name."""
    name = use_behavior(ref)
    _within("behavior", ref, timeout, lambda: user_files.module("behavior", name))
    return name


def use_file(kind: str, ref: str) -> str:
    """A user's file of ``kind`` made known here, as if its option had given it (:mod:`swarm.user_files`); its
    name."""
    if kind == "mission":
        return config.use_mission(ref)
    if kind == "behavior":
        return use_behavior(ref)
    raise SwarmError(f"a user's file of unknown kind {kind!r} ({ref})")


def _within(kind: str, ref: str, timeout: float | None, load) -> None:
    """``load()`` — its module's top level is a user's code, which may never end — or a :class:`SwarmError` naming the
    file if it takes longer than ``timeout`` s."""
    limit = IMPORT_TIMEOUT if timeout is None else timeout

    def too_long(signum: int, frame: object) -> None:
        raise SwarmError(f"{kind} file {ref}: importing it did not finish within {limit:g} s")

    previous = signal.signal(signal.SIGALRM, too_long)
    signal.setitimer(signal.ITIMER_REAL, limit)
    try:
        load()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)
