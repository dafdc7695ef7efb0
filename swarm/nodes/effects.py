"""What a node asks its shell to do: each a small value, carried out in the order returned (:func:`carry`)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import assert_never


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


class Carrier:
    """How a shell (or the bus) carries out effects: one method a kind. A kind it was not made to carry comes from a
    node it does not serve: a bug, said at once (:class:`CannotCarry`) rather than dropped."""

    def put(self, e: Put) -> None:
        self.cannot(e)

    def follow(self, e: Follow) -> None:
        self.cannot(e)

    def unfollow(self, e: Unfollow) -> None:
        self.cannot(e)

    def ask(self, e: Ask) -> None:
        self.cannot(e)

    def log(self, e: Log) -> None:
        self.cannot(e)

    def save(self, e: Save) -> None:
        self.cannot(e)

    def send(self, e: Send) -> None:
        self.cannot(e)

    def cannot(self, e: Effect) -> None:
        raise CannotCarry(f"{type(self).__name__} cannot carry out {e!r}")


class CannotCarry(TypeError):
    """A node returned an effect its shell has no way to carry out."""


def carry(effects: Iterable[Effect], carrier: Carrier) -> None:
    """Carry out ``effects`` in the order returned: the one dispatch of every shell and of the bus."""
    for e in effects:
        match e:
            case Put():
                carrier.put(e)
            case Follow():
                carrier.follow(e)
            case Unfollow():
                carrier.unfollow(e)
            case Ask():
                carrier.ask(e)
            case Log():
                carrier.log(e)
            case Save():
                carrier.save(e)
            case Send():
                carrier.send(e)
            case _:
                assert_never(e)
