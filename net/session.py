"""Zenoh sessions from the command line's options, after zenoh-python's examples.

Multicast scouting is off unless asked for: local runs and tests connect by
explicit loopback endpoints, separate machines by explicit endpoints too. A
user's own zenoh config file (TLS, access control, ...) is passed through
untouched and the other options are applied on top of it.
"""

from __future__ import annotations

import json
import queue
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import zenoh

from swarm.errors import SwarmError
from swarm.wire import Context, Rejected, RejectCounter, decode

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
                raise SwarmError(f"zenoh config {self.config_file}: {str(exc).splitlines()[0]}") from None
        else:
            conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        return conf

    def open(self) -> zenoh.Session:
        """Open a session; use it as ``with options.open() as session:`` so it always closes."""
        return zenoh.open(self.config())


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on right now (for loopback endpoints)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


@dataclass(frozen=True)
class Keys:
    """Key expressions of one swarm, all under its namespace (see docs/protocol.md)."""

    namespace: str

    def robot(self, robot: int | str, topic: str) -> str:
        return f"{self.namespace}/robot/{robot}/{topic}"

    def all_robots(self, topic: str) -> str:
        return self.robot("*", topic)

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


@dataclass
class Inbox:
    """A subscriber whose samples wait in a queue, read with a bounded wait.

    Payloads are checked on the way out (:func:`swarm.wire.decode`); bad ones are
    dropped and counted in ``rejected``, so a bad message never reaches the caller.
    """

    kind: str
    context: Context
    rejected: RejectCounter = field(default_factory=RejectCounter)
    _queue: "queue.Queue[tuple[str, bytes]]" = field(default_factory=queue.Queue)

    def callback(self, sample: zenoh.Sample) -> None:
        self._queue.put((str(sample.key_expr), sample.payload.to_bytes()))

    def subscribe(self, session: zenoh.Session, key: str) -> zenoh.Subscriber:
        return session.declare_subscriber(key, self.callback)

    def get(self, timeout: float) -> tuple[str, dict] | None:
        """The next good message within ``timeout`` seconds, or None."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                key, payload = self._queue.get(timeout=max(deadline - time.monotonic(), 0.0))
            except queue.Empty:
                return None
            try:
                return key, decode(self.kind, payload, self.context)
            except Rejected as exc:
                self.rejected.add(exc.reason)  # dropped and counted; keep waiting for a good one

    def drain(self) -> Iterator[tuple[str, dict]]:
        """Every good message waiting now."""
        while True:
            item = self.get(0.0)
            if item is None:
                return
            yield item
