"""Errors shared by the core and its shells."""


class UserError(Exception):
    """A mistake in the user's input (file, option, parameter).

    The command line prints ``str(error)`` as one line on stderr and exits non-zero,
    without a traceback. The message names the file (and line) and the problem.
    """


class ProfileError(UserError, ValueError):
    """An exercise profile is unknown or malformed."""
