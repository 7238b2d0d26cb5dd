"""Settings that document themselves: frozen dataclasses whose fields carry their default, their
one-line help and their bounds (CleanRL style).  Command-line flags, `--help`, TOML and JSON
files are all derived from the fields, so a setting is written down once.

    @dataclass(frozen=True)
    class Net:
        t_max: int = setting(500, "steps per episode [paper]", lo=1, hi=10_000)

        def __post_init__(self):
            check(self)

Types understood: int, float, str, bool and their `X | None` forms.  An int is accepted where a
float is expected; a bool is never taken for a number.  A bool field's flag is a switch (its
default is false).  A flag's value is checked against its field as argparse reads it: a bad one
ends in argparse's usage line and one error line in the flag's spelling ("--t-max 0 is outside
its range 1..10000"), exit 2.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import tomllib
import types
import typing
from functools import lru_cache

from .textfile import read_text


class SettingsError(ValueError):
    """A setting that cannot be used, with the reason (one line)."""


def setting(default, help: str, *, lo=None, hi=None, choices=None, flag: bool = True, check=None,
            short: str | None = None, hidden: bool = False, shown: str | None = None):
    """A dataclass field with its help, bounds (inclusive), allowed values and an extra check
    (a function of the value returning an error text or None).  `flag=False`: no CLI flag;
    `short`: a second spelling of the flag ("-j"); `hidden`: a flag left out of --help (tests);
    `shown`: the default as --help tells it, where the value depends on the machine."""
    meta = {"help": help, "lo": lo, "hi": hi, "choices": choices, "flag": flag, "check": check,
            "short": short, "hidden": hidden, "shown": shown}
    return dataclasses.field(default=default, metadata=meta)


@lru_cache(maxsize=None)
def _types(cls) -> dict[str, tuple[type, bool]]:
    """{field: (base type, None allowed)} of a settings class."""
    out = {}
    for name, hint in typing.get_type_hints(cls).items():
        optional = False
        args = typing.get_args(hint)
        if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
            rest = [a for a in args if a is not type(None)]
            optional = len(rest) < len(args)
            hint = rest[0] if len(rest) == 1 else hint
        out[name] = (hint, optional)
    return out


def fields(cls) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if "help" in f.metadata]


@lru_cache(maxsize=None)
def _fields(cls) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in fields(cls)}


_PLAIN = {int: "an integer", bool: "true or false", str: "text"}  # a setting of this type must be ...


def coerce(cls, name: str, value):
    """`value` as the type of field `name`, or SettingsError."""
    typ, optional = _types(cls)[name]
    if value is None:
        if optional:
            return None
        raise SettingsError(f"{name} needs a value")
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SettingsError(f"{name} must be a number, got {value!r}")
        try:
            value = float(value)
        except OverflowError:
            raise SettingsError(f"{name} = {value} is too large") from None
        if not math.isfinite(value):
            raise SettingsError(f"{name} must be a finite number, got {value!r}")
        return value
    kind = _PLAIN.get(typ)
    if kind is None:
        raise TypeError(f"setting {cls.__name__}.{name} has an unsupported type {typ}")
    if not isinstance(value, typ) or (typ is int and isinstance(value, bool)):  # True is an int to Python
        raise SettingsError(f"{name} must be {kind}, got {value!r}")
    return value


def check_value(cls, name: str, value):
    """`value` as field `name` of `cls` takes it (coerced, within its bounds, one of its
    choices, passing its check), or SettingsError."""
    value = coerce(cls, name, value)
    if value is None:
        return value
    m = _fields(cls)[name].metadata
    if m["lo"] is not None and value < m["lo"] or m["hi"] is not None and value > m["hi"]:
        lo = "" if m["lo"] is None else m["lo"]
        hi = "" if m["hi"] is None else m["hi"]
        raise SettingsError(f"{name} = {value} is outside its range {lo}..{hi}")
    if m["choices"] is not None and value not in m["choices"]:
        raise SettingsError(f"{name} must be one of {', '.join(map(str, m['choices']))}, got {value!r}")
    if m["check"] is not None:
        err = m["check"](value)
        if err:
            raise SettingsError(f"{name}: {err}")
    return value


def check(obj) -> None:
    """Validate every field of a settings object (call from __post_init__)."""
    for f in fields(type(obj)):
        v = check_value(type(obj), f.name, getattr(obj, f.name))
        if v != getattr(obj, f.name) or type(v) is not type(getattr(obj, f.name)):
            object.__setattr__(obj, f.name, v)  # 3 -> 3.0 for a float field


def from_mapping(cls, values: dict, where: str = "settings"):
    """An instance of `cls` from a mapping (TOML, JSON); unknown keys are refused."""
    if not isinstance(values, dict):
        raise SettingsError(f"{where} must be a table of settings")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise SettingsError(f"unknown {where}: {', '.join(map(str, unknown))} (known: {', '.join(sorted(known))})")
    try:
        return cls(**{k: coerce(cls, k, v) for k, v in values.items()})
    except TypeError as exc:
        raise SettingsError(f"{where}: {exc}") from None


def to_mapping(obj) -> dict:
    return {f.name: getattr(obj, f.name) for f in fields(type(obj))}


def flag_name(name: str) -> str:
    return "--" + name.replace("_", "-")


def flagged(message: str, names) -> str:
    """A settings error ("t_max = 0 is outside ...") in its flag's spelling ("--t-max 0 is
    outside ..."), if it names one of `names`."""
    head, _, rest = message.partition(" ")
    name = head.removesuffix(":")
    if name not in names:
        return message
    return f"{flag_name(name)}{head[len(name):]} {rest.removeprefix('= ')}"


def _parse(cls, name: str):
    """The argparse type of field `name`: text to a value of the field's type."""
    typ, _ = _types(cls)[name]

    def parse(text: str):
        try:
            value = typ(text)
        except (ValueError, OverflowError):
            raise argparse.ArgumentTypeError(f"expected {typ.__name__}, got {text!r}") from None
        try:
            return coerce(cls, name, value)
        except SettingsError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = typ.__name__
    return parse


class _Checked(argparse.Action):
    """Stores a flag's value once its field takes it (`check_value`); else argparse's error."""

    def __init__(self, *args, settings=None, **kwargs):
        self.settings = settings
        super().__init__(*args, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        value = self.const if self.nargs == 0 else values
        try:
            check_value(self.settings, self.dest, value)
        except SettingsError as exc:
            raise argparse.ArgumentError(None, flagged(str(exc), [self.dest])) from None
        setattr(namespace, self.dest, value)


def add_flags(parser, cls, title: str | None = None) -> None:
    """One flag per field of `cls` (default None, so that the caller sees what was given), its
    value checked against the field as it is read."""
    group = parser.add_argument_group(title) if title else parser
    for f in fields(cls):
        m = f.metadata
        if not m["flag"]:
            continue
        names = [flag_name(f.name)] + ([m["short"]] if m["short"] else [])
        kw = {"dest": f.name, "action": _Checked, "settings": cls, "default": None}
        if _types(cls)[f.name][0] is bool:  # a switch
            if f.default is not False:
                raise TypeError(f"setting {cls.__name__}.{f.name}: a switch's default is false")
            kw.update(nargs=0, const=True, help=m["help"])
        else:
            shown = m["shown"] or ("none" if f.default is None else f.default)
            metavar = "{" + ",".join(map(str, m["choices"])) + "}" if m["choices"] else f.name.upper()
            kw.update(type=_parse(cls, f.name), metavar=metavar, help=f"{m['help']} (default: {shown})")
        if m["hidden"]:
            kw["help"] = argparse.SUPPRESS
        group.add_argument(*names, **kw)


def given(cls, args) -> dict:
    """The fields of `cls` set on the command line (flags made by `add_flags`)."""
    return {f.name: getattr(args, f.name) for f in fields(cls)
            if f.metadata["flag"] and getattr(args, f.name, None) is not None}


def from_flags(cls, args, **defaults):
    """An instance of `cls` from the flags `add_flags(parser, cls)` made, over `defaults` for
    flags not given; a rule between fields that fails is a SettingsError in flag spelling."""
    try:
        return from_mapping(cls, {**defaults, **given(cls, args)}, "argument")
    except SettingsError as exc:
        raise SettingsError(flagged(str(exc), [f.name for f in fields(cls)])) from None


def load_toml(path) -> dict:
    """A TOML file as a dict, or SettingsError (unreadable, not text, not TOML) in one line."""
    text = read_text(path, "settings file", SettingsError)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SettingsError(f"{path} is not valid TOML: {exc}") from None
