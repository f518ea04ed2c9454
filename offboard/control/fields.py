"""Building and validating the control parameter dataclasses.

`build_dataclass(cls, mapping, prefix)` builds a frozen parameter dataclass from a mapping (a
parsed TOML table or a dict), rejecting unknown keys with a ConfigError that names the key and
lists the known ones, and re-raising validation errors with the full dotted field name.
`positive_float` / `positive_vec3` are the field checks the dataclasses' `__post_init__` use.

Its own module so that `attitude`, `position` and `params` (which imports both) all import it at
module level without a cycle.
"""

from __future__ import annotations

import dataclasses
import math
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
    kwargs: dict[str, Any] = dict(data)
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{prefix}{exc.field}", exc.problem, exc.fix) from None
    except TypeError as exc:  # e.g. a list where a number belongs, caught by a constructor
        raise ConfigError(where, str(exc), "check the value types") from None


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
