"""Foxglove: a running swarm as the Foxglove app shows robots, live (its WebSocket server, ``swarm up --foxglove``)
and recorded (an MCAP file, ``swarm up --record FILE.mcap``), from the messages the launcher hears.

One sink feeds both, through one Foxglove context, so a recording holds exactly what a live viewer sees
(docs/foxglove.md). Its topics, every message stamped with the run's time (tick × dt, so that a recording
replays at the emulator's pace):

- ``/arena`` (``foxglove.SceneUpdate``): the robots (a disc, a heading arrow, an id), the running behavior's
  graph, the target or box, the goal, the radius within which robots sense or touch it;
- ``/robot/<i>/pose`` (``foxglove.PoseInFrame``), ``/robot/<i>/command`` (JSON: ``linear``, ``angular``,
  ``share``): per robot, to plot;
- ``/swarm/behavior`` (JSON: ``behavior``, ``theta``, ``phi``, ``energy``, ``threshold``, ``episode``,
  ``state``), at each status; ``/swarm/switches`` (``foxglove.Log``), one line per switch;
- ``/swarm/env``, ``/swarm/status`` (JSON): the swarm's own messages as they came (docs/protocol.md), from which
  ``swarm replay`` draws the live view again; a recording's ``swarm`` metadata holds the run's configuration.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
from foxglove.channels import LogChannel, PoseInFrameChannel, SceneUpdateChannel
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    CylinderPrimitive,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from swarm import config
from swarm.model import Model, linked

FRAME = "arena"  # the arena's frame: x east, y north, metres, as the emulator's
DEFAULT_PORT = 8765  # the Foxglove app's default for a WebSocket connection
RAW = ("env", "status")  # the swarm's messages kept as they came, for swarm replay

COMMAND_SCHEMA = {
    "type": "object",
    "properties": {
        "tick": {"type": "integer"},
        "linear": {"type": "number", "description": "v, m/s"},
        "angular": {"type": "number", "description": "ω, rad/s"},
        "share": {"type": "number", "description": "the robot's share of the behavior's energy"},
    },
}
BEHAVIOR_SCHEMA = {
    "type": "object",
    "properties": {
        "tick": {"type": "integer"},
        "episode": {"type": "integer"},
        "behavior": {"type": "string"},
        "theta": {"type": "number", "description": "θ, m"},
        "phi": {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}}},
        "energy": {"type": "number", "description": "the network's energy"},
        "threshold": {"type": "number", "description": "its ε: the behavior converges below it"},
    },
}

ROBOT = Color(r=0.20, g=0.45, b=0.85, a=1.0)
EDGE = Color(r=0.55, g=0.55, b=0.55, a=0.9)
OBJECT = Color(r=0.85, g=0.25, b=0.20, a=1.0)
GOAL = Color(r=0.95, g=0.80, b=0.10, a=0.8)
RADIUS = Color(r=0.85, g=0.25, b=0.20, a=0.5)
TEXT = Color(r=1.0, g=1.0, b=1.0, a=1.0)
UP = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` as (host, port); the host defaults to loopback. Raises ValueError with the reason."""
    host, _, port = text.rpartition(":")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"expected [HOST:]PORT with PORT 1..65535, got {text!r}")
    return host or "127.0.0.1", int(port)


def stamp(tick: int, dt: float) -> int:
    """The run's time at ``tick``, in ns (what every message is logged at)."""
    return int(round(tick * dt * 1e9))


def _timestamp(ns: int) -> Timestamp:
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _heading(psi: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(psi / 2.0), w=math.cos(psi / 2.0))


def graph_edges(behavior: dict) -> list[tuple[int, int]]:
    """The running behavior's edges, each pair once, from its ``behavior`` message: who reads whom
    (:func:`swarm.model.linked`), as the robots do."""
    adjacency, prev, nxt = np.array(behavior["adjacency"]), np.array(behavior["prev"]), np.array(behavior["next"])
    pairs = {
        (min(i, int(j)), max(i, int(j)))
        for i in behavior["members"]
        for j in linked(adjacency, prev, nxt, i, bool(behavior["cyclic"]))
        if int(j) != i
    }
    return sorted(pairs)


class FoxgloveSink:
    """The swarm's messages as Foxglove topics, to a live server on ``address`` and/or an MCAP file ``mcap``."""

    def __init__(self, model: Model, address: tuple[str, int] | None = None, mcap: Path | None = None):
        self.model, self.dt = model, model.dt
        self.context = foxglove.Context()
        self.writer = foxglove.open_mcap(mcap, context=self.context) if mcap is not None else None
        self.server = None
        if address is not None:
            self.server = foxglove.start_server(name="swarm", host=address[0], port=address[1], context=self.context)
        ctx, n = self.context, model.n
        self.scene = SceneUpdateChannel("/arena", context=ctx)
        self.poses = [PoseInFrameChannel(f"/robot/{i}/pose", context=ctx) for i in range(n)]
        self.commands = [_json_channel(f"/robot/{i}/command", "swarm.Command", COMMAND_SCHEMA, ctx) for i in range(n)]
        self.behavior_topic = _json_channel("/swarm/behavior", "swarm.Behavior", BEHAVIOR_SCHEMA, ctx)
        self.switches = LogChannel("/swarm/switches", context=ctx)
        self.raw = {kind: _json_channel(f"/swarm/{kind}", f"swarm.{kind}", {"type": "object"}, ctx) for kind in RAW}
        if self.writer is not None:  # what swarm replay needs to draw the live view again
            source = config.mission_file(model.mission.name)
            self.writer.write_metadata(
                "swarm", {"config": json.dumps(model.table), "mission_file": "" if source is None else str(source)}
            )
        self.edges: list[tuple[int, int]] = []
        self._switched = -1  # the last switch logged (its tick)
        self._status_tick = -1

    @property
    def port(self) -> int | None:
        """The live server's port (the one asked for, or the one given for port 0)."""
        return None if self.server is None else int(self.server.port)

    def behavior(self, msg: dict) -> None:
        self.edges = graph_edges(msg)

    def env(self, msg: dict) -> None:
        ns = stamp(msg["tick"], self.dt)
        self.raw["env"].log(msg, log_time=ns)
        poses = msg["poses"]
        for i, (x, y, psi) in enumerate(poses):
            pose = Pose(position=Vector3(x=x, y=y, z=0.0), orientation=_heading(psi))
            self.poses[i].log(PoseInFrame(timestamp=_timestamp(ns), frame_id=FRAME, pose=pose), log_time=ns)
        self.scene.log(SceneUpdate(entities=self._entities(msg, ns)), log_time=ns)

    def cmd(self, msg: dict) -> None:
        command = {"tick": msg["tick"], "linear": msg["linear"], "angular": msg["angular"], "share": msg["share"]}
        self.commands[msg["robot"]].log(command, log_time=stamp(msg["tick"], self.dt))

    def status(self, msg: dict) -> None:
        if msg["tick"] == self._status_tick:
            return
        self._status_tick = msg["tick"]
        ns = stamp(msg["tick"], self.dt)
        self.raw["status"].log(msg, log_time=ns)
        phi = msg["phi"]
        self.behavior_topic.log(
            {
                "tick": msg["tick"],
                "episode": msg["episode"],
                "behavior": msg["behavior"],
                "theta": msg["theta"],
                "phi": {"x": phi[0], "y": phi[1]},
                "energy": msg["energy"],
                "threshold": msg["threshold"],
            },
            log_time=ns,
        )
        for switch in msg["switches"]:
            if switch["tick"] > self._switched:
                self._switched = switch["tick"]
                at = stamp(switch["tick"], self.dt)
                line = f"episode {switch['episode']}: {switch['behavior']} (θ {switch['theta']:.3f} m)"
                line += f" in state {switch['state']}"
                log = Log(timestamp=_timestamp(at), level=LogLevel.Info, message=line, name="coordinator")
                self.switches.log(log, log_time=at)

    def _entities(self, msg: dict, ns: int) -> list[SceneEntity]:
        robot, mission = self.model.robot, self.model.mission
        when = _timestamp(ns)
        poses = msg["poses"]
        discs, arrows, texts = [], [], []
        for i, (x, y, psi) in enumerate(poses):
            discs.append(
                CylinderPrimitive(
                    pose=Pose(position=Vector3(x=x, y=y, z=0.01), orientation=UP),
                    size=Vector3(x=robot.diameter, y=robot.diameter, z=0.02),
                    bottom_scale=1.0,
                    top_scale=1.0,
                    color=ROBOT,
                )
            )
            arrows.append(
                ArrowPrimitive(
                    pose=Pose(position=Vector3(x=x, y=y, z=0.03), orientation=_heading(psi)),
                    shaft_length=0.6 * robot.diameter,
                    shaft_diameter=0.15 * robot.diameter,
                    head_length=0.4 * robot.diameter,
                    head_diameter=0.4 * robot.diameter,
                    color=TEXT,
                )
            )
            texts.append(
                TextPrimitive(
                    pose=Pose(position=Vector3(x=x, y=y, z=0.08), orientation=UP),
                    billboard=True,
                    font_size=14.0,
                    scale_invariant=True,
                    color=TEXT,
                    text=str(i),
                )
            )
        team = SceneEntity(timestamp=when, frame_id=FRAME, id="robots", cylinders=discs, arrows=arrows, texts=texts)
        points = [Point3(x=poses[k][0], y=poses[k][1], z=0.02) for pair in self.edges for k in pair]
        graph = SceneEntity(
            timestamp=when,
            frame_id=FRAME,
            id="graph",
            lines=[LinePrimitive(type=LinePrimitiveLineType.LineList, thickness=0.01, points=points, color=EDGE)]
            if points
            else [],
        )
        x, y = msg["point"]
        where = Pose(position=Vector3(x=x, y=y, z=0.05), orientation=UP)
        size = Vector3(x=0.1, y=0.1, z=0.1)
        shape: dict[str, Any] = (
            {"cubes": [CubePrimitive(pose=where, size=size, color=OBJECT)]}
            if mission.observed == "box"
            else {"spheres": [SpherePrimitive(pose=where, size=size, color=OBJECT)]}
        )
        radius = mission.object_radius
        if radius > 0:
            ring = [
                Point3(x=x + radius * math.cos(a), y=y + radius * math.sin(a), z=0.005)
                for a in (2 * math.pi * k / 48 for k in range(48))
            ]
            shape["lines"] = [
                LinePrimitive(type=LinePrimitiveLineType.LineLoop, thickness=0.005, points=ring, color=RADIUS)
            ]
        thing = SceneEntity(timestamp=when, frame_id=FRAME, id=mission.observed or "object", **shape)
        entities = [team, graph, thing]
        if mission.goal is not None:
            tolerance = float(mission.mission.get("goal_tolerance", 0.1))
            entities.append(
                SceneEntity(
                    timestamp=when,
                    frame_id=FRAME,
                    id="goal",
                    cylinders=[
                        CylinderPrimitive(
                            pose=Pose(
                                position=Vector3(x=mission.goal.real, y=mission.goal.imag, z=0.001), orientation=UP
                            ),
                            size=Vector3(x=2 * tolerance, y=2 * tolerance, z=0.002),
                            bottom_scale=1.0,
                            top_scale=1.0,
                            color=GOAL,
                        )
                    ],
                )
            )
        return entities

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        if self.server is not None:
            self.server.stop()


def _json_channel(topic: str, name: str, schema: dict, context: foxglove.Context) -> foxglove.Channel:
    return foxglove.Channel(
        topic,
        message_encoding="json",
        schema=foxglove.Schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode()),
        context=context,
    )
