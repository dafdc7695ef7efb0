"""``swarm bridge vehicles``: :class:`swarm.nodes.vehicles.VehicleNode` on MAVLink links and Zenoh.

The node decides everything (see its module): real vehicles stand in for
emulated robots, their poses to the world, the robots' commands to them as
velocity setpoints. This shell opens one link per ``--vehicle I=ENDPOINT``
(signed with a key), speaks on each as the vehicle's onboard controller once its
heartbeat names the vehicle's system, feeds the node every parsed message, the
robots' commands and liveliness, and the time (:data:`SETPOINT_RATE` times a
second), sends and puts what it returns, and puts the bridge's status.
"""

from __future__ import annotations

import threading
import time
from functools import partial

from pymavlink import mavutil

from swarm.bridge.link import open_link, receiving
from swarm.net.process import Participant
from swarm.net.session import Received
from swarm.nodes.effects import Carrier, Effect, Put, Send, carry
from swarm.nodes.vehicles import AUTOPILOTS, SETPOINT_RATE, VehicleNode
from swarm.run import RunSpec

__all__ = ["AUTOPILOTS", "VehicleBridge"]

mav = mavutil.mavlink
STATUS_PERIOD = 0.5  # s


class VehicleBridge(Carrier):
    """The vehicles side of one swarm: robot ``I``'s vehicle on each ``endpoints[I]``."""

    def __init__(
        self,
        participant: Participant,
        spec: RunSpec,
        endpoints: dict[int, str],
        autopilot: str,
        signing_key: bytes | None = None,
    ):
        self.p = participant
        self.node = VehicleNode(spec, list(endpoints), autopilot, time.monotonic())
        self.links = {
            robot: open_link(url, 1, mav.MAV_COMP_ID_ONBOARD_COMPUTER, signing_key) for robot, url in endpoints.items()
        }
        self.lock = threading.Lock()  # the node and the links
        self.presence = participant.presence(roles=("agent",))
        box, keys = participant.mailbox, participant.keys
        participant.serve(self._on_cmd, self._on_alive)
        for robot in endpoints:
            box.subscribe(participant.session, keys.robot(robot, "cmd"), "cmd")
        # and every batch (one subscription, so none comes twice): its robots' commands are handled, the rest dropped
        box.subscribe(participant.session, keys.batches_of("cmds", "*")[0], "cmds")
        participant.announce()

    def _on_alive(self, role: str, ident: str, up: bool) -> None:
        with self.lock:
            self.node.alive(role, ident, up)

    def _on_cmd(self, got: Received) -> None:
        if got.msg["robot"] not in self.links:
            return  # a robot of a batch this bridge does not stand in for
        with self.lock:
            self._do(self.node.command(got.msg, got.at))

    def handle(self, robot: int, msg, now: float) -> None:
        """One message from robot ``robot``'s vehicle (under the lock)."""
        self._do(self.node.handle(robot, msg, now))

    def _do(self, effects: list[Effect]) -> None:
        carry(effects, self)

    def send(self, e: Send) -> None:
        encoder = self.links[e.robot].mav
        system = self.node.vehicles[e.robot].system
        if system:
            encoder.srcSystem = system  # an onboard controller shares its vehicle's id
        encoder.send(e.message)

    def put(self, e: Put) -> None:
        self.p.out.put(self.p.keys.of(e.topic, e.robot), e.payload)

    def run(self) -> None:
        threads = [
            receiving(conn, self.p.stop, self.lock, partial(self.handle, robot), f"vehicle-{robot}", self.p.fail)
            for robot, conn in self.links.items()
        ]
        next_status, period = 0.0, 1.0 / SETPOINT_RATE
        next_setpoint = time.monotonic()
        try:
            while not self.p.stop.is_set():
                next_setpoint += period
                self.p.stop.wait(max(next_setpoint - time.monotonic(), 0.0))
                now = time.monotonic()
                with self.lock:
                    self._do(self.node.tend(now))
                    if now >= next_status:
                        next_status = now + STATUS_PERIOD
                        self.p.out.put(self.p.keys.bridge_status("vehicles"), self.node.status(now))
        finally:
            for t in threads:
                t.join(timeout=1.0)
            for conn in self.links.values():
                conn.close()
        self.p.raise_failure()
