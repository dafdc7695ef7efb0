"""The errors a user sees, each told in one line: bad input (exit 2), or a run that did not finish (exit 1)."""


class SwarmError(Exception):
    """Bad input from the user (config, mission, policy file, arguments).

    The command line prints its message on one line and exits with code 2.
    """

    exit_code = 2


class RunFailed(SwarmError):
    """A run that ended before doing what it was asked: a process failed, or a stop came from elsewhere.

    The command line prints its message on one line and exits with code 1.
    """

    exit_code = 1
