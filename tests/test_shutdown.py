"""A process leaves when it is told to, even while messages keep arriving and its handlers call into the session.

zenoh-python refuses to close a session that another thread is inside ("Already
borrowed"), and a session left open hangs the interpreter's exit. A robot's
handlers run on zenoh's threads and call into the session (they declare
publishers and subscribers, they ask): seen in CI as a robot that hung when
stopped. Each case runs in a real process of its own, against a real session.
"""

from __future__ import annotations

import subprocess

import pytest

from conftest import SWARM
from swarm.net.session import free_tcp_port

pytestmark = pytest.mark.process

# A participant whose handler asks the session something for each message, as a robot's does, while another
# thread publishes to it as fast as it can; once the handler has been called a hundred times (within 20 s), the
# process closes and leaves.
SCRIPT = """
import sys, threading, time
import zenoh
from swarm import wire
from swarm.net.process import Participant, joined, leave
from swarm.net.session import Keys, ZenohOptions

quiesced, endpoint = sys.argv[1] == "quiesced", sys.argv[2]
keys, stop = Keys("shutdown"), threading.Event()
with joined(ZenohOptions("peer", (), (endpoint,))) as session:
    participant = Participant(session, keys, 3, "agent", 0, stop)
    handled = []

    def handle(got):
        handled.append(got)
        try:
            session.get(keys.behavior, lambda reply: None)
        except zenoh.ZError:  # racing: the session may close under a handler left serving (no mailbox closed)
            pass

    participant.mailbox.serve(handle)
    participant.mailbox.subscribe(session, keys.robot(0, "ping"), "stop")
    publisher = session.declare_publisher(keys.robot(0, "ping"))

    sent = []

    def feed():
        while not stop.is_set():
            try:
                publisher.put(wire.encode("stop", tick=0, reason="ping"))
            except Exception:
                return
            sent.append(1)

    def until(test):
        deadline = time.monotonic() + 20
        while not test() and time.monotonic() < deadline:
            time.sleep(0.001)  # how often to ask, until the deadline

    threading.Thread(target=feed, daemon=True).start()
    until(lambda: len(handled) >= 100)
    if quiesced:
        participant.__exit__(None, None, None)  # what the mains do on the way out: the mailbox takes no more
        before, puts = len(handled), len(sent)
        until(lambda: len(sent) >= puts + 1000)  # the feed goes on: a thousand more messages sent
        print("handled after close:", len(handled) - before, "of", before)
print("closed", flush=True)
leave(0)
"""


def _run(mode: str) -> subprocess.CompletedProcess:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    python = SWARM[:2]  # the interpreter, -P: the installed package
    return subprocess.run(
        [*python, "-c", SCRIPT, mode, endpoint], capture_output=True, text=True, timeout=30, stdin=subprocess.DEVNULL
    )


def test_a_participant_that_stops_taking_messages_first_closes_its_session_cleanly():
    for _ in range(3):
        done = _run("quiesced")
        after, handled = done.stdout.split()[3::2] if done.returncode == 0 else ("?", "?")
        assert (done.returncode, done.stderr, after) == (0, "", "0") and int(handled) > 0, done
        assert done.stdout.endswith("closed\n")


def test_a_session_closed_while_a_handler_is_inside_it_still_closes_and_its_process_leaves():
    # The mailbox left open, the handler is inside the session as it closes. The session's own context manager
    # refuses then ("Already borrowed") and the process hangs; the processes' close path must not.
    for _ in range(3):
        done = _run("racing")
        assert (done.returncode, done.stdout.strip(), done.stderr) == (0, "closed", "")
