"""Checking a command's arguments before it does anything.

Every command checks all its arguments in a `validate...(args)` function that writes nothing,
connects nowhere, raises CLIError with the reason, and returns the command's one frozen value
(`RunCommand`, `StudyCommand`, `SweepCommand`, ...): the code below takes that value, never the
argparse Namespace.  `coordinator.cli.parse` runs it right after argparse (the parser's default
`value_of`), so that bad input ends with argparse's usage line and one error line, exit 2, and
nothing written.  Numeric options are settings fields (common/settings.py), their bounds written
once, on the field, and checked there as argparse reads each flag; what is left here are the
rules between values.
"""
from __future__ import annotations

import dataclasses

from common.settings import SettingsError, flagged, from_flags
from common.wire.zconfig import ZenohConfigError, config_from_args

from .errors import CLIError, UsageError
from .pool.session import Transport
from .spec import RunSpec, given_flat


def limits(cls, name: str) -> tuple:
    """(lo, hi) of settings field `name` of `cls`: to reuse a bound instead of copying it."""
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    return f.metadata["lo"], f.metadata["hi"]


def settings_from_args(cls, args, **defaults):
    """An instance of settings class `cls` from the flags `add_flags(parser, cls)` made (and
    `defaults` for flags not given), or UsageError naming the flag (a rule between fields)."""
    try:
        return from_flags(cls, args, **defaults)
    except SettingsError as exc:
        raise UsageError(str(exc)) from None


def validate_transport(args, pool):
    """The Zenoh flags and the pool settings as a Transport, with its configuration built once
    to refuse a bad file, mode or namespace now rather than once files exist."""
    try:
        tr = Transport.from_args(args, pool)
    except ValueError as exc:  # the namespace
        raise UsageError(str(exc)) from None
    try:
        config_from_args(args)
    except (ValueError, ZenohConfigError) as exc:  # the file, mostly
        raise CLIError(str(exc)) from None
    return tr


def spec_from_flags(args, groups=("ga", "model", "maze"), maze: str | None = None):
    """The run spec of the flags over the defaults (`maze`, if given, for --maze): a rule
    between flags that fails is a UsageError, a bad --maze file a CLIError (one line)."""

    flags = given_flat(args, groups)
    maze = flags.pop("maze", maze)
    try:
        spec = RunSpec().with_flat(flags, "argument")
    except SettingsError as exc:  # a rule between flags (elites <= population)
        raise UsageError(flagged(str(exc), list(flags))) from None
    if maze is None:
        return spec
    try:
        return spec.with_flat({"maze": maze})
    except SettingsError as exc:
        raise CLIError(str(exc)) from None
