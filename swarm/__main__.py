"""``python -m swarm`` and the ``swarm`` command: :func:`swarm.cli.main` (``swarm up`` starts its children so)."""

import sys


def run() -> None:
    """The ``swarm`` command, its imports included in what Ctrl-C ends quietly: ``swarm: interrupted``, exit 130
    (a Ctrl-C in the first half-second, while the command line still loads, printed Python's traceback)."""
    try:
        from swarm.cli import main
    except KeyboardInterrupt:
        print("swarm: interrupted", file=sys.stderr)
        raise SystemExit(130) from None
    main()


if __name__ == "__main__":
    run()
