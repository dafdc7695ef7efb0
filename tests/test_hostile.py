"""Hostile messages that are well-formed (issue 28): each is dropped and counted, and the run stays the engine's.

A stranger on the swarm's router can put any payload on any key. These are the ones that decoded and did harm
before: a count past a 64-bit integer, ids spelled in other digits. On the in-memory bus (the very nodes the
processes run) and on the pure parts the shells use.
"""

from __future__ import annotations

import numpy as np
import pytest

from swarm import policy_file, wire
from swarm.engine import EVAL_STREAM, Engine, Job, episode_seed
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


def test_a_command_counting_past_a_64_bit_integer_is_counted_and_the_episode_is_the_engines(policies):
    """One `cmd` with `rejected = 2**63` (it killed the coordinator: stored in an int64 array unchecked)."""
    loaded, model = policy_file.load(policies["box"])
    ticks: list[dict] = []
    bus = Bus(RunSpec(model.table, 7, EVAL_STREAM, 1, "lockstep"), loaded.policy, on_env=ticks.append)
    bus.start()
    while bus.world.tick < 30:
        bus.step()
    bus.inject("cmd", 1, _cmd(tick=30, rejected=2**63))
    while not bus.coordinator.done:
        assert bus.now < 600.0, "the run never ended"
        bus.step()
    engine = Engine(model, batch=1, record=True)
    [expected] = engine.run([Job(episode_seed(7, EVAL_STREAM, 0), loaded.policy.episode, 0)])
    assert np.array_equal(np.array([t["poses"] for t in ticks]), np.array(engine.traces[0].poses))
    assert [e.ret for e in bus.coordinator.finished] == [expected.ret]
    assert bus.coordinator.rejected.counts["out of range"] == 1 and bus.world.rejected.counts["out of range"] == 1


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
