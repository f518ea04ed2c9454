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

Commands: each COMMAND_LONG waits for its COMMAND_ACK and is resent (confirmation +1) up to
`command_attempts` times in all, with a bounded backoff: the first wait is `ack_timeout_s`, each
next one `ack_backoff` times longer, at most `ack_timeout_max_s`. The waits run on the vehicle's
clock (the time of its latest state sample), so a lockstep SITL, whose time only moves with the
setpoints, gets the same number of its own seconds to answer however fast or slow the daemon's
wall clock runs; where the vehicle's clock is unknown (before the first sample) or stands still
(telemetry lost), a wait also ends after `vehicle_clock_stall_factor` times as long in wall time.
A mode or arm command is confirmed by the vehicle's HEARTBEAT as well as by its COMMAND_ACK: a
HEARTBEAT showing the mode asked for (armed, for ARM) while the command is pending completes it
(a lost ACK with the state already changed is success), so a command fails only when the vehicle
neither acknowledges it nor changes state. TEMPORARILY_REJECTED is retried after
`rejected_retry_s` up to `rejected_attempts` times; DENIED / UNSUPPORTED / FAILED end it.
IN_PROGRESS extends the wait. The confirmations after an ACCEPTED (CONFIRM_OFFBOARD, WAIT_ARMED
after our ARM) time out on the vehicle's clock too, and only once `confirm_heartbeats`
HEARTBEATs have shown the old state (lost HEARTBEATs are no evidence either way).

While streaming, if no setpoint went out for `watchdog_period_s` (telemetry slowed down), the last
setpoint is sent again, so PX4 always sees >= 1 / watchdog_period_s Hz.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from offboard.link import messages, px4
from offboard.link.messages import MAVLinkMessage
from offboard.link.protocol_types import ACTION_MODES as ACTION_MODES  # re-exported
from offboard.link.protocol_types import ExitReason as ExitReason  # re-exported
from offboard.link.protocol_types import ParamRead as _ParamRead
from offboard.link.protocol_types import PendingCommand as _Command
from offboard.link.protocol_types import Phase as Phase  # re-exported
from offboard.link.protocol_types import ProtocolConfig as ProtocolConfig  # re-exported
from offboard.link.protocol_types import ProtocolStats as ProtocolStats  # re-exported
from offboard.link.protocol_types import VehicleStatus as VehicleStatus  # re-exported
from offboard.link.protocol_types import shows_armed, shows_landing, shows_mode

#: Timers fire this much early, so a caller waking exactly at a deadline (floating-point
#: rounding) never spins on a deadline that is "not yet" due.
_EPS_S = 1e-6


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
        #: the vehicle's clock: the time of its latest state sample (None before the first)
        self._vehicle_s: float | None = None
        self._phase_since_vehicle_s: float | None = None
        #: HEARTBEATs received since the phase began
        self._phase_heartbeats = 0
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
        self._phase_since_vehicle_s = self._vehicle_s
        self._phase_heartbeats = 0

    def _elapsed(self, since_s: float, since_vehicle_s: float | None, now_s: float) -> float:
        """Seconds since then (wall `since_s`, vehicle `since_vehicle_s`) on the vehicle's
        clock, or the wall time since then divided by `vehicle_clock_stall_factor` when that is
        more (the vehicle's clock stalled); the wall time itself while the vehicle's clock is
        not known yet."""
        wall_s = now_s - since_s
        if self._vehicle_s is None or since_vehicle_s is None:
            return wall_s
        return max(self._vehicle_s - since_vehicle_s, wall_s / self.cfg.vehicle_clock_stall_factor)

    def _ack_wait_s(self, cmd: _Command) -> float:
        """How long attempt `cmd.attempts` waits for its ACK (vehicle seconds)."""
        c = self.cfg
        return min(c.ack_timeout_s * c.ack_backoff ** max(0, cmd.attempts - 1), c.ack_timeout_max_s)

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
        confirm: Callable[[VehicleStatus], bool] | None = None,
        wall_clock: bool = False,
        attempts_max: int | None = None,
    ) -> list[MAVLinkMessage]:
        cmd = _Command(
            label,
            command,
            tuple(params),
            on_result,
            confirm,
            wall_clock=wall_clock,
            attempts_max=attempts_max,
        )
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
        cmd.sent_vehicle_s = self._vehicle_s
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
        self._phase_heartbeats += 1
        cmd = self._pending
        if cmd is not None and cmd.confirm is not None and cmd.confirm(status):
            # the state asked for is there: the ACK was lost (or is still on its way)
            return self._command_done(True, "confirmed by HEARTBEAT (no COMMAND_ACK)", now_s)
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
        if self._vehicle_s is None or t_s > self._vehicle_s:
            self._vehicle_s = t_s
        # what was started before the vehicle's clock was known is timed from its first sample
        cmd = self._pending
        if cmd is not None and cmd.sent_vehicle_s is None:
            cmd.sent_vehicle_s = self._vehicle_s
        if self._phase_since_vehicle_s is None:
            self._phase_since_vehicle_s = self._vehicle_s
        if self.phase is Phase.WAIT_STATE:
            self.streaming = True
            self._set_phase(Phase.STREAM, now_s)
        return []

    def setpoint_sent(self, msg: MAVLinkMessage, t_s: float, now_s: float) -> list[MAVLinkMessage]:
        """The caller sent setpoint `msg`, computed for the sample at vehicle time `t_s`."""
        if self._vehicle_s is None or t_s > self._vehicle_s:
            self._vehicle_s = t_s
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
                    confirm=shows_mode(px4.MODE_OFFBOARD),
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
                confirm=shows_armed,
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
            confirm=shows_landing if mode == px4.MODE_LAND else shows_mode(mode),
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
            confirm=shows_landing if mode == px4.MODE_LAND else shows_mode(mode),
            # telemetry lost: the vehicle's clock stands still and PX4 runs its own offboard-loss
            # failsafe (COM_OF_LOSS_T); ask on the wall clock, 3 times (1 + 2 + 3 s), not for the
            # 4 x 12 s the stalled-clock rule would wait
            wall_clock=reason is ExitReason.TELEMETRY_LOST,
            attempts_max=3 if reason is ExitReason.TELEMETRY_LOST else None,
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
            elif (
                (now_s - cmd.sent_at_s)
                if cmd.wall_clock
                else self._elapsed(cmd.sent_at_s, cmd.sent_vehicle_s, now_s)
            ) >= self._ack_wait_s(cmd) - _EPS_S:
                cmd.waited_s += self._ack_wait_s(cmd)
                if cmd.attempts < (cmd.attempts_max or self.cfg.command_attempts):
                    out += self._send_command(cmd, now_s)
                else:
                    no_hb = " and no HEARTBEAT showing it" if cmd.confirm is not None else ""
                    out += self._command_done(
                        False,
                        f"no COMMAND_ACK{no_hb} after {cmd.attempts} attempts "
                        f"({cmd.waited_s:g} s of {'wall' if cmd.wall_clock else 'vehicle'} time)",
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
        # confirmations: on the vehicle's clock, and only once HEARTBEATs have shown the old state
        since_vehicle = self._elapsed(self._phase_since_s, self._phase_since_vehicle_s, now_s)
        shown = self._phase_heartbeats >= self.cfg.confirm_heartbeats
        if (
            self.phase is Phase.CONFIRM_OFFBOARD
            and since_vehicle >= self.cfg.mode_confirm_timeout_s - _EPS_S
            and shown
        ):
            mode = self.status.mode.name if self.status else "no heartbeat"
            self._finish(
                ExitReason.COMMAND_FAILED,
                "DO_SET_MODE OFFBOARD was accepted but the "
                f"heartbeat still shows {mode} after {self.cfg.mode_confirm_timeout_s:g} s",
                now_s,
            )
            return out
        if self.phase is Phase.WAIT_ARMED:
            if self._armed_command_accepted:
                limit: float | None = self.cfg.arm_confirm_timeout_s
                waited, due = since_vehicle, shown
            else:
                limit, waited, due = self.cfg.arm_wait_timeout_s, since, True
            if limit is not None and due and waited >= limit - _EPS_S:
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
