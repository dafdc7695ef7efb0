"""`swarm up` as an operator meets it: where its processes listen, what is left when its launcher dies, what its
exit status says, what it restarts, and what it refuses before starting anything (issue 11)."""

from __future__ import annotations

import ipaddress
import os
import shutil
import signal
import subprocess
from pathlib import Path

import psutil
import pytest

from conftest import (
    QUICK_SEED,
    SWARM,
    Children,
    SwarmWatch,
    assert_refused,
    assert_the_engines_episode,
    engine_episode,
    last_json,
    leftovers,
    namespace,
    polled,
    swarm_here,
    swarm_up,
    until,
)
from swarm import config, kernels, policy_file, wire
from swarm.launcher.up import any_port, ids_label, reachable, robots_per_process, sweep_logs
from swarm.model import Model
from swarm.net.session import Keys, Outbox, ZenohOptions
from swarm.policy_file import PolicyFile
from swarm.training import train

LOOPBACK = (ipaddress.ip_address("127.0.0.1"), ipaddress.ip_address("::1"))


def up_box(ns: str, policy: Path, *args: str) -> list[str]:
    """`swarm up` of the box mission in namespace ``ns`` with ``policy``, and ``args``."""
    return [*SWARM, "up", "--namespace", ns, "--mission", "box", "--policy", str(policy), *args]


def swarm_processes(launcher: int, count: int, timeout: float) -> list[psutil.Process]:
    """The launcher and its ``count`` children, once all of them are there."""
    children = polled(lambda: (lambda c: c if len(c) >= count else [])(psutil.Process(launcher).children()), timeout)
    assert children, f"the launcher started {len(psutil.Process(launcher).children())} of {count} children"
    return [psutil.Process(launcher), *children]


def listening(proc: psutil.Process) -> list[tuple[str, int]]:
    """The addresses a process listens on: TCP sockets listening, and every bound UDP socket."""
    found = []
    for conn in proc.net_connections(kind="inet"):
        if (conn.type == 1 and conn.status == psutil.CONN_LISTEN) or (conn.type == 2 and not conn.raddr):
            found.append((conn.laddr.ip, conn.laddr.port))
    return found


def wait_listening(procs: list[psutil.Process], timeout: float) -> dict[int, list[tuple[str, int]]]:
    """Every process's listening addresses, once each has at least one (a peer listens once its session opens)."""
    found: dict[int, list[tuple[str, int]]] = {}

    def look() -> bool:
        found.update({p.pid: listening(p) for p in procs})
        return all(found.values())

    polled(look, timeout)
    return found


def exited(procs: list[psutil.Process], timeout: float) -> list[psutil.Process]:
    """Wait until every process has exited (reaped or not); the ones that have not."""
    running: list[psutil.Process] = []

    def gone() -> bool:
        running[:] = [p for p in procs if _running(p)]
        return not running

    polled(gone, timeout)
    return running


def _running(proc: psutil.Process) -> bool:
    try:
        return proc.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


@pytest.mark.process
def test_every_process_listens_only_on_loopback_and_a_stop_from_outside_is_a_failed_run(policies, tmp_path):
    """Without --listen no process of the swarm is bound to a wildcard address (zenoh's own default for a
    peer is every interface). A stop put from outside ends the run with exit 1 naming who stopped it, and the
    robots that left on it are not restarted. (And a team of five, the default, runs every law interpreted: no
    process pays numba's start.)"""
    ns = namespace()
    with Children() as children:
        up = children.start(up_box(ns, policies["box"], "--episodes", "0", "--json"))
        procs = swarm_processes(up.pid, 7, timeout=60)
        assert {child_label(p.cmdline()): laws_of(p) for p in procs[1:]} == dict.fromkeys(
            ["coordinator", "world", "0", "1", "2", "3", "4"], "interpreted"
        )
        bound = wait_listening(procs, timeout=60)
        assert all(bound.values()), bound
        for pid, addresses in bound.items():
            for ip, port in addresses:
                assert ipaddress.ip_address(ip) in LOOPBACK, (pid, ip, port, psutil.Process(pid).cmdline())
        (router_port,) = {port for _, port in listening(procs[0])}
        keys = Keys(ns)
        with ZenohOptions("client", (f"tcp/127.0.0.1:{router_port}",)).open(wait=10) as session:
            # Without access control a stranger may pose as the operator's bridge: it is obeyed, but not unseen.
            watch = SwarmWatch(session, keys)
            watch.wait_for_status(lambda s: s["tick"] > 10, 60)
            token = session.liveliness().declare_token(keys.alive("bridge", "gcs"))
            session.put(
                keys.robot(0, "override"),
                wire.encode("override", tick=0, robot=0, mode="hold", armed=True, velocity=[0.0, 0.0]),
            )
            status = watch.wait_for_status(lambda s: s["overrides"], 30)
            assert status["overrides"] == [
                {"robot": 0, "override": "hold", "mode": "HOLD", "session": "unknown", "bridge": "bridge/gcs"}
            ]  # a plain put names no session
            token.undeclare()
            watch.close()
            zid = str(session.info.zid())  # named by the sender (zenoh's source info)
            Outbox(session).put(keys.stop, wire.encode("stop", tick=0, reason="intruder"), sourced=True)
            out, err = up.communicate(timeout=60)
    assert up.returncode == 1, err
    line = err.strip().splitlines()[-1]
    assert line.startswith(
        "swarm: error: the run was stopped from outside: a stop "
        f"message ('intruder') from session {zid}, after 0 episodes"
    )
    assert last_json(out)["restarts"] == 0
    logs = Path(line.rpartition("(logs kept in ")[2].rstrip(")"))
    assert "robot 0: override hold, from session unknown (bridge/gcs)" in (logs / "robot-0.log").read_text()
    shutil.rmtree(logs)
    assert leftovers(ns) == []


def test_children_listen_where_the_router_does():
    assert any_port("tcp/127.0.0.1:7447") == "tcp/127.0.0.1:0"
    assert any_port("tcp/0.0.0.0:7447") == "tcp/0.0.0.0:0"  # all interfaces: the user asked for them
    assert any_port("tls/[::1]:7447#iface=lo") == "tls/[::1]:0#iface=lo"
    assert any_port("unixsock-stream/tmp/sock") == "tcp/127.0.0.1:0"
    assert reachable("tcp/0.0.0.0:7447") == "tcp/127.0.0.1:7447"
    assert reachable("tcp/[::]:7447") == "tcp/[::1]:7447"
    assert reachable("tls/10.0.0.2:7447") == "tls/10.0.0.2:7447"


@pytest.mark.process
def test_a_killed_launcher_takes_its_swarm_and_its_learners_lock_with_it(tmp_path):
    """SIGKILL of `swarm up --learn`: every child stops within the lease, the checkpoint's lock goes with the
    learner, and the log folder left behind is removed by the next launcher. While the learner runs, a second
    learner on its checkpoint is refused before it starts anything."""
    ns, checkpoint, temp = namespace(), tmp_path / "learned.json", tmp_path / "tmp"
    temp.mkdir()
    env = {**os.environ, "TMPDIR": str(temp)}
    with Children() as children:
        up = subprocess.Popen(
            swarm_up(
                "--namespace",
                ns,
                "--mission",
                "box",
                "--learn",
                "--episodes",
                "50",
                "--checkpoint",
                str(checkpoint),
                "--clock",
                "lockstep",
                "--json",
            ),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
            env=env,
        )
        children.procs.append(up)
        procs = swarm_processes(up.pid, 7, timeout=60)
        lock = policy_file.lock_path(checkpoint)
        until(checkpoint.exists, 60, "no episode was learned")
        assert lock.read_text().strip() == str(procs[1].pid)  # the coordinator holds it
        second = subprocess.run(
            swarm_up(
                "--namespace", namespace(), "--mission", "box", "--learn", "--resume", "--checkpoint", str(checkpoint)
            ),
            capture_output=True,
            text=True,
            timeout=60,
            stdin=subprocess.DEVNULL,
        )
        assert second.returncode == 2
        assert second.stderr.strip() == (
            f"swarm: error: --checkpoint {checkpoint} is being written by another "
            f"learner (pid {procs[1].pid}): stop it first, or choose another "
            "--checkpoint"
        )
        up.kill()
        up.communicate(timeout=10)
        alive = exited(procs[1:], timeout=30.0)  # by the lease (2 s); the bound is generous for a busy machine
    assert alive == [], alive
    assert leftovers(ns) == []
    assert not lock.exists()
    left = list(temp.glob("swarm-up-*"))
    assert len(left) == 1 and left[0].name.startswith(f"swarm-up-{up.pid}-")
    mine = temp / f"swarm-up-{os.getpid()}-x"  # a launcher still running keeps its folder
    mine.mkdir()
    assert sweep_logs(temp) == left and list(temp.glob("swarm-up-*")) == [mine]


@pytest.mark.process
def test_a_paused_launcher_still_reports_every_episode(policies):
    """SIGSTOP of the launcher for its whole run: the children finish the episode without it; after SIGCONT it
    reports that episode (from the coordinator's own account) and exits 0."""
    ns = namespace()
    with Children() as children:
        up = children.start(
            up_box(ns, policies["box"], "--episodes", "1", "--clock", "lockstep", "--seed", str(QUICK_SEED), "--json")
        )
        procs = swarm_processes(up.pid, 7, timeout=60)
        wait_listening(procs, timeout=60)
        up.send_signal(signal.SIGSTOP)
        try:
            alive = exited(procs[1:], timeout=90)  # zombies: their parent cannot reap them while stopped
        finally:
            up.send_signal(signal.SIGCONT)
        out, err = up.communicate(timeout=60)
    assert alive == []
    assert up.returncode == 0, err
    summary = last_json(out)
    assert summary["episodes"] == 1 and summary["successes"] == 1 and summary["restarts"] == 0
    assert summary["returns"] == [engine_episode(policies["box"], QUICK_SEED)[1]]  # the very episode the swarm ran
    assert leftovers(ns) == []


@pytest.mark.process
def test_a_failed_run_keeps_its_logs_and_names_them(policies, tmp_path):
    """The world killed: exit 1, the line names the folder its logs are kept in; a finished run leaves none."""
    ns, temp = namespace(), tmp_path / "tmp"
    temp.mkdir()
    env = {**os.environ, "TMPDIR": str(temp)}
    with Children() as children:
        up = subprocess.Popen(
            swarm_up(
                "--namespace", ns, "--mission", "box", "--policy", str(policies["box"]), "--episodes", "0", "--json"
            ),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
            env=env,
            text=True,
        )
        children.procs.append(up)
        procs = swarm_processes(up.pid, 7, timeout=60)
        wait_listening(procs, timeout=60)
        world = next(p for p in procs[1:] if p.cmdline()[3:5] == ["swarm.launcher.child", "world"])
        world.kill()
        out, err = up.communicate(timeout=60)
    assert up.returncode == 1, err
    (logs,) = temp.glob("swarm-up-*")
    line = err.strip().splitlines()[-1]
    assert line.startswith("swarm: error: world exited with code -9") and line.endswith(f"(logs kept in {logs})")
    assert (logs / "world.log").exists() and (logs / "coordinator.log").exists()
    done = subprocess.run(
        swarm_up(
            "--namespace",
            namespace(),
            "--mission",
            "box",
            "--policy",
            str(policies["box"]),
            "--episodes",
            "1",
            "--clock",
            "lockstep",
            "--seed",
            str(QUICK_SEED),  # the test is about the folder, not the run
            "--json",
        ),
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
        env=env,
    )
    assert done.returncode == 0, done.stderr
    assert list(temp.glob("swarm-up-*")) == [logs]  # the finished run's folder is gone; the failed one's kept


@pytest.mark.parametrize(
    "args, message",
    [
        (["--clock", "lockstep", "--speed", "inf"], "--speed must be above 0 and at most 100"),
        (["--speed", "nan"], "--speed must be above 0 and at most 100"),
        (["--speed", "1e9"], "--speed must be above 0 and at most 100"),
        (["--seed", "99999999999999999999999"], "--seed must be at most 9223372036854775807"),
        (["--episodes", "99999999999999999999999"], "--episodes must be at most 9223372036854775807"),
        (["--seed", "-1"], "--seed must be at least 0"),
        (["--zenoh-config", "{bad_listen}"], "zenoh cannot open a session on tcp/999.1.1.1:7447"),
        (["--listen", "tcp/999.1.1.1:7447"], "zenoh cannot open a session on tcp/999.1.1.1:7447"),
        (["--listen", "{taken}"], "zenoh cannot open a session on {taken}"),
    ],
)
def test_bad_options_are_refused_before_anything_starts(args, message, tmp_path):
    """Each a one-line error and exit 2, before training (none was asked for: no --policy) or any process."""
    import socket

    bad_listen = tmp_path / "bad.json5"
    bad_listen.write_text('{ listen: { endpoints: ["tcp/999.1.1.1:7447"] } }')
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        taken = f"tcp/127.0.0.1:{holder.getsockname()[1]}"
        fill = {"bad_listen": str(bad_listen), "taken": taken}
        args = [a.format(**fill) for a in args]
        temp = tmp_path / "tmp"
        temp.mkdir()
        done = swarm_here("up", "--mission", "box", *args, cwd=tmp_path)
    assert_refused(done, message.format(**fill))  # no process started
    assert "training" not in done.stderr and list(temp.iterdir()) == []  # no training, no run's folder


@pytest.mark.process
def test_memory_stays_bounded_under_a_flood(policies):
    """Waves of hostile payloads (some oversized) on every key: each counted, and the swarm's resident memory
    after them within 20 % of before (benchmarks/flood_memory.py prints the full figure)."""
    import numpy as np
    import zenoh

    ns = namespace()
    keys = Keys(ns)
    rng = np.random.default_rng(3)
    targets = [keys.robot(i, part) for i in range(5) for part in ("odom", "state", "cmd", "override")]
    targets += [keys.behavior, keys.params]  # (not the env and status keys: the test's own watch listens there)
    with Children() as children:
        up = children.start(up_box(ns, policies["box"], "--episodes", "0", "--json"))
        procs = swarm_processes(up.pid, 7, timeout=60)
        (router_port,) = {port for _, port in wait_listening(procs, timeout=60)[up.pid]}
        with ZenohOptions("client", (f"tcp/127.0.0.1:{router_port}",)).open(wait=10) as session:
            watch = SwarmWatch(session, keys)
            watch.wait_for_status(lambda s: s["tick"] > 10, 60)
            before = sum(p.memory_info().rss for p in procs)
            sent = 0
            for _ in range(2):
                for _ in range(10_000):
                    big = rng.random() < 0.04
                    payload = rng.bytes(wire.MAX_PAYLOAD + 1000 if big else int(rng.integers(1, 300)))
                    session.put(
                        targets[int(rng.integers(len(targets)))],
                        payload,
                        congestion_control=zenoh.CongestionControl.BLOCK,
                    )
                    sent += 1
            # each payload is refused by every listener of its key: at least once
            tick = watch.wait_for_status(lambda s: s["rejected"]["total"] >= sent, 60)["tick"]
            watch.wait_for_status(lambda s: s["tick"] >= tick + 60, 60)  # two more seconds of the run, settled
            after = sum(p.memory_info().rss for p in procs)
            watch.close()
        up.send_signal(signal.SIGINT)
        up.communicate(timeout=60)
    assert up.returncode == 130
    assert after <= 1.2 * before, (before / 1e6, after / 1e6)
    assert leftovers(ns) == []


def test_robots_share_processes_past_robot_processes():
    """One process a robot up to emulator.robot_processes robots; past it ceil(N / emulator.shared_processes) robots
    to a process."""
    emulator = {"robot_processes": 20, "shared_processes": 5}
    teams = (2, 5, 20, 21, 40, 41, 50, 100)
    assert [robots_per_process(n, emulator) for n in teams] == [1, 1, 1, 5, 8, 9, 10, 20]


def test_a_packed_process_is_named_by_runs_of_its_ids_in_a_name_a_file_system_takes():
    """A process of many robots names its log by runs of its ids (67 ids spelled out, 134-199, passed the file
    system's 255 bytes and `swarm up --robots 200` died); with robots remote among them, by its first and last."""
    assert [ids_label([3]), ids_label(list(range(134, 200))), ids_label([0, 2, 4, 5, 6, 7, 8, 9])] == [
        "3",
        "134-199",
        "0,2,4-9",
    ]
    assert ids_label(list(range(0, 400, 2))) == "0-398"  # (every other one remote)
    labels = [ids_label(list(range(a, min(a + 334, 1000)))) for a in range(0, 1000, 334)]
    assert labels == ["0-333", "334-667", "668-999"]


def child_label(argv: list[str]) -> str:
    """A child of ``swarm up`` by its command line: its role (``python -P -m MODULE ROLE``), or a robot process's
    ids."""
    return argv[argv.index("--ids") + 1] if "--ids" in argv else argv[4]


def laws_of(proc) -> str | None:
    """How a child runs the laws, as its launcher set them: ``SWARM_LAWS`` in its environment."""
    return proc.environ().get(kernels.INTERPRETED)


@pytest.mark.process
def test_a_large_team_packs_its_robots_and_joins_as_clients(tmp_path):
    """The layout of a big team, at five robots by its constants (3 robots to a mesh, 2 robot processes, the laws
    interpreted up to 10 robots × team size): the robots share two processes (3 + 2), every child is a client of the
    router (no mesh), none listens, only the process of 2 robots runs the laws interpreted (the world and the
    coordinator compute for 5 × 5), and the lockstep episode is still the engine's, tick for tick."""
    emulator = {"mesh_robots": 3, "robot_processes": 2, "shared_processes": 2, "interpreted_laws": 10}
    table = config.merge(config.load("box"), {"emulator": emulator, "mission": {"duration": 3.0}}, "test")
    model = Model.from_config(table)
    policy, _ = train(model, episodes=10, seed=3)
    path = tmp_path / "big.json"
    policy_file.save(path, PolicyFile("box", model.table, policy, 3, 10), model)
    ns, record = namespace(), tmp_path / "run.jsonl"
    argv = up_box(ns, path, "--clock", "lockstep", "--episodes", "1", "--seed", "7", "--record", str(record))
    with Children() as children:
        up = children.start([*argv, "--json"])
        procs = swarm_processes(up.pid, 4, timeout=60)[1:]  # coordinator, world, two robot processes
        lines = [" ".join(p.cmdline()) for p in procs]
        agents = sorted(line.partition("--ids ")[2].split()[0] for line in lines if " agent " in line)
        assert agents == ["0,1,2", "3,4"], lines
        assert all("--mode client" in line and "--listen" not in line for line in lines), lines
        laws = {child_label(p.cmdline()): laws_of(p) for p in procs}
        assert laws == {"coordinator": None, "world": None, "0,1,2": None, "3,4": "interpreted"}, lines
        out, err = up.communicate(timeout=600)
    assert up.returncode == 0, err
    assert_the_engines_episode(record, path, 7)
    assert leftovers(ns) == []
