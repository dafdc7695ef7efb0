"""``swarm bridge gcs``: :class:`swarm.nodes.gcs.GroundStationNode` on a MAVLink link and Zenoh.

The node decides everything (see its module): every emulated robot a MAVLink
vehicle of its own, ground-station commands as the robot's override. This shell
opens the link (signed with a key: every message it sends is signed, and every
message it takes must be, but HEARTBEAT and RADIO_STATUS), gives robot ``i`` its
own encoder (system ``sysid_base + i``, its own sequence), feeds the node the
parsed messages, the world's environment, the robots' liveliness and the time,
sends and puts what it returns, and puts the bridge's status.
"""

from __future__ import annotations

import threading
import time

from pymavlink import mavutil

from swarm.bridge.link import open_link, receiving
from swarm.mavlink import Origin
from swarm.net.process import Participant
from swarm.net.session import Received
from swarm.nodes.effects import Carrier, Effect, Put, Send, carry
from swarm.nodes.gcs import GroundStationNode
from swarm.run import RunSpec

__all__ = ["GroundStationBridge"]

mav = mavutil.mavlink
STATUS_PERIOD = 0.5  # s
LOOP_PERIOD = 0.01  # s: the send loop's step


class GroundStationBridge(Carrier):
    """The ground-station side of one swarm, on ``url``."""

    def __init__(
        self,
        participant: Participant,
        spec: RunSpec,
        url: str,
        sysid_base: int,
        origin: Origin,
        rate: float,
        signing_key: bytes | None = None,
    ):
        self.p = participant
        self.node = GroundStationNode(spec, participant.keys.namespace, sysid_base, origin, rate, time.monotonic())
        self.conn = open_link(url, sysid_base, 1, signing_key)
        self.encoders = [mav.MAVLink(self.conn, srcSystem=sysid_base + i, srcComponent=1) for i in range(self.node.n)]
        for enc in self.encoders:
            enc.signing = self.conn.mav.signing  # one key, one timestamp: every robot signs (or none does)
        self.lock = threading.Lock()  # the node and the encoders
        self.presence = participant.presence(roles=("agent",))
        participant.serve(self._on_env, self._on_alive)
        participant.mailbox.subscribe(participant.session, participant.keys.env, "env")
        participant.announce()

    def _on_alive(self, role: str, ident: str, up: bool) -> None:
        with self.lock:
            self.node.alive(role, ident, up)

    def _on_env(self, got: Received) -> None:
        with self.lock:
            self.node.env(got.msg)

    def handle(self, msg, now: float) -> None:
        """One message from a ground station (under the lock)."""
        self._do(self.node.handle(msg, now))

    def _do(self, effects: list[Effect]) -> None:
        carry(effects, self)

    def send(self, e: Send) -> None:
        self.encoders[e.robot].send(e.message)

    def put(self, e: Put) -> None:  # overrides, put with this session named: robots log who overrode them
        self.p.out.put(self.p.keys.of(e.topic, e.robot), e.payload, sourced=True)

    def run(self) -> None:
        receiver = receiving(self.conn, self.p.stop, self.lock, self.handle, "mavlink-receive", self.p.fail)
        next_status = 0.0
        try:
            while not self.p.stop.wait(LOOP_PERIOD):
                now = time.monotonic()
                with self.lock:
                    self._do(self.node.tend(now))
                    if now >= next_status:
                        next_status = now + STATUS_PERIOD
                        self.p.out.put(self.p.keys.bridge_status("gcs"), self.node.status())
        finally:
            receiver.join(timeout=1.0)
            self.conn.close()
        self.p.raise_failure()
