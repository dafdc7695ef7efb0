"""How ``swarm up`` starts its coordinator, its world and its robot processes: ``python -P -m
swarm.launcher.child ROLE OPTIONS``.

Not the ``swarm`` command: a child imports only what its role needs (no parsing of the command line's options, no
terminal), so it joins in a fraction of the CPU. OPTIONS are the ``swarm coordinator``, ``swarm world`` and
``swarm agent`` options the launcher passes (:func:`child_argv`; the launcher has checked them), so a process list
reads the same; errors are the command's: one line, ``swarm: error: …``, and exit 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from swarm.errors import SwarmError
from swarm.net.session import ZenohOptions

ROLES = ("coordinator", "world", "agent")


def child_argv(
    role: str,
    options: ZenohOptions,
    wait: float,
    ids: list[int] | None = None,
    own: list[tuple[str, Path]] | None = None,
    run: tuple[Path, Path] | None = None,
) -> list[str]:
    """The command line of a child of role ``role``: ``world``; ``agent`` for robots ``ids``; ``coordinator`` with
    ``run``, its plan's file and where it leaves its summary (``swarm coordinator --run --summary``). ``own``: the
    users' files it loads its own copy of, as ``(kind, path)`` (``--mission FILE``, ``--behavior FILE``)."""
    argv = [sys.executable, "-P", "-m", "swarm.launcher.child", role, "--mode", options.mode]
    argv += ["--namespace", options.namespace, "--wait", repr(wait)]
    if run is not None:
        argv += ["--run", str(run[0]), "--summary", str(run[1])]
    for endpoint in options.connect:
        argv += ["--connect", endpoint]
    for endpoint in options.listen:
        argv += ["--listen", endpoint]
    if options.lease is not None:
        argv += ["--lease", repr(options.lease)]
    if options.config_file is not None:
        argv += ["--zenoh-config", str(options.config_file)]
    for kind, path in own or ():
        argv += [f"--{kind}", str(path)]
    if ids is not None:
        argv += ["--ids", ",".join(map(str, ids))]
    return argv


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise SwarmError(f"a child of swarm up: {message}")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m swarm.launcher.child", add_help=False)
    parser.add_argument("role", choices=ROLES)
    parser.add_argument("--mode", required=True)
    parser.add_argument("--namespace", required=True)
    parser.add_argument("--wait", type=float, required=True)
    parser.add_argument("--connect", action="append", default=[])
    parser.add_argument("--listen", action="append", default=[])
    parser.add_argument("--lease", type=float, default=None)
    parser.add_argument("--zenoh-config", type=Path, default=None)
    parser.add_argument("--mission", default=None)
    parser.add_argument("--behavior", action="append", default=[])
    parser.add_argument("--ids", default=None)
    parser.add_argument("--run", type=Path, default=None)
    parser.add_argument("--summary", type=Path, default=None)
    return parser


def main(argv: list[str]) -> None:
    """Serve the role ``argv`` names, with its options; leave with 0, or 2 after one line on a user's error."""
    from swarm.net.process import leave

    try:
        given = _parser().parse_args(argv)
        options = ZenohOptions(
            given.mode,
            tuple(given.connect),
            tuple(given.listen),
            False,
            given.zenoh_config,
            given.namespace,
            given.lease,
        )
        if given.mission is not None or given.behavior:
            from swarm.launcher.user_code import import_behavior, import_mission

            if given.mission is not None:
                import_mission(given.mission)
            for behavior in given.behavior:
                import_behavior(behavior)
        if given.role == "coordinator":
            from swarm.launcher.mains import serve_coordinator
            from swarm.launcher.run_plan import CoordinatorPlan

            if given.run is None:
                raise SwarmError("a child of swarm up: the coordinator needs --run")
            plan = CoordinatorPlan.read(given.run)
            serve_coordinator(options, plan.spec, *plan.start(), given.summary)
        elif given.role == "world":
            from swarm.launcher.mains import serve_world

            serve_world(options, given.wait)
        else:
            from swarm.launcher.mains import parse_ids, serve_agents

            serve_agents(options, parse_ids(given.ids or ""), given.wait)
    except SwarmError as exc:
        print(f"swarm: error: {exc}", file=sys.stderr, flush=True)
        leave(exc.exit_code)
    leave()


if __name__ == "__main__":
    main(sys.argv[1:])
