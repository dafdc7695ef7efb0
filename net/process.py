"""What every process of a swarm has: a session, its keys, one mailbox, publishers, a token, a stop flag.

A process stops when its stop flag is set: by a well-formed ``stop`` message on
the swarm's stop key, by SIGTERM or SIGINT (see :func:`stop_on_signals`), or by its own loop.
"""

from __future__ import annotations

import signal
import threading

import zenoh

from net.session import Keys, Mailbox, Outbox
from swarm import wire


class Participant:
    """One Zenoh participant of a swarm: a role (``world``, ``coordinator``, ``agent``) and an id."""

    def __init__(self, session: zenoh.Session, keys: Keys, robots: int, role: str, ident: int | str,
                 stop: threading.Event):
        self.session, self.keys, self.role, self.ident = session, keys, role, ident
        self.mailbox = Mailbox(wire.Context(robots))
        self.out = Outbox(session)
        self.stop = stop
        self._stop_sub = session.declare_subscriber(keys.stop, self._on_stop)
        self._token: zenoh.LivelinessToken | None = None

    def _on_stop(self, sample: zenoh.Sample) -> None:
        """Only a well-formed stop message stops the process; anything else on the key is dropped and counted."""
        try:
            wire.decode("stop", sample.payload.to_bytes(), self.mailbox.context)
        except wire.Rejected as exc:
            self.mailbox.reject(exc.reason)
            return
        self.stop.set()

    def announce(self) -> None:
        """Hold this participant's liveliness token: it is up and subscribed."""
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.role, self.ident))


def stop_on_signals(stop: threading.Event) -> None:
    """SIGTERM and SIGINT set ``stop``: loops end at their next bounded wait and close their sessions."""
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda signum, frame: stop.set())
