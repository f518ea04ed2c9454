"""A small scripted fake PX4 and a `Link` to it, in simulated time (no sockets, no sleeping).

Written for the daemon tests from PX4's documented and recorded behaviour (docs/DESIGN.md section 4,
docs/PX4-WIRE-FACTS.md), independently of the daemon's code:

* HEARTBEAT at 1 Hz from 1/1 (autopilot 12, type 2), custom_mode = main << 16 | sub << 24,
  base_mode 1 (+128 armed);
* COMMAND_ACK for SET_MESSAGE_INTERVAL (the rate changes), DO_SET_MODE (any mode; OFFBOARD
  only with a setpoint in the last 0.5 s when armed) and ARM (TEMPORARILY_REJECTED without a
  recent setpoint stream);
* PARAM_VALUE by name for a few parameters, nothing for unknown names;
* LOCAL_POSITION_NED + ATTITUDE_QUATERNION at the requested rate (default 30 Hz);
* offboard loss: no setpoint for 1 s in OFFBOARD -> POSCTL (hover in place);
* AUTO.LOITER holds, AUTO.LAND descends at 1 m/s and disarms 0.5 s after touching down.

The airframe is a point mass whose attitude follows the setpoint at once:
a = (thrust / MPC_THR_HOVER) g (R e3) - g e3 (ENU), on flat ground at z = 0.

Every message goes through real MAVLink 2 bytes both ways; `sent` keeps what the daemon sent,
with the simulated time, for exact assertions.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink2

from offboard import frames

G = frames.GRAVITY_M_S2


class _Buf:
    def __init__(self) -> None:
        self.data = bytearray()

    def write(self, b: bytes) -> None:
        self.data += b


def mode_value(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


POSCTL = mode_value(3)
OFFBOARD = mode_value(6)
LOITER = mode_value(4, 3)
LAND = mode_value(4, 6)


class FakePx4:
    def __init__(
        self,
        hover_thrust: float = 0.5,
        telemetry_hz: float = 30.0,
        params: dict[str, float] | None = None,
        sysid: int = 1,
        start_mode: int = LOITER,
    ) -> None:
        self.t = 0.0
        self.sysid = sysid
        self.hover = hover_thrust
        self.rates = {32: telemetry_hz, 31: telemetry_hz}
        self.params = (
            {"MPC_THR_HOVER": hover_thrust, "MPC_TILTMAX_AIR": 45.0, "COM_OF_LOSS_T": 1.0}
            if params is None
            else params
        )
        self.mode = start_mode
        self.armed = False
        self.p = [0.0, 0.0, 0.0]  # ENU
        self.v = [0.0, 0.0, 0.0]
        self.q_ned_frd = (1.0, 0.0, 0.0, 0.0)
        self.thrust = 0.0
        self.last_setpoint_t = -math.inf
        #: the last SET_POSITION_TARGET_LOCAL_NED as ((p ENU), (v ENU)), None after an attitude one
        self.position_target: tuple | None = None
        self.landed_t: float | None = None
        self.telemetry_on = True
        self.battery_percent = 90
        self.nan_positions = False
        #: hold replies back until the next telemetry/heartbeat, so they arrive in one batch
        self.hold_replies = False
        self.ack_commands = True
        self.next_hb = 0.0
        self.next_tel = {32: 0.0, 31: 0.0, 331: math.inf}
        self.script: list[tuple[float, Callable[[FakePx4], None]]] = []
        self._out = _Buf()
        self._enc = mavlink2.MAVLink(self._out, srcSystem=sysid, srcComponent=1)
        self._dec = mavlink2.MAVLink(None)
        self.sent: list[tuple[float, object]] = []  # what the daemon sent
        self.extra_out: list[bytes] = []

    # -- scripting ---------------------------------------------------------------------------
    def at(self, t: float, fn: Callable[[FakePx4], None]) -> None:
        self.script.append((t, fn))
        self.script.sort(key=lambda e: e[0])

    # -- the daemon's bytes in -----------------------------------------------------------------
    def receive(self, data: bytes) -> None:
        for msg in self._dec.parse_buffer(data) or []:
            self.sent.append((self.t, msg))
            self._handle(msg)

    def _ack(self, command: int, result: int, msg: object) -> None:
        if self.ack_commands:
            self._enc.send(
                mavlink2.MAVLink_command_ack_message(
                    command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                )
            )

    def _stream_ok(self) -> bool:
        return self.t - self.last_setpoint_t < 0.5

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "SET_ATTITUDE_TARGET":
            self.last_setpoint_t = self.t
            self.position_target = None
            if self.mode == OFFBOARD:
                self.q_ned_frd = tuple(msg.q)
                self.thrust = msg.thrust
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            # position + velocity feed-forward (type_mask 2048: yaw rate ignored), frame LOCAL_NED
            self.last_setpoint_t = self.t
            if msg.coordinate_frame == 1 and msg.type_mask == 2048:
                self.position_target = ((msg.y, msg.x, -msg.z), (msg.vy, msg.vx, -msg.vz))
        elif kind == "COMMAND_LONG" and msg.target_system == self.sysid:
            if msg.command == 511:
                self.rates[int(msg.param1)] = 1e6 / msg.param2
                if self.next_tel.get(int(msg.param1), 0.0) == math.inf:
                    self.next_tel[int(msg.param1)] = self.t
                self._ack(511, 0, msg)
            elif msg.command == 176:
                mode = mode_value(int(msg.param2), int(msg.param3))
                if mode == OFFBOARD and self.armed and not self._stream_ok():
                    self._ack(176, 1, msg)
                else:
                    self.mode = mode
                    self._ack(176, 0, msg)
            elif msg.command == 400:
                if msg.param1 == 1.0:
                    if self.mode == OFFBOARD and not self._stream_ok():
                        self._ack(400, 1, msg)
                    else:
                        self.armed = True
                        self._ack(400, 0, msg)
                else:
                    self.armed = False
                    self._ack(400, 0, msg)
            else:
                self._ack(msg.command, 3, msg)
        elif kind == "PARAM_REQUEST_READ" and msg.target_system == self.sysid:
            name = msg.param_id.decode() if isinstance(msg.param_id, bytes) else msg.param_id
            if name in self.params:
                self._enc.send(
                    mavlink2.MAVLink_param_value_message(
                        name.encode(), self.params[name], 9, len(self.params), 0
                    )
                )

    # -- time ----------------------------------------------------------------------------------
    def _physics(self, dt: float) -> None:
        if not self.armed:
            self.v = [0.0, 0.0, 0.0]
            return
        if self.mode == OFFBOARD and self.position_target is not None:
            # PX4's own position control, idealised: follow the target's velocity and close
            # the position gap at 2 /s
            pt, vt = self.position_target
            self.v = [vt[i] + 2.0 * (pt[i] - self.p[i]) for i in range(3)]
        elif self.mode == OFFBOARD:
            q_enu = frames.q_enu_flu_from_q_ned_frd(self.q_ned_frd)
            z_b = frames.quat_rotate(q_enu, (0.0, 0.0, 1.0))
            k = self.thrust / self.hover * G
            a = [k * z_b[0], k * z_b[1], k * z_b[2] - G]
            for i in range(3):
                self.v[i] += a[i] * dt
        elif self.mode == LAND:
            self.v = [0.0, 0.0, -1.0]
        else:  # LOITER / POSCTL: hold position
            self.v = [0.0, 0.0, 0.0]
        for i in range(3):
            self.p[i] += self.v[i] * dt
        if self.p[2] <= 0.0:
            self.p[2] = 0.0
            self.v = [self.v[0] * 0, self.v[1] * 0, max(0.0, self.v[2])]
            if self.mode == LAND:
                if self.landed_t is None:
                    self.landed_t = self.t
                elif self.t - self.landed_t >= 0.5:
                    self.armed = False
                    self.mode = OFFBOARD  # PX4 reverts to the last user mode after auto-disarm

    def _heartbeat(self) -> None:
        self._enc.send(
            mavlink2.MAVLink_heartbeat_message(
                2, 12, 1 | (128 if self.armed else 0), self.mode, 4 if self.armed else 3, 3
            )
        )

    def _telemetry(self, msg_id: int) -> None:
        ms = int(round(self.t * 1000))
        if msg_id == 32:
            pn = frames.enu_to_ned(self.p)
            if self.nan_positions:
                pn = (math.nan, pn[1], pn[2])
            vn = frames.enu_to_ned(self.v)
            self._enc.send(mavlink2.MAVLink_local_position_ned_message(ms, *pn, *vn))
        elif msg_id == 331:  # as PX4: position LOCAL_NED, velocity in BODY_FRD
            q = self.q_ned_frd if self.armed else (1.0, 0.0, 0.0, 0.0)
            v_body = frames.quat_rotate(frames.quat_conjugate(q), frames.enu_to_ned(self.v))
            self._enc.send(
                mavlink2.MAVLink_odometry_message(
                    int(round(self.t * 1e6)),
                    1,
                    12,
                    *frames.enu_to_ned(self.p),
                    list(q),
                    *v_body,
                    0.0,
                    0.0,
                    0.0,
                    [math.nan] * 21,
                    [math.nan] * 21,
                )
            )
        else:
            q = self.q_ned_frd if self.armed else (1.0, 0.0, 0.0, 0.0)
            self._enc.send(mavlink2.MAVLink_attitude_quaternion_message(ms, *q, 0.0, 0.0, 0.0))

    def next_event_t(self) -> float:
        times = [self.next_hb]
        if self.telemetry_on:
            times += list(self.next_tel.values())
        if self.script:
            times.append(self.script[0][0])
        return min(times)

    def advance_to(self, t_end: float) -> bytes:
        """Run until `t_end` (or the first emission before it); return the bytes emitted."""
        emitted = False
        while not self._out.data or (self.hold_replies and not emitted):
            t_next = self.next_event_t()
            if t_next > t_end:
                self._physics(t_end - self.t)
                self.t = t_end
                break
            self._physics(max(0.0, t_next - self.t))
            self.t = t_next
            while self.script and self.script[0][0] <= self.t:
                _, fn = self.script.pop(0)
                fn(self)
            if self.mode == OFFBOARD and self.armed and self.t - self.last_setpoint_t > 1.0:
                self.mode = POSCTL  # PX4 offboard-loss failsafe
            if self.t >= self.next_hb:
                emitted = True
                self._heartbeat()
                self._enc.send(
                    mavlink2.MAVLink_sys_status_message(
                        0, 0, 0, 500, 16200, -100, self.battery_percent, 0, 0, 0, 0, 0, 0
                    )
                )
                self.next_hb += 1.0
            # Attitude first, then position: one consistent sample per period.
            for mid in (31, 32, 331):
                if self.telemetry_on and self.t >= self.next_tel[mid]:
                    emitted = True
                    self._telemetry(mid)
                    self.next_tel[mid] += 1.0 / self.rates[mid]
                elif not self.telemetry_on and self.t >= self.next_tel[mid]:
                    self.next_tel[mid] += 1.0 / self.rates[mid]
        data = bytes(self._out.data)
        self._out.data = bytearray()
        for extra in self.extra_out:
            data += extra
        self.extra_out.clear()
        return data


class FakeLink:
    """The daemon's `Link` to a `FakePx4`: simulated clock, real MAVLink bytes both ways."""

    source_system = 254

    def __init__(self, px4: FakePx4, extra_sources: list[Callable[[float], bytes]] | None = None) -> None:
        self.px4 = px4
        self._enc = mavlink2.MAVLink(_Buf(), srcSystem=254, srcComponent=191)
        self._dec = mavlink2.MAVLink(None)
        self.closed = False

    def now(self) -> float:
        return self.px4.t

    def set_target(self, system_id: int) -> None:
        self.target = system_id

    def poll(self, timeout_s: float):
        data = self.px4.advance_to(self.px4.t + max(timeout_s, 0.0))
        t = self.px4.t
        return [(m, t) for m in (self._dec.parse_buffer(data) or [])]

    def send(self, msg) -> float:
        buf = _Buf()
        self._enc.file = buf
        self._enc.send(msg)
        self.px4.receive(bytes(buf.data))
        return self.px4.t

    def close(self) -> None:
        self.closed = True
