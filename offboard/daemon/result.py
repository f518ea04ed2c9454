"""What a daemon run did (`Result`) and its timing statistics (`Stats`)."""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from offboard.control.types import VehicleState
from offboard.daemon.flightlog import StepRecord
from offboard.link.protocol import ExitReason

#: latency / processing / controller-step statistics are over the last this many steps (a
#: bounded window, so memory stays flat on long flights: ~17 min at 100 Hz)
STATS_WINDOW = 100_000


@dataclass(frozen=True, slots=True)
class Stats:
    """Median / p99 / max of a sample in microseconds."""

    n: int
    p50_us: float
    p99_us: float
    max_us: float

    @classmethod
    def of(cls, values_s: Iterable[float]) -> Stats:
        if not values_s:
            return cls(0, math.nan, math.nan, math.nan)
        v = sorted(values_s)
        p99 = v[min(len(v) - 1, int(math.ceil(0.99 * len(v))) - 1)]
        return cls(len(v), statistics.median(v) * 1e6, p99 * 1e6, v[-1] * 1e6)


@dataclass(frozen=True, slots=True)
class Result:
    """What a run did. `exit_code` is what `offboard run` exits with."""

    completed: bool
    exit_reason: ExitReason
    detail: str
    exit_code: int
    target_system: int
    latency: Stats
    processing: Stats
    controller_step: Stats
    setpoints_sent: int
    watchdog_resends: int
    telemetry_accepted: int
    telemetry_rejected: dict[str, int]
    other_systems: dict[int, int]
    autopilot_params: dict[str, float]
    params_missing: tuple[str, ...]
    flight_time_s: float
    final_state: VehicleState | None
    log_path: Path | None
    tlog_path: Path | None
    events: tuple[str, ...]
    records: tuple[StepRecord, ...] = ()
    #: what the link dropped before the daemon saw it: other sources (source lock) and signing
    #: rejections by kind
    link_rejected: dict[str, int] = field(default_factory=dict)
