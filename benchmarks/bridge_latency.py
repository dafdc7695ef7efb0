"""Latency from a robot's command on Zenoh to its setpoint on the wire, through `swarm bridge vehicles`.

Starts a real-time convoy swarm (`swarm up`), a pymavlink vehicle standing in for
robot 0 and the vehicles bridge; listens to robot 0's commands on Zenoh and, as
the vehicle, to the SET_POSITION_TARGET_LOCAL_NED it receives. Each command is
matched to the first setpoint that carries its yaw rate (−ω, as a float32) from
20 ms before its arrival here on (the bridge, another subscriber, may hear it
first: such latencies come out negative and are counted as they are), and the
delay between the two arrivals is its latency. Prints p50, p99 and the maximum.

    python benchmarks/bridge_latency.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from swarm.net.session import Keys, ZenohOptions, free_tcp_port

SWARM = [sys.executable, "-P", "-m", "swarm"]
mav = mavutil.mavlink


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def vehicle(port: int, setpoints: list, stop: threading.Event) -> None:
    """A rover that stands still, armed in GUIDED, and notes when each setpoint arrives."""
    conn = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=7, source_component=1, dialect="ardupilotmega"
    )
    next_beat = 0.0
    while not stop.is_set():
        msg = conn.recv_match(blocking=True, timeout=0.005)
        now = time.monotonic()
        while msg is not None:
            if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                setpoints.append((now, msg.yaw_rate))
            msg = conn.recv_match(blocking=False)
        if now >= next_beat:
            next_beat = now + 0.1  # position at 10 Hz, heartbeat with it
            conn.mav.heartbeat_send(
                mav.MAV_TYPE_GROUND_ROVER,
                mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_SAFETY_ARMED,
                15,
                mav.MAV_STATE_ACTIVE,
            )
            conn.mav.local_position_ned_send(0, 0.3, -0.2, 0.0, 0.0, 0.0, 0.0)
            conn.mav.attitude_send(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    conn.close()


def latencies(commands: list[tuple[float, float]], setpoints: list[tuple[float, float]]) -> np.ndarray:
    """For each command (arrival, ω), the delay to the first setpoint from 20 ms before on whose yaw rate is its −ω."""
    out = []
    sp_times = np.array([t for t, _ in setpoints])
    sp_rates = np.array([r for _, r in setpoints], dtype=np.float32)
    for t, omega in commands:
        later = np.flatnonzero((sp_times >= t - 0.02) & (sp_rates == np.float32(-omega)))
        if later.size:
            out.append(sp_times[later[0]] - t)
    return np.array(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    args = parser.parse_args()
    ns, port, udp = f"bench{uuid.uuid4().hex[:8]}", free_tcp_port(), free_udp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as work:
        policy = Path(work) / "convoy.json"
        subprocess.run(
            [*SWARM, "train", "--mission", "convoy", "--episodes", "60", "--out", str(policy)],
            check=True,
            capture_output=True,
            stdin=subprocess.DEVNULL,
        )
        procs = [
            subprocess.Popen(
                [
                    *SWARM,
                    "up",
                    "--mission",
                    "convoy",
                    "--policy",
                    str(policy),
                    "--listen",
                    endpoint,
                    "--namespace",
                    ns,
                    "--json",
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                stdin=subprocess.DEVNULL,
            )
        ]
        stop = threading.Event()
        setpoints: list[tuple[float, float]] = []
        commands: list[tuple[float, float]] = []
        threading.Thread(target=vehicle, args=(udp, setpoints, stop), daemon=True).start()
        try:
            time.sleep(2.0)
            with ZenohOptions("client", (endpoint,)).open(wait=30) as session:
                import msgpack

                sub = session.declare_subscriber(
                    Keys(ns).robot(0, "cmd"),
                    lambda s: commands.append((time.monotonic(), msgpack.unpackb(s.payload.to_bytes())["angular"])),
                )
                procs.append(
                    subprocess.Popen(
                        [
                            *SWARM,
                            "bridge",
                            "vehicles",
                            "--vehicle",
                            f"0=udpin:127.0.0.1:{udp}",
                            "--connect",
                            endpoint,
                            "--mode",
                            "client",
                            "--namespace",
                            ns,
                        ],
                        stdin=subprocess.DEVNULL,
                    )
                )
                deadline = time.monotonic() + 60
                while not setpoints and time.monotonic() < deadline:
                    time.sleep(0.1)
                commands.clear()
                time.sleep(args.seconds)
                sub.undeclare()
        finally:
            stop.set()
            for proc in reversed(procs):
                proc.terminate()
                proc.wait(timeout=30)
    lat = latencies(commands, setpoints) * 1e3
    if lat.size == 0:
        raise SystemExit("no command reached the vehicle")
    print(
        f"commands {len(commands)}, matched {lat.size}, setpoints {len(setpoints)}, "
        f"heard first by the bridge {np.mean(lat < 0) * 100:.1f} %"
    )
    print(
        f"command on Zenoh -> setpoint on the wire: p50 {np.percentile(lat, 50):.2f} ms, "
        f"p99 {np.percentile(lat, 99):.2f} ms, max {lat.max():.2f} ms"
    )


if __name__ == "__main__":
    main()
