"""``swarm replay``: a recording (``swarm up --record FILE.mcap``) played back in the live view, and to the Foxglove
app if asked, at the run's own pace times ``--speed``.

The recording holds the swarm's own ``env`` and ``status`` messages as they came (``/swarm/env``,
``/swarm/status``) and the run's configuration (its ``swarm`` metadata), so the live view is drawn from exactly
what it drew from while the run was live; every channel is served again to Foxglove as it was recorded.
"""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from swarm import config
from swarm.errors import SwarmError
from swarm.launcher.user_code import use_file
from swarm.model import Model


class Replayed:
    """What the live view reads of a swarm (as :class:`swarm.launcher.up.Watch`), from a recording."""

    def __init__(self, robots: int):
        self.status: dict | None = None
        self.env: dict | None = None
        self.robots = robots

    def alive(self) -> dict[int, bool]:
        up = set(self.status["alive"].get("robots", [])) if self.status is not None else set()
        return {i: i in up for i in range(self.robots)}


def recorded_model(summary_metadata: dict[str, str], where: Path) -> Model:
    """The model of the run a recording's ``swarm`` metadata describes."""
    try:
        table = json.loads(summary_metadata["config"])
        name = table["mission"]["kind"]
        own = json.loads(summary_metadata.get("files", "[]"))  # users' files: the mission's, the behaviors'
        own = [(str(kind), str(ref)) for kind, ref in own]
        if summary_metadata.get("mission_file"):  # a recording made before the behaviors' files
            own.append(("mission", summary_metadata["mission_file"]))
    except (KeyError, TypeError, ValueError):
        raise SwarmError(f"{where}: not a swarm recording (no run configuration in it)") from None
    for kind, ref in own:
        use_file(kind, ref)
    return Model.from_config(config.validate(config.merge(config.defaults(name), table, f"recording {where}")))


def replay(
    path: Path,
    speed: float,
    address: tuple[str, int] | None,
    on_model: Callable[[Model], Callable[[Replayed], None]],
    on_served: Callable[[int], None] | None = None,
) -> int:
    """Play ``path`` back: ``on_model(model)`` gives what to call with the replayed watch at each message (the
    live view's tick); with ``address``, every channel is served to Foxglove too. Returns the ticks replayed."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        handle = path.open("rb")
    except OSError as exc:
        raise SwarmError(f"cannot read recording {path}: {exc.strerror}") from None
    with handle:
        try:
            reader = make_reader(handle)
            metadata = {m.name: m.metadata for m in reader.iter_metadata()}
            if "episode" in metadata:  # swarm eval's: the engine sent no messages for the live view to draw
                raise SwarmError(
                    f"{path} is an episode of swarm eval, with no live view to replay: open it in Foxglove"
                )
            model = recorded_model(metadata.get("swarm", {}), path)
            summary = reader.get_summary()
            recorded = [] if summary is None else [(summary.schemas[c.schema_id], c) for c in summary.channels.values()]
            tick = on_model(model)
            messages = reader.iter_messages(log_time_order=True)
            return _play(messages, recorded, model, speed, address, tick, on_served)
        except (McapError, struct.error, EOFError) as exc:  # the reader's own, and what a short file raises
            if _json_lines(path):
                raise SwarmError(
                    f"{path} holds JSON lines (swarm up --record with a name not ending .mcap): swarm replay plays "
                    "MCAP recordings, which swarm up --record FILE.mcap makes"
                ) from None
            raise SwarmError(f"recording {path} is corrupt (not MCAP: {exc})") from None


def _json_lines(path: Path) -> bool:
    """Whether ``path``'s first line is a tick's environment message as JSON (what ``swarm up --record FILE.jsonl``
    writes)."""
    import json

    try:
        with path.open("rb") as handle:
            first = handle.readline(1 << 20)
        line = json.loads(first)
        return isinstance(line, dict) and "tick" in line and "step" in line
    except (OSError, ValueError):
        return False


def _play(
    messages: Iterator[Any],
    recorded: list[tuple[Any, Any]],
    model: Model,
    speed: float,
    address: tuple[str, int] | None,
    tick: Callable[[Replayed], None],
    on_served: Callable[[int], None] | None,
) -> int:
    import foxglove

    watch = Replayed(model.n)
    context = foxglove.Context()
    server = None
    channels: dict[int, Any] = {}  # every recorded channel, made before the server: its first advertisement has all
    if address is not None:
        for schema, channel in recorded:
            channels[channel.id] = foxglove.Channel(
                channel.topic,
                message_encoding=channel.message_encoding,
                schema=foxglove.Schema(name=schema.name, encoding=schema.encoding, data=schema.data),
                context=context,
            )
        server = foxglove.start_server(name="swarm replay", host=address[0], port=address[1], context=context)
        if on_served is not None:
            on_served(int(server.port))
    start, first, ticks = time.monotonic(), None, 0
    try:
        for _schema, channel, message in messages:
            first = message.log_time if first is None else first
            due = start + (message.log_time - first) / 1e9 / speed
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            if channel.id in channels:
                channels[channel.id].log(message.data, log_time=message.log_time)
            if channel.topic == "/swarm/env":
                watch.env = json.loads(message.data)
                ticks += 1
                tick(watch)
            elif channel.topic == "/swarm/status":
                watch.status = json.loads(message.data)
                tick(watch)
    finally:
        if server is not None:
            server.stop()
    return ticks
