"""Building and validating the control parameter dataclasses.

`build_dataclass(cls, mapping, prefix)` builds a frozen parameter dataclass from a mapping (a
parsed TOML table or a dict), rejecting unknown keys with a ConfigError that names the key and
lists the known ones, rejecting a value of the wrong type as the mission loader does (a number
field takes an int or a float, never a string or a boolean: ``h_s = "0.8"`` is an error naming
`h_s`, not 0.8; a string field takes a string; a vector a list of numbers), and re-raising
validation errors with the full dotted field name.
`positive_float` / `positive_vec3` are the field checks the dataclasses' `__post_init__` use.

Its own module so that `attitude`, `position` and `params` (which imports both) all import it at
module level without a cycle.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

from offboard.errors import ConfigError
from offboard.frames import Vec3

T = TypeVar("T")


def build_dataclass(cls: type[T], data: object, prefix: str = "") -> T:
    """Construct `cls` from `data`; unknown or missing keys are ConfigErrors naming the key."""
    where = prefix.rstrip(".") or cls.__name__
    if not isinstance(data, Mapping):
        raise ConfigError(
            where,
            f"expected a table of settings, got {type(data).__name__}",
            "write it as a TOML table / dict of key = value",
        )
    # `cls` is a dataclass by contract; a TypeVar cannot say so (DataclassInstance is not public)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type] # see above
    for key in data:
        if key not in fields:
            raise ConfigError(f"{prefix}{key}", "unknown key", "known keys: " + ", ".join(sorted(fields)))
    for name, f in fields.items():
        if name not in data and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{prefix}{name}", "missing", "add this key")
    hints = typing.get_type_hints(cls)
    for key, value in data.items():
        _check_type(value, hints.get(key), f"{prefix}{key}")
    kwargs: dict[str, Any] = dict(data)
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{prefix}{exc.field}", exc.problem, exc.fix) from None
    except TypeError as exc:  # e.g. a list where a number belongs, caught by a constructor
        raise ConfigError(where, str(exc), "check the value types") from None


def _show(value: object) -> str:
    kind = {str: "a string", bool: "a boolean", list: "a list", dict: "a table"}.get(type(value))
    text = repr(value) if len(repr(value)) <= 40 else repr(value)[:37] + "..."
    return f"{text} ({kind})" if kind else text


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check_type(value: object, hint: object, key: str) -> None:
    """A ConfigError naming `key` when `value` does not have the field's declared type (float,
    int, str, bool, a tuple of floats, or an optional one of those); other types are left to
    the dataclass's own checks."""
    name = key.rsplit(".", 1)[-1].rsplit(" ", 1)[-1]
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            _check_type(value, rest[0], key)
        return
    if hint is float and not _is_number(value):
        raise ConfigError(
            key, f"expected a number, got {_show(value)}", f"write a number without quotes, e.g. {name} = 0.8"
        )
    if hint is int and not (isinstance(value, int) and not isinstance(value, bool)):
        raise ConfigError(key, f"expected a whole number, got {_show(value)}", f"e.g. {name} = 3")
    if hint is bool and not isinstance(value, bool):
        raise ConfigError(key, f"expected true or false, got {_show(value)}", f"e.g. {name} = true")
    if hint is str and not isinstance(value, str):
        raise ConfigError(
            key, f"expected a string, got {_show(value)}", f'write it in quotes, e.g. {name} = "..."'
        )
    if typing.get_origin(hint) is tuple and all(a is float for a in args):
        if not isinstance(value, (list, tuple)) or not all(_is_number(v) for v in value):
            raise ConfigError(
                key,
                f"expected a list of {len(args)} numbers, got {_show(value)}",
                f"e.g. {name} = [1.0, 2.0, 3.0]",
            )


def positive_vec3(value: object, field_name: str, unit: str) -> Vec3:
    """`value` as three finite floats > 0, or ConfigError naming `field_name` (and the index)."""
    try:
        items = [float(v) for v in value]  # type: ignore[attr-defined] # any object: TypeError below
    except (TypeError, ValueError):
        raise ConfigError(
            field_name, f"{value!r} is not three numbers", f"give [x, y, z] in {unit}, each > 0"
        ) from None
    if len(items) != 3:
        raise ConfigError(
            field_name, f"has {len(items)} components, expected 3", f"give [x, y, z] in {unit}, each > 0"
        )
    for i, v in enumerate(items):
        if not (math.isfinite(v) and v > 0.0):
            raise ConfigError(
                f"{field_name}[{i}]", f"{v} is not a positive finite number", f"give a value > 0 in {unit}"
            )
    return (items[0], items[1], items[2])


def positive_float(value: object, field_name: str, unit: str) -> float:
    """`value` as a finite float > 0, or ConfigError naming `field_name`."""
    try:
        v = float(value)  # type: ignore[arg-type] # any object: TypeError / ValueError below
    except (TypeError, ValueError):
        raise ConfigError(field_name, f"{value!r} is not a number", f"give a value > 0 in {unit}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise ConfigError(field_name, f"{v} is not a positive finite number", f"give a value > 0 in {unit}")
    return v
