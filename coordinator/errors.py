"""The errors every command reports with exit code 2, before or while it works."""


class CLIError(Exception):
    """An error to report in one line, exit code 2 (a bad file, a failed run, ...)."""


class UsageError(CLIError):
    """A bad command-line argument: reported the argparse way, the command's usage line and one
    error line, exit 2, by `coordinator.cli.parse` before the command does anything."""
