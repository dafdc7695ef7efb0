"""Foxglove, recorded and live: `swarm up --record FILE.mcap` read back with the mcap reader (channels, Foxglove's
schemas, a message per tick), and `swarm up --foxglove` served to a foxglove.websocket.v1 client of the test's own."""

from __future__ import annotations

import asyncio
import json
import signal
import struct
import subprocess
import time
from pathlib import Path

import pytest
import websockets
from mcap.reader import make_reader

from conftest import SWARM, Children, assert_refused, made_once, namespace, swarm_here
from swarm import policy_file
from swarm.commands.offline import recording_name
from swarm.evaluation import evaluate, policies_to_compare
from swarm.launcher.foxglove import stamp
from swarm.net.session import free_tcp_port

ROBOTS = 5
SCHEMAS = {
    "/arena": "foxglove.SceneUpdate",
    **{f"/robot/{i}/pose": "foxglove.PoseInFrame" for i in range(ROBOTS)},
    **{f"/robot/{i}/command": "swarm.Command" for i in range(ROBOTS)},
    "/swarm/behavior": "swarm.Behavior",
    "/swarm/switches": "foxglove.Log",
    "/swarm/env": "swarm.env",
    "/swarm/status": "swarm.status",
}


UP = ["up", "--episodes", "1", "--clock", "lockstep", "--seed", "3"]


@pytest.fixture(scope="session")
def recording(short_box, shared_dir) -> tuple[Path, dict]:
    """A lockstep run of one episode recorded to MCAP, and the run's JSON outcome (run once per test run)."""
    with made_once(shared_dir, "recording") as where:
        if where is not None:
            done = subprocess.run(
                [*SWARM, *UP, "--policy", str(short_box), "--record", "run.mcap", "--json", "--namespace", namespace()],
                capture_output=True,
                text=True,
                timeout=800,
                cwd=where,
                stdin=subprocess.DEVNULL,
            )
            assert done.returncode == 0, done.stderr
            (where / "outcome.json").write_text(done.stdout.strip().splitlines()[-1])
    where = shared_dir / "recording"
    return where / "run.mcap", json.loads((where / "outcome.json").read_text())


@pytest.mark.process
def test_a_recording_holds_every_tick_on_foxgloves_schemas(recording, short_box):
    record, outcome = recording
    with record.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    channels = {c.topic: c for c in summary.channels.values()}
    assert {topic: summary.schemas[c.schema_id].name for topic, c in channels.items()} == SCHEMAS
    assert channels["/arena"].message_encoding == "protobuf" and channels["/swarm/behavior"].message_encoding == "json"
    counts = {topic: summary.statistics.channel_message_counts.get(c.id, 0) for topic, c in channels.items()}
    ticks = counts["/arena"]
    # An episode of 6 s is 182 steps of 0.033 s: the world's environment at each tick of it, each robot's pose with it,
    # each robot's command for each (lockstep loses none), a switch at least at the start.
    assert outcome["episodes"] == 1 and ticks >= 182 and counts["/swarm/env"] == ticks
    assert all(counts[f"/robot/{i}/pose"] == ticks for i in range(ROBOTS))
    assert all(counts[f"/robot/{i}/command"] >= ticks - 1 for i in range(ROBOTS))
    assert counts["/swarm/switches"] >= 1 and counts["/swarm/behavior"] >= 1 and counts["/swarm/status"] >= 1
    dt = policy_file.load(short_box)[1].dt
    with record.open("rb") as f:
        times = {
            channel.topic: [message.log_time for _, _, message in messages]
            for channel, messages in _by_channel(make_reader(f).iter_messages())
        }
    arena = times["/arena"]
    assert arena == sorted(arena) and arena[1] - arena[0] == round(dt * 1e9)  # the run's time, tick by tick
    assert max(max(t) for t in times.values()) < arena[-1] + 1e9  # every message stamped with the run's time
    again = subprocess.run(
        [*SWARM, *UP, "--policy", str(short_box), "--record", str(record)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=record.parent,
    )
    assert again.returncode == 2 and "exists" in again.stderr  # never written over


def _by_channel(messages) -> list:
    grouped: dict = {}
    for schema, channel, message in messages:
        grouped.setdefault(channel.id, (channel, []))[1].append((schema, channel, message))
    return list(grouped.values())


@pytest.mark.process
def test_a_recording_plays_back_in_the_live_view_at_its_speed(recording):
    record, outcome = recording
    started = time.monotonic()
    done = subprocess.run(
        [*SWARM, "replay", str(record), "--speed", "12"], capture_output=True, text=True, timeout=60, cwd=record.parent
    )
    took = time.monotonic() - started
    assert done.returncode == 0, done.stderr
    with record.open("rb") as f:
        summary = make_reader(f).get_summary()
    ticks = next(
        summary.statistics.channel_message_counts[c.id] for c in summary.channels.values() if c.topic == "/arena"
    )
    assert f"replayed {ticks} ticks of" in done.stderr
    assert f"episode 0: return {outcome['returns'][0]:.2f}" in done.stdout + done.stderr  # the live view's own line
    assert took >= 6.0 / 12  # 6 s of run time at 12 times its pace: paced, not dumped (a busy machine is slower)


@pytest.mark.process
@pytest.mark.parametrize(
    "args, message",
    [
        (["nowhere.mcap"], "no such file"),
        (["run.json"], "corrupt"),
        (["ticks.jsonl"], "holds JSON lines (swarm up --record with a name not ending .mcap)"),
        (["run.mcap", "--speed", "0"], "--speed must be above 0"),
        (["run.mcap", "--foxglove", "8765:x"], "--foxglove"),
    ],
)
def test_a_bad_replay_is_a_one_line_error(recording, args, message):
    record, _ = recording
    (record.parent / "run.json").write_text("{}")
    (record.parent / "ticks.jsonl").write_text('{"tick": 0, "step": 0}\n{"tick": 1, "step": 1}\n')  # (--record FILE)
    assert_refused(swarm_here("replay", *args, cwd=record.parent), message)


async def _watch(port: int, deadline: float) -> tuple[dict, list[bytes]]:
    """Connect as the Foxglove app does, take the channels of its first advertisement (all of them: a server
    starts once its channels are made), subscribe to the arena, and return the channels and the first messages."""
    while True:
        try:
            ws = await websockets.connect(
                f"ws://127.0.0.1:{port}", subprotocols=["foxglove.websocket.v1", "foxglove.sdk.v1"], open_timeout=2
            )
            break
        except (OSError, websockets.exceptions.InvalidHandshake):
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.3)  # how often to try again, until the deadline
    async with ws:
        message: dict = {}
        while message.get("op") != "advertise":
            message = json.loads(await asyncio.wait_for(ws.recv(), deadline - time.monotonic()))
        channels = {c["topic"]: c for c in message["channels"]}
        assert "/arena" in channels, sorted(channels)
        subscriptions = [{"id": 1, "channelId": channels["/arena"]["id"]}]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
        got: list[bytes] = []
        while len(got) < 3:
            message = await asyncio.wait_for(ws.recv(), deadline - time.monotonic())
            if isinstance(message, bytes):
                got.append(message)
        return channels, got


@pytest.mark.process
def test_a_foxglove_client_sees_the_channels_and_receives_the_scene(short_box, tmp_path):
    port = free_tcp_port()
    with Children() as children:
        up = children.start(
            [
                *SWARM,
                "up",
                "--policy",
                str(short_box),
                "--clock",
                "realtime",
                "--foxglove",
                f"127.0.0.1:{port}",
                "--namespace",
                namespace(),
                "--json",
            ]
        )
        channels, messages = asyncio.run(_watch(port, time.monotonic() + 60))
        up.send_signal(signal.SIGINT)
        _, err = up.communicate(timeout=60)
    assert set(SCHEMAS) <= set(channels), sorted(channels)
    assert channels["/arena"]["schemaName"] == "foxglove.SceneUpdate" and channels["/arena"]["encoding"] == "protobuf"
    for message in messages:
        op, subscription, ns = struct.unpack_from("<BIQ", message)
        assert (op, subscription) == (1, 1) and len(message) > 13 + 100  # a scene: five robots and more
    assert up.returncode == 130, err


def test_a_bad_foxglove_address_is_refused_before_any_work(tmp_path):
    assert_refused(swarm_here("up", "--mission", "box", "--foxglove", "localhost:http", cwd=tmp_path), "--foxglove")


@pytest.mark.process
def test_a_replay_serves_the_recorded_channels_to_foxglove(recording):
    record, _ = recording
    port = free_tcp_port()
    with Children() as children:
        replay = children.start([*SWARM, "replay", str(record), "--foxglove", f"127.0.0.1:{port}"])
        channels, messages = asyncio.run(_watch(port, time.monotonic() + 30))
        replay.communicate(timeout=60)  # 6 s of run time at its own pace
    assert set(SCHEMAS) <= set(channels) and channels["/arena"]["schemaName"] == "foxglove.SceneUpdate"
    assert all(struct.unpack_from("<BI", m) == (1, 1) for m in messages) and replay.returncode == 0


@pytest.mark.process
def test_eval_records_every_episode_of_every_policy_as_the_engine_ran_it(short_box, tmp_path):
    """`swarm eval --record DIR`: one recording per policy and episode, on the live run's schemas; the trained
    policy's first episode step for step the engine's (commands, energy, switches), and the evaluation's figures
    the same as without recording."""
    out = tmp_path / "episodes"
    done = subprocess.run(
        [*SWARM, "eval", "--mission", "box", "--policy", str(short_box), "--episodes", "2", "--record", str(out),
         "--json", "--plot", str(tmp_path / "eval.png")],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    loaded, model = policy_file.load(short_box)
    policies = policies_to_compare(model, loaded.policy)
    assert sorted(p.relative_to(out) for p in out.rglob("*.mcap")) == sorted(
        recording_name(p.name, e) for p in policies for e in range(2)
    )
    traces: dict[int, tuple] = {}
    unrecorded = evaluate(model, policies, 2, 0)
    recorded = evaluate(model, policies, 2, 0, record=lambda r, t, name: traces.setdefault(r.index, (r, t, name)))
    assert [r.ret for rs in recorded.values() for r in rs] == [r.ret for rs in unrecorded.values() for r in rs]
    assert report["policies"]["trained"]["returns"] == [r.ret for r in unrecorded["trained"]]
    result, trace, _ = traces[0]  # policy 0 (trained), episode 0
    with (out / recording_name("trained", 0)).open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        messages: dict[str, list] = {}
        for _, channel, message in reader.iter_messages(log_time_order=True):
            messages.setdefault(channel.topic, []).append(message)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert topics == {k: v for k, v in SCHEMAS.items() if k not in ("/swarm/env", "/swarm/status")}
    assert metadata["episode"]["policy"] == "trained" and float(metadata["episode"]["return"]) == result.ret
    assert len(messages["/arena"]) == result.steps + 1 == len(messages["/robot/4/pose"])
    commands = [json.loads(m.data) for m in messages["/robot/2/command"]]
    assert [c["linear"] for c in commands] == [float(v[2]) for v in trace.linear]
    assert [c["tick"] for c in commands] == list(range(result.steps))
    energies = [json.loads(m.data)["energy"] for m in messages["/swarm/behavior"]]
    assert energies == pytest.approx([float(s.sum()) for s in trace.shares], rel=1e-12)
    switches = messages["/swarm/switches"]
    assert len(switches) == len(result.intervals) >= 1
    assert [m.log_time for m in switches] == [stamp(i.start, model.dt) for i in result.intervals]


@pytest.mark.parametrize("made", ["file", "full"])
def test_eval_refuses_a_record_directory_it_would_write_over_before_any_work(tmp_path, made):
    target = tmp_path / "episodes"
    if made == "file":
        target.write_text("mine")
    else:
        target.mkdir()
        (target / "keep.mcap").write_text("mine")
    done = subprocess.run(
        [*SWARM, "eval", "--mission", "box", "--record", str(target)],
        capture_output=True, text=True, timeout=60, cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 2 and "--record" in done.stderr and done.stderr.count("\n") == 1, done.stderr
    assert (target if made == "file" else target / "keep.mcap").read_text() == "mine"
