"""The error every command reports in one line, with exit code 2."""


class CLIError(Exception):
    """An error to report in one line, exit code 2."""
