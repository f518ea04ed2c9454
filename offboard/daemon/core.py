"""The offboard daemon: telemetry -> state -> controller -> SET_ATTITUDE_TARGET, supervised.

Event-driven, one thread, one reader: `Link.poll` returns every message that arrived and
`_dispatch` hands each to its handler. A setpoint is computed for every accepted state sample
(LOCAL_POSITION_NED with the latest ATTITUDE_QUATERNION, or ODOMETRY), using the sample's vehicle
time as controller time, and sent at once; the protocol's watchdog re-sends the last setpoint if
telemetry slows below 20 Hz. Heartbeats, command timeouts and failsafe checks run on the link's
clock between messages.

This module is the I/O edge: it reads clocks through the `Link` (`link.now()`) and measures
controller step time with `time.perf_counter`. Everything it decides with is pure
(`OffboardProtocol`, `Supervisor`, `FlightPlan`, `TelemetryDecoder`).
"""

from __future__ import annotations

import gc
import math
import statistics
import struct
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, ClassVar

from offboard import frames
from offboard.control.interface import PredictiveController
from offboard.control.types import Reference, VehicleState
from offboard.daemon.fence_update import fence_change
from offboard.daemon.flightlog import EventLog, FlightLog, StatusLine, StepRecord
from offboard.daemon.plan import FlightPlan, TakeoffSettings
from offboard.daemon.supervisor import Failsafe, Supervisor, SupervisorConfig
from offboard.errors import HeartbeatTimeout
from offboard.link import messages, px4
from offboard.link.messages import MAVLinkMessage
from offboard.link.mission_protocol import MissionTransferConfig, TransferResult, current_plan_ids
from offboard.link.plan_watch import PlanWatcher
from offboard.link.protocol import ExitReason, OffboardProtocol, Phase, ProtocolConfig, VehicleStatus
from offboard.link.telemetry import TelemetryDecoder
from offboard.link.transport import Link

#: Parameters read from the autopilot, and what each one sets.
AUTOPILOT_PARAMS = ("MPC_THR_HOVER", "MPC_TILTMAX_AIR", "COM_OF_LOSS_T")

STATE_SOURCES = ("local", "odometry")

#: Message ids the daemon reads (HEARTBEAT, SYS_STATUS, PARAM_VALUE, ATTITUDE_QUATERNION,
#: LOCAL_POSITION_NED, COMMAND_ACK, BATTERY_STATUS, STATUSTEXT, ODOMETRY); the transport need not
#: decode anything else (it still goes to the .tlog).
HANDLED_MESSAGE_IDS = frozenset({0, 1, 22, 31, 32, 77, 147, 253, 331})
#: ... and, when the plan came from the autopilot (live fence updates): MISSION_CURRENT and the
#: mission-protocol messages of a fence download
PLAN_MESSAGE_IDS = frozenset({42, 44, 73, 39, 51, 40, 47})
PLAN_MESSAGES = (
    "MISSION_COUNT",
    "MISSION_ITEM_INT",
    "MISSION_ITEM",
    "MISSION_REQUEST_INT",
    "MISSION_REQUEST",
    "MISSION_ACK",
)

#: latency / processing / controller-step statistics are over the last this many steps (a
#: bounded window, so memory stays flat on long flights: ~17 min at 100 Hz)
STATS_WINDOW = 100_000


@dataclass(frozen=True, slots=True)
class DaemonOptions:
    """Everything `run_mission` needs besides the link, the mission and the controller.
    Times in seconds (wall clock unless noted), rates in Hz."""

    arm: bool = False
    sysid: int | None = None
    source_system: int = 254
    source_component: int = 191
    heartbeat_timeout_s: float = 10.0
    telemetry_rate_hz: float = 100.0
    state_source: str = "local"
    first_state_timeout_s: float = 5.0
    gcs_heartbeat: bool = False
    read_params: bool = True
    #: thrust of the level setpoints streamed while the vehicle is disarmed (PX4 ignores them
    #: until armed; they let PX4 accept OFFBOARD and arming)
    ground_idle_thrust: float = 0.1
    takeoff: TakeoffSettings = field(default_factory=TakeoffSettings)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    log_dir: Path | None = None
    status_line: bool | None = None
    echo_events: bool = False
    keep_records: bool = False
    #: wall-clock cap on the whole run (None: none); hitting it is an interrupt (hold, exit 0)
    max_wall_s: float | None = None
    #: after a pilot takeover, pause instead of exiting and resume when OFFBOARD is selected again
    resume_after_takeover: bool = False
    #: MAVLink 2 signing key (offboard.link.signing.SigningKey; repr hidden) for `open_link`
    signing_key: Any = field(default=None, repr=False)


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


def _control_fields(out: Any) -> tuple[Any, tuple[float, float, float], tuple[str, ...], float, bool]:
    """(AttitudeTarget, u_enu_m_s2, active constraint labels, clearance_m, infeasible) of a
    `ControlOutput` (offboard.control.interface). An output flagged invalid is an error."""
    diag = out.diagnostics
    if not diag.valid:
        raise ValueError("the controller reported unusable input (diagnostics.valid = False)")
    u = out.accel_enu_m_s2
    return (
        out.target,
        (float(u[0]), float(u[1]), float(u[2])),
        tuple(diag.active_constraints),
        float(diag.clearance_m),
        bool(diag.infeasible),
    )


_NO_OBSERVER = (math.nan, math.nan, math.nan, math.nan)


def _observer_fields(out: Any) -> tuple[float, float, float, float]:
    """(D_e, D_n, D_u, drag) of the offset-free law's diagnostics, NaN where a controller has
    no observer (baselines whose diagnostics lack the fields included)."""
    diag = out.diagnostics
    d = getattr(diag, "disturbance_enu_m_s2", None)
    if d is None:
        return _NO_OBSERVER
    return (float(d[0]), float(d[1]), float(d[2]), float(getattr(diag, "drag_per_s", math.nan)))


class Daemon:
    """Flies `mission` through `link`. `controller` has `update(state, ref) -> ControlOutput`;
    None builds the predictive controller from `controller_params` (with the autopilot's
    MPC_THR_HOVER / MPC_TILTMAX_AIR when they are read) and the mission's zones.

    `autopilot_plan` (an `offboard.daemon.autopilot_plan.AutopilotPlan`: `mission` was
    downloaded from the autopilot): the daemon watches MISSION_CURRENT's plan ids
    (`offboard.link.plan_watch.PlanWatcher`); a new fence is downloaded between control steps,
    its zones go to the controller (`set_zones`) at once and the rest of the route is re-planned
    from the vehicle's position (`offboard.daemon.fence_update`); a vehicle inside a new zone
    holds (exit 5). A new mission is refused with a log line."""

    def __init__(
        self,
        link: Link,
        mission: Any,
        controller: Any = None,
        options: DaemonOptions = DaemonOptions(),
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

    # -- public ----------------------------------------------------------------------------
    def request_stop(self) -> None:
        """Ask the daemon to hold and exit (thread- and signal-safe)."""
        self._stop.set()

    def run(self) -> Result:
        try:
            self._t0 = self.link.now()
            if self._wait_heartbeat():
                self._loop()
        except Exception as exc:
            # a bug, not a user mistake: leave the reason as the last line of the events log
            self.events.write(self.link.now() - self._t0, f"exit: crashed: {type(exc).__name__}: {exc}")
            raise
        finally:
            gc.unfreeze()
            self.status.clear()
            if self.flight_log is not None:
                self.flight_log.close()
            self.events.close()
        return self._result()

    # -- helpers ---------------------------------------------------------------------------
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

    def _wait_heartbeat(self) -> bool:
        """Wait for the autopilot; False if a stop was requested meanwhile."""
        deadline = self.link.now() + self.opt.heartbeat_timeout_s
        heard: dict[int, str] = {}
        while True:
            now = self.link.now()
            if self._stop.is_set():
                self._early_exit = "stopped before an autopilot was heard"
                return False
            if now >= deadline:
                break
            for msg, _t in self.link.poll(min(0.1, deadline - now)):
                if msg.get_type() != "HEARTBEAT":
                    continue
                sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
                is_autopilot = (
                    msg.autopilot != px4.MAV_AUTOPILOT_INVALID
                    and compid == px4.MAV_COMP_ID_AUTOPILOT1
                    and msg.type not in (px4.MAV_TYPE_GCS, px4.MAV_TYPE_ONBOARD_CONTROLLER)
                )
                if not is_autopilot:
                    continue
                if self.opt.sysid is not None and sysid != self.opt.sysid:
                    heard[sysid] = "autopilot"
                    self.other_systems[sysid] = self.other_systems.get(sysid, 0) + 1
                    continue
                self.target_system = sysid
                self.link.set_target(sysid)
                self._first_heartbeat = (msg, _t)
                self._event(
                    self.link.now(),
                    f"autopilot heartbeat from system {sysid} (autopilot type {msg.autopilot})",
                )
                return True
        hint = (
            "is PX4 running and sending to this address? PX4 SITL sends its offboard link "
            "to UDP 14540; `sitl` does too"
        )
        if heard:
            hint = (
                f"heard autopilot(s) {sorted(heard)} but --sysid {self.opt.sysid} was asked; "
                "drop --sysid or give the right one"
            )
        raise HeartbeatTimeout(
            f"no autopilot HEARTBEAT (compid 1, autopilot != INVALID) within "
            f"{self.opt.heartbeat_timeout_s:g} s ({hint})"
        )

    def _protocol_config(self) -> ProtocolConfig:
        base = self.opt.protocol
        streams = (
            (px4.MSG_ID_ODOMETRY,)
            if self.opt.state_source == "odometry"
            else (px4.MSG_ID_LOCAL_POSITION_NED, px4.MSG_ID_ATTITUDE_QUATERNION)
        )
        return replace(
            base,
            target_system=self.target_system,
            arm=self.opt.arm,
            resume_after_takeover=self.opt.resume_after_takeover,
            gcs_heartbeat=self.opt.gcs_heartbeat,
            telemetry_rate_hz=self.opt.telemetry_rate_hz,
            stream_messages=streams,
            params=AUTOPILOT_PARAMS if self.opt.read_params else (),
        )

    def _loop(self) -> None:
        proto = self.proto = OffboardProtocol(self._protocol_config())
        set_filter = getattr(self.link, "set_message_filter", None)
        ap = self.autopilot_plan
        if ap is not None:
            self.plan_watch = PlanWatcher(
                ap.mission_id,
                ap.fence_id,
                MissionTransferConfig(self.target_system, px4.MAV_COMP_ID_AUTOPILOT1),
            )
        if set_filter is not None:
            set_filter(HANDLED_MESSAGE_IDS | (PLAN_MESSAGE_IDS if ap is not None else frozenset()))
        # Everything loaded so far (numpy, scipy, pymavlink, the mission) is long-lived: move it
        # out of the collector's way so a full collection cannot stall a control step.
        gc.collect()
        gc.freeze()
        now = self.link.now()
        self.supervisor.heartbeat_received(now)
        self._send(proto.start(now))
        if self._first_heartbeat is not None:
            self._on_heartbeat(*self._first_heartbeat)
        self._after_setup_check(now)
        while not proto.done:
            now = self.link.now()
            deadline = proto.next_deadline_s()
            timeout = 0.05 if deadline is None else min(0.05, max(0.0, deadline - now))
            for msg, t_recv in self.link.poll(timeout):
                self._dispatch(msg, t_recv)
                if proto.done:
                    break
            now = self.link.now()
            self._send(proto.tick(now))
            if self.plan_watch is not None and self.plan_watch.busy and not proto.done:
                self._send(self.plan_watch.tick(now))
                self._take_fence(now)
            self._after_setup_check(now)
            self._supervise(now)
            if self._stop.is_set() or (
                self.opt.max_wall_s is not None and now - self._t0 > self.opt.max_wall_s
            ):
                self._stop.clear()
                self._send(proto.interrupt(now))
            self._drain_events()
            self._status(now)
        self._drain_events()

    def _after_setup_check(self, now: float) -> None:
        proto = self.proto
        assert proto is not None
        if proto.phase is not Phase.SETUP and self.controller is None:
            self._build_controller(now)
        if proto.phase is Phase.WAIT_STATE:
            if self._first_state_wait_since is None:
                self._first_state_wait_since = now
            elif now - self._first_state_wait_since > self.opt.first_state_timeout_s:
                c = self.decoder.counters
                self._failsafe(
                    Failsafe(
                        ExitReason.TELEMETRY_LOST,
                        "none",
                        f"no valid state sample within {self.opt.first_state_timeout_s:g} s of setup "
                        f"(accepted {c.accepted}, rejected {c.rejected}); is the autopilot sending "
                        "LOCAL_POSITION_NED and ATTITUDE_QUATERNION (or ODOMETRY)?",
                    ),
                    now,
                )

    def _build_controller(self, now: float) -> None:
        assert self.proto is not None
        values = dict(self.proto.param_values)
        for name in self.proto.params_missing:
            self._event(now, f"{name} not read from the autopilot; the config value is used")
        if self.controller_factory is not None:
            self.controller = self.controller_factory(values)
        else:
            from offboard.daemon.control import build_predictive_controller

            self.controller, notes = build_predictive_controller(self.controller_params, values, self.mission)
            for note in notes:
                self._event(now, note)
        self._event(now, "controller ready")

    def _failsafe(self, fs: Failsafe, now: float) -> None:
        assert self.proto is not None
        self._send(self.proto.failsafe(fs.reason, fs.action, fs.detail, now))

    def _supervise(self, now: float) -> None:
        proto = self.proto
        assert proto is not None
        if proto.done or proto.phase is Phase.FAILSAFE:
            return
        fs = self.supervisor.check_link(now, proto.streaming)
        if fs is not None:
            self._failsafe(fs, now)

    # -- dispatch --------------------------------------------------------------------------
    def _dispatch(self, msg: MAVLinkMessage, t_recv: float) -> None:
        sysid = msg.get_srcSystem()
        if sysid != self.target_system:
            self.other_systems[sysid] = self.other_systems.get(sysid, 0) + 1
            return
        if msg.get_srcComponent() != px4.MAV_COMP_ID_AUTOPILOT1:
            self.other_components += 1  # e.g. a camera or gimbal of the same system: ignored
            return
        handler = self._handlers.get(msg.get_type())
        if handler is not None:
            try:
                handler(self, msg, t_recv)
            except (
                ArithmeticError,
                AttributeError,
                TypeError,
                ValueError,
                KeyError,
                IndexError,
                struct.error,
            ) as exc:
                # A malformed message must never stop the control loop: count it, log the first.
                self.handler_errors += 1
                if self.handler_errors == 1:
                    self._event(t_recv, f"ignored a malformed {msg.get_type()}: {type(exc).__name__}: {exc}")

    def _on_heartbeat(self, msg: MAVLinkMessage, t_recv: float) -> None:
        assert self.proto is not None
        self.supervisor.heartbeat_received(t_recv)
        status = VehicleStatus.from_heartbeat(msg.base_mode, msg.custom_mode, msg.system_status)
        if (
            self.proto.engaged
            and not self.proto.done
            and not status.armed
            and status.mode != px4.MODE_OFFBOARD
            and status.system_status in (px4.MAV_STATE_UNINIT, px4.MAV_STATE_BOOT)
        ):
            # A booting autopilot (disarmed, not in OFFBOARD, status UNINIT/BOOT) after we had
            # engaged OFFBOARD: it restarted. (PX4 also reports UNINIT in OFFBOARD without a
            # setpoint stream, hence the mode test.) Never command a fresh autopilot on our own:
            # report it and stop (no mode request).
            self._failsafe(
                Failsafe(
                    ExitReason.AUTOPILOT_RESTARTED,
                    "none",
                    f"the autopilot restarted (HEARTBEAT system_status "
                    f"{status.system_status} = booting); restart the daemon for a "
                    "fresh offboard entry",
                ),
                t_recv,
            )
            return
        before = self.proto.phase
        self._send(self.proto.on_heartbeat(status, t_recv))
        after = self.proto.phase
        if before is Phase.FLYING and after is Phase.PAUSED:
            # remember where the mission was; a new plan joins it there on resume
            if self.plan is not None and self._last_state is not None:
                self._resume_mission_s = self.plan.mission_time(self._last_state.t_s)
            self.plan = None
        elif before is Phase.PAUSED and after is Phase.FLYING:
            self._event(t_recv, f"resuming at mission time {self._resume_mission_s:.2f} s")
        elif before is not Phase.FLYING and after is Phase.FLYING:
            self._event(t_recv, "armed in OFFBOARD: the flight plan starts with the next sample")

    def _on_command_ack(self, msg: MAVLinkMessage, t_recv: float) -> None:
        assert self.proto is not None
        own = getattr(self.link, "source_system", None)
        target = getattr(msg, "target_system", 0)
        if own is not None and target not in (0, own):
            return
        self._send(self.proto.on_command_ack(msg.command, msg.result, t_recv))

    def _on_param_value(self, msg: MAVLinkMessage, t_recv: float) -> None:
        assert self.proto is not None
        value = px4.decode_param_value(msg.param_value, msg.param_type)
        self._send(self.proto.on_param_value(messages.param_name(msg.param_id), value, t_recv))

    def _on_attitude_quaternion(self, msg: MAVLinkMessage, t_recv: float) -> None:
        if self.opt.state_source == "local":
            self.decoder.attitude_quaternion(
                msg.time_boot_ms,
                (msg.q1, msg.q2, msg.q3, msg.q4),
                (msg.rollspeed, msg.pitchspeed, msg.yawspeed),
            )

    def _on_local_position_ned(self, msg: MAVLinkMessage, t_recv: float) -> None:
        if self.opt.state_source != "local":
            return
        state = self.decoder.local_position_ned(
            msg.time_boot_ms, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz)
        )
        self._check_clock_reset(t_recv)
        if state is not None:
            self._on_state(state, t_recv)

    def _check_clock_reset(self, t_recv: float) -> None:
        reset = self.decoder.take_clock_reset()
        if reset is None:
            return
        old_s, new_s = reset
        self._event(
            t_recv,
            f"autopilot clock went back from {old_s:.3f} s to {new_s:.3f} s "
            "(autopilot restart, or a bad sample)",
        )
        assert self.proto is not None
        if self.proto.engaged and not self.proto.done:
            self._failsafe(
                Failsafe(
                    ExitReason.AUTOPILOT_RESTARTED,
                    "none",
                    f"the autopilot's clock went back from {old_s:.3f} s to "
                    f"{new_s:.3f} s; restart the daemon for a fresh offboard "
                    "entry",
                ),
                t_recv,
            )

    def _on_odometry(self, msg: MAVLinkMessage, t_recv: float) -> None:
        if self.opt.state_source != "odometry":
            return
        state = self.decoder.odometry(
            msg.time_usec,
            msg.frame_id,
            msg.child_frame_id,
            (msg.x, msg.y, msg.z),
            tuple(msg.q),
            (msg.vx, msg.vy, msg.vz),
            (msg.rollspeed, msg.pitchspeed, msg.yawspeed),
        )
        self._check_clock_reset(t_recv)
        if state is not None:
            self._on_state(state, t_recv)

    def _on_battery(self, msg: MAVLinkMessage, t_recv: float) -> None:
        assert self.proto is not None
        fs = self.supervisor.battery(float(msg.battery_remaining), t_recv, self.proto.phase is Phase.FLYING)
        if fs is not None:
            self._failsafe(fs, t_recv)

    def _on_statustext(self, msg: MAVLinkMessage, t_recv: float) -> None:
        text = msg.text.decode("utf-8", "replace") if isinstance(msg.text, bytes) else msg.text
        text = text.split("\x00", 1)[0]
        self.status_text.append(text)
        self._event(t_recv, f"autopilot says (severity {msg.severity}): {text}")

    _handlers: ClassVar[dict[str, Callable[[Daemon, MAVLinkMessage, float], None]]] = {
        "HEARTBEAT": _on_heartbeat,
        "COMMAND_ACK": _on_command_ack,
        "PARAM_VALUE": _on_param_value,
        "ATTITUDE_QUATERNION": _on_attitude_quaternion,
        "LOCAL_POSITION_NED": _on_local_position_ned,
        "ODOMETRY": _on_odometry,
        "SYS_STATUS": _on_battery,
        "BATTERY_STATUS": _on_battery,
        "STATUSTEXT": _on_statustext,
        "MISSION_CURRENT": lambda self, msg, t: self._on_mission_current(msg, t),
        **{k: (lambda self, msg, t: self._on_plan_message(msg, t)) for k in PLAN_MESSAGES},
    }

    # -- the plan on the autopilot (live fence updates) ------------------------------------
    def _on_mission_current(self, msg: MAVLinkMessage, t_recv: float) -> None:
        watch = self.plan_watch
        if watch is None or self.proto is None or self.proto.done:
            return
        mission_id, fence_id, _rally = current_plan_ids(msg)
        self._send(watch.on_mission_current(mission_id, fence_id, t_recv))
        self._take_fence(t_recv)

    def _on_plan_message(self, msg: MAVLinkMessage, t_recv: float) -> None:
        watch = self.plan_watch
        if watch is None or self.proto is None or self.proto.done:
            return
        self._send(watch.on_message(msg, t_recv))
        self._take_fence(t_recv)

    def _next_waypoint(self) -> int | None:
        """Original (downloaded) index of the waypoint being flown to; 0 before the first leg
        of the mission as downloaded; None when the mission is flown to its end."""
        traj = self.mission.trajectory
        st = self._last_state
        if self.plan is not None and st is not None:
            if self.plan.done(st.t_s):
                return None
            mission_s = self.plan.mission_time(st.t_s)
        else:
            mission_s = self._resume_mission_s
        j = 0 if mission_s <= 0.0 else max(0, int(traj.waypoint_index(mission_s)) - 1)
        if self._wp_base is None:
            return j
        return self._wp_base + max(j - 1, 0)

    def _take_fence(self, now: float) -> None:
        watch = self.plan_watch
        assert watch is not None
        got = watch.take_fence()
        if got is not None:
            self._apply_fence(got, now)

    def _apply_fence(self, fence: TransferResult, now: float) -> None:
        proto = self.proto
        assert proto is not None
        st = self._last_state
        yaw = frames.quat_to_euler_zyx(st.q_enu_flu)[2] if st is not None else 0.0
        nxt = self._next_waypoint()
        t_c = time.perf_counter()
        ch = fence_change(
            self.autopilot_plan,
            fence.items,
            fence.opaque_id,
            self.mission,
            st.p_enu_m if st is not None else None,
            yaw,
            nxt,
        )
        took_s = time.perf_counter() - t_c
        self.fence_updates.append((fence.opaque_id, took_s))
        self._event(now, ch.summary())
        for note in ch.notes:
            self._event(now, note)
        if self.controller is not None:
            set_zones = getattr(self.controller, "set_zones", None)
            if set_zones is None:
                self._failsafe(
                    Failsafe(
                        ExitReason.CONTROLLER_ERROR,
                        "hold",
                        f"{type(self.controller).__name__} cannot take new no-fly "
                        f"zones in flight (fence {fence.opaque_id})",
                    ),
                    now,
                )
                return
            set_zones(ch.zones)  # the law keeps out of the new zones from the next step on
        if ch.failsafe is not None:
            self.mission = replace(self.mission, zones=ch.zones, geofence=ch.geofence)
            self._failsafe(ch.failsafe, now)
            return
        if ch.mission is None:
            self.mission = replace(self.mission, zones=ch.zones, geofence=ch.geofence)
            self._event(now, "the mission is flown: no re-plan")
            return
        joined = bool(nxt) and st is not None
        self.mission = ch.mission
        self._wp_base = nxt if joined else None
        self._resume_mission_s = 0.0
        where = "from the vehicle's position" if joined else "from the mission's start"
        if self.plan is not None and st is not None:
            self.plan = FlightPlan(ch.mission.trajectory, st.p_enu_m, yaw, st.t_s, self.opt.takeoff)
        n_left = len(ch.mission.waypoints) - (1 if joined else 0)
        self._event(
            now,
            f"re-planned {where} in {took_s * 1e3:.1f} ms: {n_left} waypoint(s), "
            f"{ch.mission.duration_s:.2f} s, {len(ch.mission.detours)} detour(s)",
        )

    # -- the control step ------------------------------------------------------------------
    def _on_state(self, state: VehicleState, t_recv: float) -> None:
        proto = self.proto
        assert proto is not None
        self._last_state = state
        self.supervisor.state_received(t_recv)
        self._send(proto.on_state(state.t_s, t_recv))
        if not proto.streaming:
            return
        if self.controller is None:  # setup ended in this same batch of messages
            self._build_controller(t_recv)
        phase = proto.phase
        flying = phase in (Phase.FLYING, Phase.FINISHING)
        armed = bool(proto.status and proto.status.armed)
        infeasible = False
        active: tuple[str, ...] = ()
        clearance = math.nan
        u = (math.nan, math.nan, math.nan)
        step_s = math.nan
        if flying:
            if self.plan is None:
                yaw0 = frames.quat_to_euler_zyx(state.q_enu_flu)[2]
                self.plan = FlightPlan(
                    self.mission.trajectory,
                    state.p_enu_m,
                    yaw0,
                    state.t_s,
                    self.opt.takeoff,
                    mission_start_s=self._resume_mission_s,
                )
                if self._flight_t0_s is None:
                    self._flight_t0_s = state.t_s
                # a new flight: the offset-free law's observer starts from its priors, and holds
                # until lift-off when the daemon armed the vehicle itself (it is on the ground)
                reset = getattr(self.controller, "reset", None)
                if isinstance(self.controller, PredictiveController):
                    self.controller.reset(on_ground=self.opt.arm and self._resume_mission_s == 0.0)
                elif reset is not None:
                    reset()
                self._event(
                    t_recv,
                    f"flight starts at t = {state.t_s:.3f} s: take-off "
                    f"{self.plan.takeoff_end_s - state.t_s:.2f} s, mission "
                    f"{self.plan.end_s - self.plan.takeoff_end_s:.2f} s",
                )
            ref = self.plan.reference(state.t_s)
            plan_phase = (
                "takeoff"
                if self.plan.in_takeoff(state.t_s)
                else ("hold" if self.plan.done(state.t_s) else "mission")
            )
            waypoint = self.plan.waypoint_index(state.t_s)
        else:
            ref = Reference(state.p_enu_m, yaw_enu_rad=frames.quat_to_euler_zyx(state.q_enu_flu)[2])
            plan_phase = "prearm" if not armed else ("paused" if phase is Phase.PAUSED else "hold")
            waypoint = 0
        if flying or armed:
            t_c = time.perf_counter()
            try:
                out = self.controller.update(state, ref)
                target, u, active, clearance, infeasible = _control_fields(out)
                obs = _observer_fields(out)
                q_ned_frd = frames.q_ned_frd_from_q_enu_flu(target.q_enu_flu)
                thrust = float(target.thrust_norm)
                if not math.isfinite(thrust):
                    raise ValueError(f"thrust {thrust} is not finite")
            except Exception as exc:  # never crash the control loop: hold and report
                self._failsafe(
                    Failsafe(ExitReason.CONTROLLER_ERROR, "hold", f"{type(exc).__name__}: {exc}"), t_recv
                )
                return
            step_s = time.perf_counter() - t_c
            self._steps.append(step_s)
            thrust = min(1.0, max(0.0, thrust))
        else:
            yaw_ned = frames.yaw_ned_from_enu(ref.yaw_enu_rad)
            q_ned_frd = frames.euler_zyx_to_quat(0.0, 0.0, yaw_ned)
            thrust = self.opt.ground_idle_thrust
            obs = _NO_OBSERVER
        # time_boot_ms of the setpoint = the vehicle time of the sample it answers (PX4 ignores
        # the field; it tells the autopilot, the bundled SITL's lockstep and a log reader exactly
        # which sample each setpoint was computed from)
        ms = int(round(state.t_s * 1000.0))
        sp = messages.set_attitude_target(ms, self.target_system, 1, q_ned_frd, thrust)
        self._processing.append(time.perf_counter() - t_recv if self._perf_link else math.nan)
        t_sent = self.link.send(sp)
        latency = t_sent - t_recv
        self._latency.append(latency)
        self._send(proto.setpoint_sent(sp, state.t_s, t_sent))
        err = math.dist(state.p_enu_m, ref.p_enu_m)
        self._last_err, self._last_clearance, self._last_ref = err, clearance, ref
        rec = StepRecord(
            state.t_s,
            t_recv - self._t0,
            phase.value,
            plan_phase,
            waypoint,
            *state.p_enu_m,
            *state.v_enu_m_s,
            *state.q_enu_flu,
            *ref.p_enu_m,
            *ref.v_enu_m_s,
            *ref.a_enu_m_s2,
            ref.yaw_enu_rad,
            *u,
            *q_ned_frd,
            thrust,
            err,
            clearance,
            ";".join(active),
            int(infeasible),
            latency * 1e6,
            step_s * 1e6,
            *obs,
        )
        if self.flight_log is not None:
            self.flight_log.write(rec)
        if self.opt.keep_records:
            self._records.append(rec)
        if proto.phase is Phase.FLYING and self.plan is not None:
            fs = self.supervisor.check_control(state.t_s, infeasible, self._geofence_breach(state.p_enu_m))
            if fs is not None:
                self._failsafe(fs, t_sent)
            elif self.plan.done(state.t_s):
                self._send(proto.finish(str(getattr(self.mission, "on_complete", "hold")), t_sent))

    def _geofence_breach(self, p_enu_m: tuple[float, float, float]) -> str | None:
        fence = getattr(self.mission, "geofence", None)
        return None if fence is None else fence.breach(p_enu_m)

    def _status(self, now: float) -> None:
        if not self.status.enabled or self.proto is None:
            return
        st = self.proto.status
        mode = st.mode.name if st else "?"
        wp = ""
        if self.plan is not None and self._last_state is not None:
            n = getattr(self.mission.trajectory, "waypoint_count", None)
            i = self.plan.waypoint_index(self._last_state.t_s)
            wp = f" wp {i}/{n}" if n else ""
        clr = "" if math.isnan(self._last_clearance) else f" clear {self._last_clearance:.2f} m"
        err = "" if math.isnan(self._last_err) else f" err {self._last_err:.2f} m"
        self.status.update(now, f"{mode:<14} {self.proto.phase.value:<16}{wp}{err}{clr}")

    def _result(self) -> Result:
        proto = self.proto
        if proto is None:
            reason, detail = ExitReason.INTERRUPTED, self._early_exit
        else:
            reason = proto.exit_reason or ExitReason.COMMAND_FAILED
            detail = proto.exit_detail
        flight_time = 0.0
        if self._flight_t0_s is not None and self._last_state is not None:
            flight_time = self._last_state.t_s - self._flight_t0_s
        log_path = self.flight_log.path if self.flight_log else None
        return Result(
            completed=reason is ExitReason.COMPLETED,
            exit_reason=reason,
            detail=detail,
            exit_code=reason.exit_code,
            target_system=self.target_system,
            latency=Stats.of(self._latency),
            processing=Stats.of([x for x in self._processing if not math.isnan(x)]),
            controller_step=Stats.of(self._steps),
            setpoints_sent=proto.stats.setpoints_sent if proto else 0,
            watchdog_resends=proto.stats.watchdog_resends if proto else 0,
            telemetry_accepted=self.decoder.counters.accepted,
            telemetry_rejected=dict(self.decoder.counters.rejected),
            other_systems=dict(self.other_systems),
            autopilot_params=dict(proto.param_values) if proto else {},
            params_missing=tuple(proto.params_missing) if proto else (),
            flight_time_s=flight_time,
            final_state=self._last_state,
            log_path=log_path,
            tlog_path=self.tlog_path,
            events=tuple(self.events.lines),
            records=tuple(self._records),
            link_rejected=self._link_rejected(),
        )

    def _link_rejected(self) -> dict[str, int]:
        out: dict[str, int] = {}
        if self.other_systems:
            out["other systems"] = sum(self.other_systems.values())
        if self.other_components:
            out["other components"] = self.other_components
        n = getattr(self.link, "foreign_datagrams", 0)
        if n:
            out["other sources"] = int(n)
        ver = getattr(self.link, "verifier", None)
        if ver is not None:
            out.update({f"signing: {k}": v for k, v in ver.counters.items()})
        return out
