"""The one base class for errors a user can fix: the CLI prints them as one line, exit 2."""


class VorcalError(Exception):
    """Bad input (a config key, a connection string, a log file): the message says what."""

    exit_code = 2


class UsageError(VorcalError):
    """A bad combination of command-line options that argparse cannot see."""
