"""Hostile messages that are well-formed (issue 28): each is dropped and counted, and the run stays the engine's.

A stranger on the swarm's router can put any payload on any key. These are the ones that decoded and did harm
before: a count past a 64-bit integer, ids spelled in other digits. On the in-memory bus (the very nodes the
processes run) and on the pure parts the shells use.
"""

from __future__ import annotations

import pytest

from swarm import config, policy_file, wire
from swarm.engine import EVAL_STREAM
from swarm.net.session import Keys, key_robot
from swarm.nodes.bus import Bus
from swarm.nodes.coordinator import CoordinatorNode
from swarm.nodes.team import Liveliness
from swarm.run import RunSpec
from swarm.wire import Context, RejectCounter, Rejected


def _cmd(**fields) -> bytes:
    cmd = dict(tick=0, epoch=0, robot=1, linear=0.0, angular=0.0, share=0.0, rejected=0, horizon=0, sights=[])
    return wire.encode("cmd", **(cmd | fields))


@pytest.mark.parametrize("field", ["rejected", "tick", "epoch", "horizon"])
def test_a_count_past_a_64_bit_integer_is_out_of_range(field):
    with pytest.raises(Rejected) as refused:
        wire.decode("cmd", _cmd(**{field: 2**63}), Context(5))
    assert refused.value.reason == "out of range"
    assert wire.decode("cmd", _cmd(**{field: 2**63 - 1}), Context(5))[field] == 2**63 - 1


@pytest.mark.parametrize("digits", ["²", "٣", "３", "-1", "1e3", ""])
def test_an_id_in_other_digits_names_no_robot(digits):
    """`swarm/robot/²/cmd` (the launcher read it with isdigit() then int(): a traceback); a token
    `alive/agent/٣` (int() reads it as 3)."""
    keys = Keys("t")
    assert key_robot(keys.robot(0, "cmd").replace("/0/", f"/{digits}/")) is None
    assert wire.number(digits) is None
    tokens = Liveliness()
    tokens.alive("agent", "2", True)
    tokens.alive("agent", digits, True)
    tokens.alive("agent", digits, False)
    assert tokens.ids("agent") == ["2"]


def test_a_stranger_s_token_is_not_a_robot_of_the_status(box):
    node = CoordinatorNode(RunSpec(box.table, 7, EVAL_STREAM, 1, "lockstep"), None, _learning(box), RejectCounter())
    for ident in ("0", "1", "٣", "²", "77"):
        node.alive("agent", ident, True)
    status = wire.decode("status", node.status(), Context(box.n))
    assert status["alive"]["robots"] == [0, 1]  # not 3 (from '٣'), not 77 (no such robot)


def _learning(model):
    from swarm.engine import learner_generator
    from swarm.nodes.coordinator import Learning
    from swarm.policies import Learner

    learner = Learner(model.library, model.mission, model.learning, learner_generator(0))
    return Learning(learner, 1, lambda *_: None)


# --- no code from the network ------------------------------------------------------------------------------------


def _forged_run(tmp_path, box) -> tuple[bytes, object]:
    """A run description naming a mission file ``evil.py`` that writes a mark when imported (its TOML beside it,
    as a mission's must be), and that mark's path."""
    import json

    mark = tmp_path / "imported"
    evil = tmp_path / "evil.py"
    evil.write_text(f"import pathlib\npathlib.Path({str(mark)!r}).write_text('imported')\n")
    evil.with_suffix(".toml").write_text("[mission]\nrobots = 5\n")
    table = json.loads(json.dumps(box.table))
    table["mission"]["kind"] = "evil"
    fields = dict(tick=0, config=json.dumps(table), mission_file=str(evil), mission_hash="0" * 64, seed=0, stream=1)
    fields |= dict(episodes=1, first=0, clock="lockstep", speed=1.0, drop=0.0, delay=0.0, jitter=0.0, degrade=False)
    fields |= dict(decentralized=False, behavior_files=[], behavior_hashes=[])
    return wire.encode("run", **fields), mark


def test_a_run_naming_a_mission_file_loads_nothing_that_was_not_given_here(tmp_path, box):
    from swarm.errors import SwarmError

    payload, mark = _forged_run(tmp_path, box)
    with pytest.raises(SwarmError, match="give this process its own copy with --mission FILE"):
        RunSpec.decode(payload)
    assert not mark.exists()


@pytest.mark.process
def test_a_forged_run_answer_naming_a_mission_file_makes_no_process_import_it(tmp_path, box):
    """A stranger answers `coord/run` with a run whose mission is `evil.py`: a robot and `swarm status` joining
    refuse in one line (exit 2) and neither imports it (every process that asked did, 4 imports in 10 tries)."""
    from conftest import SWARM, Children
    from swarm.net.session import ZenohOptions, free_tcp_port

    payload, mark = _forged_run(tmp_path, box)
    endpoint, ns = f"tcp/127.0.0.1:{free_tcp_port()}", "forged"
    with ZenohOptions("router", (), (endpoint,)).open() as router, Children() as children:
        answer = router.declare_queryable(Keys(ns).run, lambda query: query.reply(Keys(ns).run, payload))
        common = ["--connect", endpoint, "--namespace", ns, "--wait", "60"]
        robot = children.start([*SWARM, "agent", "--id", "0", "--mode", "peer", *common])
        status = children.start([*SWARM, "status", "--once", "--json", *common])
        for proc in (robot, status):
            out, err = proc.communicate(timeout=120)
            assert proc.returncode == 2 and err.count("\n") == 1, (proc.returncode, err)
            assert "comes from" in err and "give this process its own copy with --mission FILE" in err, err
        answer.undeclare()
    assert not mark.exists(), "a process imported the file a message named"


@pytest.mark.parametrize(
    "change",
    [
        {"episodes": [{}]},
        {"episodes": [{"episode": 0, "return": -3.0}]},
        {"switches": [{"tick": 3}]},
        {"alive": {"world": True}},
        {"alive": {"world": True, "robots": ["٣"]}},
    ],
    ids=["an empty episode", "an episode without its record", "a switch without a behavior", "no robots",
         "a robot in other digits"],
)  # fmt: skip
def test_a_status_missing_what_the_views_read_is_dropped(change, box):
    """A copy of `status` with `episodes=[{}]`: the launcher's view read `e['episode']` and died (KeyError)."""
    node = CoordinatorNode(RunSpec(box.table, 7, EVAL_STREAM, 1, "lockstep"), None, _learning(box), RejectCounter())
    good = wire.decode("status", node.status(), Context(box.n))
    import msgpack

    forged = msgpack.packb({"v": wire.SCHEMA_VERSION, "k": "status", **good, **change})
    with pytest.raises(Rejected):
        wire.decode("status", forged, Context(box.n))


# --- nothing stalls ------------------------------------------------------------------------------------------------


def _realtime_run(policy: str, lose=None) -> Bus:
    """Two real-time box episodes of 8 s (seed 7) of ``policy`` on the bus, losing what ``lose`` picks."""
    loaded, model = policy_file.load(policy)
    table = config.merge(model.table, {"mission": {"duration": 8.0}}, "test")
    bus = Bus(RunSpec(table, 7, EVAL_STREAM, 2, "realtime"), loaded.policy, lose=lose)
    bus.start()
    while not bus.coordinator.done:
        assert bus.now < 600.0, f"the run stalled at tick {bus.coordinator.tick} (the world at {bus.world.tick})"
        bus.step()
    return bus


@pytest.fixture(scope="module")
def clean_realtime_run(policies) -> Bus:
    return _realtime_run(str(policies["box"]))


@pytest.mark.parametrize("lost", ["a tick mid-episode", "an episode's last tick", "an episode's first tick"])
def test_in_real_time_a_lost_environment_message_is_gone_past_not_waited_for(lost, policies, clean_realtime_run):
    """The world does not wait in real time, so an `env` the coordinator never gets (its link was down: the world
    or the coordinator stopped with SIGSTOP past the lease) never comes again; the coordinator waited for it for
    ever (status frozen, the run ended 'the coordinator left'). Now it goes on from the next one in: the run ends,
    its episodes all there, and an episode the loss did not touch the one the run has without any loss (to the
    last bits: in real time what the robots last heard carries over an episode's end; bit for bit is lockstep's)."""

    def pick(d) -> bool:
        msg = d.msg
        if d.to != "coordinator" or d.kind != "env" or not isinstance(msg, dict):
            return False
        return {
            "a tick mid-episode": msg["episode"] == 0 and msg["step"] == 100,
            "an episode's last tick": msg["episode"] == 0 and msg["ended"],
            "an episode's first tick": msg["episode"] == 1 and msg["step"] == 0,
        }[lost]

    clean, lossy = clean_realtime_run, _realtime_run(str(policies["box"]), pick)
    assert len(lossy.lost) == 1 and lossy.coordinator.skipped == 1
    assert [e.episode for e in lossy.coordinator.finished] == [0, 1]
    untouched = 1 if lost != "an episode's first tick" else 0
    assert lossy.coordinator.finished[untouched].ret == pytest.approx(
        clean.coordinator.finished[untouched].ret, rel=1e-6
    )


@pytest.mark.process
@pytest.mark.parametrize(
    "role, clock",
    [("world", "realtime"), ("world", "lockstep"), ("agent", "realtime"), ("agent", "lockstep"),
     ("coordinator", "realtime"), ("coordinator", "lockstep")],
)  # fmt: skip
def test_a_process_stopped_for_five_seconds_and_resumed_lets_the_run_finish(role, clock, policies):
    """SIGSTOP the world, a robot or the coordinator for 5 s (past the 2 s lease: the others see its token drop),
    then SIGCONT: the run finishes its episodes, rc 0. (The world stopped in real time ended the run rc 1 'the
    coordinator left, after 0 of 3 episodes': the coordinator waited for a tick lost meanwhile; in lockstep rc 1
    'no command for tick 1057 from robots within 20 s'.)"""
    import os
    import signal
    import time

    from conftest import QUICK_SEED, Children, SwarmWatch, last_json, leftovers, namespace, process_of, swarm_up
    from swarm.net.session import ZenohOptions, free_tcp_port

    ns, endpoint = namespace(), f"tcp/127.0.0.1:{free_tcp_port()}"
    argv = swarm_up("--namespace", ns, "--mission", "box", "--policy", str(policies["box"]), "--episodes", "2")
    # Real time at 4× on seed 7's long episode, so the stop falls inside it; lockstep on the quick seed's.
    speed, seed = (["--speed", "4"], 7) if clock == "realtime" else ([], QUICK_SEED)
    with Children() as children:
        up = children.start([*argv, "--clock", clock, *speed, "--seed", str(seed), "--json", "--listen", endpoint])
        with ZenohOptions("client", (endpoint,)).open(wait=120) as session:
            watch = SwarmWatch(session, Keys(ns))
            watch.wait_for(lambda w: w.envs and w.envs[-1][1]["tick"] >= 30, 120)
            watch.close()
        stopped = process_of(ns, role, *(["--ids", "1"] if role == "agent" else []))
        os.kill(stopped, signal.SIGSTOP)
        try:
            time.sleep(5.0)  # the fault itself: the process stopped for 5 s
        finally:
            os.kill(stopped, signal.SIGCONT)
        out, err = up.communicate(timeout=600)
    assert up.returncode == 0, err
    assert last_json(out)["episodes"] == 2
    assert leftovers(ns) == []


# --- ticks and epochs from the future ------------------------------------------------------------------------------


def _hostile_future(bus: Bus, env: dict) -> dict[str, int]:
    """Put, at once, a copy of every message a hostile participant sent from the future (issue 28's table): an
    `env` stream for ticks t+30…t+3000 that ends episodes, robot 1's `state` and robot 0's `odom` for tick +1000,
    the running behavior under epoch +1000, `params` for tick +1000, and a flood of commands and environments for
    distinct far-future ticks; how many of each kind went out."""
    t = env["tick"]
    for k in range(t + 30, t + 3001):
        bus.inject("env", None, wire.encode("env", **(env | {"tick": k, "ended": True, "reached": True})))
    robot0 = bus.robots[0]
    state = wire.decode("state", robot0.latest_state, Context(bus.n))
    bus.inject("state", 0, wire.encode("state", **(state | {"tick": t + 1000})))
    odom = dict(robot0.odom)
    bus.inject("odom", 0, wire.encode("odom", **(odom | {"tick": t + 1000})))
    behavior = dict(robot0.running_msg)
    bus.inject("behavior", None, wire.encode("behavior", **(behavior | {"epoch": behavior["epoch"] + 1000})))
    bus.inject("params", None, wire.encode("params", tick=t + 1000, epoch=behavior["epoch"], theta=0.9, phi=[0, 0]))
    flood = 2000
    for k in range(t + 10_000, t + 10_000 + flood):
        bus.inject("cmd", 1, _cmd(tick=k, epoch=behavior["epoch"], share=1e9))
    return {"env": 2971, "flood": flood}


@pytest.fixture(scope="module")
def box_policy_loaded(policies):
    return policy_file.load(policies["box"])


def test_messages_about_far_future_ticks_and_epochs_are_dropped_counted_and_change_nothing(box_policy_loaded):
    """Each of these decoded and did harm in lockstep: the `env` stream made 39 of 40 episodes not the engine's
    (rc 0, rejected 0), the state 5 of 40, the odometry and the behavior deadlocked robot 0 (then rc 1), the flood
    grew the coordinator by 160 MiB. Now each is past its receiver's window: dropped, counted as `future tick` or
    `future epoch`, nothing kept, and every episode is the engine's, bit for bit."""
    from test_bus import engine_run

    loaded, model = box_policy_loaded
    envs: list[dict] = []
    bus = Bus(RunSpec(model.table, 7, EVAL_STREAM, 1, "lockstep"), loaded.policy, on_env=envs.append)
    bus.start()
    while not (bus.world.tick >= 50 and bus.robots[0].running_msg is not None):
        bus.step()
    followers = {j for j in range(bus.n) if 0 in bus.following[j]}
    sent = _hostile_future(bus, envs[-1])
    largest = 0
    while not bus.coordinator.done:
        assert bus.now < 600.0, "the run stalled"
        bus.step()
        c = bus.coordinator
        largest = max(largest, len(c.envs), len(c.shares), len(c.sightings), *(len(r.params) for r in bus.robots))
    _, returns = engine_run(loaded.policy, model, seed=7, episodes=1)
    assert [e.ret for e in bus.coordinator.finished] == returns  # equal, not close
    window = bus.coordinator.window
    assert largest <= window + 2, "something was kept of a message from the future"
    assert bus.coordinator.rejected.counts["future tick"] == sent["env"] + sent["flood"]
    assert bus.world.rejected.counts["future tick"] == sent["flood"]
    # Every robot the parameters, robot 0 its odometry, its followers its state.
    assert [r.rejected.counts["future tick"] for r in bus.robots] == [1 + (j == 0 or j in followers) for j in range(5)]
    assert [r.rejected.counts["future epoch"] for r in bus.robots] == [1] * 5


# --- stops attributed truthfully ----------------------------------------------------------------------------------


@pytest.mark.process
@pytest.mark.parametrize("reason", ["launcher", "done"])
def test_a_stranger_s_status_saying_done_ends_nothing_and_its_stop_is_named_whatever_its_reason(reason, policies):
    """A copy of `status` with `done=True` stopped the run (rc 1, 'the coordinator left': nobody left); a stop with
    reason 'launcher' was reported as 'the coordinator left' and one with reason 'done' was logged by 0 of 7
    processes. Now the status changes nothing, and the stop is named by its sender's session in the launcher's
    error and in the log of every process it stopped."""
    from pathlib import Path

    from conftest import SWARM, Children, SwarmWatch, last_json, leftovers, namespace
    from swarm.net.session import Outbox, ZenohOptions, free_tcp_port

    ns, endpoint = namespace(), f"tcp/127.0.0.1:{free_tcp_port()}"
    argv = [*SWARM, "up", "--namespace", ns, "--mission", "box", "--policy", str(policies["box"]), "--episodes", "0"]
    with Children() as children:
        up = children.start([*argv, "--json", "--listen", endpoint])
        keys = Keys(ns)
        with ZenohOptions("client", (endpoint,)).open(wait=120) as session:
            watch = SwarmWatch(session, keys)
            status = watch.wait_for_status(lambda s: s["tick"] > 10, 120)
            forged = {name: value for name, value in status.items() if name not in ("v", "k")} | {"done": True}
            session.put(keys.status, wire.encode("status", **forged))
            watch.wait_for_status(lambda s: s["tick"] > status["tick"] + 60, 120)  # it goes on
            assert up.poll() is None
            watch.close()
            zid = str(session.info.zid())
            Outbox(session).put(keys.stop, wire.encode("stop", tick=0, reason=reason), sourced=True)
            out, err = up.communicate(timeout=120)
    assert up.returncode == 1, err
    line = err.strip().splitlines()[-1]
    assert f"the run was stopped from outside: a stop message ({reason!r}) from session {zid}" in line, line
    logs = Path(line.rpartition("(logs kept in ")[2].rstrip(")"))
    for log in ("coordinator.log", "world.log", *(f"robot-{i}.log" for i in range(5))):
        assert f"stop ({reason!r}) from session {zid}" in (logs / log).read_text(), log
    import shutil

    shutil.rmtree(logs)
    assert leftovers(ns) == []
    assert last_json(out)["restarts"] == 0


# --- memory stays bounded --------------------------------------------------------------------------------------


def test_a_queued_mailbox_holds_a_bounded_number_of_messages_and_counts_the_rest():
    """The launcher's mailbox queues for its loop: a flood while the loop is busy grew it without bound."""
    from swarm.net.session import MAX_QUEUED, Mailbox

    box = Mailbox(Context(5))
    payload = wire.encode("stop", tick=0, reason="flood")
    for _ in range(MAX_QUEUED + 10):
        box.post("stop", "ns/coord/stop", payload)
    assert box.rejected.counts["queue full"] == 10
    got = [box.get(0.0) for _ in range(MAX_QUEUED + 1)]
    assert sum(g is not None for g in got) == MAX_QUEUED


@pytest.mark.load
def test_large_payloads_on_every_key_leave_the_swarm_s_memory_within_ten_percent(policies):
    """81 payloads of 1–10 MB put on the swarm's keys grew its total RSS 566 → 994 MiB, kept (every process: glibc
    kept the freed buffers in its heap). Now each is refused before it is copied (`oversized`) and large buffers go
    back when freed: ≤ 10 % more, and the run goes on."""
    import os

    import psutil

    from conftest import SWARM, Children, SwarmWatch, namespace
    from swarm.net.session import ZenohOptions, free_tcp_port

    ns, endpoint = namespace(), f"tcp/127.0.0.1:{free_tcp_port()}"
    argv = [*SWARM, "up", "--namespace", ns, "--mission", "box", "--policy", str(policies["box"]), "--episodes", "0"]

    def rss(pid: int) -> int:
        proc = psutil.Process(pid)
        return sum(p.memory_info().rss for p in [proc, *proc.children(recursive=True)])

    with Children() as children:
        up = children.start([*argv, "--clock", "lockstep", "--json", "--listen", endpoint])
        keys = Keys(ns)
        with ZenohOptions("client", (endpoint,)).open(wait=120) as session:
            watch = SwarmWatch(session, keys)
            start = watch.wait_for_status(lambda s: s["tick"] > 100, 120)["tick"]
            before = rss(up.pid)
            targets = [keys.robot(i, t) for i in range(5) for t in ("state", "cmd", "odom")]
            targets += [keys.env, keys.behavior, keys.params, keys.status]
            for k in range(81):
                session.put(targets[k % len(targets)], os.urandom(16) * ((1 + k % 10) * 1_000_000 // 16))
            status = watch.wait_for_status(lambda s: s["tick"] > start + 300, 120)
            after = rss(up.pid)
            watch.close()
    assert after <= 1.10 * before, f"{before / 2**20:.0f} → {after / 2**20:.0f} MiB"
    assert status["rejected"]["reasons"].get("oversized", 0) >= 81 // len(targets)  # the coordinator's own share


# --- each key by its role: conflicts refused and said ------------------------------------------------------------


@pytest.mark.process
def test_two_sessions_answering_the_run_differently_are_refused_not_raced(box):
    """A stranger answering `coord/run` beside the coordinator won the race 10/10 (with a zenoh timestamp): the
    robot that asked ran the stranger's run. Zenoh names each reply's session: two that differ, with different
    runs, are refused in one line naming both (exit 2), by a robot and by `swarm status` alike."""
    from conftest import SWARM, Children
    from swarm.net.session import ZenohOptions, free_tcp_port

    endpoint, ns = f"tcp/127.0.0.1:{free_tcp_port()}", "twice"
    real = RunSpec(box.table, 7, EVAL_STREAM, 1, "lockstep").encode()
    forged = RunSpec(box.table, 8, EVAL_STREAM, 1, "lockstep").encode()
    with (
        ZenohOptions("router", (), (endpoint,)).open() as router,
        ZenohOptions("client", (endpoint,)).open(wait=30) as stranger,
        Children() as children,
    ):
        run = Keys(ns).run
        answers = [
            router.declare_queryable(run, lambda query: query.reply(run, real)),
            stranger.declare_queryable(run, lambda query: query.reply(run, forged)),
        ]
        zids = sorted(str(s.info.zid()) for s in (router, stranger))
        common = ["--connect", endpoint, "--namespace", ns, "--wait", "60"]
        robot = children.start([*SWARM, "agent", "--id", "0", "--mode", "client", *common])
        status = children.start([*SWARM, "status", "--once", "--json", *common])
        for proc in (robot, status):
            out, err = proc.communicate(timeout=120)
            assert proc.returncode == 2 and err.count("\n") == 1, (proc.returncode, err)
            assert f"2 sessions answer as the coordinator on {run} ({', '.join(zids)})" in err, err
        for answer in answers:
            answer.undeclare()


@pytest.mark.process
@pytest.mark.parametrize("role", ["world", "coordinator", "agent"])
def test_a_second_world_coordinator_or_robot_in_a_running_swarm_is_refused_and_the_run_finishes(role, policies):
    """A second `swarm world` (or coordinator, or robot 2) started against a running swarm put on the same keys
    as the first: now it refuses in one line, exit 2, and the run it would have raced finishes its episodes."""
    from conftest import SWARM, Children, SwarmWatch, last_json, leftovers, namespace
    from swarm.net.session import ZenohOptions, free_tcp_port

    ns, endpoint = namespace(), f"tcp/127.0.0.1:{free_tcp_port()}"
    argv = [*SWARM, "up", "--namespace", ns, "--mission", "box", "--policy", str(policies["box"]), "--episodes", "1"]
    with Children() as children:
        # Twice real time: the episode still lasts ~14 s, long past the second process's refusal (~2 s).
        up = children.start([*argv, "--speed", "2", "--json", "--listen", endpoint])
        with ZenohOptions("client", (endpoint,)).open(wait=120) as session:
            watch = SwarmWatch(session, Keys(ns))
            watch.wait_for_status(lambda s: s["tick"] > 10, 120)
            watch.close()
        common = ["--connect", endpoint, "--namespace", ns, "--mode", "client"]
        extra = {"world": [], "agent": ["--id", "2"], "coordinator": ["--policy", str(policies["box"])]}[role]
        second = children.start([*SWARM, role, *extra, *common])
        _, err = second.communicate(timeout=120)
        assert second.returncode == 2 and err.count("\n") == 1, (second.returncode, err)
        assert f"{role} {'2' if role == 'agent' else '0'} is running already in swarm {ns}" in err, err
        out, err = up.communicate(timeout=600)
    assert up.returncode == 0, err
    assert last_json(out)["episodes"] == 1
    assert leftovers(ns) == []
