"""Security (issue 4): a swarm over real TLS with access control, from the shipped examples.

The certificates come from ``examples/secure/make-certs.sh`` (openssl); the
router and member configs are the examples', their namespace rewritten to the
test's. Without the right credentials a participant cannot join; with a
watcher's it joins and hears the swarm, but nothing it puts reaches anyone:
not a forged command, not a stop. A member's put does arrive (it is counted),
so the test would see a leak.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import threading
from contextlib import ExitStack
from pathlib import Path

import msgpack
import pytest
import zenoh

from conftest import Children, assert_the_engines_episode, last_json, leftovers, lockstep_box, namespace, swarm_up
from swarm import wire
from swarm.errors import SwarmError
from swarm.net.session import Keys, Outbox, ZenohOptions, free_tcp_port

pytestmark = pytest.mark.process

REPO = Path(__file__).resolve().parent.parent
EXAMPLES = REPO / "examples" / "secure"


@pytest.fixture(scope="module")
def certificates(tmp_path_factory) -> Path:
    """The examples' directory, copied, with throwaway certificates made by its script (and a rogue CA's)."""
    where = tmp_path_factory.mktemp("secure")
    shutil.copytree(EXAMPLES, where, dirs_exist_ok=True)
    roles = ["coordinator", "world", "robot"]
    for directory, names in (("certs", ["member", "viewer", "bridge", *roles]), ("rogue", ["member"])):
        done = subprocess.run(
            ["sh", str(where / "make-certs.sh"), directory, *names],
            cwd=where,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert done.returncode == 0, done.stderr
    return where


def configs(where: Path, scheme: str, ns: str) -> Path:
    """The example configs of ``scheme`` with access control on namespace ``ns``, and two intruders' configs."""
    out = where / f"{scheme}-{ns}"
    out.mkdir()
    for name in ("router", "member", "viewer", "bridge", "coordinator", "world", "robot"):
        text = (where / scheme / f"{name}.json5").read_text()
        (out / f"{name}.json5").write_text(text.replace('"swarm/', f'"{ns}/'))
    tls: dict = {"root_ca_certificate": "certs/ca.pem"}
    if scheme == "mtls":  # no certificate at all; a member's name on a certificate of another CA
        tls["enable_mtls"] = True
        strangers = {
            "intruder": {"link": {"tls": tls}},
            "forger": {
                "link": {
                    "tls": {
                        **tls,
                        "connect_private_key": "rogue/member-key.pem",
                        "connect_certificate": "rogue/member.pem",
                    }
                }
            },
        }
    else:  # no password at all; a member's name with a wrong password
        strangers = {
            "intruder": {"link": {"tls": tls}},
            "forger": {"link": {"tls": tls}, "auth": {"usrpwd": {"user": "member", "password": "guess"}}},
        }
    for name, transport in strangers.items():
        (out / f"{name}.json5").write_text(json.dumps({"transport": transport}))
    return out


def session_as(where: Path, config: Path, endpoint: str, wait: float = 2.0):
    """A client session with ``config`` (run in ``where``: the configs' paths are relative to it)."""
    here = os.getcwd()
    os.chdir(where)
    try:
        return ZenohOptions("client", (endpoint,), config_file=config).open(wait=wait)
    finally:
        os.chdir(here)


@pytest.mark.parametrize("scheme", ["mtls", "password"])
def test_with_access_control_only_members_join_and_command(scheme, certificates, policies, tmp_path):
    ns, port = namespace(), free_tcp_port()
    endpoint, keys = f"tls/127.0.0.1:{port}", Keys(ns)
    conf = configs(certificates, scheme, ns)
    record = tmp_path / "ticks.jsonl"
    with Children() as children:
        up = subprocess.Popen(
            lockstep_box(
                ns,
                policies["box"],
                7,
                "--listen",
                endpoint,
                "--zenoh-config",
                str(conf / "router.json5"),
                "--member-config",
                str(conf / "member.json5"),
                "--record",
                str(record),
                "--json",
            ),
            cwd=certificates,  # the installed swarm, from the examples' directory
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            stdin=subprocess.DEVNULL,
        )
        children.procs.append(up)
        with session_as(certificates, conf / "viewer.json5", endpoint, wait=30) as viewer, ExitStack() as later:
            ticks: list[int] = []
            heard = threading.Event()

            def on_env(sample) -> None:
                ticks.append(msgpack.unpackb(sample.payload.to_bytes())["tick"])
                if ticks[-1] >= 5:
                    heard.set()

            sub = viewer.declare_subscriber(keys.env, on_env)  # first: a lockstep episode is over in seconds
            member = later.enter_context(session_as(certificates, conf / "member.json5", endpoint, wait=30))
            bridge = later.enter_context(session_as(certificates, conf / "bridge.json5", endpoint, wait=30))
            token = bridge.liveliness().declare_token(keys.alive("bridge", "gcs"))  # an operator's bridge is up
            assert heard.wait(60), "the viewer heard nothing: it should be let in to listen"
            forged = wire.encode(
                "cmd",
                tick=ticks[-1] + 1000,
                epoch=0,
                robot=1,
                linear=0.2,
                angular=1.0,
                share=0.0,
                rejected=0,
                horizon=0,
                sights=[],
            )  # had it reached the world: a "future tick", counted
            block = zenoh.CongestionControl.BLOCK
            for _ in range(3):
                viewer.put(keys.robot(1, "cmd"), forged, congestion_control=block)
                viewer.put(keys.robot(0, "odom"), b"\xc1 garbage", congestion_control=block)
                viewer.put(keys.stop, wire.encode("stop", tick=0, reason="forged"), congestion_control=block)
            member.put(keys.robot(0, "odom"), b"\xc1 garbage", congestion_control=block)  # a member's arrives
            hold = wire.encode("override", tick=0, robot=1, mode="hold", armed=False, velocity=[0.0, 0.0])
            for _ in range(3):  # had it reached robot 1: held still, and the episode not the engine's
                member.put(keys.robot(1, "override"), hold, congestion_control=block)
            forged_at = ticks[-1]
            for stranger in ("intruder", "forger"):
                with pytest.raises(SwarmError, match="cannot open a session"):
                    session_as(certificates, conf / f"{stranger}.json5", endpoint).close()
            out, err = up.communicate(timeout=600)
            sub.undeclare()
            token.undeclare()
    assert ticks[-1] > forged_at + 30  # the episode ran on after the forgeries (100 ms or more): they had time to act
    assert up.returncode == 0, err
    summary = last_json(out)
    assert summary["episodes"] == 1 and summary["successes"] == 1  # the forged stop stopped nothing
    assert summary["rejected_messages"] == 1  # the member's garbage, by robot 0; nothing of the viewer's
    assert_the_engines_episode(record, policies["box"], 7)  # the forged command drove nothing
    assert leftovers(ns) == []


@pytest.mark.parametrize("scheme", ["mtls", "password"])
def test_with_access_control_the_bridge_identity_overrides_and_is_named(scheme, certificates, policies):
    """The ACL's bridge identity holds a robot: it obeys, and the status (the live view) names the override and the
    session it came from."""
    ns, port = namespace(), free_tcp_port()
    endpoint, keys = f"tls/127.0.0.1:{port}", Keys(ns)
    conf = configs(certificates, scheme, ns)
    with Children() as children:
        up = subprocess.Popen(
            swarm_up(
                "--namespace",
                ns,
                "--mission",
                "box",
                "--policy",
                str(policies["box"]),
                "--episodes",
                "0",
                "--listen",
                endpoint,
                "--zenoh-config",
                str(conf / "router.json5"),
                "--member-config",
                str(conf / "member.json5"),
                "--json",
            ),
            cwd=certificates,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            stdin=subprocess.DEVNULL,
        )
        children.procs.append(up)
        with session_as(certificates, conf / "bridge.json5", endpoint, wait=30) as bridge:
            from conftest import SwarmWatch

            watch = SwarmWatch(bridge, keys)
            watch.wait_for_status(lambda s: s["tick"] > 10, 60)
            token = bridge.liveliness().declare_token(keys.alive("bridge", "gcs"))
            hold = wire.encode("override", tick=0, robot=2, mode="hold", armed=False, velocity=[0.0, 0.0])
            Outbox(bridge).put(keys.robot(2, "override"), hold, sourced=True)
            status = watch.wait_for_status(lambda s: s["overrides"], 30)
            assert status["overrides"] == [
                {
                    "robot": 2,
                    "override": "hold (disarmed)",
                    "mode": "DISARMED",
                    "session": str(bridge.info.zid()),
                    "bridge": "bridge/gcs",
                }
            ]
            first, tick = watch.envs[-1][1]["poses"][2], len(watch.envs)
            watch.wait_for(lambda w: len(w.envs) >= tick + 30, 60)  # a second of ticks
            assert watch.envs[-1][1]["poses"][2] == first  # robot 2 stands still
            watch.close()
            token.undeclare()
        up.send_signal(signal.SIGINT)
        out, err = up.communicate(timeout=60)
    assert up.returncode == 130, err
    assert leftovers(ns) == []


@pytest.mark.parametrize("scheme", ["mtls", "password"])
def test_with_one_identity_a_role_each_writes_only_its_own_keys(scheme, certificates, policies, tmp_path, box):
    """`--member-config '{role}.json5'`: the coordinator, the world and the robots each their own identity. A robot
    identity gone rogue answers `coord/run` with another run and puts near-future environment, parameters and
    odometry (within every window: only the router can stop them); a world identity puts a behavior and a stop.
    None of it reaches anyone: a viewer asking `coord/run` hears the coordinator alone, the episode is the engine's,
    nothing is counted as rejected (nothing arrived), the stop stopped nothing."""
    from swarm.engine import EVAL_STREAM
    from swarm.run import RunSpec

    ns, port = namespace(), free_tcp_port()
    endpoint, keys = f"tls/127.0.0.1:{port}", Keys(ns)
    conf = configs(certificates, scheme, ns)
    record = tmp_path / "ticks.jsonl"
    argv = lockstep_box(ns, policies["box"], 7, "--listen", endpoint, "--zenoh-config", str(conf / "router.json5"))
    argv += ["--member-config", str(conf / "{role}.json5"), "--record", str(record), "--json"]
    with Children() as children:
        up = subprocess.Popen(
            argv, cwd=certificates, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL
        )
        children.procs.append(up)
        with session_as(certificates, conf / "viewer.json5", endpoint, wait=30) as viewer, ExitStack() as later:
            envs: list[dict] = []
            heard = threading.Event()

            def on_env(sample) -> None:
                envs.append(msgpack.unpackb(sample.payload.to_bytes()))
                if envs[-1]["tick"] >= 5:
                    heard.set()

            sub = viewer.declare_subscriber(keys.env, on_env)
            robot = later.enter_context(session_as(certificates, conf / "robot.json5", endpoint, wait=30))
            world = later.enter_context(session_as(certificates, conf / "world.json5", endpoint, wait=30))
            rogue = str(robot.info.zid())
            forged_run = RunSpec(box.table, 8, EVAL_STREAM, 1, "lockstep").encode()
            answer = robot.declare_queryable(keys.run, lambda query: query.reply(keys.run, forged_run))
            assert heard.wait(60), "the viewer heard nothing"
            t = envs[-1]["tick"]
            env = {k: v for k, v in envs[-1].items() if k not in ("v", "k")}
            block = zenoh.CongestionControl.BLOCK
            for k in range(t + 1, t + 4):
                robot.put(keys.env, wire.encode("env", **(env | {"tick": k, "ended": True})), congestion_control=block)
                robot.put(keys.params, wire.encode("params", tick=k, epoch=0, theta=0.9, phi=[0.0, 0.0]))
                odom = dict(tick=k, robot=0, pose=[0.0, 0.0, 0.0], ids=[], centres=[], lag=0, sights=[])
                robot.put(keys.robot(0, "odom"), wire.encode("odom", **odom), congestion_control=block)
            world.put(keys.stop, wire.encode("stop", tick=0, reason="forged"), congestion_control=block)
            repliers = {
                str(r.replier_id.zid)
                for r in viewer.get(
                    keys.run, target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE, timeout=5.0
                )
                if r.ok is not None
            }
            forged_at = envs[-1]["tick"]
            out, err = up.communicate(timeout=600)
            answer.undeclare()
            sub.undeclare()
    assert rogue not in repliers and len(repliers) == 1, repliers
    assert envs[-1]["tick"] > forged_at + 30
    assert up.returncode == 0, err
    summary = last_json(out)
    assert summary["episodes"] == 1 and summary["successes"] == 1
    assert summary["rejected_messages"] == 0
    assert_the_engines_episode(record, policies["box"], 7)
    assert leftovers(ns) == []
