"""The world's protocol on the pure node (issue 12): fed commands, liveliness and the time, in milliseconds."""

from __future__ import annotations

import numpy as np
import pytest

from swarm import config
from swarm.errors import SwarmError
from swarm.nodes.effects import Put
from swarm.nodes.world import WorldNode
from swarm.run import RunSpec
from swarm.wire import Context, RejectCounter, decode, encode

N = 5
CTX = Context(N)


def node(clock: str = "lockstep", degrade: bool = False, episodes: int = 0) -> WorldNode:
    w = WorldNode(RunSpec(config.load("box"), clock=clock, degrade=degrade, episodes=episodes), RejectCounter())
    for i in range(N):
        w.alive("agent", str(i), True)
    w.alive("coordinator", "0", True)
    return w


def cmd(robot: int, tick: int, linear: float = 0.1, angular: float = 0.0) -> dict:
    return decode(
        "cmd",
        encode(
            "cmd",
            tick=tick,
            epoch=0,
            robot=robot,
            linear=linear,
            angular=angular,
            share=0.0,
            rejected=0,
            horizon=0,
            sights=[],
        ),
        CTX,
    )


def published(effects) -> tuple[list[dict], list[dict]]:
    """The odometry and environment messages among ``effects``."""
    odom = [decode("odom", e.payload, CTX) for e in effects if isinstance(e, Put) and e.topic == "odom"]
    env = [decode("env", e.payload, CTX) for e in effects if isinstance(e, Put) and e.topic == "env"]
    return odom, env


def test_a_tick_is_every_robots_odometry_and_the_environment():
    odom, (env,) = published(node().start(0.0))
    assert [o["robot"] for o in odom] == list(range(N)) and {o["tick"] for o in odom} == {0}
    assert env["tick"] == 0 and env["step"] == 0 and len(env["poses"]) == N and not env["ended"]


def test_lockstep_integrates_once_the_last_command_of_the_tick_is_in():
    w = node()
    start, _ = published(w.start(0.0))
    for i in range(N - 1):
        assert w.receive("cmd", cmd(i, 0), 0.001) == []
    odom, (env,) = published(w.receive("cmd", cmd(N - 1, 0), 0.002))
    assert env["tick"] == 1 and env["step"] == 1
    moved = [np.hypot(a["pose"][0] - b["pose"][0], a["pose"][1] - b["pose"][1]) for a, b in zip(odom, start)]
    assert np.allclose(moved, 0.1 * w.model.dt)  # 0.1 m/s for one step, straight ahead
    assert env["ages"][N - 1] == pytest.approx(0.002)


def test_a_command_for_a_tick_not_yet_sent_is_refused_and_counted():
    w = node()
    w.start(0.0)
    w.receive("cmd", cmd(0, 5), 0.0)
    assert w.rejected.counts == {"future tick": 1}


def test_lockstep_asks_silent_robots_again_then_gives_up_naming_them():
    w = node()
    w.start(0.0)
    for i in range(N - 1):
        w.receive("cmd", cmd(i, 0), 0.0)
    assert w.tend(0.1) == []
    again = w.tend(0.6)  # past resend_after
    assert [(e.topic, e.robot) for e in again] == [("odom", N - 1)]
    with pytest.raises(SwarmError, match=r"no command for tick 0 from robot\(s\) \[4\]"):
        w.tend(0.1 + w.emulator["lockstep_timeout"])


def test_a_lost_robot_pauses_the_lockstep_tick_without_a_timeout():
    w = node()
    w.start(0.0)
    w.alive("agent", "2", False)
    for t in np.arange(0.1, 2 * w.emulator["lockstep_timeout"], 0.1):
        w.tend(float(t))  # no SwarmError: it waits as long as it takes
    assert w.paused > w.emulator["lockstep_timeout"]


def test_real_time_ticks_at_the_period_counts_late_ticks_and_stops_silent_robots():
    w = node("realtime")
    w.start(10.0)
    assert w.wake_at() == pytest.approx(10.0 + w.period)
    assert w.tend(10.0 + 0.5 * w.period) == []  # not yet
    for i in range(N - 1):  # robot 4 stays silent
        w.receive("cmd", cmd(i, 0), 10.01)
    _, (env,) = published(w.tend(10.0 + w.period))
    assert env["tick"] == 1 and env["late"] == 1
    later = 10.0 + w.period + w.emulator["command_timeout"] + 0.01
    w.next_tick_at = later  # the next tick's end, past robot 4's timeout
    w.tend(later)
    assert w.v[0, N - 1] == 0.0


def test_real_time_holds_the_tick_while_the_coordinator_is_gone():
    w = node("realtime")
    w.start(0.0)
    w.alive("coordinator", "0", False)
    assert w.tend(w.period) == []  # held: nothing published, the time counted as paused
    assert w.paused == pytest.approx(w.period) and w.tick == 0
    w.alive("coordinator", "0", True)
    _, (env,) = published(w.tend(2 * w.period))
    assert env["tick"] == 1 and env["paused"] == pytest.approx(w.period)


def test_degraded_the_team_left_goes_on_and_the_lost_robot_stands_still():
    w = node(degrade=True)
    start, _ = published(w.start(0.0))
    w.alive("agent", "3", False)
    effects = [e for i in (0, 1, 2, 4) for e in w.receive("cmd", cmd(i, 0), 0.0)]
    odom, (env,) = published(effects)  # the last of the team left ends the tick: robot 3 is not waited for
    assert env["tick"] == 1
    assert odom[3]["pose"] == start[3]["pose"]  # held where it stood
    assert odom[0]["pose"] != start[0]["pose"]


def test_a_real_vehicle_is_where_it_says_it_is():
    w = node()
    w.start(0.0)
    w.receive("vehicle", {"tick": 0, "robot": 2, "pose": [0.3, -0.2, 1.0]}, 0.0)
    effects = [e for i in range(N) for e in w.receive("cmd", cmd(i, 0, linear=0.2), 0.0)]
    odom, _ = published(effects)
    assert odom[2]["pose"] == [0.3, -0.2, 1.0]  # not simulated: the vehicle moves itself


def test_the_run_ends_after_its_episodes():
    w = node(episodes=1)
    w.start(0.0)
    tick = 0
    while w.running:
        for i in range(N):
            w.receive("cmd", cmd(i, tick, linear=0.0), 0.0)
        tick += 1
        assert tick <= w.model.mission.steps + 1
    assert w.episode == 1 and w.tick == tick + 1  # the episode's last tick ends it: no commands asked for
