"""What every process of a swarm has: a session, its keys, one mailbox, publishers, a token, a stop flag.

A process stops when its stop flag is set: by a well-formed ``stop`` message on
the swarm's stop key, by SIGTERM or SIGINT, by the death of the launcher that
started it (see :func:`supervise`), or by its own loop.
"""

from __future__ import annotations

import faulthandler
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import NoReturn

import zenoh

from swarm import wire
from swarm.errors import SwarmError
from swarm.net.session import (
    Keys,
    Mailbox,
    Outbox,
    Presence,
    Received,
    ZenohOptions,
    alive_ids,
    give_back_large_buffers,
    on_zenoh_thread,
    source_of,
    zenoh_reason,
)

LAUNCHER_ENV = "SWARM_LAUNCHER_PID"  # set by `swarm up` for its children: the process they live and die with
LAUNCHER_POLL = 0.2  # s between two looks at whether the launcher is still there
LEAVE_GRACE = 15.0  # s a process has to leave once its stop flag is set (`swarm up` itself waits 5 s, then SIGTERM)


class Participant:
    """One Zenoh participant of a swarm: a role (``world``, ``coordinator``, ``agent``) and an id — or, for the
    robots of one process, their ids (``idents``), each with its token on the process's one session."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        robots: int,
        role: str,
        ident: int | str,
        stop: threading.Event,
        idents: list[int] | None = None,
        witness: ZenohOptions | None = None,
    ):
        self.session, self.keys, self.role, self.ident = session, keys, role, ident
        self.witness = witness  # a second look at the tokens (ZenohOptions.witness), for the presence it watches
        self.idents: list[int | str] = list(idents) if idents is not None else [ident]
        self.mailbox = Mailbox(wire.Context(robots))
        self.out = Outbox(session)
        self.stop = stop
        self.failure: BaseException | None = None  # what ended a thread of the process (see fail)
        self.stopped_by: dict | None = None  # the first stop message heard: its reason and the session it came from
        self.zid = str(session.info.zid())
        up = alive_ids(session, keys, role)
        for one in self.idents:
            if str(one) in up:
                # A second world, coordinator or robot i of the same swarm would race the first on the same keys:
                # refuse before subscribing or answering anything.
                raise SwarmError(
                    f"{role} {one} is running already in swarm {keys.namespace} (its liveliness token is up): stop "
                    "it first, or use another --namespace"
                )
        self._stop_sub = session.declare_subscriber(keys.stop, on_zenoh_thread(self._on_stop))
        self._tokens: list[zenoh.LivelinessToken] = []

    def __enter__(self) -> Participant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.mailbox.close()  # before the session closes: no handler may be inside it then

    def _on_stop(self, sample: zenoh.Sample) -> None:
        """Only a well-formed stop message stops the process; anything else on the key is dropped and counted.
        Who sent it is kept, and logged with its reason unless this session sent it (a reason proves nothing: a
        stop that says ``done`` is logged too)."""
        try:
            msg = wire.decode("stop", sample.payload.to_bytes(), self.mailbox.context)
        except wire.Rejected as exc:
            self.mailbox.reject(exc.reason)
            return
        if self.stopped_by is None:
            self.stopped_by = {"reason": msg["reason"], "session": source_of(sample)}
            if self.stopped_by["session"] != self.zid:
                log(f"{self.role} {self.ident}: stop ({msg['reason']!r}) from session {self.stopped_by['session']}")
        self.stop.set()

    def say_stop(self, tick: int, reason: str) -> None:
        """Tell every process of the swarm to stop, naming this session as the one that asked."""
        self.out.put(self.keys.stop, wire.encode("stop", tick=tick, reason=reason), sourced=True)

    def ask(self, key: str, kind: str) -> None:
        """Query ``key``; its answers arrive in the mailbox like published messages of ``kind`` (checked the same)."""

        def reply(answer: zenoh.Reply) -> None:
            if answer.ok is not None:
                self.mailbox.post(kind, str(answer.ok.key_expr), answer.ok.payload.to_bytes())

        # Unconsolidated: zenoh's default keeps one answer a key, and the world answers its last few environments.
        consolidation = zenoh.ConsolidationMode.NONE
        self.session.get(key, on_zenoh_thread(reply), consolidation=consolidation, timeout=5.0)

    def serve(
        self,
        handler: Callable[[Received], None],
        on_alive: Callable[[str, str, bool], None],
        on_idle: Callable[[], None] | None = None,
    ) -> None:
        """Hand the mailbox's messages and liveliness changes to ``handler`` and ``on_alive`` on its one thread,
        ``on_idle`` after each burst (:meth:`Mailbox.serve`); an exception there stops the process, and
        :meth:`raise_failure` raises it."""
        self.mailbox.serve(handler, on_alive, self.fail, on_idle)

    def fail(self, exc: BaseException) -> None:
        """A thread of the process (the mailbox's, a MAVLink link's) ended on ``exc``: stop the process with it."""
        if self.failure is None:
            self.failure = exc
        self.stop.set()

    def raise_failure(self) -> None:
        """Raise what ended a thread of the process, if anything did (for the process's loop, as it ends)."""
        if self.failure is not None:
            raise self.failure

    def presence(self, roles: tuple[str, ...] = ()) -> Presence:
        """Watch the tokens of ``roles`` (or all): each change into the mailbox, in turn with the messages; a lost
        one looked at again through the witness, if the process has one (:class:`Presence`)."""
        alive, witness = self.mailbox.alive, self.witness
        return Presence(self.session, self.keys, roles=roles, on_change=alive, witness=witness, on_split=self.bypass)

    def bypass(self, session: zenoh.Session) -> None:
        """Hear and put every message through ``session`` too (the witness's client session on the router): a peer
        is reachable only that way (:class:`swarm.net.session.Presence`)."""
        self.mailbox.bypass(session)
        self.out.bypass(session)

    def announce(self) -> None:
        """Hold this participant's liveliness token (each of its ids'): it is up and subscribed."""
        self._tokens = [self.session.liveliness().declare_token(self.keys.alive(self.role, i)) for i in self.idents]


@contextmanager
def joined(options: ZenohOptions, wait: float = 0.0) -> Iterator[zenoh.Session]:
    """A process's session (see :meth:`ZenohOptions.open`), closed on the way out. A close that fails ends the
    process there and then: a session left open would keep zenoh's threads waiting on the interpreter's teardown,
    and the process would hang instead of leaving. It leaves with code 0 if its work was done (a close can time out
    on a peer that no longer answers — a router stopped with SIGSTOP — after everything was said), else with 1 and
    the error that ended the work."""
    give_back_large_buffers()
    session = options.open(wait)
    done = False
    try:
        yield session
        done = True
    finally:
        try:
            session.close()  # not its __exit__: that refuses while another thread is inside the session
        except Exception as exc:
            if not done:  # what ended the work, which leaving at once would otherwise hide
                error = sys.exc_info()[1]
                if isinstance(error, SwarmError):
                    log(f"swarm: error: {error}")
                else:
                    traceback.print_exc()
            log(f"closing the zenoh session failed ({zenoh_reason(exc)}): leaving at once")
            leave(0 if done else 1)


def log(line: str) -> None:
    """One line on the process's standard error (its log file, under ``swarm up``)."""
    print(line, file=sys.stderr, flush=True)


def leave(code: int = 0) -> NoReturn:
    """End the process at once, its sessions closed and its output flushed: without the interpreter's teardown
    (numpy's, zenoh's and the rest's modules finalised, about 0.2 s of CPU), which a swarm's processes would all
    pay at the same moment when it stops — on a busy machine, seconds."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _leave_in_time(stop: threading.Event) -> None:
    """Once ``stop`` is set, leave within :data:`LEAVE_GRACE` s whatever a thread is stuck in: a process told to stop
    must not stay, and what held it is logged — every thread's stack — so the log says why. A thread stuck holding the
    interpreter is out of Python's reach; faulthandler's own thread does the same a little later, without it."""
    stop.wait()
    faulthandler.dump_traceback_later(LEAVE_GRACE + 5.0, exit=True)
    time.sleep(LEAVE_GRACE)
    log(f"swarm: still here {LEAVE_GRACE:.0f} s after being told to stop: leaving at once; its threads were:")
    faulthandler.dump_traceback(all_threads=True)
    leave(1)


def supervise(stop: threading.Event) -> None:
    """SIGTERM and SIGINT set ``stop``, and so does the end of the launcher the process was started by.

    Loops end at their next bounded wait and close their sessions; a process still there :data:`LEAVE_GRACE` s later
    logs its threads' stacks and leaves at once (:func:`_leave_in_time`). A child of ``swarm up``
    (:data:`LAUNCHER_ENV` names its launcher) must not outlive it: killed with SIGKILL, the
    launcher cannot stop anyone, so each child watches its parent itself; its parent becomes
    another process (init, a subreaper) the moment the launcher dies.
    """
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda signum, frame: stop.set())
    threading.Thread(target=_leave_in_time, args=(stop,), name="leave-watch", daemon=True).start()
    launcher = os.environ.get(LAUNCHER_ENV)
    pid = None if launcher is None else wire.number(launcher)
    if pid is None:
        return

    def watch() -> None:
        while not stop.wait(LAUNCHER_POLL):
            if os.getppid() != pid:
                log(f"the launcher (pid {pid}) is gone: stopping")
                stop.set()

    threading.Thread(target=watch, name="launcher-watch", daemon=True).start()
