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
import msgspec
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
from swarm.coordination import network_energy
from swarm.engine import EpisodeResult, Trace
from swarm.model import Model, edges
from swarm.wire import number

FRAME = "arena"  # the arena's frame: x east, y north, metres, as the emulator's
DEFAULT_PORT = 8765  # the Foxglove app's default for a WebSocket connection
RAW = ("env", "status")  # the swarm's messages kept as they came, for swarm replay
JSON = msgspec.json.Encoder()  # the JSON topics' encoder (NaN as null, which JSON allows; faster than json's)
GOAL_MARK = 0.05  # m: the smallest goal drawn (a goal with no radius still shows)
OBJECT_SIZE = 0.1  # m: the target's sphere, the box's cube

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
RADIUS = Color(r=0.85, g=0.25, b=0.20, a=0.2)
TEXT = Color(r=1.0, g=1.0, b=1.0, a=1.0)
UP = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` as (host, port); the host defaults to loopback. Raises ValueError with the reason."""
    host, _, port = text.rpartition(":")
    value = number(port)
    if value is None or not 0 < value < 65536:
        raise ValueError(f"expected [HOST:]PORT with PORT 1..65535, got {text!r}")
    return host or "127.0.0.1", value


def stamp(tick: int, dt: float) -> int:
    """The run's time at ``tick``, in ns (what every message is logged at)."""
    return int(round(tick * dt * 1e9))


def _timestamp(ns: int) -> Timestamp:
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _heading(psi: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(psi / 2.0), w=math.cos(psi / 2.0))


def graph_edges(behavior: dict) -> list[tuple[int, int]]:
    """The running behavior's edges from its ``behavior`` message (:func:`swarm.model.edges`)."""
    return edges(
        np.array(behavior["adjacency"]),
        np.array(behavior["prev"]),
        np.array(behavior["next"]),
        behavior["members"],
        bool(behavior["cyclic"]),
    )


class FoxgloveSink:
    """The swarm's messages as Foxglove topics, to a live server on ``address`` and/or an MCAP file ``mcap``."""

    def __init__(self, model: Model, address: tuple[str, int] | None = None, mcap: Path | None = None):
        self.model, self.dt = model, model.dt
        self.context = foxglove.Context()
        self.writer = foxglove.open_mcap(mcap, context=self.context) if mcap is not None else None
        ctx, n = self.context, model.n
        self.scene = SceneUpdateChannel("/arena", context=ctx)
        self.poses = [PoseInFrameChannel(f"/robot/{i}/pose", context=ctx) for i in range(n)]
        self.commands = [_json_channel(f"/robot/{i}/command", "swarm.Command", COMMAND_SCHEMA, ctx) for i in range(n)]
        self.behavior_topic = _json_channel("/swarm/behavior", "swarm.Behavior", BEHAVIOR_SCHEMA, ctx)
        self.switches = LogChannel("/swarm/switches", context=ctx)
        self.raw = {kind: _json_channel(f"/swarm/{kind}", f"swarm.{kind}", {"type": "object"}, ctx) for kind in RAW}
        # The server after every channel: a client that connects sees them all in its first advertisement, not some
        # then the rest (a client that stopped at the scene's missed those made after it).
        self.server = None
        if address is not None:
            self.server = foxglove.start_server(name="swarm", host=address[0], port=address[1], context=ctx)
        if self.writer is not None:  # what swarm replay needs to draw the live view again
            own = [[kind, str(path)] for kind, path in config.users_files(model.table)]
            self.writer.write_metadata("swarm", {"config": json.dumps(model.table), "files": json.dumps(own)})
        self.edges: list[tuple[int, int]] = []
        goal, radius = model.mission.goal, max(model.mission.goal_radius, GOAL_MARK)
        self.goal = [] if goal is None else [_disc(goal.real, goal.imag, 0.001, 2 * radius, GOAL)]  # it never moves
        self._switched = -1  # the last switch logged (its tick)
        self._status_tick = -1

    @property
    def port(self) -> int | None:
        """The live server's port (the one asked for, or the one given for port 0)."""
        return None if self.server is None else int(self.server.port)

    # --- the swarm's messages as they come (the live run's Watch) ------------------------

    def behavior(self, msg: dict) -> None:
        self.graph(graph_edges(msg))

    def env(self, msg: dict) -> None:
        self.raw["env"].log(JSON.encode(msg), log_time=stamp(msg["tick"], self.dt))
        self.arena(msg["tick"], msg["poses"], complex(*msg["point"]))

    def cmd(self, msg: dict) -> None:
        self.command(msg["tick"], msg["robot"], msg["linear"], msg["angular"], msg["share"])

    def status(self, msg: dict) -> None:
        if msg["tick"] == self._status_tick:
            return
        self._status_tick = msg["tick"]
        self.raw["status"].log(JSON.encode(msg), log_time=stamp(msg["tick"], self.dt))
        behavior = (msg["behavior"], msg["theta"], complex(*msg["phi"]), msg["threshold"])
        self.running(msg["tick"], msg["episode"], *behavior, msg["energy"])
        for switch in msg["switches"]:
            self.switch(switch["tick"], switch["episode"], switch["behavior"], switch["theta"], switch["state"])

    # --- what the topics show, from whatever ran (a live run, an episode of the engine) ---------

    def graph(self, pairs: list[tuple[int, int]]) -> None:
        """The running behavior's edges, drawn on the arena from now on."""
        self.edges = pairs

    def arena(self, tick: int, poses: list[list[float]], point: complex) -> None:
        """Every robot's pose (x, y, ψ) and the target or box at ``tick``: the scene and the poses."""
        ns = stamp(tick, self.dt)
        headings = [_heading(psi) for _x, _y, psi in poses]
        for i, (x, y, _psi) in enumerate(poses):
            pose = Pose(position=Vector3(x=x, y=y, z=0.0), orientation=headings[i])
            self.poses[i].log(PoseInFrame(timestamp=_timestamp(ns), frame_id=FRAME, pose=pose), log_time=ns)
        self.scene.log(SceneUpdate(entities=self._entities(poses, headings, point, ns)), log_time=ns)

    def command(self, tick: int, robot: int, linear: float, angular: float, share: float) -> None:
        """Robot ``robot``'s command for ``tick`` and its share of the behavior's energy."""
        command = {"tick": tick, "linear": linear, "angular": angular, "share": share}
        self.commands[robot].log(JSON.encode(command), log_time=stamp(tick, self.dt))

    def running(
        self, tick: int, episode: int, behavior: str, theta: float, phi: complex, threshold: float, energy: float
    ) -> None:
        """The behavior running at ``tick``, its parameters, the network's energy and its ε."""
        self.behavior_topic.log(
            JSON.encode(
                {
                    "tick": tick,
                    "episode": episode,
                    "behavior": behavior,
                    "theta": theta,
                    "phi": {"x": phi.real, "y": phi.imag},
                    "energy": energy,
                    "threshold": threshold,
                }
            ),
            log_time=stamp(tick, self.dt),
        )

    def switch(self, tick: int, episode: int, behavior: str, theta: float, state: int) -> None:
        """A switch to ``behavior`` at ``tick`` in ``state``, logged once however often it is told."""
        if tick <= self._switched:
            return
        self._switched = tick
        at = stamp(tick, self.dt)
        line = f"episode {episode}: {behavior} (θ {theta:.3f} m) in state {state}"
        log = Log(timestamp=_timestamp(at), level=LogLevel.Info, message=line, name="coordinator")
        self.switches.log(log, log_time=at)

    def _entities(
        self, poses: list[list[float]], headings: list[Quaternion], point: complex, ns: int
    ) -> list[SceneEntity]:
        robot, mission = self.model.robot, self.model.mission
        when, d = _timestamp(ns), robot.diameter
        discs, arrows, texts = [], [], []
        for i, (x, y, _psi) in enumerate(poses):
            discs.append(_disc(x, y, 0.01, d, ROBOT, height=0.02))
            arrows.append(
                ArrowPrimitive(
                    pose=Pose(position=Vector3(x=x, y=y, z=0.03), orientation=headings[i]),
                    shaft_length=0.6 * d,
                    shaft_diameter=0.15 * d,
                    head_length=0.4 * d,
                    head_diameter=0.4 * d,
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
        lines = [LinePrimitive(type=LinePrimitiveLineType.LineList, thickness=0.01, points=points, color=EDGE)]
        graph = SceneEntity(timestamp=when, frame_id=FRAME, id="graph", lines=lines if points else [])
        where = Pose(position=Vector3(x=point.real, y=point.imag, z=0.05), orientation=UP)
        size = Vector3(x=OBJECT_SIZE, y=OBJECT_SIZE, z=OBJECT_SIZE)
        shape: dict[str, Any] = (
            {"cubes": [CubePrimitive(pose=where, size=size, color=OBJECT)]}
            if mission.shape == "square"
            else {"spheres": [SpherePrimitive(pose=where, size=size, color=OBJECT)]}
        )
        if mission.object_radius > 0:  # a flat translucent disc: one primitive where a ring takes dozens of points
            shape["cylinders"] = [_disc(point.real, point.imag, 0.004, 2 * mission.object_radius, RADIUS)]
        thing = SceneEntity(timestamp=when, frame_id=FRAME, id=mission.observed or "object", **shape)
        entities = [team, graph, thing]
        if self.goal:
            entities.append(SceneEntity(timestamp=when, frame_id=FRAME, id="goal", cylinders=self.goal))
        return entities

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        if self.server is not None:
            self.server.stop()


def _disc(x: float, y: float, z: float, diameter: float, color: Color, height: float = 0.002) -> CylinderPrimitive:
    """A flat disc of ``diameter`` centred on (x, y) at height z."""
    return CylinderPrimitive(
        pose=Pose(position=Vector3(x=x, y=y, z=z), orientation=UP),
        size=Vector3(x=diameter, y=diameter, z=height),
        bottom_scale=1.0,
        top_scale=1.0,
        color=color,
    )


def _json_channel(topic: str, name: str, schema: dict, context: foxglove.Context) -> foxglove.Channel:
    return foxglove.Channel(
        topic,
        message_encoding="json",
        schema=foxglove.Schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode()),
        context=context,
    )


def record_episode(model: Model, result: EpisodeResult, trace: Trace, path: Path, policy: str) -> None:
    """One episode of the engine (``swarm eval --record``) written to ``path`` as ``swarm up --record`` writes a
    live run: the same sink and topics, every step's scene, poses, commands and running behavior, a log line per
    switch (no ``/swarm/env`` or ``/swarm/status``: the engine sends no messages). Its ``episode`` metadata names
    the policy and the episode."""
    lib = model.library
    sink = FoxgloveSink(model, mcap=path)
    try:
        assert sink.writer is not None
        sink.writer.write_metadata(
            "episode",
            {
                "policy": policy,
                "episode": str(result.index),
                "return": repr(result.ret),
                "reached": str(result.reached),
            },
        )
        graphs, intervals = list(trace.graphs), list(result.intervals)
        for t in range(result.steps + 1):
            while graphs and graphs[0][0] <= t:
                sink.graph(graphs.pop(0)[1])
            while len(intervals) > 1 and intervals[1].start <= t:
                intervals.pop(0)
            now = intervals[0]
            m = now.behavior
            if now.start == t:
                sink.switch(t, result.index, lib.names[m], trace.theta[t], now.state)
            if t < len(trace.linear):  # the last step has no command: the episode ended at it
                shares = trace.shares[t]
                for i in range(model.n):
                    sink.command(t, i, float(trace.linear[t][i]), float(trace.angular[t][i]), float(shares[i]))
                energy = float(network_energy(shares[None])[0])
                threshold = float(lib.energy_threshold[m])
                sink.running(t, result.index, lib.names[m], trace.theta[t], trace.phi[t], threshold, energy)
            sink.arena(t, trace.poses[t].tolist(), trace.points[t])
    finally:
        sink.close()
