"""Field readers for the mission files: typed values out of parsed TOML / JSON with a
`MissionError(source, item, problem)` for anything else (shared by the TOML parser in
`offboard.mission.loader` and the checks in `offboard.mission.assembly`)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from collections.abc import Set as AbstractSet
from typing import Any

from offboard.errors import MissionError
from offboard.mission.spec import MAX_MAGNITUDE


class FieldReader:
    """Reads one mission file's fields: each check raises a MissionError naming `source`, the
    item and the problem."""

    def __init__(self, source: str) -> None:
        self.source = source

    def error(self, item: str, problem: str) -> MissionError:
        return MissionError(self.source, item, problem)

    def table(
        self, obj: Any, item: str, allowed: AbstractSet[str], required: AbstractSet[str] = frozenset()
    ) -> Mapping[str, Any]:
        if not isinstance(obj, Mapping):
            raise self.error(item, f"expected a table, got {show_value(obj)}")
        for key in obj:
            if key not in allowed:
                raise self.error(
                    f"{item}.{key}" if item else key,
                    f"unknown key (allowed here: {', '.join(sorted(allowed))})",
                )
        for key in sorted(required):
            if key not in obj:
                raise self.error(f"{item}.{key}" if item else key, "missing (this key is required)")
        return obj

    def number(
        self, value: Any, item: str, *, positive: bool = False, nonneg: bool = False, unit: str = ""
    ) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(item, f"expected a number{unit and ' in ' + unit}, got {show_value(value)}")
        x = float(value)
        if not math.isfinite(x):
            raise self.error(item, f"{value} is not a finite number (NaN and inf are not allowed)")
        if abs(x) > MAX_MAGNITUDE:
            raise self.error(item, f"{x:g} is implausibly large (|value| <= {MAX_MAGNITUDE:g})")
        if positive and not x > 0.0:
            raise self.error(item, f"{x:g} must be positive")
        if nonneg and x < 0.0:
            raise self.error(item, f"{x:g} must not be negative")
        return x

    def vector(self, value: Any, n: int, item: str) -> tuple[float, ...]:
        if not isinstance(value, (list, tuple)):
            raise self.error(item, f"expected a list of {n} numbers, got {show_value(value)}")
        if len(value) != n:
            raise self.error(item, f"has {len(value)} components, expected {n}")
        return tuple(self.number(v, f"{item}[{i}]") for i, v in enumerate(value))

    def choice(self, value: Any, item: str, options: Sequence[str]) -> str:
        if value not in options:
            raise self.error(item, f"{show_value(value)} is not one of {', '.join(map(repr, options))}")
        return str(value)  # one of the (str) options

    def boolean(self, value: Any, item: str) -> bool:
        if not isinstance(value, bool):
            raise self.error(item, f"expected true or false, got {show_value(value)}")
        return value


def show_value(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
