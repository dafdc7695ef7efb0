"""Robots on another machine: a network namespace joined by a veth pair, so traffic really crosses an interface.

`swarm up --listen tcp/0.0.0.0:PORT --remote-agents 3,4` runs everything but
robots 3 and 4; they are started inside the other namespace with
`swarm agent --id I --connect tcp/HOST:PORT`, and `swarm status` watches from
there too. Skipped where the machine does not allow network namespaces.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import uuid

import pytest

from conftest import QUICK_SEED, Children, assert_the_engines_episode, last_json, leftovers, lockstep_box
from swarm.net.session import free_tcp_port

pytestmark = pytest.mark.process


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


@pytest.fixture
def other_host():
    """A network namespace at 10.213.S.2 whose veth peer, here, is 10.213.S.1; yields (namespace, host address)."""
    if shutil.which("ip") is None or os.geteuid() != 0:
        pytest.skip("network namespaces need the ip tool and root")
    tag = uuid.uuid4().hex[:6]
    name, here, there = f"sw{tag}", f"vh{tag}", f"vn{tag}"
    subnet = 10 + int(tag, 16) % 200
    if _ip("netns", "add", name).returncode != 0:
        pytest.skip("this machine does not allow network namespaces")
    try:
        steps = [
            ("link", "add", here, "type", "veth", "peer", "name", there),
            ("link", "set", there, "netns", name),
            ("addr", "add", f"10.213.{subnet}.1/24", "dev", here),
            ("link", "set", here, "up"),
            ("netns", "exec", name, "ip", "addr", "add", f"10.213.{subnet}.2/24", "dev", there),
            ("netns", "exec", name, "ip", "link", "set", there, "up"),
            ("netns", "exec", name, "ip", "link", "set", "lo", "up"),
        ]
        for step in steps:
            done = _ip(*step)
            if done.returncode != 0:
                pytest.skip(f"cannot set up a veth pair here: {done.stderr.strip()}")
        yield name, there, f"10.213.{subnet}.1"
    finally:
        _ip("link", "del", here)
        _ip("netns", "del", name)


def _received_bytes(netns: str, device: str) -> int:
    out = _ip("-s", "-j", "-n", netns, "link", "show", device).stdout
    return int(json.loads(out)[0]["stats64"]["rx"]["bytes"])


def test_robots_on_another_host_join_and_the_episode_is_the_engines(other_host, policies, tmp_path):
    netns, device, host = other_host
    ns, port = f"t{uuid.uuid4().hex[:10]}", free_tcp_port()
    record = tmp_path / "ticks.jsonl"
    with Children() as children:
        up = children.start(
            lockstep_box(
                ns,
                policies["box"],
                QUICK_SEED,
                "--listen",
                f"tcp/0.0.0.0:{port}",
                "--remote-agents",
                "3,4",
                "--record",
                str(record),
                "--json",
            )
        )
        before = _received_bytes(netns, device)
        elsewhere = ["ip", "netns", "exec", netns, sys.executable, "-P", "-m", "swarm"]
        remote = [
            children.start([*elsewhere, "agent", "--id", str(i), "--connect", f"tcp/{host}:{port}", "--namespace", ns])
            for i in (3, 4)
        ]
        status = subprocess.run(
            [
                *elsewhere,
                "status",
                "--connect",
                f"tcp/{host}:{port}",
                "--namespace",
                ns,
                "--once",
                "--json",
                "--wait",
                "60",
            ],
            capture_output=True,
            text=True,
            timeout=90,
        )
        out, err = up.communicate(timeout=600)
        remote_errors = [p.communicate(timeout=30)[1] for p in remote]
    assert up.returncode == 0, err
    assert all(p.returncode == 0 for p in remote), remote_errors
    assert status.returncode == 0, status.stderr
    seen = json.loads(status.stdout)
    assert seen["mission"] == "box" and seen["robots"] == 5 and set(seen["alive"]) == {0, 1, 2, 3, 4}
    assert _received_bytes(netns, device) - before > 100_000  # the robots' traffic crossed the interface
    summary = last_json(out)
    assert summary["episodes"] == 1 and summary["successes"] == 1
    assert_the_engines_episode(record, policies["box"], QUICK_SEED)
    assert leftovers(ns) == []
