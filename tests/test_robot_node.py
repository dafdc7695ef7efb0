"""The robot's protocol on the pure node (issue 12): fed messages, liveliness and the time, in milliseconds.

Each test drives :class:`swarm.nodes.robot.RobotNode` as its shell would and reads
the effects it returns; no Zenoh, no process, no clock.
"""

from __future__ import annotations

import numpy as np
import pytest

from swarm import config
from swarm.nodes.effects import Ask, Follow, Log, Put, Unfollow
from swarm.nodes.robot import HeardStates, RobotNode
from swarm.run import RunSpec
from swarm.wire import Context, RejectCounter, decode

N = 5
CTX = Context(N)


def ring(epoch: int = 0, members: list[int] | None = None, behavior: str = "cyclic_pursuit") -> dict:
    """A cyclic-pursuit behavior message over robots 0..4 in order (robot i follows i - 1 and i + 1)."""
    zeros = [[0.0] * N for _ in range(N)]
    return dict(
        tick=0,
        epoch=epoch,
        behavior=behavior,
        theta=0.4,
        phi=[0.0, 0.0],
        cyclic=True,
        adjacency=zeros,
        lengths2=zeros,
        leader_gain=[0.0] * N,
        centroid_gain=[0.0] * N,
        prev=[(i - 1) % N for i in range(N)],
        next=[(i + 1) % N for i in range(N)],
        members=list(range(N)) if members is None else members,
    )


def odom(tick: int, robot: int = 0) -> dict:
    return dict(
        tick=tick,
        robot=robot,
        pose=[0.5 * np.cos(robot), 0.5 * np.sin(robot), 0.0],
        ids=[],
        centres=[],
        lag=0,
        sights=[],
    )


def params(tick: int, epoch: int = 0) -> dict:
    return dict(tick=tick, epoch=epoch, theta=0.4, phi=[0.0, 0.0])


def state(robot: int, tick: int) -> dict:
    angle = 2 * np.pi * robot / N
    return dict(tick=tick, epoch=0, robot=robot, point=[0.5 * np.cos(angle), 0.5 * np.sin(angle)], pose=[0, 0, 0])


def node(clock: str = "lockstep", degrade: bool = False, robot: int = 0) -> RobotNode:
    spec = RunSpec(config.load("box"), clock=clock, degrade=degrade)
    n = RobotNode(spec, robot, RejectCounter())
    for role in ("world", "coordinator"):
        n.alive(role, "0", True)
    return n


def commands(effects) -> list[dict]:
    return [decode("cmd", e.payload, CTX) for e in effects if isinstance(e, Put) and e.topic == "cmd"]


def running(n: RobotNode, tick: int = 0, at: float = 0.0) -> list:
    """Behavior, parameters and odometry of ``tick``: the effects, in order."""
    out = n.receive("behavior", ring(), at)
    out += n.receive("params", params(tick), at)
    return out + n.receive("odom", odom(tick), at)


def test_odometry_is_answered_with_a_state_and_the_neighbours_are_followed_and_asked():
    n = node()
    out = running(n)
    puts = [e for e in out if isinstance(e, Put)]
    assert [(p.topic, p.robot) for p in puts] == [("state", 0)]
    assert decode("state", puts[0].payload, CTX)["tick"] == 0
    assert [e for e in out if isinstance(e, (Follow, Ask))] == [Follow(1), Ask("state", 1), Follow(4), Ask("state", 4)]
    assert commands(out) == []  # lockstep: it waits for both neighbours' states of the tick


def test_lockstep_commands_once_every_neighbour_of_the_tick_is_heard():
    n = node()
    running(n)
    assert commands(n.receive("state", state(1, 0), 0.0)) == []
    (cmd,) = commands(n.receive("state", state(4, 0), 0.0))
    assert cmd["tick"] == 0 and cmd["epoch"] == 0 and cmd["robot"] == 0 and cmd["share"] > 0.0
    assert commands(n.receive("state", state(4, 0), 0.0)) == []  # once a tick


def test_the_world_asking_again_gets_the_same_command():
    n = node()
    running(n)
    n.receive("state", state(1, 0), 0.0)
    (first,) = [e for e in n.receive("state", state(4, 0), 0.0) if isinstance(e, Put)]
    again = n.receive("odom", odom(0), 1.0)  # the same tick's odometry: its command was lost
    assert again == [Put("cmd", 0, first.payload)]


def test_a_stuck_lockstep_tick_asks_the_silent_neighbours_again():
    n = node()
    running(n, at=0.0)
    n.receive("state", state(1, 0), 0.0)
    assert n.tend(0.4) == []  # not yet: resend_after is 0.5 s
    assert n.tend(0.6) == [Ask("state", 4)]
    assert n.tend(0.7) == []  # and not again at once


def test_a_lockstep_tick_stalled_for_four_resends_is_logged_once_with_what_it_waits_for():
    n = node()
    n.receive("behavior", ring(), 0.0)
    n.receive("odom", odom(0), 0.0)
    assert not [e for e in n.tend(1.9) if isinstance(e, Log)]  # 4 × resend_after (0.5 s) not yet past
    assert [e for e in n.tend(2.1) if isinstance(e, Log)] == [Log("robot 0: lockstep tick 0 waits for its parameters")]
    n.receive("params", params(0), 2.2)
    n.receive("state", state(1, 0), 2.2)
    assert not [e for e in n.tend(5.0) if isinstance(e, Log)]  # once a tick
    n.receive("odom", odom(1), 5.0)
    n.receive("params", params(1), 5.0)
    n.alive("world", "0", False)
    said = [e for e in n.tend(7.1) if isinstance(e, Log)]
    assert said == [Log("robot 0: lockstep tick 1 waits for the world to be up (its token is down)")]
    n.alive("world", "0", True)
    n.receive("odom", odom(2), 8.0)
    n.receive("params", params(2), 8.0)
    n.receive("state", state(1, 2), 8.0)
    said = [e for e in n.tend(10.1) if isinstance(e, Log)]
    assert said == [Log("robot 0: lockstep tick 2 waits for the states of robot(s) [4]")]


def test_real_time_commands_without_late_neighbours_once_its_patience_runs_out():
    n = node("realtime")
    running(n, at=10.0)
    assert n.wake_at() == pytest.approx(10.0 + 0.5 * n.model.dt)
    assert commands(n.tend(10.0 + 0.1 * n.model.dt)) == []
    (cmd,) = commands(n.tend(10.0 + 0.6 * n.model.dt))
    assert cmd["tick"] == 0
    assert n.wake_at() is None  # the tick is done


def test_without_the_world_or_the_coordinator_it_commands_nothing():
    for gone in ("world", "coordinator"):
        n = node("realtime")
        n.alive(gone, "0", False)
        running(n, at=0.0)
        assert commands(n.tend(1.0)) == []
        n.alive(gone, "0", True)
        assert len(commands(n.tend(1.0))) == 1


def test_another_behavior_under_a_known_epoch_and_an_older_one_are_refused_and_counted():
    n = node()
    running(n)
    n.receive("behavior", ring(epoch=0), 0.0)  # the coordinator sent it again: fine
    assert n.rejected.total == 0
    n.receive("behavior", ring(epoch=0, behavior="static_formation"), 0.0)
    assert n.rejected.counts == {"conflicting behavior": 1}
    n.receive("behavior", ring(epoch=2), 0.0)
    n.receive("behavior", ring(epoch=1), 0.0)
    assert n.rejected.counts == {"conflicting behavior": 1, "stale epoch": 1}


def test_parameters_of_a_behavior_never_received_make_it_ask_for_the_behavior():
    n = node()
    out = n.receive("params", params(0, epoch=3), 0.0) + n.receive("odom", odom(0), 0.0)
    assert out.count(Ask("behavior", None)) == 1
    assert Ask("behavior", None) not in n.tend(0.2)  # at most every resend_after
    later = n.receive("params", params(1, epoch=3), 0.7) + n.receive("odom", odom(1), 0.7)
    assert later.count(Ask("behavior", None)) == 1


def test_a_switch_follows_exactly_the_new_neighbours():
    n = node()
    running(n)
    moved = ring(epoch=1)
    moved["prev"] = [2, 0, 3, 1, 4]  # robot 0 now between 2 and 1 ... as the cycle says
    moved["next"] = [1, 3, 0, 2, 4]
    n.receive("behavior", moved, 0.0)
    out = n.receive("params", params(1, epoch=1), 0.0) + n.receive("odom", odom(1), 0.0)
    assert [e for e in out if isinstance(e, (Follow, Unfollow))] == [Unfollow(4), Follow(2)]


def test_a_robot_the_graph_leaves_out_stands_by():
    n = node()
    n.receive("behavior", ring(members=[1, 2, 3, 4]), 0.0)
    n.receive("params", params(0), 0.0)
    n.receive("odom", odom(0), 0.0)
    n.receive("state", state(1, 0), 0.0)
    (cmd,) = commands(n.receive("state", state(4, 0), 0.0))
    assert (cmd["linear"], cmd["angular"], cmd["share"]) == (0.0, 0.0, 0.0)


def test_degraded_it_does_not_wait_for_a_neighbour_whose_token_dropped():
    n = node(degrade=True)
    for j in range(N):
        n.alive("agent", str(j), True)
    running(n)
    n.receive("state", state(1, 0), 0.0)
    n.alive("agent", "4", False)
    assert len(commands(n.tend(0.1))) == 1


def test_a_neighbour_back_before_its_state_is_waited_for_again_whatever_the_order_states_come_in():
    """The look for the tick's states goes on from where the last stopped (issue 29): a neighbour let go because its
    token dropped is looked at again once it is back, and states in either order make the tick at the last one."""
    n = node(degrade=True)
    for j in range(N):
        n.alive("agent", str(j), True)
    running(n)  # robot 0 on the ring needs robots 1 and 4
    n.alive("agent", "1", False)
    assert commands(n.tend(0.1)) == []  # robot 1 let go, robot 4 unheard
    n.alive("agent", "1", True)  # back before its state: waited for again
    assert commands(n.receive("state", state(4, 0), 0.2)) == []
    (cmd,) = commands(n.receive("state", state(1, 0), 0.3))
    assert cmd["tick"] == 0
    n.receive("params", params(1), 0.4)
    n.receive("odom", odom(1), 0.4)
    assert commands(n.receive("state", state(4, 1), 0.5)) == []  # the other order: robot 4's first
    assert len(commands(n.receive("state", state(1, 1), 0.5))) == 1


def test_robots_of_one_process_share_one_view_of_the_states_heard():
    """A state kept by one robot of a process is heard by the others that read it (the shell hands it to one)."""
    spec = RunSpec(config.load("box"))
    view = HeardStates(5)
    a, b = RobotNode(spec, 0, RejectCounter(), heard=view), RobotNode(spec, 2, RejectCounter(), heard=view)
    for n in (a, b):
        for role in ("world", "coordinator"):
            n.alive(role, "0", True)
        n.receive("behavior", ring(), 0.0)
        n.receive("params", params(0), 0.0)
        n.receive("odom", odom(0, n.i), 0.0)
    a.receive("state", state(4, 0), 0.0)  # robot 0's other neighbour: robot 1, robot 2's both
    (cmd,) = commands(a.receive("state", state(1, 0), 0.0))
    assert cmd["robot"] == 0
    (cmd,) = commands(b.receive("state", state(3, 0), 0.0))  # robot 1's state, handed to robot 0, is heard
    assert cmd["robot"] == 2 and set(view.ticks) == {1, 3, 4}


def test_an_operators_hold_stops_it_while_the_bridge_is_up_and_is_logged_with_its_session():
    n = node()
    hold = dict(tick=0, robot=0, mode="hold", armed=True, velocity=[0.0, 0.0])
    n.receive("override", hold, 0.0, source="abc123")
    running(n)
    n.receive("state", state(1, 0), 0.0)
    free = n.receive("state", state(4, 0), 0.0)
    assert commands(free)[0]["linear"] != 0.0  # the bridge's token is down: the swarm drives it
    n.alive("bridge", "gcs", True)
    n.receive("params", params(1), 0.0)
    n.receive("odom", odom(1), 0.0)
    n.receive("state", state(1, 1), 0.0)
    held = n.receive("state", state(4, 1), 0.0)
    (cmd,) = commands(held)
    assert (cmd["linear"], cmd["angular"]) == (0.0, 0.0) and cmd["share"] > 0.0  # its share is the behavior's
    assert Log("robot 0: override hold, from session abc123 (bridge/gcs)") in held


def test_news_older_than_max_lag_still_drives_the_robot_for_max_lag_steps():
    """Real time: with odometry saying its commands were applied 15 steps late, the robot still moves, safe for
    max_lag steps (the world stops a command applied later than that): not standing still for good."""
    n = node("realtime")
    n.receive("behavior", ring(), 10.0)
    n.receive("params", params(0), 10.0)
    (cmd,) = commands(n.receive("odom", dict(odom(0), lag=15), 10.0) + n.tend(10.0 + n.model.dt))
    assert cmd["horizon"] == n.max_lag == 10
    assert abs(cmd["linear"]) + abs(cmd["angular"]) > 0.0


def test_robots_computed_together_command_the_bytes_each_commands_alone(monkeypatch):
    """A process's robots, due at once, in one call of the law and one of the safety filter per lag (issue 29): each
    command the bytes the robot computes alone — with views that disagree (robot 2's state heard as two different
    points: two calls of the law), lags that differ (two calls of the filter), an operator's guided velocity and
    hold, a robot left out of the graph."""
    import swarm.nodes.robot
    from swarm.nodes.robot import compute_together
    from swarm.robot import from_poses

    def feed(n: RobotNode) -> list:
        """The robot's messages (the operator's first: its tick is computed as soon as its neighbours are heard)."""
        i = n.i
        n.alive("bridge", "gcs", True)
        out = []
        if i in (0, 1):
            mode = "guided" if i == 0 else "hold"
            override = dict(tick=0, robot=i, mode=mode, armed=True, velocity=[0.05, -0.02])
            out += n.receive("override", override, 10.0, "s1")
        out += n.receive("behavior", ring(members=[0, 1, 2, 3]), 10.0)
        out += n.receive("params", params(0), 10.0)
        out += n.receive("odom", dict(odom(0, i), lag=2 if i == 3 else 0), 10.0)
        for j in ((i - 1) % N, (i + 1) % N):  # its neighbours on the ring, where their odometry puts them
            _, _, x = from_poses([odom(0, j)["pose"]], n.model.robot.projection_distance)
            heard = dict(state(j, 0), point=[float(x[0].real), float(x[0].imag)])
            if j == 2 and i == 3:
                heard["point"] = [0.1, -0.2]  # robot 3 heard another robot 2 than robot 1 did
            out += n.receive("state", heard, 10.0)
        return out

    now = 10.0 + 0.6 * node("realtime").model.dt  # past the patience: every robot is due
    alone, together = [], []
    for i in range(N):
        n = node("realtime", robot=i)
        alone.append([e.payload for e in feed(n) + n.tend(now) if isinstance(e, Put) and e.topic == "cmd"])
    nodes = [node("realtime", robot=i) for i in range(N)]
    for n in nodes:
        n.together = True
    outs = [feed(n) for n in nodes]
    calls: dict[str, list[int]] = {"law": [], "filter": []}  # how many robots each call computed
    law, safety = swarm.nodes.robot.robots_control, swarm.nodes.robot.robots_speeds
    spy_law = lambda lib, rows, *a: calls["law"].append(rows.size) or law(lib, rows, *a)  # noqa: E731
    spy_filter = lambda model, u, *a: calls["filter"].append(u.size) or safety(model, u, *a)  # noqa: E731
    monkeypatch.setattr(swarm.nodes.robot, "robots_control", spy_law)
    monkeypatch.setattr(swarm.nodes.robot, "robots_speeds", spy_filter)
    ready = [(n, out) for n, out in zip(nodes, outs, strict=True) if n.due(now, out)]
    assert len(ready) == N
    compute_together(ready, now)
    assert calls == {"law": [3, 1], "filter": [2, 1]}  # robots 0-2 / 3 (its robot 2 differs); lag 0: 0, 2 / 2: 3
    together = [[e.payload for e in out if isinstance(e, Put) and e.topic == "cmd"] for out in outs]
    assert together == alone and all(len(c) == 1 for c in alone)
    speeds = [(c["linear"], c["angular"]) for c in (decode("cmd", p[0], CTX) for p in alone)]
    assert speeds[1] == speeds[4] == (0.0, 0.0) and speeds[0] != speeds[2] != (0.0, 0.0)  # held, left out; driven
