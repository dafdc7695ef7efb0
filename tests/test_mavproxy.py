"""`swarm bridge gcs` against MAVProxy (from PyPI, headless, commands fed on its standard input).

With signing on, MAVProxy signs with the bridge's passphrase (``signing key``):
``vehicle 3``, ``disarm``, ``arm throttle``, ``mode GUIDED`` and ``velocity`` act on
robot 2 (system 3) and no other; with its signing disabled, its unsigned ``arm
throttle`` is refused and counted.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import MAVProxy  # noqa: E402,F401  (installed by the test command: pip install --no-deps MAVProxy)
import msgpack
import numpy as np

from conftest import SWARM, Children, SwarmWatch, free_udp_port, leftovers, namespace, stop_swarm, until
from swarm.net.session import Keys, ZenohOptions, free_tcp_port

PASSPHRASE = "swarm-test-passphrase"


def test_mavproxy_drives_the_robot_it_names_and_its_unsigned_arm_is_refused(policies, tmp_path):
    ns, port, udp = namespace(), free_tcp_port(), free_udp_port()
    endpoint, keys = f"tcp/127.0.0.1:{port}", Keys(ns)
    common = ["--mode", "peer", "--connect", endpoint, "--namespace", ns]
    key_file = tmp_path / "signing.key"
    key_file.write_text(PASSPHRASE + "\n")
    with ZenohOptions("router", (), (endpoint,)).open() as router, Children() as children:
        watch = SwarmWatch(router, keys)
        vehicles: dict = {}
        sub = router.declare_subscriber(
            keys.bridge_status("gcs"), lambda s: vehicles.update(msgpack.unpackb(s.payload.to_bytes()))
        )
        children.start([*SWARM, "coordinator", "--policy", str(policies["convoy"]), *common])
        children.start([*SWARM, "world", *common])
        for i in range(5):
            children.start([*SWARM, "agent", "--ids", str(i), *common])
        bridge = children.start(
            [*SWARM, "bridge", "gcs", "--mavlink", f"udpout:127.0.0.1:{udp}", "--signing-key", str(key_file), *common]
        )
        env = dict(os.environ, HOME=str(tmp_path))  # no ~/.mavproxy of the user's
        mavproxy = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "MAVProxy.mavproxy",
                f"--master=udpin:127.0.0.1:{udp}",
                "--no-state",
                "--mav20",
                "--nowait",
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
        )
        children.procs.append(mavproxy)
        said: list[str] = []
        threading.Thread(target=lambda: said.extend(mavproxy.stdout), daemon=True).start()

        def type_(line: str) -> None:
            mavproxy.stdin.write(line + "\n")
            mavproxy.stdin.flush()

        def robot(i: int) -> dict:
            return vehicles.get("vehicles", [{}] * 5)[i]

        def counts() -> dict:
            return vehicles.get("rejected", {})

        try:
            until(lambda: sum("Detected vehicle" in line for line in said) >= 5, 30, "MAVProxy never saw 5 vehicles")
            type_(f"signing key {PASSPHRASE}")
            type_("vehicle 3")
            type_("disarm")
            until(lambda: robot(2).get("armed") is False, 30, "robot 2 never disarmed")
            assert all(robot(i)["armed"] for i in (0, 1, 3, 4))

            type_("signing disable")
            before = counts().get("unsigned", 0)
            type_("arm throttle")
            until(lambda: counts().get("unsigned", 0) > before, 30, "the unsigned arm was never counted")
            assert robot(2)["armed"] is False  # refused

            type_(f"signing key {PASSPHRASE}")
            type_("arm throttle")
            until(lambda: robot(2).get("armed") is True, 30, "robot 2 never armed again")
            type_("mode GUIDED")
            until(lambda: robot(2).get("mode") == "guided", 30, "robot 2 never in GUIDED")
            start = np.array(watch.envs[-1][1]["poses"][2])
            for _ in range(10):  # 2 s of 0.15 m/s forward, sooner than the 3 s timeout each
                type_("velocity 0.15 0 0")
                time.sleep(0.2)  # the operator's pace: 5 Hz
            end = np.array(watch.envs[-1][1]["poses"][2])
            assert np.hypot(*(end[:2] - start[:2])) > 0.1, (start, end)
            assert robot(2)["mode"] == "guided"
            assert all(robot(i)["mode"] == "auto" and robot(i)["armed"] for i in (0, 1, 3, 4))
            assert bridge.poll() is None
        finally:
            mavproxy.stdin.close()
            mavproxy.terminate()
            sub.undeclare()
            watch.close()
            stop_swarm(router, keys, [p for p in children.procs if p is not mavproxy])
            try:
                mavproxy.wait(timeout=30)
            except subprocess.TimeoutExpired:  # MAVProxy's own exit, slow on a busy machine: not what is tested
                mavproxy.kill()
    assert bridge.returncode == 0
    assert leftovers(ns) == []
