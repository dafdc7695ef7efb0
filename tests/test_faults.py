"""Faults (issue 4, second part): a robot process killed mid-episode is started again and rejoins.

In lockstep the world waits for the missing robot's command and asks again, the
coordinator sends the running behavior again, the neighbours query the robot's
state: the restarted robot picks the tick up where it was, and the episode is
still the engine's, tick for tick.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import msgpack

from conftest import SWARM, Children, assert_the_engines_episode, last_json, leftovers, namespace
from net.session import Keys, ZenohOptions, free_tcp_port


def robot_process(ns: str, robot: int) -> int:
    """The pid of the agent process hosting ``robot`` in swarm ``ns``."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = [a.decode() for a in (entry / "cmdline").read_bytes().split(b"\0")]
        except OSError:
            continue
        if ns in argv and "agent" in argv and "--ids" in argv and argv[argv.index("--ids") + 1] == str(robot):
            return int(entry.name)
    raise AssertionError(f"no process hosts robot {robot}")


def test_a_robot_killed_mid_episode_is_restarted_and_the_episode_is_the_engines(policies, tmp_path):
    ns, port = namespace(), free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    record = tmp_path / "ticks.jsonl"
    with Children() as children:
        up = children.start([*SWARM, "up", "--namespace", ns, "--mission", "box", "--policy", str(policies["box"]),
                             "--episodes", "1", "--clock", "lockstep", "--seed", "7", "--listen", endpoint,
                             "--record", str(record), "--json"])
        time.sleep(1.0)
        with ZenohOptions("client", (endpoint,)).open(wait=30) as session:
            mid = threading.Event()
            sub = session.declare_subscriber(
                Keys(ns).env, lambda s: msgpack.unpackb(s.payload.to_bytes())["tick"] >= 100 and mid.set())
            assert mid.wait(60), "the swarm never reached tick 100"
            os.kill(robot_process(ns, 2), signal.SIGKILL)
            sub.undeclare()
            out, err = up.communicate(timeout=120)
    assert up.returncode == 0, err
    summary = last_json(out)
    assert summary["episodes"] == 1 and summary["successes"] == 1 and summary["restarts"] == 1
    assert_the_engines_episode(record, policies["box"], 7)
    assert leftovers(ns) == []


def test_in_real_time_a_restarted_robot_rejoins_on_the_running_behavior(policies):
    """It asks the coordinator for the behavior it missed and commands again under the current epoch."""
    ns, port = namespace(), free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    keys = Keys(ns)
    with Children() as children:
        up = children.start([*SWARM, "up", "--namespace", ns, "--mission", "convoy", "--policy",
                             str(policies["convoy"]), "--listen", endpoint, "--json"])
        time.sleep(1.0)
        with ZenohOptions("client", (endpoint,)).open(wait=30) as session:
            latest: dict = {}
            commanded = threading.Event()

            def on_status(sample) -> None:
                latest.update(msgpack.unpackb(sample.payload.to_bytes()))

            def on_cmd(sample) -> None:
                cmd = msgpack.unpackb(sample.payload.to_bytes())
                if latest.get("restarted") and cmd["epoch"] == latest.get("epoch"):
                    commanded.set()

            subs = [session.declare_subscriber(keys.status, on_status),
                    session.declare_subscriber(keys.robot(1, "cmd"), on_cmd)]
            deadline = time.monotonic() + 60
            while latest.get("alive", {}).get("robots") != [0, 1, 2, 3, 4] and time.monotonic() < deadline:
                time.sleep(0.05)
            os.kill(robot_process(ns, 1), signal.SIGKILL)
            time.sleep(0.3)
            latest["restarted"] = True
            assert commanded.wait(20), "the restarted robot never commanded under the running behavior"
            for sub in subs:
                sub.undeclare()
        up.send_signal(signal.SIGINT)
        out, err = up.communicate(timeout=60)
    assert up.returncode == 0, err
    assert last_json(out)["restarts"] == 1
    assert leftovers(ns) == []
