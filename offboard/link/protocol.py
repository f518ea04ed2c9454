"""The PX4 offboard protocol as a pure state machine.

Inputs are events with the time they happened (`now_s`, a monotonic wall-clock reading the caller
passes in; vehicle time comes with state samples); outputs are the MAVLink messages to send, in
order. Nothing here reads a clock or touches a socket, so tests drive it with exact times and
assert the exact messages.

Sequence (docs/DESIGN.md section 4, docs/PX4-WIRE-FACTS.md sections 5-8)::

    SETUP            HEARTBEAT (then 1 Hz); SET_MESSAGE_INTERVAL for LOCAL_POSITION_NED and
                     ATTITUDE_QUATERNION (one at a time, each awaiting its COMMAND_ACK);
                     PARAM_REQUEST_READ for each parameter (answer or timeout -> config value)
    WAIT_STATE       until the first valid state sample
    STREAM           setpoints on every sample for `stream_before_offboard_s` of vehicle time
    REQUEST_OFFBOARD DO_SET_MODE(1 [+128 armed], 6, 0) -> COMMAND_ACK
    CONFIRM_OFFBOARD until a HEARTBEAT shows OFFBOARD ("engaged"); from here on any other mode
                     is someone else's (pilot takeover or PX4 failsafe): stop at once, never fight
    ARMING           COMPONENT_ARM_DISARM(1) -> COMMAND_ACK (only with `arm=True`)
    WAIT_ARMED       until a HEARTBEAT shows armed (after our ARM, or a human's)
    FLYING           the daemon flies the plan; `finish()` when it is done
    PAUSED           (only with `resume_after_takeover`) someone else changed the mode: no
                     commands; OFFBOARD selected again -> FLYING
    FINISHING        DO_SET_MODE AUTO.LOITER (hold) or AUTO.LAND, streaming until it is ACKed
    WAIT_DISARM      (land) until a HEARTBEAT shows disarmed
    FAILSAFE         streaming stopped; DO_SET_MODE hold/land/return -> COMMAND_ACK
    DONE             `exit_reason` says why

Commands: each COMMAND_LONG waits `ack_timeout_s` for its COMMAND_ACK and is resent (confirmation
+1) up to `command_attempts` times; TEMPORARILY_REJECTED is retried after `rejected_retry_s` up to
`rejected_attempts` times; DENIED / UNSUPPORTED / FAILED end it. IN_PROGRESS extends the wait.

While streaming, if no setpoint went out for `watchdog_period_s` (telemetry slowed down), the last
setpoint is sent again, so PX4 always sees >= 1 / watchdog_period_s Hz.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import Enum

from offboard.link import messages, px4
from offboard.link.messages import MAVLinkMessage

#: Timers fire this much early, so a caller waking exactly at a deadline (floating-point
#: rounding) never spins on a deadline that is "not yet" due.
_EPS_S = 1e-6


class Phase(str, Enum):
    SETUP = "setup"
    WAIT_STATE = "wait_state"
    STREAM = "stream"
    REQUEST_OFFBOARD = "request_offboard"
    CONFIRM_OFFBOARD = "confirm_offboard"
    ARMING = "arming"
    WAIT_ARMED = "wait_armed"
    FLYING = "flying"
    PAUSED = "paused"
    FINISHING = "finishing"
    WAIT_DISARM = "wait_disarm"
    FAILSAFE = "failsafe"
    DONE = "done"


class ExitReason(str, Enum):
    """Why the daemon stopped. `exit_code` is what `offboard run` exits with."""

    COMPLETED = "completed"
    INTERRUPTED = "interrupted"
    TELEMETRY_LOST = "telemetry lost"
    PILOT_TAKEOVER = "pilot takeover"
    DISARMED = "disarmed externally"
    INFEASIBLE = "constraint infeasible"
    GEOFENCE = "geofence breach"
    LOW_BATTERY = "low battery"
    CONTROLLER_ERROR = "controller error"
    COMMAND_FAILED = "command failed"
    AUTOPILOT_RESTARTED = "autopilot restarted"
    #: a fence uploaded during the flight has a zone around the vehicle: it holds there
    INSIDE_ZONE = "inside a new no-fly zone"
    #: a fence uploaded during the flight leaves no route for the rest of the mission
    REROUTE_FAILED = "no route with the new fence"

    @property
    def exit_code(self) -> int:
        return _EXIT_CODES[self]

    @property
    def is_failsafe(self) -> bool:
        return self not in (ExitReason.COMPLETED, ExitReason.INTERRUPTED)


_EXIT_CODES = {
    ExitReason.COMPLETED: 0,
    ExitReason.INTERRUPTED: 0,
    ExitReason.COMMAND_FAILED: 4,
    ExitReason.TELEMETRY_LOST: 5,
    ExitReason.INFEASIBLE: 5,
    ExitReason.GEOFENCE: 5,
    ExitReason.LOW_BATTERY: 5,
    ExitReason.CONTROLLER_ERROR: 5,
    ExitReason.PILOT_TAKEOVER: 6,
    ExitReason.DISARMED: 6,
    ExitReason.AUTOPILOT_RESTARTED: 5,
    ExitReason.INSIDE_ZONE: 5,
    ExitReason.REROUTE_FAILED: 5,
}

#: Failsafe actions -> the PX4 mode asked for.
ACTION_MODES = {"hold": px4.MODE_HOLD, "land": px4.MODE_LAND, "return": px4.MODE_RTL}


@dataclass(frozen=True, slots=True)
class VehicleStatus:
    """What a PX4 HEARTBEAT says."""

    armed: bool
    mode: px4.Px4Mode
    system_status: int

    @classmethod
    def from_heartbeat(cls, base_mode: int, custom_mode: int, system_status: int) -> VehicleStatus:
        return cls(
            bool(base_mode & px4.MAV_MODE_FLAG_SAFETY_ARMED),
            px4.Px4Mode.from_custom_mode(custom_mode),
            int(system_status),
        )


@dataclass(frozen=True, slots=True)
class ProtocolConfig:
    """Timing and behaviour of the protocol. Times in seconds (wall clock unless noted)."""

    target_system: int = 1
    target_component: int = px4.MAV_COMP_ID_AUTOPILOT1
    arm: bool = False
    gcs_heartbeat: bool = False
    heartbeat_period_s: float = 1.0
    telemetry_rate_hz: float = 100.0
    stream_messages: tuple[int, ...] = (px4.MSG_ID_LOCAL_POSITION_NED, px4.MSG_ID_ATTITUDE_QUATERNION)
    params: tuple[str, ...] = ("MPC_THR_HOVER", "MPC_TILTMAX_AIR", "COM_OF_LOSS_T")
    param_timeout_s: float = 1.0
    param_attempts: int = 2
    #: vehicle time (s) of setpoint streaming before OFFBOARD is requested
    stream_before_offboard_s: float = 1.0
    ack_timeout_s: float = 1.0
    command_attempts: int = 3
    rejected_retry_s: float = 1.0
    rejected_attempts: int = 5
    mode_confirm_timeout_s: float = 3.0
    #: wall time to wait for a human to arm; None = wait indefinitely
    arm_wait_timeout_s: float | None = None
    arm_confirm_timeout_s: float = 3.0
    watchdog_period_s: float = 0.05
    #: wall time to wait for the disarm after asking for AUTO.LAND
    land_timeout_s: float = 120.0
    #: after someone else changed the mode: pause (no commands; setpoints keep streaming, which
    #: PX4 ignores outside OFFBOARD) and resume when OFFBOARD is selected again, instead of exiting
    resume_after_takeover: bool = False


@dataclass(slots=True)
class _Command:
    label: str
    command: int
    params: tuple[float, ...]
    on_result: Callable[[bool, str, float], list[MAVLinkMessage]]
    attempts: int = 0
    rejected: int = 0
    transmissions: int = 0
    sent_at_s: float = 0.0
    retry_at_s: float | None = None


@dataclass(slots=True)
class _ParamRead:
    name: str
    attempts: int = 0
    sent_at_s: float = 0.0


@dataclass(slots=True)
class ProtocolStats:
    setpoints_sent: int = 0
    watchdog_resends: int = 0
    heartbeats_sent: int = 0
    commands_sent: int = 0
    acks_ignored: int = 0


class OffboardProtocol:
    """See the module docstring. All methods return the messages to send, in order."""

    def __init__(self, config: ProtocolConfig) -> None:
        self.cfg = config
        self.phase = Phase.SETUP
        self.exit_reason: ExitReason | None = None
        self.exit_detail = ""
        self.streaming = False
        self.engaged = False
        self.status: VehicleStatus | None = None
        self.param_values: dict[str, float] = {}
        self.params_missing: list[str] = []
        self.stats = ProtocolStats()
        #: (now_s, text) lines for the log; the caller drains it
        self.events: list[tuple[float, str]] = []
        self._pending: _Command | None = None
        self._queue: list[_Command] = []
        self._params: dict[str, _ParamRead] = {}
        self._next_heartbeat_s: float | None = None
        self._last_setpoint: MAVLinkMessage | None = None
        self._last_setpoint_s: float | None = None
        self._stream_start_t_s: float | None = None
        self._phase_since_s = 0.0
        self._armed_command_accepted = False
        self._finish_mode: px4.Px4Mode | None = None
        self._failsafe_reason: ExitReason | None = None

    # -- helpers ---------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.phase is Phase.DONE

    def _log(self, now_s: float, text: str) -> None:
        self.events.append((now_s, text))

    def _set_phase(self, phase: Phase, now_s: float) -> None:
        if phase is not self.phase:
            self._log(now_s, f"phase {self.phase.value} -> {phase.value}")
        self.phase = phase
        self._phase_since_s = now_s

    def _finish(self, reason: ExitReason, detail: str, now_s: float) -> None:
        self.streaming = False
        self._pending = None
        self._queue.clear()
        self.exit_reason = reason
        self.exit_detail = detail
        self._log(now_s, f"exit: {reason.value}" + (f": {detail}" if detail else ""))
        self._set_phase(Phase.DONE, now_s)

    def _command(
        self,
        label: str,
        command: int,
        params: Sequence[float],
        on_result: Callable[[bool, str, float], list[MAVLinkMessage]],
        now_s: float,
    ) -> list[MAVLinkMessage]:
        cmd = _Command(label, command, tuple(params), on_result)
        if self._pending is not None:
            self._queue.append(cmd)
            return []
        return self._send_command(cmd, now_s)

    def _send_command(self, cmd: _Command, now_s: float) -> list[MAVLinkMessage]:
        self._pending = cmd
        confirmation = cmd.transmissions
        cmd.transmissions += 1
        cmd.attempts += 1
        cmd.sent_at_s = now_s
        cmd.retry_at_s = None
        self.stats.commands_sent += 1
        self._log(now_s, f"send {cmd.label} (transmission {cmd.transmissions})")
        return [
            messages.command_long(
                self.cfg.target_system, self.cfg.target_component, cmd.command, confirmation, cmd.params
            )
        ]

    def _command_done(self, ok: bool, result: str, now_s: float) -> list[MAVLinkMessage]:
        cmd = self._pending
        assert cmd is not None
        self._pending = None
        self._log(now_s, f"{cmd.label}: {result}")
        out = cmd.on_result(ok, result, now_s)
        if self._pending is None and self._queue and not self.done:
            out += self._send_command(self._queue.pop(0), now_s)
        return out

    def _armed(self) -> bool:
        return bool(self.status and self.status.armed)

    # -- inputs ----------------------------------------------------------------------------
    def start(self, now_s: float, heartbeat_due_s: float | None = None) -> list[MAVLinkMessage]:
        """Begin: first heartbeat, stream-rate requests and parameter reads. `heartbeat_due_s`:
        the caller has been sending heartbeats already (`offboard.link.announce`); the next one
        is due then, so the 1 Hz grid goes on instead of starting afresh."""
        if heartbeat_due_s is not None and heartbeat_due_s > now_s + _EPS_S:
            self._next_heartbeat_s = heartbeat_due_s
            out: list[MAVLinkMessage] = []
        else:
            out = self._heartbeat(now_s)
        for msg_id in self.cfg.stream_messages:
            out += self._command(
                f"SET_MESSAGE_INTERVAL({msg_id}, {self.cfg.telemetry_rate_hz:g} Hz)",
                px4.MAV_CMD_SET_MESSAGE_INTERVAL,
                messages.set_message_interval_params(msg_id, self.cfg.telemetry_rate_hz),
                self._on_interval_result,
                now_s,
            )
        for name in self.cfg.params:
            read = _ParamRead(name)
            self._params[name] = read
            out += self._send_param_read(read, now_s)
        return out + self._check_setup_done(now_s)

    def _send_param_read(self, read: _ParamRead, now_s: float) -> list[MAVLinkMessage]:
        read.attempts += 1
        read.sent_at_s = now_s
        return [messages.param_request_read(self.cfg.target_system, self.cfg.target_component, read.name)]

    def _on_interval_result(self, ok: bool, result: str, now_s: float) -> list[MAVLinkMessage]:
        if not ok:
            self._log(
                now_s, f"stream rate request not accepted ({result}); using the autopilot's default rate"
            )
        return self._check_setup_done(now_s)

    def _check_setup_done(self, now_s: float) -> list[MAVLinkMessage]:
        if self.phase is Phase.SETUP and self._pending is None and not self._queue and not self._params:
            self._set_phase(Phase.WAIT_STATE, now_s)
        return []

    def on_heartbeat(self, status: VehicleStatus, now_s: float) -> list[MAVLinkMessage]:
        """A HEARTBEAT from the target autopilot."""
        previous = self.status
        self.status = status
        if previous is None or previous.mode != status.mode or previous.armed != status.armed:
            self._log(now_s, f"vehicle {status.mode.name} {'armed' if status.armed else 'disarmed'}")
        phase = self.phase
        if phase is Phase.DONE:
            return []
        if phase is Phase.CONFIRM_OFFBOARD and status.mode == px4.MODE_OFFBOARD:
            self.engaged = True
            self._log(now_s, "OFFBOARD engaged")
            return self._after_offboard(now_s)
        if (
            self.engaged
            and phase in (Phase.ARMING, Phase.WAIT_ARMED, Phase.FLYING)
            and status.mode != px4.MODE_OFFBOARD
        ):
            if self.cfg.resume_after_takeover and phase is Phase.FLYING:
                self._pending = None
                self._queue.clear()
                self._log(
                    now_s,
                    f"mode changed to {status.mode.name} by someone else: paused, "
                    "no commands; select OFFBOARD to resume",
                )
                self._set_phase(Phase.PAUSED, now_s)
                return []
            self._finish(
                ExitReason.PILOT_TAKEOVER,
                f"mode changed to {status.mode.name} by someone else; stopped commanding",
                now_s,
            )
            return []
        if phase is Phase.PAUSED:
            if not status.armed:
                self._finish(ExitReason.DISARMED, "the vehicle was disarmed while paused", now_s)
            elif status.mode == px4.MODE_OFFBOARD:
                self._log(now_s, "OFFBOARD selected again: resuming the mission")
                self._set_phase(Phase.FLYING, now_s)
            return []
        if phase is Phase.WAIT_ARMED and status.armed:
            self._set_phase(Phase.FLYING, now_s)
            return []
        if phase is Phase.FLYING and previous is not None and previous.armed and not status.armed:
            self._finish(ExitReason.DISARMED, "the vehicle was disarmed during the flight", now_s)
            return []
        if phase is Phase.WAIT_DISARM and not status.armed:
            self._finish(ExitReason.COMPLETED, "landed and disarmed", now_s)
        return []

    def on_command_ack(self, command: int, result: int, now_s: float) -> list[MAVLinkMessage]:
        cmd = self._pending
        if cmd is None or command != cmd.command:
            self.stats.acks_ignored += 1
            return []
        name = px4.RESULT_NAMES.get(result, f"result {result}")
        if result == px4.MAV_RESULT_ACCEPTED:
            return self._command_done(True, name, now_s)
        if result == px4.MAV_RESULT_IN_PROGRESS:
            cmd.sent_at_s = now_s
            return []
        if result == px4.MAV_RESULT_TEMPORARILY_REJECTED:
            cmd.rejected += 1
            if cmd.rejected < self.cfg.rejected_attempts:
                cmd.attempts = 0
                cmd.retry_at_s = now_s + self.cfg.rejected_retry_s
                self._log(now_s, f"{cmd.label}: {name}, retrying in {self.cfg.rejected_retry_s:g} s")
                return []
        return self._command_done(False, name, now_s)

    def on_param_value(self, name: str, value: float, now_s: float) -> list[MAVLinkMessage]:
        if name in self._params:
            del self._params[name]
            self.param_values[name] = value
            self._log(now_s, f"param {name} = {value:g}")
            return self._check_setup_done(now_s)
        return []

    def on_state(self, t_s: float, now_s: float) -> list[MAVLinkMessage]:
        """A valid state sample at vehicle time `t_s` arrived."""
        if self.phase is Phase.WAIT_STATE:
            self.streaming = True
            self._set_phase(Phase.STREAM, now_s)
        return []

    def setpoint_sent(self, msg: MAVLinkMessage, t_s: float, now_s: float) -> list[MAVLinkMessage]:
        """The caller sent setpoint `msg`, computed for the sample at vehicle time `t_s`."""
        self._last_setpoint = msg
        self._last_setpoint_s = now_s
        self.stats.setpoints_sent += 1
        if self.phase is Phase.STREAM:
            if self._stream_start_t_s is None:
                self._stream_start_t_s = t_s
            if t_s - self._stream_start_t_s >= self.cfg.stream_before_offboard_s:
                self._set_phase(Phase.REQUEST_OFFBOARD, now_s)
                return self._command(
                    "DO_SET_MODE OFFBOARD",
                    px4.MAV_CMD_DO_SET_MODE,
                    messages.set_mode_params(px4.MODE_OFFBOARD, self._armed()),
                    self._on_offboard_result,
                    now_s,
                )
        return []

    def _on_offboard_result(self, ok: bool, result: str, now_s: float) -> list[MAVLinkMessage]:
        if not ok:
            self._finish(
                ExitReason.COMMAND_FAILED,
                f"DO_SET_MODE OFFBOARD: {result} (is the setpoint stream reaching PX4?)",
                now_s,
            )
            return []
        if self.status is not None and self.status.mode == px4.MODE_OFFBOARD:
            # Already in OFFBOARD (we re-asked): engaged at once.
            self.engaged = True
            self._log(now_s, "OFFBOARD engaged")
            return self._after_offboard(now_s)
        self._set_phase(Phase.CONFIRM_OFFBOARD, now_s)
        return []

    def _after_offboard(self, now_s: float) -> list[MAVLinkMessage]:
        if self._armed():
            self._set_phase(Phase.FLYING, now_s)
            return []
        if self.cfg.arm:
            self._set_phase(Phase.ARMING, now_s)
            return self._command(
                "COMPONENT_ARM_DISARM arm",
                px4.MAV_CMD_COMPONENT_ARM_DISARM,
                (1.0,),
                self._on_arm_result,
                now_s,
            )
        self._set_phase(Phase.WAIT_ARMED, now_s)
        self._log(now_s, "waiting for a pilot to arm (run with --arm to arm automatically)")
        return []

    def _on_arm_result(self, ok: bool, result: str, now_s: float) -> list[MAVLinkMessage]:
        if not ok:
            self._finish(
                ExitReason.COMMAND_FAILED,
                f"arming: {result} (check PX4's preflight checks, e.g. in QGroundControl)",
                now_s,
            )
            return []
        self._armed_command_accepted = True
        if self._armed():
            self._set_phase(Phase.FLYING, now_s)
        else:
            self._set_phase(Phase.WAIT_ARMED, now_s)
        return []

    def finish(self, on_complete: str, now_s: float) -> list[MAVLinkMessage]:
        """The plan is flown: ask for AUTO.LOITER (`hold`) or AUTO.LAND (`land`)."""
        if self.phase is not Phase.FLYING:
            return []
        mode = px4.MODE_LAND if on_complete == "land" else px4.MODE_HOLD
        self._finish_mode = mode
        self._set_phase(Phase.FINISHING, now_s)
        return self._command(
            f"DO_SET_MODE {mode.name}",
            px4.MAV_CMD_DO_SET_MODE,
            messages.set_mode_params(mode, True),
            self._on_finish_result,
            now_s,
        )

    def _on_finish_result(self, ok: bool, result: str, now_s: float) -> list[MAVLinkMessage]:
        self.streaming = False
        mode = self._finish_mode
        assert mode is not None
        if not ok:
            self._finish(
                ExitReason.COMMAND_FAILED,
                f"DO_SET_MODE {mode.name}: {result}; "
                "setpoints stopped, PX4's offboard-loss failsafe takes over",
                now_s,
            )
            return []
        if mode == px4.MODE_LAND:
            if not self._armed():
                self._finish(ExitReason.COMPLETED, "landed and disarmed", now_s)
            else:
                self._set_phase(Phase.WAIT_DISARM, now_s)
            return []
        self._finish(ExitReason.COMPLETED, "holding (AUTO.LOITER)", now_s)
        return []

    def failsafe(self, reason: ExitReason, action: str, detail: str, now_s: float) -> list[MAVLinkMessage]:
        """Stop streaming at once and ask PX4 for `action` (hold | land | return | none)."""
        if self.phase in (Phase.DONE, Phase.FAILSAFE):
            return []
        self.streaming = False
        self._log(now_s, f"failsafe: {reason.value}: {detail}; action {action}")
        if not self.engaged or action == "none" or self.phase in (Phase.WAIT_DISARM, Phase.PAUSED):
            # (paused: someone else has the vehicle; never send it a mode)
            self._finish(reason, detail, now_s)
            return []
        mode = ACTION_MODES[action]
        self._pending = None
        self._queue.clear()
        self._failsafe_reason = reason
        self.exit_detail = detail
        self._set_phase(Phase.FAILSAFE, now_s)
        return self._command(
            f"DO_SET_MODE {mode.name}",
            px4.MAV_CMD_DO_SET_MODE,
            messages.set_mode_params(mode, self._armed()),
            self._on_failsafe_result,
            now_s,
        )

    def _on_failsafe_result(self, ok: bool, result: str, now_s: float) -> list[MAVLinkMessage]:
        reason = self._failsafe_reason
        assert reason is not None
        detail = self.exit_detail
        if not ok:
            detail += f"; the mode request was not accepted ({result})"
        self._finish(reason, detail, now_s)
        return []

    def interrupt(self, now_s: float) -> list[MAVLinkMessage]:
        """SIGINT/SIGTERM: hold if we are commanding the vehicle, then stop."""
        if self.phase in (Phase.DONE, Phase.FAILSAFE):
            return []
        if self.phase is Phase.WAIT_DISARM:
            self._finish(ExitReason.INTERRUPTED, "stopped while landing (PX4 keeps landing)", now_s)
            return []
        if self.phase is Phase.PAUSED:
            self._finish(
                ExitReason.INTERRUPTED,
                "stopped while paused (the vehicle stays in "
                f"{self.status.mode.name if self.status else 'its mode'})",
                now_s,
            )
            return []
        return self.failsafe(ExitReason.INTERRUPTED, "hold", "stopped by a signal", now_s)

    def tick(self, now_s: float) -> list[MAVLinkMessage]:
        """Timers: heartbeat, command and parameter timeouts, phase timeouts, watchdog."""
        if self.done:
            return []
        out: list[MAVLinkMessage] = []
        if self._next_heartbeat_s is not None and now_s >= self._next_heartbeat_s - _EPS_S:
            out += self._heartbeat(now_s)
        cmd = self._pending
        if cmd is not None:
            if cmd.retry_at_s is not None:
                if now_s >= cmd.retry_at_s - _EPS_S:
                    out += self._send_command(cmd, now_s)
            elif now_s - cmd.sent_at_s >= self.cfg.ack_timeout_s - _EPS_S:
                if cmd.attempts < self.cfg.command_attempts:
                    out += self._send_command(cmd, now_s)
                else:
                    out += self._command_done(
                        False,
                        f"no COMMAND_ACK after {cmd.attempts} attempts ({self.cfg.ack_timeout_s:g} s each)",
                        now_s,
                    )
        for read in list(self._params.values()):
            if now_s - read.sent_at_s >= self.cfg.param_timeout_s - _EPS_S:
                if read.attempts < self.cfg.param_attempts:
                    out += self._send_param_read(read, now_s)
                else:
                    del self._params[read.name]
                    self.params_missing.append(read.name)
                    self._log(
                        now_s,
                        f"param {read.name}: no answer after {read.attempts} "
                        f"requests, using the config value",
                    )
                    out += self._check_setup_done(now_s)
        if self.done:
            return out
        since = now_s - self._phase_since_s
        if self.phase is Phase.CONFIRM_OFFBOARD and since >= self.cfg.mode_confirm_timeout_s:
            mode = self.status.mode.name if self.status else "no heartbeat"
            self._finish(
                ExitReason.COMMAND_FAILED,
                "DO_SET_MODE OFFBOARD was accepted but the "
                f"heartbeat still shows {mode} after {self.cfg.mode_confirm_timeout_s:g} s",
                now_s,
            )
            return out
        if self.phase is Phase.WAIT_ARMED:
            limit = (
                self.cfg.arm_confirm_timeout_s
                if self._armed_command_accepted
                else self.cfg.arm_wait_timeout_s
            )
            if limit is not None and since >= limit:
                self._finish(
                    ExitReason.COMMAND_FAILED, f"the vehicle was not armed within {limit:g} s", now_s
                )
                return out
        if self.phase is Phase.WAIT_DISARM and since >= self.cfg.land_timeout_s:
            self._finish(
                ExitReason.COMMAND_FAILED,
                f"no disarm within {self.cfg.land_timeout_s:g} s of asking for AUTO.LAND",
                now_s,
            )
            return out
        if (
            self.streaming
            and self._last_setpoint is not None
            and self._last_setpoint_s is not None
            and now_s - self._last_setpoint_s >= self.cfg.watchdog_period_s - _EPS_S
        ):
            self._last_setpoint_s = now_s
            self.stats.watchdog_resends += 1
            out.append(self._last_setpoint)
        return out

    def _heartbeat(self, now_s: float) -> list[MAVLinkMessage]:
        # Scheduled on a fixed grid so the rate is exactly 1 / heartbeat_period_s on average.
        if self._next_heartbeat_s is None:
            self._next_heartbeat_s = now_s
        while self._next_heartbeat_s <= now_s + _EPS_S:
            self._next_heartbeat_s += self.cfg.heartbeat_period_s
        self.stats.heartbeats_sent += 1
        return [messages.heartbeat(self.cfg.gcs_heartbeat)]

    def next_deadline_s(self) -> float | None:
        """The earliest time `tick` has something to do (for the caller's wait)."""
        times = []
        if self._next_heartbeat_s is not None:
            times.append(self._next_heartbeat_s)
        if self._pending is not None:
            times.append(
                self._pending.retry_at_s
                if self._pending.retry_at_s is not None
                else self._pending.sent_at_s + self.cfg.ack_timeout_s
            )
        times += [r.sent_at_s + self.cfg.param_timeout_s for r in self._params.values()]
        if self.streaming and self._last_setpoint_s is not None:
            times.append(self._last_setpoint_s + self.cfg.watchdog_period_s)
        return min(times) if times else None
