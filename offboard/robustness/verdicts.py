"""A fault-matrix row (`Row`: the fault, the expected behaviour, the measured result, the verdict
and the facts behind it) and the facts every row reads from the SITL's side of the wire and the
daemon's result: its exit, the SITL's fault-pipe counts, the commands that reached the SITL in a
window of simulated time, the daemon's recorded tracking error."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from offboard.robustness.flight import ObservedSitl


@dataclass(frozen=True, slots=True)
class Row:
    fault: str
    expected: str
    measured: str
    passed: bool
    #: the measured quantities behind `measured` and `passed` (exit code and reason, clearance,
    #: counts, delays, modes), by name, so that a test can state its own expected values
    facts: Mapping[str, Any] = field(default_factory=dict)


def link_facts(sitl: ObservedSitl) -> dict[str, int]:
    """Counts of the SITL's fault pipes: {down,up}_{sent,lost,duplicated,reordered}."""
    out: dict[str, int] = {}
    for label, pipe in (("down", sitl.offboard.down), ("up", sitl.offboard.up)):
        if pipe is not None:
            st = pipe.stats()
            out |= {
                f"{label}_sent": st.sent,
                f"{label}_lost": st.lost,
                f"{label}_duplicated": st.duplicated,
                f"{label}_reordered": st.reordered,
            }
    return out


def result_facts(res, sitl: ObservedSitl) -> dict[str, Any]:
    """The daemon's exit and the SITL's account of the flight."""
    return {
        "completed": res.completed,
        "exit_reason": res.exit_reason.value,
        "exit_code": res.exit_reason.exit_code,
        "min_clearance_m": sitl.min_clearance_m,
        "max_alt_m": sitl.max_alt_m,
        "t_end_s": sitl.sim.t_s,
        "sitl_mode": sitl.sim.mode,
        "sitl_armed": sitl.sim.armed,
        "watchdog_resends": res.watchdog_resends,
    }


def max_err_m(res, t_from_s: float, t_to_s: float) -> float:
    """Largest 3-D position error the daemon recorded (its flight records: its estimate against
    its reference) between two times of its records' clock, the autopilot's (0 if none)."""
    return max((r.err_m for r in res.records if t_from_s <= r.t_s <= t_to_s), default=0.0)


def commands_in_window(
    commands: list[tuple[float, str, int, float, float, float]],
    command: int,
    params: Mapping[int, int],
    t_from_s: float,
    t_to_s: float,
) -> list[tuple[float, str, int, float, float, float]]:
    """The commands (as `ObservedSitl.commands` records them: t_s, link, id, param1..3) with id
    `command`, param n == `params[n]` (as integers; n in 1..3) for each n given, that reached the
    SITL at a simulated time in [t_from_s, t_to_s]."""
    return [
        c
        for c in commands
        if c[2] == command
        and all(int(c[2 + n]) == v for n, v in params.items())
        and t_from_s <= c[0] <= t_to_s
    ]


def clearance_text(sitl: ObservedSitl) -> str:
    return "n/a" if math.isinf(sitl.min_clearance_m) else f"{sitl.min_clearance_m:+.2f} m"
