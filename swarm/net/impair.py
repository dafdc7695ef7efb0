"""Impaired links, for real-time trials: messages dropped at random and delayed, inside the receive path.

A process that receives a robot's traffic (the robot itself, and the world and
the coordinator for the robots' commands) passes each such message through an
:class:`Impairment` before its checks: with probability ``drop`` it is lost (and
counted in ``dropped``, not as a reject: it was never bad), otherwise it arrives
``delay ± jitter`` seconds later (uniform jitter, never before now), in the order
of its due times — as over a congested radio link.
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Impairment:
    """One receiver's impaired link: decides each message's fate and delivers the delayed ones on time."""

    drop: float  # probability a message is lost
    delay: float  # s each other one takes, ± ``jitter``
    jitter: float
    rng: np.random.Generator
    deliver: Callable[[tuple], None]  # the receiver's own path, from there on: handed each message as passed on
    dropped: int = 0
    _due: list = field(default_factory=list)
    _order: itertools.count = field(default_factory=itertools.count)
    _wake: threading.Condition = field(default_factory=threading.Condition)
    _thread: threading.Thread | None = None

    def pass_on(self, item: tuple) -> None:
        """A message (whatever the receiver makes of it: a tuple) as it comes off the wire: dropped, or handed to
        ``deliver`` after its delay."""
        with self._wake:
            if self.rng.random() < self.drop:
                self.dropped += 1
                return
            wait = max(self.delay + self.jitter * (2.0 * self.rng.random() - 1.0), 0.0)
            heapq.heappush(self._due, (time.monotonic() + wait, next(self._order), item))
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="impaired-link", daemon=True)
                self._thread.start()
            self._wake.notify()

    def _run(self) -> None:
        while True:
            with self._wake:
                while not self._due or self._due[0][0] > time.monotonic():
                    self._wake.wait(None if not self._due else self._due[0][0] - time.monotonic())
                _, _, item = heapq.heappop(self._due)
            self.deliver(item)
