"""The ``swarm`` command: train and evaluate in the batched engine, run the emulator's processes, start a whole
swarm (``up``), watch one (``status``), bridge it to MAVLink.

Bad input never shows a traceback: it prints ``swarm: error: <what>`` on one
line and exits with code 2, and no file is written. A run that ends before doing
what it was asked (``up``: a process failed, a stop from elsewhere) exits with
code 1, also with one line; one interrupted by Ctrl-C says so and exits with 130.
"""

from __future__ import annotations

import signal
import sys
import threading

import typer

from swarm.commands import offline, processes, up
from swarm.commands.common import err, interrupts
from swarm.errors import SwarmError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Learn which coordinated behavior a robot team should run next (Pierpaoli et al.).",
)

# The commands, by job (swarm/commands/): the engine's, the processes', a whole swarm's.
app.command("train")(offline.train)
app.command("eval")(offline.evaluate_command)
app.command("world")(processes.world_command)
app.command("agent")(processes.agent_command)
app.command("coordinator")(processes.coordinator_command)
app.command("up")(up.up_command)
app.command("status")(processes.status_command)
app.command("replay")(up.replay_command)
app.add_typer(processes.bridge_app, name="bridge")


def _say(message: str) -> None:
    err.print(message, markup=False, highlight=False, soft_wrap=True)


def main(argv: list[str] | None = None) -> None:
    """Entry point: run the app on ``argv`` (default: the command line's), turning every user error into one line
    and exit code 2."""
    main_thread = threading.current_thread() is threading.main_thread()
    ours = main_thread and signal.getsignal(signal.SIGINT) is not signal.SIG_IGN  # (a background job ignores it)
    previous = signal.signal(signal.SIGINT, interrupts.handler) if ours else None
    interrupts.count = 0
    try:
        code = app(args=argv, prog_name="swarm", standalone_mode=False)  # a command's typer.Exit(code) comes back
        if interrupts.count:  # typer turns a KeyboardInterrupt into a silent 130 (swarm up takes Ctrl-C itself)
            raise KeyboardInterrupt
        if isinstance(code, int) and code:
            sys.exit(code)
    except SwarmError as exc:
        _say(f"swarm: error: {exc}")
        sys.exit(exc.exit_code)
    except (KeyboardInterrupt, typer.Abort):
        _say("swarm: interrupted")
        sys.exit(130)
    except typer.TyperException as exc:  # typer's own usage errors (its vendored click)
        ctx = getattr(exc, "ctx", None)
        if type(exc).__name__ == "NoArgsIsHelpError" and ctx is not None:
            _say(ctx.get_help())
        else:
            _say(f"swarm: error: {exc.format_message()}")
        sys.exit(getattr(exc, "exit_code", 2))
    except Exception as exc:
        if type(exc).__name__ != "ZError":  # zenoh's own errors (a bad endpoint, a refused config) are user errors
            raise
        from swarm.net.session import zenoh_reason

        _say(f"swarm: error: zenoh: {zenoh_reason(exc)}")
        sys.exit(2)
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


if __name__ == "__main__":
    main()
