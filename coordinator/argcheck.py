"""Checking a command's arguments before it does anything.

Every command validates all its arguments in a `validate(args)` function that writes nothing,
connects nowhere and raises CLIError with the reason; `coordinator.cli.parse` runs it right
after argparse, so that bad input ends with argparse's usage line and one error line, exit 2,
and nothing written.  Numeric options are settings fields (common/settings.py), their bounds
written once, on the field.
"""
from __future__ import annotations

import dataclasses

from common.settings import SettingsError, check, from_mapping, given

from .errors import CLIError, UsageError


def limits(cls, name: str) -> tuple:
    """(lo, hi) of settings field `name` of `cls`: to reuse a bound instead of copying it."""
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    return f.metadata["lo"], f.metadata["hi"]


def check_flags(cls, args) -> None:
    """Each flag of settings class `cls` given on the command line within its own bounds, or
    UsageError (rules between fields are checked where the values meet: flags, a file)."""
    names = [f.name for f in dataclasses.fields(cls)]
    for name, value in given(cls, args).items():
        probe = object.__new__(cls)  # the defaults and this one value, through common.settings.check
        for f in dataclasses.fields(cls):
            if f.default is not dataclasses.MISSING:
                object.__setattr__(probe, f.name, f.default)
        object.__setattr__(probe, name, value)
        try:
            check(probe)
        except SettingsError as exc:
            raise UsageError(flagged(str(exc), names)) from None


def settings_from_args(cls, args, **defaults):
    """An instance of settings class `cls` from the flags `add_flags(parser, cls)` made (and
    `defaults` for flags not given), or UsageError naming the flag and its range."""
    check_flags(cls, args)
    values = {**defaults, **given(cls, args)}
    try:
        return from_mapping(cls, values, "argument")
    except SettingsError as exc:
        raise UsageError(flagged(str(exc), [f.name for f in dataclasses.fields(cls)])) from None


def flagged(message: str, names) -> str:
    """A settings error ("t_max = 0 is outside ...") in its flag's spelling ("--t-max 0 is outside ...")."""
    head, _, rest = message.partition(" ")
    name = head.removesuffix(":")
    if name not in names:
        return message
    if rest.startswith("= "):
        rest = rest[2:]
    return f"--{name.replace('_', '-')}{head[len(name):]} {rest}"


def validate_transport(args, pool):
    """The Zenoh flags and the pool settings as a Transport, with its configuration built once
    to refuse a bad file, mode or namespace now rather than once files exist."""
    from common.wire.zconfig import ZenohConfigError, config_from_args

    from .pool.session import Transport

    try:
        tr = Transport.from_args(args, pool)
    except ValueError as exc:  # the namespace
        raise UsageError(str(exc)) from None
    try:
        config_from_args(args)
    except (ValueError, ZenohConfigError) as exc:  # the file, mostly
        raise CLIError(str(exc)) from None
    return tr


def spec_from_flags(args, groups=("ga", "model", "maze")):
    """The run spec of the flags over the defaults: a bad flag is a UsageError, a bad --maze
    file a CLIError (one line)."""
    from .spec import RunSpec, given_flat

    check_spec_flags(args, groups)
    flags = given_flat(args, groups)
    maze = flags.pop("maze", None)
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


def check_spec_flags(args, groups=("ga", "model")) -> None:
    """The run spec's flags (coordinator/spec.py), each within its bounds."""
    from common.model.params import ModelParams

    from .spec import GASettings

    for g, cls in (("ga", GASettings), ("model", ModelParams)):
        if g in groups:
            check_flags(cls, args)
