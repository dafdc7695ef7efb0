"""Zenoh sessions from the command line's options, after zenoh-python's examples.

Multicast scouting is off unless asked for: local runs and tests connect by
explicit loopback endpoints, separate machines by explicit endpoints too. A
user's own zenoh config file (TLS, access control, ...) is passed through
untouched and the other options are applied on top of it.
"""

from __future__ import annotations

import ctypes
import json
import queue
import re
import socket
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import zenoh

from swarm import wire
from swarm.errors import SwarmError
from swarm.nodes.team import Liveliness, natural
from swarm.wire import BATCH_OF, BATCHES, Context, RejectCounter, Rejected, decode, keyed_robot, max_payload, number

if TYPE_CHECKING:
    from swarm.net.impair import Impairment
    from swarm.run import RunSpec

MODES = ("peer", "client", "router")


@dataclass(frozen=True)
class ZenohOptions:
    """``--mode``, ``--connect``, ``--listen``, ``--no-multicast-scouting``, ``--zenoh-config``, ``--namespace``."""

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = False
    config_file: Path | None = None
    namespace: str = "swarm"
    lease: float | None = None  # s without a word from a peer before its link, and its tokens, are dropped

    def config(self) -> zenoh.Config:
        """The zenoh configuration these options describe."""
        if self.mode not in MODES:
            raise SwarmError(f"unknown zenoh mode '{self.mode}' (choose from: {', '.join(MODES)})")
        if not self.namespace or any(c in self.namespace for c in "*$?#"):
            raise SwarmError(f"namespace '{self.namespace}' must be a non-empty key without wildcards")
        if self.config_file is not None:
            try:
                conf = zenoh.Config.from_file(str(self.config_file))
            except Exception as exc:  # zenoh reports bad files with its own exception types
                raise SwarmError(f"zenoh config {self.config_file}: {zenoh_reason(exc, in_file=True)}") from None
        else:
            conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        # No shared memory: the swarm's messages are small, and with it on every process maps the memory pools of
        # whoever sends it large payloads (a flood of them cost each process ~45 MB of RSS, kept for good).
        conf.insert_json5("transport/shared_memory/enabled", "false")
        # Of two peers that find each other, only one dials (zenoh's default: both do). Two links in one transport, one
        # of them expired by a lease (a process stopped past it, then resumed), can leave the pair split for good:
        # neither hears the other again, nor any token drop (eclipse-zenoh/zenoh#2806; a lockstep run waited for
        # ever on one robot's command after the world was stopped 5 s). One dialer, one link: it drops, it is dialled
        # again; and two peers that cannot reach each other are brokered by the router.
        one_dials = json.dumps({"peer": {"to_router": "always", "to_peer": "greater-zid"}})
        for scouting in ("gossip", "multicast"):
            conf.insert_json5(f"scouting/{scouting}/autoconnect_strategy", one_dials)
        for option, endpoints in (("--connect", self.connect), ("--listen", self.listen)):
            for endpoint in endpoints:  # one at a time, to name the bad one
                try:
                    zenoh.Config().insert_json5(f"{option[2:]}/endpoints", json.dumps([endpoint]))
                except zenoh.ZError as exc:
                    raise SwarmError(f"{option} {endpoint}: {zenoh_reason(exc)}") from None
            if endpoints:
                conf.insert_json5(f"{option[2:]}/endpoints", json.dumps(list(endpoints)))
        if self.lease is not None:
            if not 0.1 <= self.lease <= 3600:
                raise SwarmError(f"--lease must be between 0.1 and 3600 s, got {self.lease:g}")
            conf.insert_json5("transport/link/tx/lease", json.dumps(int(self.lease * 1000)))
        return conf

    def witness(self) -> ZenohOptions | None:
        """The options of a client session on this one's ``--connect`` endpoints (the swarm's router, as the
        launcher starts its children): a second look at who holds a token, for :class:`Presence`. None when there
        is nobody to connect to, or this session is a client already (its look is the router's)."""
        if not self.connect or self.mode == "client":
            return None
        return replace(self, mode="client", listen=())

    def open(self, wait: float = 0.0) -> zenoh.Session:
        """Open a session, trying again for ``wait`` seconds while its endpoints cannot be reached.

        Use it as ``with options.open() as session:`` so it always closes.
        """
        conf = self.config()
        deadline = time.monotonic() + wait
        while True:
            try:
                return zenoh.open(conf)
            except zenoh.ZError as exc:
                if time.monotonic() >= deadline:
                    where = ", ".join(self.connect or self.listen) or "the network"
                    raise SwarmError(f"zenoh cannot open a session on {where}: {zenoh_reason(exc)}") from None
            time.sleep(0.2)
            conf = self.config()  # a config is consumed by a failed open


def zenoh_reason(exc: BaseException, in_file: bool = False) -> str:
    """A zenoh error in the user's words, one line: its message without the Rust source locations
    (`` at /….rs:615``) and wrappers (``Json5Err(Message { msg: "…" })``, ``Single(…)``) it carries, a parse
    error's place (``in_file``: a config file's) as "line L, column C"."""
    whole = str(exc) or type(exc).__name__
    text = whole.splitlines()[0]
    place = re.search(r"-->\s*(\d+):(\d+)", whole) or re.search(r"line: (\d+), column: (\d+)", whole)
    expected = re.search(r"^\s*= (.*)$", whole, re.MULTILINE)  # a JSON5 parser's diagnostic, over several lines
    wrapped = re.search(r'msg: "(.*?)"(?:, location|\s*\})', text)
    if expected:
        text = expected.group(1)
    elif wrapped:
        text = wrapped.group(1)
    text = re.sub(r"\s+at /\S+?\.rs:\d+\.?", "", text)
    text = re.sub(r"\bSingle\((.*?)\)", r"\1", text).strip().rstrip("!. ")
    if in_file and place and (expected or "location: Some" in whole):
        text += f" (line {place.group(1)}, column {place.group(2)})"
    return text


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on right now (for loopback endpoints)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


KEYS_KEPT = 4096  # keys a Keys remembers, at most


@dataclass(frozen=True)
class Keys:
    """Key expressions of one swarm, all under its namespace (see docs/protocol.md)."""

    namespace: str
    _made: dict = field(default_factory=dict, compare=False, repr=False)  # robot and batch keys built so far

    def robot(self, robot: int | str, topic: str) -> str:
        key = self._made.get((robot, topic))
        if key is None:
            key = self._made[(robot, topic)] = f"{self.namespace}/robot/{robot}/{topic}"
        return key

    def of(self, topic: str, robot: int | None) -> str:
        """The key a node's :class:`~swarm.nodes.effects.Put` names: robot ``robot``'s ``topic``, or with ``robot``
        None the swarm's own ``topic`` key (``env``, ``behavior``, ``params``, ``status``, ``stop``)."""
        return self.robot(robot, topic) if robot is not None else getattr(self, topic)

    def all_robots(self, topic: str) -> str:
        return self.robot("*", topic)

    def batch(self, kind: str, robots: list[int]) -> str:
        """The key of a batch (:data:`swarm.wire.BATCHES`) of ``robots`` (ascending): ``robot/<first>/<kind>/<second>
        /…``, every one named, so a process can hear exactly the robots it reads (:meth:`batches_of`)."""
        made = (kind, *robots)  # (the same few groups, every tick)
        key = self._made.get(made)
        if key is None:
            key = self.robot(robots[0], kind) + "".join(f"/{r}" for r in robots[1:])
            if len(self._made) < KEYS_KEPT:  # (real time, whichever robots made theirs: groups that vary)
                self._made[made] = key
        return key

    def batches_of(self, kind: str, robot: int | str) -> list[str]:
        """The key expressions of every ``kind`` batch that holds robot ``robot``'s item (``*``: everyone's)."""
        if robot == "*":
            return [f"{self.robot('*', kind)}/**"]
        return [f"{self.robot(robot, kind)}/**", f"{self.robot('*', kind)}/**/{robot}/**"]

    def process(self, robots: list[int]) -> str:
        """The liveliness token of a robot process serving ``robots`` (ascending): the world puts their odometry
        together, on the ``odoms`` batch key of all of them."""
        return self.alive("process", "/".join(str(r) for r in robots))

    @property
    def behavior(self) -> str:
        return f"{self.namespace}/coord/behavior"

    @property
    def env(self) -> str:
        return f"{self.namespace}/world/env"

    @property
    def status(self) -> str:
        return f"{self.namespace}/coord/status"

    def alive(self, role: str, ident: int | str) -> str:
        return f"{self.namespace}/alive/{role}/{ident}"

    @property
    def params(self) -> str:
        return f"{self.namespace}/coord/params"

    @property
    def learn(self) -> str:
        return f"{self.namespace}/coord/learn"

    @property
    def stop(self) -> str:
        return f"{self.namespace}/coord/stop"

    @property
    def run(self) -> str:
        return f"{self.namespace}/coord/run"

    def bridge_status(self, name: str) -> str:
        return f"{self.namespace}/bridge/{name}/status"


M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter (malloc.h)
MMAP_THRESHOLD = 128 * 1024  # bytes: glibc's own starting value, held fixed


TRIM_EVERY = 1.0  # s between a process's returns of its freed heap pages (a microsecond each when there are none)
_trimming = threading.Event()  # the trimmer of this process runs


def give_back_large_buffers() -> None:
    """Make every allocation past 128 kB a mapping of its own, given back to the system when freed (glibc); and
    from now on give the free pages of every heap back each :data:`TRIM_EVERY` s (:func:`give_back_freed`).

    glibc raises its threshold for that to the largest block freed so far (up to 32 MB), so after a stranger's
    1–10 MB payloads each later one comes from the heap and stays: 81 of them grew every process of a swarm by
    33–52 MB (+55 % in all, benchmarks/large_payloads.py); held fixed, +5 %. Zenoh's buffers (Rust, the same malloc)
    and Python's are both served so. But zenoh reassembles a large message from 64 kB pieces, below the threshold,
    on whichever of its threads is free, and a router forwards payloads on keys its own process never reads: the
    freed pieces stayed in several heaps with no refusal of ours to say when (+8–11 % beside CPU hogs), so the pages
    go back on a clock. Elsewhere than glibc: nothing to do."""
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)
    except (OSError, AttributeError):
        return
    if not _trimming.is_set():
        _trimming.set()
        threading.Thread(target=_trim_forever, name="trim", daemon=True).start()


def _trim_forever() -> None:
    while True:
        time.sleep(TRIM_EVERY)
        give_back_freed()


def give_back_freed() -> None:
    """Give the system back the free pages of every heap (glibc's ``malloc_trim``). Elsewhere than glibc: nothing
    to do."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        return


SOURCED = frozenset({"override", "stop"})  # kinds whose senders name their session (zenoh's source info)


def source_of(sample: zenoh.Sample) -> str:
    """The session a sample says it came from (its sender's zenoh id), or ``unknown`` when it names none.

    A claim, not a proof: without access control anyone may name any session; with it, the
    router decides who may put what (docs/operations.md)."""
    info = sample.source_info
    return "unknown" if info is None else str(info.source_id.zid)


@dataclass(slots=True)
class Received:
    """One good message: its kind, key, checked fields, when it arrived (monotonic s), and, for the
    :data:`SOURCED` kinds, the session it says it came from."""

    kind: str
    key: str
    msg: dict
    at: float
    source: str | None = None


MAX_QUEUED = 4096  # messages a mailbox holds for its loop (the launcher's: minutes of a swarm's env + status)

Item = tuple  # ("msg", kind, key, payload, at, source) | ("alive", role, ident, up) | ("call", step): in a mailbox


def on_zenoh_thread(callback: Callable) -> zenoh.handlers.Callback:
    """``callback`` run on zenoh's own receiving thread, not on a Python thread of its own (zenoh-python's default
    starts one per subscriber: a robot hearing 19 neighbours had 19 threads, each woken per message). It must be
    quick and must not call into the session (no put, no declare): it only checks and queues."""

    def called(sample: zenoh.Sample) -> None:
        keep_thread_state()
        callback(sample)

    return zenoh.handlers.Callback(called, indirect=False)


_KEPT: set[int] = set()  # the zenoh threads that keep their Python thread state


def keep_thread_state() -> None:
    """Let the (zenoh, not Python) thread this is called on keep its Python thread state between two calls.

    zenoh-python takes the GIL for a callback with ``PyGILState_Ensure`` and gives it back with
    ``PyGILState_Release``; on a thread Python did not start, that makes a thread state and deletes it again for each
    message (with its 16 kB frame stack: an mmap and a munmap): ~15 us a message, measured with a bare pair of
    sessions (benchmarks/callback_thread_state.py). One ``PyGILState_Ensure`` more, never released, holds the count
    above zero, so the thread state stays and each later call only swaps the GIL. A handful of threads a process."""
    ident = threading.get_ident()
    if ident not in _KEPT:
        _KEPT.add(ident)
        ctypes.pythonapi.PyGILState_Ensure()


class Mailbox:
    """Every subscription of a process, in one place, in one queue: for a loop (:meth:`get`), or for a handler on
    the mailbox's one thread (:meth:`serve`).

    Zenoh's receiving thread only measures a payload and queues it (see :func:`on_zenoh_thread`); payloads are
    checked off the queue (:func:`swarm.wire.decode`); bad ones are dropped and counted in ``rejected`` and never
    reach the caller. A message whose ``robot`` field is not the robot its key names is refused too. Liveliness
    changes told to :meth:`alive` queue with the messages, so a handler sees both in the order they came.
    """

    def __init__(self, context: Context):
        self.context = context
        self.rejected = RejectCounter()
        self.lock = threading.RLock()
        self.failure: BaseException | None = None  # what ended the handler's thread, if anything did
        self._handler: Callable[[Received], None] | None = None
        self._on_alive: Callable[[str, str, bool], None] | None = None
        self._on_failure: Callable[[BaseException], None] | None = None
        self._on_idle: Callable[[], None] | None = None
        self._impairment: Impairment | None = None  # of the kinds in _impaired, if the run impairs links
        self._impaired: frozenset[str] = frozenset()
        self._queue: queue.SimpleQueue[Item | None] = queue.SimpleQueue()
        self._unread: deque[Received] = deque()  # a batch's messages not yet taken by get
        self._closed = False
        self._heard: list[Heard] = []  # every subscription, to declare again on a bypass
        self._heard_lock = threading.Lock()
        self._bypass: zenoh.Session | None = None  # the router's way to peers the direct one lost (bypass)

    def serve(
        self,
        handler: Callable[[Received], None],
        on_alive: Callable[[str, str, bool], None] | None = None,
        on_failure: Callable[[BaseException], None] | None = None,
        on_idle: Callable[[], None] | None = None,
    ) -> None:
        """Hand every good message to ``handler``, and every liveliness change to ``on_alive``, in the order they
        came, on one thread of the mailbox's own, under :attr:`lock` (hold it to touch what they touch), and call
        ``on_idle`` when none is left waiting (a burst is over: what it made may go out together). An exception in
        any ends that thread: it is kept in :attr:`failure` and given to ``on_failure``."""
        self._handler, self._on_alive, self._on_failure = handler, on_alive, on_failure
        self._on_idle = on_idle
        threading.Thread(target=self._serve, name="mailbox", daemon=True).start()

    def _serve(self) -> None:
        while (item := self._queue.get()) is not None:
            with self.lock:
                if self._closed:
                    return
                try:
                    self._handle(item)
                    if self._on_idle is not None and self._queue.empty():
                        self._on_idle()
                except BaseException as exc:  # on its own thread it would vanish: hand it to the process
                    self.failure = exc
                    if self._on_failure is not None:
                        self._on_failure(exc)
                    return

    def _handle(self, item: Item) -> None:
        if item[0] == "alive":
            if self._on_alive is not None:
                self._on_alive(item[1], item[2], item[3])
            return
        if item[0] == "call":
            item[1]()
            return
        handler = self._handler
        for got in self._check(*item[1:]):
            if handler is not None:
                handler(got)

    def subscribe(self, session: zenoh.Session, key: str, kind: str, remote: bool = False) -> Heard:
        """Take the messages of ``kind`` on ``key`` (``remote``: only other sessions' puts, not this one's own)."""
        arrive, clock, sourced = self._arrive, time.monotonic, kind in SOURCED
        largest = max_payload(kind, self.context)

        def callback(sample: zenoh.Sample) -> None:
            payload = sample.payload
            if len(payload) > largest:  # before it is copied out of zenoh's buffer: a 10 MB one costs nothing
                self._oversized()
                return
            source = source_of(sample) if sourced else None
            arrive(kind, str(sample.key_expr), payload.to_bytes(), clock(), source)

        origin = zenoh.Locality.REMOTE if remote else zenoh.Locality.ANY
        first = session.declare_subscriber(key, on_zenoh_thread(callback), allowed_origin=origin)
        heard = Heard(self, key, callback, [first])
        with self._heard_lock:
            self._heard.append(heard)
            if self._bypass is not None:
                heard.also(self._bypass)
        return heard

    def forget(self, heard: Heard) -> None:
        """A subscription undeclared: none to declare again on a bypass."""
        with self._heard_lock:
            if heard in self._heard:
                self._heard.remove(heard)

    def bypass(self, session: zenoh.Session) -> None:
        """Hear every key this mailbox hears through ``session`` too, from now on (a client session on the swarm's
        router: :meth:`Presence` found a peer reachable only through it). A message that also comes the direct way
        comes twice; the nodes take each tick's once."""
        with self._heard_lock:
            if self._bypass is not None:
                return
            self._bypass = session
            for heard in self._heard:
                heard.also(session)

    def subscribe_every(self, session: zenoh.Session, keys: Keys, kind: str) -> None:
        """Take every robot's messages of ``kind`` (``cmd``): each put alone, and each process's batches of them."""
        self.subscribe(session, keys.all_robots(kind), kind)
        self.subscribe(session, keys.batches_of(BATCH_OF[kind], "*")[0], BATCH_OF[kind])

    def post(self, kind: str, key: str, payload: bytes) -> None:
        """A payload that came another way (a query's reply)."""
        self._arrive(kind, key, payload, time.monotonic())

    def alive(self, role: str, ident: str, up: bool) -> None:
        """A liveliness change, for the handler's ``on_alive`` (a :class:`Presence`'s ``on_change``)."""
        if not self._closed:
            self._queue.put(("alive", role, ident, up))

    def call(self, step: Callable[[], None]) -> None:
        """Run ``step`` on the handler's thread, in turn with the messages (what an impaired link delivers late)."""
        if not self._closed:
            self._queue.put(("call", step))

    def impair(self, spec: RunSpec, receiver: int, kinds: set[str]) -> None:
        """If the run impairs the robots' links, pass messages of ``kinds`` through receiver ``receiver``'s
        impaired link (:mod:`swarm.net.impair`: dropped or delayed) before anything else."""
        if not spec.impaired:
            return
        from swarm.net.impair import Impairment

        deliver = lambda item: self._receive(item[0], item[1], item[2], time.monotonic(), None)  # noqa: E731
        self._impairment = Impairment(spec.drop, spec.delay, spec.jitter, spec.link_rng(receiver), deliver)
        self._impaired = frozenset(kinds)

    def _arrive(self, kind: str, key: str, payload: bytes, at: float, source: str | None = None) -> None:
        if self._impairment is not None and kind in self._impaired:
            self._impairment.pass_on((kind, key, payload))
            return
        self._receive(kind, key, payload, at, source)

    def close(self) -> None:
        """Take no more messages. Once it returns no handler is running or will run, so the session can close
        without racing one: a handler that acts (puts, follows, asks) calls into the session, and zenoh-python
        refuses to close a session another thread is inside ("Already borrowed")."""
        with self.lock:
            self._closed = True
        self._queue.put(None)  # the handler's thread, if any, ends

    def _receive(self, kind: str, key: str, payload: bytes, at: float, source: str | None) -> None:
        if self._queue.qsize() >= MAX_QUEUED:
            self.reject("queue full")  # a flood faster than the loop: memory stays bounded
        elif not self._closed:
            self._queue.put(("msg", kind, key, payload, at, source))

    def reject(self, reason: str) -> None:
        with self.lock:
            self.rejected.add(reason)

    def _oversized(self) -> None:
        """A payload past its kind's largest: counted (its memory goes back with the process's next trim)."""
        self.reject("oversized")

    def _check(self, kind: str, key: str, payload: bytes, at: float, source: str | None) -> list[Received]:
        """A payload as the messages it holds (a batch: each of its items, as if put alone), checked; none if bad."""
        try:
            msg = decode(kind, payload, self.context)
        except Rejected as exc:
            self.reject(exc.reason)
            return []
        if kind in BATCHES:
            if list(key_robots(key)) != [item["robot"] for item in msg["items"]]:
                self.reject("wrong key")  # the key names every robot of the batch
                return []
            return [Received(BATCHES[kind], key, item, at, source) for item in msg["items"]]
        robot = keyed_robot(kind, msg)
        if robot is not None and key_robot(key) != robot:
            self.reject("wrong key")
            return []
        return [Received(kind, key, msg, at, source)]

    def get(self, timeout: float) -> Received | None:
        """The next good message within ``timeout`` seconds, or None (liveliness changes are not queued here)."""
        if self._unread:  # the rest of a batch
            return self._unread.popleft()
        deadline = time.monotonic() + timeout
        while True:
            try:
                item = self._queue.get(timeout=max(deadline - time.monotonic(), 0.0))
            except queue.Empty:
                return None
            if item is None or item[0] != "msg":
                continue
            got = self._check(*item[1:])
            if got:
                self._unread.extend(got[1:])
                return got[0]


@lru_cache(maxsize=4096)  # a process hears a few keys per robot, over and over
def key_robot(key: str) -> int | None:
    """The robot a ``…/robot/<i>/…`` key names, or None."""
    parts = key.split("/")
    for a, b in zip(parts, parts[1:]):
        if a == "robot":
            return number(b)
    return None


@lru_cache(maxsize=4096)
def key_robots(key: str) -> tuple[int | None, ...]:
    """The robots a batch's key ``…/robot/<i>/<batch>/<j>/<k>…`` names, ``(i, j, k, …)`` (``()`` for any other)."""
    parts = key.split("/")
    for n in range(len(parts) - 2):
        if parts[n] == "robot" and parts[n + 2] in BATCHES:
            return tuple(number(p) for p in [parts[n + 1], *parts[n + 3 :]])
    return ()


MAX_PUBLISHERS = 4096  # publishers an outbox keeps declared (the oldest goes first)


class Heard:
    """One subscription of a mailbox: on its process's session, and on the bypass once there is one."""

    def __init__(self, mailbox: Mailbox, key: str, callback: Callable, subs: list[zenoh.Subscriber]):
        self._mailbox, self.key, self._callback, self._subs = mailbox, key, callback, subs

    def also(self, session: zenoh.Session) -> None:
        """Hear the key through ``session`` too (every origin: its puts come from the process's other session)."""
        self._subs.append(session.declare_subscriber(self.key, on_zenoh_thread(self._callback)))

    def undeclare(self) -> None:
        self._mailbox.forget(self)
        for sub in self._subs:
            sub.undeclare()
        self._subs.clear()


class Outbox:
    """A session's publishers, one per key, declared on first use: reliable, blocking, unbatched."""

    def __init__(self, session: zenoh.Session):
        self.session = session
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._sent = 0  # sourced puts so far (their sequence numbers)
        self._keep = MAX_PUBLISHERS
        self._bypass: zenoh.Session | None = None  # puts also go the router's way (Mailbox.bypass)

    def bypass(self, session: zenoh.Session) -> None:
        """Put every payload through ``session`` too, from now on (see :meth:`Mailbox.bypass`)."""
        self._bypass = session

    def put(self, key: str, payload: bytes, sourced: bool = False) -> None:
        """Put ``payload`` on ``key``; ``sourced``: name this session as its source (for overrides and stops,
        so that whoever obeys them can say who asked)."""
        publisher = self._publishers.get(key)
        if publisher is None:
            # BLOCK: lockstep must not lose a sample. Not express: zenoh sends at once on an idle link and batches
            # only what queues behind a busy one (50 robots: lockstep 17 → 21 ticks/s, real-time command age
            # p50 444 → 87 ms; 5 and 20 robots alike within the noise; docs/benchmarks.md).
            if len(self._publishers) >= self._keep:  # keys that vary (states: whichever robots made theirs): bounded
                self._publishers.pop(next(iter(self._publishers))).undeclare()
            publisher = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            self._publishers[key] = publisher
        if sourced:
            self._sent += 1
            publisher.put(payload, source_info=zenoh.SourceInfo(publisher.id, self._sent))
        else:
            publisher.put(payload)
        bypass = self._bypass
        if bypass is not None and not sourced:  # (a sourced put names this session: it goes the direct way only)
            try:
                bypass.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            except zenoh.ZError:  # the bypass closed (the process leaving): the direct put stands
                pass


class Batches:
    """Robots' payloads of one kind (``odom``, ``cmd``, ``state``) gathered while a burst of work lasts, put when it
    ends (:meth:`put`): each process's robots' in one batch (:data:`swarm.wire.BATCHES`) on the key that names them
    all, a robot alone on its own key (``robot/<i>/<kind>``; a ``state`` alone is a batch of one: its readers hear
    only batches)."""

    def __init__(self, out: Outbox, keys: Keys, kind: str):
        self.out, self.keys, self.kind = out, keys, kind
        self.batch = BATCH_OF[kind]
        self.pending: dict[int, bytes] = {}

    def add(self, robot: int, payload: bytes) -> None:
        """Robot ``robot``'s next payload; one it has pending goes out first (each is sent, none replaced)."""
        if robot in self.pending:
            self.put()
        self.pending[robot] = payload

    def put(self, groups: list[tuple[int, ...]] | None = None) -> list[int]:
        """Put what is pending: as one batch of all (``groups`` None: one process's robots), or one batch for each
        of ``groups`` whose robots are all pending (the world: a robot process each), the rest each alone. Returns
        the robots put."""
        pending, self.pending = self.pending, {}
        if not pending:
            return []
        if groups is None:
            groups = [tuple(sorted(pending))]
        alone = set(pending)
        for group in groups:
            if len(group) > 1 and alone.issuperset(group):
                payloads = [pending[r] for r in group]
                self.out.put(self.keys.batch(self.batch, list(group)), wire.batch(self.batch, payloads))
                alone.difference_update(group)
        for robot in sorted(alone):
            payload = pending[robot]
            if self.kind == "state":
                self.out.put(self.keys.batch(self.batch, [robot]), wire.batch(self.batch, [payload]))
            else:
                self.out.put(self.keys.robot(robot, self.kind), payload)
        return sorted(pending)


RECHECK = 2.0  # s between two looks at which tokens are up (Presence)


class Presence:
    """Who holds a liveliness token in a swarm now, and who lost theirs: a liveliness subscriber's view.

    A token drops within milliseconds when its process dies, and after the lease
    when it hangs or its link is cut (see ``ZenohOptions.lease``). What follows from
    the tokens — whom a run waits for, the team of a degrading run — is the pure
    :class:`swarm.nodes.team.Liveliness` it feeds; this class only adds the
    subscription, a lock (zenoh calls back on its own threads) and the list of losses.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        keep: int = 50,
        roles: tuple[str, ...] = (),
        on_change: Callable[[str, str, bool], None] | None = None,
        recheck: float = RECHECK,
        witness: ZenohOptions | None = None,
        on_split: Callable[[zenoh.Session], None] | None = None,
    ):
        self._prefix = keys.alive("", "")[:-1]  # "<ns>/alive/"
        self._on_split = on_split  # told once of the witness's session when a token is up only through it
        self._witness = witness  # where to open a second look, when a token is lost (see _recheck)
        self._witness_session: zenoh.Session | None = None
        self._every = recheck
        self._lock = threading.Lock()
        self.view = Liveliness()
        self.lost: list[dict] = []
        self._keep = keep
        self._on_change = on_change  # told of every token that appears or drops, in order, under our lock: quick
        self._roles = frozenset(roles)  # just these roles, or all
        # One subscription, on a Python thread of its own (zenoh-python's default), not on zenoh's threads: a token's
        # drop (its link's lease run out) and its return (over another link) come on two of zenoh's threads, and the
        # one that took the GIL first went first — a coordinator stopped past the lease saw the world come back,
        # then go, for good. zenoh's own order is the order they are queued in here.
        self._sub = session.liveliness().declare_subscriber(f"{self._prefix}**", self._on_sample, history=True)
        self._session = session
        threading.Thread(target=self._recheck, name="presence", daemon=True).start()

    def _parse(self, key: str) -> tuple[str, str] | None:
        """The role and id a token's key names, if it is of a role this view watches."""
        role, _, ident = key[len(self._prefix) :].partition("/")
        return None if self._roles and role not in self._roles else (role, ident)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        token = self._parse(str(sample.key_expr))
        if token is not None:
            self._change(*token, sample.kind == zenoh.SampleKind.PUT)

    def _change(self, role: str, ident: str, up: bool) -> None:
        with self._lock:
            self.view.alive(role, ident, up)
            if not up:
                self.lost.append({"role": role, "id": ident, "at": time.time()})
                del self.lost[: -self._keep]
            if self._on_change is not None:
                self._on_change(role, ident, up)  # (a mailbox's queue) in the order of the view's changes

    def _recheck(self) -> None:
        """Every ``recheck`` s (:data:`RECHECK`), ask which tokens are up and correct the view where it has said
        otherwise twice running. A token dropped over one link and back over another can be heard in the wrong
        order: a robot once believed the coordinator gone after it came back, and never commanded again (lockstep:
        'no command for tick 32 from robot(s) [3]'). Two looks in a row, so a drop or a return on its way is not
        undone.

        While a token is lost, the look is also the witness's (a client session on the swarm's router): a token
        either sees is up. A peer link dropped while a process was stopped past the lease is not always dialled
        again (zenoh's gossip offers the pair to each other once), and the router, believing the pair linked, did
        not pass the token on either: the world waited for ever on a robot whose commands it kept receiving through
        the router (issue 28; a liveliness get on the world's own session agreed with its view)."""
        odd: set[tuple[str, str, bool]] = set()
        odd_split: set[tuple[str, str]] = set()
        while True:
            time.sleep(self._every)
            try:
                present = self._look(self._session)
            except zenoh.ZError:  # the session is closed: the process is leaving
                if self._witness_session is not None:
                    self._witness_session.close()
                return
            with self._lock:
                believed = {token for token, up in self.view.tokens.items() if up}
                lost = not all(self.view.tokens.values())
            split: set[tuple[str, str]] = set()
            if lost or self._witness_session is not None:
                # Once asked, always: a token the witness brought back is missing from the own look for good, and
                # without the witness's word the next looks took it down again, and so on (a lockstep run paused
                # at every other correction: four CPU hogs, the world stopped 5 s).
                witnessed = self._witnessed()
                split = witnessed - present
                present |= witnessed
            self._split(split, odd_split)
            odd_split = split
            now = {(*t, True) for t in present - believed} | {(*t, False) for t in believed - present}
            for role, ident, up in sorted(now & odd):
                log_line = f"liveliness: {role} {ident} is {'up' if up else 'down'}, not as last heard: corrected"
                print(log_line, file=sys.stderr, flush=True)
                self._change(role, ident, up)
            odd = now

    def _split(self, split: set[tuple[str, str]], before: set[tuple[str, str]]) -> None:
        """Tokens only the witness has seen, two looks running: their holders' peer links to this process are gone
        and not dialled again, and the router, believing the pair linked, passes their messages on no more than
        their tokens (a coordinator stopped past the lease in real time then heard the world's environment never
        again, while the world ran both episodes to their end). Tell ``on_split`` once: the process's messages go
        the router's way too from then on."""
        both = split & before
        if not both or self._on_split is None or self._witness_session is None:
            return
        on_split, self._on_split = self._on_split, None
        names = ", ".join(f"{role} {ident}" for role, ident in sorted(both))
        line = f"zenoh: {names} reachable only through the router: messages now pass it too"
        print(line, file=sys.stderr, flush=True)
        on_split(self._witness_session)

    def _look(self, session: zenoh.Session) -> set[tuple[str, str]]:
        """The tokens up now (of the roles this view watches), as ``session`` is told of them."""
        replies = session.liveliness().get(f"{self._prefix}**", timeout=self._every / 2)
        return {t for r in replies if r.ok is not None and (t := self._parse(str(r.ok.key_expr)))}

    def _witnessed(self) -> set[tuple[str, str]]:
        """The tokens up as the witness sees them: its session opened at the first need and kept; nothing without a
        witness, or while it cannot be reached (the router stopped: the view's own look stands)."""
        if self._witness is None:
            return set()
        try:
            if self._witness_session is None:
                conf = self._witness.config()
                conf.insert_json5("listen/endpoints", "[]")  # none a config file names: the process's own session has
                self._witness_session = zenoh.open(conf)
            return self._look(self._witness_session)
        except (zenoh.ZError, SwarmError):
            return set()

    def ids(self, role: str) -> list[str]:
        """The ids of ``role`` whose tokens are up, in natural order."""
        with self._lock:
            return self.view.ids(role)

    def up(self, role: str, ident: str) -> bool:
        """Whether ``role``/``ident`` holds its token now (one dictionary read: cheap enough for every message)."""
        return self.view.up(role, ident)

    def missing(self, robots: int, peer: str, degrade: bool = False) -> list[str]:
        """Whom a run waits for (:meth:`swarm.nodes.team.Liveliness.missing`)."""
        with self._lock:
            return self.view.missing(robots, peer, degrade)

    def enlist(self, robots: int) -> None:
        with self._lock:
            self.view.enlist(robots)

    def answered(self, robot: int) -> None:
        with self._lock:
            self.view.answered(robot)

    def team(self) -> np.ndarray:
        with self._lock:
            return self.view.team()

    def losses(self) -> list[dict]:
        with self._lock:
            return list(self.lost)


def alive_ids(session: zenoh.Session, keys: Keys, role: str, timeout: float = 1.0) -> set[str]:
    """The ids of role ``role`` whose liveliness tokens are up now."""
    prefix = keys.alive(role, "")
    found = set()
    for reply in session.liveliness().get(keys.alive(role, "*"), timeout=timeout):
        if reply.ok is not None:
            found.add(str(reply.ok.key_expr)[len(prefix) :])
    return found


def wait_alive(
    session: zenoh.Session, keys: Keys, role: str, ids: set[str], timeout: float, stop: Callable[[], bool] | None = None
) -> None:
    """Wait until every id of ``role`` holds its token; raise :class:`SwarmError` naming who is missing."""
    deadline = time.monotonic() + timeout
    while True:
        missing = set(ids) - alive_ids(session, keys, role)
        if not missing:
            return
        if time.monotonic() > deadline or (stop is not None and stop()):
            raise SwarmError(f"no {role} {', '.join(sorted(missing, key=natural))} appeared within {timeout:g} s")
        time.sleep(0.05)


def query_one(
    session: zenoh.Session, key: str, timeout: float, what: str, stop: Callable[[], bool] | None = None
) -> bytes:
    """The payload of the one answer to a query on ``key``, asking again until ``timeout``. Answers that differ
    from sessions that differ (zenoh names each reply's session) are refused, not raced: another swarm in the same
    namespace, or a stranger answering in the ``what``'s place (raises :class:`SwarmError` naming both)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not (stop is not None and stop()):
        answers: dict[str, bytes] = {}
        # Every queryable's answer, unconsolidated: zenoh's default keeps one answer a key (the latest timestamp's),
        # which is how a stranger's answer won the race.
        replies = session.get(
            key, target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE, timeout=1.0
        )
        for reply in replies:
            if reply.ok is not None:
                replier = "unknown" if reply.replier_id is None else str(reply.replier_id.zid)
                answers.setdefault(replier, reply.ok.payload.to_bytes())
        if len(set(answers.values())) > 1:
            raise SwarmError(
                f"{len(answers)} sessions answer as the {what} on {key} ({', '.join(sorted(answers))}), and their "
                "answers differ: another swarm uses this namespace, or someone answers in its place; not joining"
            )
        if answers:
            return next(iter(answers.values()))
        time.sleep(0.05)
    raise SwarmError(f"no {what} answered on {key} within {timeout:g} s")
