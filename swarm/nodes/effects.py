"""What a node asks its shell to do: each a small value, carried out in the order returned."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Put:
    """Put ``payload`` on robot ``robot``'s ``topic`` key (``robot/<robot>/<topic>``), or with ``robot`` None on the
    swarm's own ``topic`` key (``env``, ``behavior``, ``params``, ``status``)."""

    topic: str
    robot: int | None
    payload: bytes


@dataclass(frozen=True)
class Follow:
    """Start hearing robot ``robot``'s states."""

    robot: int


@dataclass(frozen=True)
class Unfollow:
    """Stop hearing robot ``robot``'s states."""

    robot: int


@dataclass(frozen=True)
class Ask:
    """Query for ``what`` (``state`` or ``cmd`` of robot ``robot``, or with ``robot`` None the running ``behavior``
    or the world's last environments, ``env``); the answers come back as messages of that kind. A robot's state is
    answered by the robot, its command and the environments by the world, the behavior by the coordinator."""

    what: str
    robot: int | None


@dataclass(frozen=True)
class Log:
    """A line for the process's log."""

    line: str


@dataclass(frozen=True)
class Save:
    """A learning run finished its ``episodes``-th episode: checkpoint the learner."""

    episodes: int


@dataclass(frozen=True)
class Send:
    """A MAVLink message (a pymavlink message object) to send as robot ``robot``'s system."""

    robot: int
    message: object


Effect = Put | Follow | Unfollow | Ask | Log | Save | Send
