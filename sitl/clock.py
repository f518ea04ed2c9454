"""The SITL's clocks: the serving loops that decide when the plant advances.

`realtime` steps the plant one period every period / speed wall seconds and answers every datagram
in between. `lockstep` steps one period per SET_ATTITUDE_TARGET received on the offboard link
(with `FreeRun.step_per_read`, one per read of the socket however many were queued) and emits the
telemetry due in it; commands, parameters and requests are answered at once without advancing
time. When no setpoint comes, the plant runs on its own ("free run"), after a silence and at a
speed that `FreeRun` sets per situation:

* before the client's first setpoint: once nothing has been heard on any link for
  `FreeRun.before_first_s` (a client still setting up talks: its commands and requests are
  answered at once, and it goes silent when it waits for a state sample), at real time;
* the client has flown OFFBOARD and the autopilot now flies itself (e.g. AUTO.LAND after the
  mission): after `FreeRun.after_offboard_s`, at `FreeRun.after_offboard_speed` x real time;
* otherwise (a client silent in OFFBOARD has stopped: the offboard-loss failsafe must get to
  run): after `FreeRun.stalled_s`, at real time.

The defaults make every case `lockstep_timeout_s` at real time (what `sitl --clock lockstep`
serves); `offboard sim` and the fault matrix run the same loop with `SIM_FREE_RUN`.

This is the only lockstep loop of one SITL: `Sitl.serve_forever()` runs it, and every embedding
(`offboard sim`, `offboard.robustness.reliability`, tests) goes through `serve_forever()`.
`serve_fleet_lockstep` is the loop of several SITLs on one clock (`offboard fleet`).
"""

from __future__ import annotations

import math
import select
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from offboard.errors import ConfigError
from sitl.autopilot import OFFBOARD


class Sitl(Protocol):
    """What the clocks use of `sitl.server.Sitl` (a protocol: the server imports this module)."""

    cfg: Any
    sim: Any
    period_s: float

    @property
    def links(self) -> Sequence[Any]: ...

    def step_period(self) -> None: ...

    def _drain(self, sock: Any, lockstep: bool, per_read: bool = False) -> bool: ...

    @property
    def offboard(self) -> Any: ...

    def advance_period(self) -> None: ...

    def emit_period(self) -> None: ...

    def handle_datagram(self, link: Any, data: bytes, addr: Any) -> bool: ...

    def _read_queued(self, sock: Any) -> list[tuple[bytes, Any]]: ...


@dataclass(frozen=True, slots=True)
class FreeRun:
    """How the lockstep clock runs the plant while no setpoint comes (see the module doc).
    Wall-clock seconds of silence; None = `SitlConfig.lockstep_timeout_s`."""

    #: silence before the first setpoint (nothing heard on any link since the loop started or
    #: the last datagram) before the plant runs on its own at real time
    before_first_s: float | None = None
    #: silence before the free run once the client has flown OFFBOARD and the autopilot flies
    #: itself
    after_offboard_s: float | None = None
    #: x real time of that free run. Bounded on purpose: an unbounded free run floods the
    #: client with telemetry faster than it can decode it.
    after_offboard_speed: float = 1.0
    #: silence before the real-time run of a client that has sent setpoints (in OFFBOARD, or not
    #: yet there)
    stalled_s: float | None = None
    #: one period per read of the socket, however many setpoints were queued: with the client
    #: answering every state sample one to one there is never more than one; more means it is
    #: answering old samples (a backlog), and stepping once lets it catch up instead of keeping
    #: that delay for the rest of the flight. False: one period per setpoint.
    step_per_read: bool = False

    def __post_init__(self) -> None:
        for name in ("before_first_s", "after_offboard_s", "stalled_s"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ConfigError(f"free_run.{name}", f"must be a positive number of seconds, got {v!r}")
        v = self.after_offboard_speed
        if not (math.isfinite(v) and v > 0):
            raise ConfigError("free_run.after_offboard_speed", f"must be a positive factor, got {v!r}")


#: The free run of `offboard sim` and the fault matrix: 50x real time 10 ms after the daemon has
#: left OFFBOARD (it streams no more; the autopilot's own landing, ~12 s, then takes ~0.25 wall
#: seconds: on the 2-core VM the plant's period costs ~140 us of the 200, the rest leaves the
#: daemon time to decode what it is sent; 100x and 1000x flew no faster); a client silent in
#: OFFBOARD for 2 s has stopped (1x, so that the failsafe runs); one period per read (no
#: backlog). Before the first setpoint: 50 ms of silence, then 1x, so that the hand-over to
#: lockstep happens at the first state sample, deterministically (the daemon's set-up, ~1 ms of
#: answered requests, is over; it waits for a state sample); a slow controller step (tens of
#: ms) never advances the plant on its own.
SIM_FREE_RUN = FreeRun(
    before_first_s=0.05, after_offboard_s=0.01, after_offboard_speed=50.0, stalled_s=2.0, step_per_read=True
)


def serve_realtime(sitl: Sitl, should_stop: Callable[[], bool]) -> None:
    """One period every period / speed wall seconds (never catching up more than 10 behind)."""
    wall_period = sitl.period_s / sitl.cfg.speed
    socks = [link.sock for link in sitl.links]
    next_step = time.monotonic() + wall_period
    while not should_stop():
        now = time.monotonic()
        if now >= next_step:
            sitl.step_period()
            next_step += wall_period
            if now - next_step > 10 * wall_period:  # far behind: do not try to catch up
                next_step = now + wall_period
            continue
        try:
            r, _, _ = select.select(socks, [], [], min(next_step - now, 0.05))
        except (OSError, ValueError):
            break
        for s in r:
            sitl._drain(s, lockstep=False)


def serve_lockstep(
    sitl: Sitl, should_stop: Callable[[], bool], on_period: Callable[[float], None] | None = None
) -> None:
    """The lockstep clock (module doc). `on_period(sim_t_s)` runs after each free-run period and
    after each read that advanced time (for a caller that acts at simulated instants)."""
    cfg = sitl.cfg
    sim = sitl.sim
    fr = cfg.free_run
    socks = [link.sock for link in sitl.links]
    timeout_s = cfg.lockstep_timeout_s
    stalled_s = timeout_s if fr.stalled_s is None else fr.stalled_s
    after_offboard_s = timeout_s if fr.after_offboard_s is None else fr.after_offboard_s
    before_first_s = timeout_s if fr.before_first_s is None else fr.before_first_s
    fast_period = sitl.period_s / fr.after_offboard_speed
    per_read = fr.step_per_read
    last_setpoint = time.monotonic()  # before the first setpoint: the last datagram heard
    next_free: float | None = None
    period = sitl.period_s
    seen_setpoint = False
    was_offboard = False
    while not should_stop():
        now = time.monotonic()
        if sim.mode == OFFBOARD:
            was_offboard = True
        fast = seen_setpoint and was_offboard and sim.mode != OFFBOARD
        wait_s = after_offboard_s if fast else stalled_s if seen_setpoint else before_first_s
        if next_free is None and now - last_setpoint >= wait_s:
            period = fast_period if fast else sitl.period_s
            next_free = now  # silent client: run on its own
        if next_free is not None and now >= next_free:
            sitl.step_period()
            next_free += period
            if now - next_free > 10 * period:
                next_free = now + period
            if on_period is not None:
                on_period(sim.t_s)
            continue
        wait = (next_free - now) if next_free is not None else (last_setpoint + wait_s - now)
        try:
            r, _, _ = select.select(socks, [], [], max(min(wait, 0.05), 0.0))
        except (OSError, ValueError):
            break
        stepped = False
        for s in r:
            if sitl._drain(s, lockstep=True, per_read=per_read):
                stepped = True
        if r and not seen_setpoint and next_free is None:
            last_setpoint = time.monotonic()  # a client still setting up: not silent
        if stepped:
            seen_setpoint = True
            last_setpoint = time.monotonic()
            next_free = None
            if on_period is not None:
                on_period(sim.t_s)


def serve_fleet_lockstep(
    sitls: Sequence[Sitl],
    awaited: Callable[[int], bool],
    should_stop: Callable[[], bool],
    on_period: Callable[[float], None] | None = None,
    stall_s: float = 2.0,
    start_wait_s: float = 60.0,
    start_period_wall_s: float = 0.05,
    stats: dict[str, int] | None = None,
) -> float:
    """One lockstep clock for several SITLs (`offboard fleet`); returns the simulated time the
    shared clock started at (every SITL's clock reads the same).

    1. Start: each SITL sends its HEARTBEAT and state at once; then, until every SITL has
       received a first setpoint, nothing advances before every daemon has been heard once
       (however long its start-up takes), then all advance together one period each time every
       daemon has been silent for `start_period_wall_s` of wall time (each has handled what it
       was sent and waits for the next instant), so that the shared
       clock's start is the same from run to run: the flights are functions of the seed.
    2. Then every period: all SITLs advance together (`Sitl.advance_period`, then each one's
       `emit_period`: telemetry of one instant) once every SITL that `awaited(i)` has received
       a setpoint since the last period, or after `stall_s` of wall time without one (a daemon
       that hangs does not stop the others). Such a period is a function of the machine's
       load, not of the seed: `stats["stalled_periods"]` counts them (0 in a healthy run)."""
    n = len(sitls)
    owner: dict[Any, tuple[int, Any, Any]] = {}
    for i, s in enumerate(sitls):
        for link in s.links:
            owner[link.sock] = (i, s, link)
    ready = [False] * n
    engaged = [False] * n
    alive = [False] * n  # heard anything from the daemon yet

    #: what a daemon sent after its setpoint of this period (a command after the last setpoint of
    #: the mission): handled right after the step, so that it takes effect at the same instant
    #: whether it came in the setpoint's read or later (and not depending on the other daemons)
    deferred: list[list[tuple[Any, bytes, Any]]] = [[] for _ in range(n)]

    def handle(i: int, s: Any, link: Any, data: bytes, addr: Any) -> None:
        if link is s.offboard:
            alive[i] = True
            if ready[i]:
                deferred[i].append((link, data, addr))
                return
        if s.handle_datagram(link, data, addr) and link is s.offboard:
            ready[i] = engaged[i] = True

    def take(timeout_s: float) -> bool:
        """Handle what arrives within `timeout_s` (a SITL whose setpoint of this period came is
        not read until the step); True if anything did."""
        wait = [k for k, (i, s, link) in owner.items() if not (ready[i] and link is s.offboard)]
        try:
            r, _, _ = select.select(wait, [], [], timeout_s)
        except (OSError, ValueError):
            return False
        got = False
        for sock in r:
            i, s, link = owner[sock]
            for data, addr in s._read_queued(sock):
                got = True
                handle(i, s, link, data, addr)
        return got

    def step_all() -> None:
        for s in sitls:
            s.advance_period()
        for s in sitls:
            s.emit_period()
        for i in range(n):
            ready[i] = False
            queued, deferred[i] = deferred[i], []
            for link, data, addr in queued:
                handle(i, sitls[i], link, data, addr)

    for s in sitls:
        for name in ("HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"):
            if name in s.offboard.next_due:
                s.offboard.next_due[name] = s.sim.t_s
        s.emit_period()
    deadline = time.monotonic() + start_wait_s
    heard = [time.monotonic()]  # wall time of the last datagram from any daemon
    while not all(engaged) and not should_stop() and time.monotonic() < deadline:
        now = time.monotonic()
        if all(alive) and now - heard[0] >= start_period_wall_s:
            # every daemon has been silent for a while: each has handled what it was sent and
            # waits for the next instant
            step_all()
            heard[0] = time.monotonic()
            continue
        if take(max(0.0, min(0.01, heard[0] + start_period_wall_s - now))):
            heard[0] = time.monotonic()
    t0 = sitls[0].sim.t_s
    last = time.monotonic()
    if stats is not None:
        stats.setdefault("stalled_periods", 0)
    while not should_stop():
        heard_all = all(ready[i] or not awaited(i) for i in range(n))
        if heard_all or time.monotonic() - last > stall_s:
            if stats is not None and not heard_all:
                stats["stalled_periods"] += 1
            step_all()
            last = time.monotonic()
            if on_period is not None:
                on_period(sitls[0].sim.t_s)
            continue
        take(0.05)
    return t0
