"""``swarm status``: the live view of a running swarm, from any machine that can reach it.

It joins the swarm's Zenoh network as one more participant that only listens:
it asks the coordinator for the run (to know the arena, the behaviors and the
team), then follows the coordinator's status and the world's environment.
"""

from __future__ import annotations

import json
import sys
import threading
import time
import uuid

from swarm.errors import SwarmError
from swarm.health import HEALTH_WINDOW
from swarm.launcher.mains import fetch_run
from swarm.launcher.up import Watch
from swarm.launcher.view import Reporter
from swarm.net.process import Participant, supervise
from swarm.net.session import Keys, Presence, ZenohOptions

DEFAULT_LEASE = 10.0  # s: zenoh's own lease, when --lease does not set one


class Gone:
    """Whether the swarm a watcher follows has stopped: its coordinator's liveliness token, seen up, is down (at
    once when the process ends or its router goes, within the lease when it hangs), or no status has come for
    ``silence`` s."""

    def __init__(self, presence: Presence, silence: float):
        self.presence, self.silence = presence, silence
        self.seen_up = False
        self.status: dict | None = None
        self.heard = time.monotonic()

    def __call__(self, status: dict | None, now: float) -> bool:
        if status is not self.status:
            self.status, self.heard = status, now
        up = self.presence.up("coordinator", "0")
        self.seen_up |= up
        return (self.seen_up and not up) or now - self.heard > self.silence


def attach(options: ZenohOptions, wait: float, once: bool, json_out: bool) -> None:
    """Show the swarm until it is done, it stops or Ctrl-C; ``once``: print one snapshot and return."""
    stop = threading.Event()
    supervise(stop)
    keys = Keys(options.namespace)
    with options.open(wait) as session:
        spec = fetch_run(session, keys, wait, stop)
        model = spec.model()
        watcher = Participant(session, keys, model.n, "watcher", uuid.uuid4().hex[:8], threading.Event())
        watch = Watch(watcher, None, env=True)
        gone = Gone(
            Presence(session, keys, roles=("coordinator",), witness=options.witness()), options.lease or DEFAULT_LEASE
        )
        reporter = Reporter(model, live=sys.stdout.isatty() and not once and not json_out, quiet=json_out)
        stopped = False
        reporter.say(f"watching swarm '{options.namespace}' ({model.mission.name}, {model.n} robots): Ctrl-C to leave")
        deadline = time.monotonic() + wait
        try:
            while not stop.is_set():
                watch.pump(0.1)
                if once:
                    now = time.monotonic()
                    if watch.env is not None:
                        reporter.health.update(watch.env, now)
                    # the late share is measured over a window of ticks, as the live view's (a paused world: none)
                    if watch.status is not None and reporter.health.watched(now) >= HEALTH_WINDOW:
                        break
                    if time.monotonic() > deadline:
                        raise SwarmError(f"no status from the swarm '{options.namespace}' within {wait:g} s")
                    continue
                reporter.tick(watch)
                if watch.status is not None and watch.status["done"]:
                    break
                if gone(watch.status, time.monotonic()):
                    stopped = True
                    break
        finally:
            reporter.close()
        if stopped:
            reporter.say(f"the swarm '{options.namespace}' stopped")
        if once:
            snapshot = snapshot_of(watch, model, reporter.health.figures())
            if json_out:
                sys.stdout.write(json.dumps(snapshot) + "\n")
            else:
                size = reporter.out.size
                # A snapshot on a terminal fills it; piped, it is drawn at the full view's size.
                shown = (size.width, size.height) if reporter.out.is_terminal else (max(size.width, 120), 40)
                reporter.out.print(reporter.render(watch.status, watch.env, watch.alive(), shown))


def snapshot_of(watch: Watch, model, health: dict) -> dict:
    """The swarm now, as one JSON object; ``health``: the run's health figures (:mod:`swarm.health`)."""
    status, env = watch.status, watch.env
    assert status is not None and env is not None, "a snapshot needs the status and an environment"
    return {
        "mission": model.mission.name,
        "robots": model.n,
        "tick": env["tick"],
        "episode": env["episode"],
        "step": env["step"],
        "behavior": status["behavior"],
        "epoch": status["epoch"],
        "theta": status["theta"],
        "energy": status["energy"],
        "episodes_done": len(status["episodes"]),
        "alive": sorted(i for i, up in watch.alive().items() if up),
        "rejected": status["rejected"],
        "poses": env["poses"],
        "health": health,
    }
