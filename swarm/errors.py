"""The one error a user sees: a problem with their input, told in one line."""


class SwarmError(Exception):
    """Bad input from the user (config, mission, policy file, arguments).

    The command line prints its message on one line and exits with code 2.
    """
