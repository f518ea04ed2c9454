"""Flight logs: one CSV row per control step, an event log, and the live status line.

The CSV (``flight.csv``) has a header and one row per setpoint computed from a state sample;
``pandas.read_csv`` reads it as is. Columns (units in the names; ENU world, FLU body):

``t_s`` vehicle time; ``wall_s`` daemon clock since start; ``phase`` protocol phase;
``plan`` takeoff | mission | hold; ``waypoint`` 1-based index (0 in take-off);
``p_{e,n,u}_m``, ``v_{e,n,u}_m_s`` state; ``q_enu_flu_{w,x,y,z}`` attitude;
``ref_p_*_m``, ``ref_v_*_m_s``, ``ref_a_*_m_s2``, ``ref_yaw_rad`` reference;
``u_{e,n,u}_m_s2`` commanded acceleration; ``cmd_q_ned_frd_{w,x,y,z}``, ``cmd_thrust_norm`` the
SET_ATTITUDE_TARGET sent; ``err_m`` 3-D position error; ``clearance_m`` distance to the nearest
no-fly zone surface (empty if none); ``active`` active constraints (``;``-joined names);
``infeasible`` 0/1; ``latency_us`` telemetry receipt -> setpoint sent; ``step_us`` controller
update time.

The MAVLink traffic itself goes to ``flight.tlog`` (see `offboard.link.transport`). Each flight
of `offboard run` / `offboard sim --log-dir DIR` gets its own directory, ``DIR/<UTC>-<mission>``
(`new_run_dir`), so a later run never overwrites an earlier one's logs.
"""

from __future__ import annotations

import csv
import datetime as _dt
import math
import re
import sys
from dataclasses import dataclass, fields
from operator import attrgetter
from pathlib import Path
from typing import IO, TextIO


def new_run_dir(log_dir: Path, mission_name: str) -> Path:
    """``log_dir/<UTC>-<mission>`` (e.g. ``20261224T013000Z-hover_step``), with ``-2``, ``-3``
    ... appended when that exists already (two runs in one second). Not created here."""
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", mission_name) or "mission"
    path = log_dir / f"{stamp}-{safe}"
    n = 1
    while path.exists():
        n += 1
        path = log_dir / f"{stamp}-{safe}-{n}"
    return path


@dataclass(frozen=True, slots=True)
class StepRecord:
    t_s: float
    wall_s: float
    phase: str
    plan: str
    waypoint: int
    p_e_m: float
    p_n_m: float
    p_u_m: float
    v_e_m_s: float
    v_n_m_s: float
    v_u_m_s: float
    q_enu_flu_w: float
    q_enu_flu_x: float
    q_enu_flu_y: float
    q_enu_flu_z: float
    ref_p_e_m: float
    ref_p_n_m: float
    ref_p_u_m: float
    ref_v_e_m_s: float
    ref_v_n_m_s: float
    ref_v_u_m_s: float
    ref_a_e_m_s2: float
    ref_a_n_m_s2: float
    ref_a_u_m_s2: float
    ref_yaw_rad: float
    u_e_m_s2: float
    u_n_m_s2: float
    u_u_m_s2: float
    cmd_q_ned_frd_w: float
    cmd_q_ned_frd_x: float
    cmd_q_ned_frd_y: float
    cmd_q_ned_frd_z: float
    cmd_thrust_norm: float
    err_m: float
    clearance_m: float
    active: str
    infeasible: int
    latency_us: float
    step_us: float
    # the offset-free law's observer (empty cells for a controller without one): modelled
    # disturbance acceleration D = d_hat - c_hat v (ENU, m/s^2) and the drag estimate (1/s)
    dist_e_m_s2: float = math.nan
    dist_n_m_s2: float = math.nan
    dist_u_m_s2: float = math.nan
    drag_per_s: float = math.nan


COLUMNS: tuple[str, ...] = tuple(f.name for f in fields(StepRecord))
#: a record's values in column order: dataclasses.astuple's deep copy of 43 scalars cost
#: ~50-110 us per row (more than the controller step), this ~2 us
_VALUES = attrgetter(*COLUMNS)


def _cell(value: object) -> object:
    if isinstance(value, float):
        if math.isnan(value):
            return ""
        return f"{value:.9g}"
    return value


class FlightLog:
    """Writes `StepRecord`s as CSV rows (flushed every `flush_every` rows and on close)."""

    def __init__(self, path: str | Path, flush_every: int = 100) -> None:
        self.path = Path(path)
        self._fh: IO[str] | None = open(self.path, "w", newline="")
        self._writer = csv.writer(self._fh)
        self._writer.writerow(COLUMNS)
        self._n = 0
        self._flush_every = flush_every

    def write(self, record: StepRecord) -> None:
        if self._fh is None:
            return
        self._writer.writerow([_cell(v) for v in _VALUES(record)])
        self._n += 1
        if self._n % self._flush_every == 0:
            self._fh.flush()

    @property
    def rows(self) -> int:
        return self._n

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


class EventLog:
    """Timestamped lines (phase changes, commands, failsafes) to a file and optionally a
    stream (stderr when not a tty status display)."""

    def __init__(self, path: str | Path | None, echo: TextIO | None = None) -> None:
        self.path = Path(path) if path else None
        self._fh: IO[str] | None = open(self.path, "w") if self.path else None
        self._echo = echo
        self.lines: list[str] = []

    def write(self, wall_s: float, text: str) -> None:
        line = f"[{wall_s:9.3f}] {text}"
        self.lines.append(line)
        if self._fh is not None:
            self._fh.write(line + "\n")
            self._fh.flush()
        if self._echo is not None:
            self._echo.write(line + "\n")
            self._echo.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


class StatusLine:
    """A one-line live status rewritten in place on a terminal; silent when not a tty."""

    def __init__(
        self, stream: TextIO | None = None, enabled: bool | None = None, period_s: float = 0.2
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.period_s = period_s
        self._next_s = -math.inf
        self._width = 0

    def update(self, now_s: float, text: str) -> None:
        if not self.enabled or now_s < self._next_s:
            return
        self._next_s = now_s + self.period_s
        pad = max(0, self._width - len(text))
        self._width = len(text)
        self.stream.write("\r" + text + " " * pad)
        self.stream.flush()

    def clear(self) -> None:
        if self.enabled and self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self.stream.flush()
            self._width = 0
