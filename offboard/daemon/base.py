"""The daemon's state and the helpers every part of it uses (events, sending, failsafes).

`Daemon` (offboard.daemon.core) is this state with its parts: the telemetry intake
(offboard.daemon.intake), the control step (offboard.daemon.step), the live fence updates
(offboard.daemon.live_fence) and the run loop (offboard.daemon.core).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from offboard.control.types import Reference, VehicleState
from offboard.daemon.control import build_predictive_controller
from offboard.daemon.flightlog import EventLog, FlightLog, StatusLine, StepRecord
from offboard.daemon.options import DaemonOptions
from offboard.daemon.plan import FlightPlan
from offboard.daemon.result import STATS_WINDOW
from offboard.daemon.supervisor import Failsafe, Supervisor
from offboard.daemon.traffic import TrafficPicture
from offboard.link.messages import MAVLinkMessage
from offboard.link.plan_watch import PlanWatcher
from offboard.link.protocol import OffboardProtocol
from offboard.link.telemetry import TelemetryDecoder
from offboard.link.transport import Link

#: the options `Daemon` flies with when none are given (frozen: one shared instance)
DEFAULT_OPTIONS = DaemonOptions()


class DaemonBase:
    """The state of one daemon run; see `offboard.daemon.core.Daemon` for the arguments."""

    def __init__(
        self,
        link: Link,
        mission: Any,
        controller: Any = None,
        options: DaemonOptions = DEFAULT_OPTIONS,
        controller_params: Any = None,
        controller_factory: Callable[[dict[str, float]], Any] | None = None,
        tlog_path: Path | None = None,
        autopilot_plan: Any = None,
    ) -> None:
        self.link = link
        self.mission = mission
        self.autopilot_plan = autopilot_plan
        self.plan_watch: PlanWatcher | None = None
        #: original waypoint index of the re-planned mission's first waypoint after the join
        #: (None: flying the mission as downloaded)
        self._wp_base: int | None = None
        self._flight_t0_s: float | None = None
        #: fences applied in flight: (fence id, seconds the re-plan took)
        self.fence_updates: list[tuple[int, float]] = []
        self.controller = controller
        #: the traffic picture (`offboard.daemon.traffic`), built once the vehicle is known
        self.traffic: TrafficPicture | None = None
        #: control steps whose traffic rows could not all be met (flown on the soft solution)
        self.traffic_infeasible_steps = 0
        self._traffic_links: list[Any] = []
        self.controller_params = controller_params
        self.controller_factory = controller_factory
        self.opt = options
        self.tlog_path = tlog_path
        self._stop = threading.Event()
        #: the link's clock is time.perf_counter (a real transport): processing time measurable
        self._perf_link = getattr(link, "clock", None) is time.perf_counter
        self.decoder = TelemetryDecoder()
        self.supervisor = Supervisor(options.supervisor)
        self.target_system: int = options.sysid if options.sysid is not None else 0
        self.other_systems: dict[int, int] = {}
        self.other_components = 0
        self.handler_errors = 0
        self.proto: OffboardProtocol | None = None
        self.plan: FlightPlan | None = None
        self._t0 = 0.0
        self._latency: deque[float] = deque(maxlen=STATS_WINDOW)
        self._processing: deque[float] = deque(maxlen=STATS_WINDOW)
        self._steps: deque[float] = deque(maxlen=STATS_WINDOW)
        self._records: list[StepRecord] = []
        self._last_state: VehicleState | None = None
        self._first_heartbeat: tuple[MAVLinkMessage, float] | None = None
        #: when the next of our own HEARTBEATs is due (the announcement grid goes on in setup)
        self._heartbeat_due_s: float | None = None
        self._resume_mission_s = 0.0
        self._early_exit = ""
        self._first_state_wait_since: float | None = None
        self._last_ref: Reference | None = None
        self._last_err = math.nan
        self._last_clearance = math.nan
        log_dir = options.log_dir
        self.flight_log = FlightLog(log_dir / "flight.csv") if log_dir else None
        self.events = EventLog(log_dir / "events.log" if log_dir else None, echo=None)
        self._echo_events = options.echo_events
        self.status = StatusLine(enabled=options.status_line)
        self.status_text: list[str] = []
        #: position mode (`options.setpoint == "position"`): the period of the reference stream
        #: (s), 0 in attitude mode; the vehicle time of the last trajectory point sent
        self._position_period_s = (
            1.0 / options.position_setpoint_rate_hz if options.setpoint == "position" else 0.0
        )
        self._last_position_sp_t = -math.inf

    # -- helpers ---------------------------------------------------------------------------
    def _traffic_events(self, now_s: float) -> None:
        """The traffic picture's log lines to the event log."""
        pic = self.traffic
        if pic is not None and pic.events:
            for text in pic.events:
                self._event(now_s, text)
            pic.events.clear()

    def _event(self, now_s: float, text: str) -> None:
        self._drain_events()
        self.events.write(now_s - self._t0, text)
        if self._echo_events:
            self.status.clear()
            print(f"offboard: {text}", file=sys.stderr)

    def _send(self, msgs: list[MAVLinkMessage]) -> float:
        t = self.link.now()
        for m in msgs:
            t = self.link.send(m)
        return t

    def _drain_events(self) -> None:
        watch = self.plan_watch
        if watch is not None and watch.events:
            pending = list(watch.events)
            watch.events.clear()
            for now_s, text in pending:
                self.events.write(now_s - self._t0, text)
                if self._echo_events:
                    self.status.clear()
                    print(f"offboard: {text}", file=sys.stderr)
        if self.proto is not None and self.proto.events:
            pending = list(self.proto.events)
            self.proto.events.clear()
            for now_s, text in pending:
                self.events.write(now_s - self._t0, text)
                if self._echo_events:
                    self.status.clear()
                    print(f"offboard: {text}", file=sys.stderr)

    def _build_controller(self, now: float) -> None:
        assert self.proto is not None
        values = dict(self.proto.param_values)
        for name in self.proto.params_missing:
            self._event(now, f"{name} not read from the autopilot; the config value is used")
        if self.controller_factory is not None:
            self.controller = self.controller_factory(values)
        else:
            self.controller, notes = build_predictive_controller(self.controller_params, values, self.mission)
            for note in notes:
                self._event(now, note)
        self._event(now, "controller ready")

    def _failsafe(self, fs: Failsafe, now: float) -> None:
        assert self.proto is not None
        self._send(self.proto.failsafe(fs.reason, fs.action, fs.detail, now))
