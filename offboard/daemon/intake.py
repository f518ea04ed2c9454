"""The daemon's telemetry intake: every received message goes through `_dispatch` to its
handler (heartbeat and mode, command acks, parameters, state samples, battery, status text,
the autopilot's plan messages); a state sample goes on to the control step."""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import ClassVar

from offboard.daemon.live_fence import LiveFence
from offboard.daemon.step import ControlStep
from offboard.daemon.supervisor import Failsafe
from offboard.link import messages, px4
from offboard.link.messages import MAVLinkMessage
from offboard.link.protocol import ExitReason, Phase, VehicleStatus
from offboard.link.traffic import DECODERS as TRAFFIC_DECODERS

#: Message ids the daemon reads (HEARTBEAT, SYS_STATUS, PARAM_VALUE, ATTITUDE_QUATERNION,
#: LOCAL_POSITION_NED, COMMAND_ACK, BATTERY_STATUS, STATUSTEXT, ODOMETRY); the transport need not
#: decode anything else (it still goes to the .tlog).
HANDLED_MESSAGE_IDS = frozenset({0, 1, 22, 31, 32, 77, 147, 253, 331})
#: ... less the state stream its `state_source` does not read (ODOMETRY when it flies on
#: ATTITUDE_QUATERNION + LOCAL_POSITION_NED, those two when it flies on ODOMETRY): their
#: handlers return at once, so they are not decoded either (PX4 sends ODOMETRY at 30 Hz)
UNREAD_STATE_IDS = {"local": frozenset({331}), "odometry": frozenset({31, 32})}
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


class TelemetryIntake(ControlStep, LiveFence):
    """Message handlers; `_handlers` maps a message type to its handler (a subclass may extend
    it). A handler error from a malformed message is counted (`handler_errors`), never raised."""

    def _dispatch(self, msg: MAVLinkMessage, t_recv: float) -> None:
        sysid = msg.get_srcSystem()
        if self.traffic is not None and msg.get_type() in TRAFFIC_DECODERS:
            self._on_traffic(msg, t_recv)
            return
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

    def _on_traffic(self, msg: MAVLinkMessage, t_recv: float) -> None:
        """A traffic message from any link (`offboard.daemon.traffic`): the vehicle's own
        GLOBAL_POSITION_INT sets the local origin; every other report goes to the picture,
        stamped on the vehicle's clock (the last state sample's time)."""
        pic = self.traffic
        assert pic is not None
        last = self._last_state
        typ = msg.get_type()
        try:
            if typ == "GLOBAL_POSITION_INT" and msg.get_srcSystem() == self.target_system:
                if last is not None and msg.get_srcComponent() == px4.MAV_COMP_ID_AUTOPILOT1:
                    pic.own_position(
                        msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3, last.p_enu_m, last.v_enu_m_s
                    )
            else:
                pic.report(TRAFFIC_DECODERS[typ](msg), last.t_s if last is not None else 0.0)
        except (ArithmeticError, AttributeError, TypeError, ValueError, KeyError, struct.error) as exc:
            self.handler_errors += 1
            if self.handler_errors == 1:
                self._event(t_recv, f"ignored a malformed {typ}: {type(exc).__name__}: {exc}")
        self._traffic_events(t_recv)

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

    _handlers: ClassVar[dict[str, Callable[[TelemetryIntake, MAVLinkMessage, float], None]]] = {
        "HEARTBEAT": _on_heartbeat,
        "COMMAND_ACK": _on_command_ack,
        "PARAM_VALUE": _on_param_value,
        "ATTITUDE_QUATERNION": _on_attitude_quaternion,
        "LOCAL_POSITION_NED": _on_local_position_ned,
        "ODOMETRY": _on_odometry,
        "SYS_STATUS": _on_battery,
        "BATTERY_STATUS": _on_battery,
        "STATUSTEXT": _on_statustext,
        "MISSION_CURRENT": LiveFence._on_mission_current,
        **dict.fromkeys(PLAN_MESSAGES, LiveFence._on_plan_message),
    }
