"""The SITL's answers to commands and parameter requests: COMMAND_LONG / COMMAND_INT (arming, mode,
takeoff, land, message intervals, message requests, capabilities) with their COMMAND_ACK, and the
parameter protocol (PARAM_REQUEST_READ / _LIST, PARAM_SET; INT32 parameters bytewise, as PX4).

`Commands` is the command half of `sitl.server.Sitl` (a base class, so that a subclass can
observe `_handle_command` as `offboard.robustness.reliability.ObservedSitl` does). It uses the
server's `sim`, `cfg`, `count`, `_forward`, `_for_us`, `_encode` and `_autopilot_version`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from sitl import autopilot as ap
from sitl.link import Link
from sitl.params import INDEX, SPECS, decode_value, encode_value
from sitl.telemetry import MSG, STREAMABLE, Telemetry

# commands
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_COMPONENT_ARM_DISARM = 400
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MSG_AUTOPILOT_VERSION = 148


class Commands(Telemetry):
    """Command and parameter handling of the SITL server (see the module doc)."""

    # `sitl.server.Sitl`'s (declared here for the type checker)
    count: Callable[..., None]
    _forward: Callable[[Link, Any], None]
    _for_us: Callable[[int, int], bool]

    def _ack(self, link: Link, msg, command: int, result: int) -> None:
        link.send(
            link.framer.pack(
                "COMMAND_ACK", command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _handle_command(self, link: Link, msg) -> None:
        ts, tc = msg.target_system, msg.target_component
        if ts == 0:
            self._forward(link, msg)  # broadcast: forwarded, not answered (as recorded)
            return
        if not self._for_us(ts, tc):
            self.count(f"{link.name}: command for another system/component")
            return
        cmd = msg.command
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_INT":
            p += [msg.x / 1e7, msg.y / 1e7, msg.z]
        else:
            p += [msg.param5, msg.param6, msg.param7]
        sim = self.sim
        result = ap.RESULT_UNSUPPORTED
        if cmd == CMD_COMPONENT_ARM_DISARM:
            result = sim.arm_disarm(
                p[0] > 0.5, int(round(p[1])) == ap.FORCE_MAGIC if math.isfinite(p[1]) else False
            )
        elif cmd == CMD_DO_SET_MODE:
            if all(math.isfinite(v) for v in p[:3]):
                result = sim.set_mode(int(p[0]), int(p[1]), int(p[2]))
            else:
                result = ap.RESULT_DENIED
        elif cmd == CMD_NAV_TAKEOFF:
            result = sim.takeoff(p[6], self.cfg.home_alt_m)
        elif cmd == CMD_NAV_LAND:
            result = sim.land()
        elif cmd == CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(link, p[0], p[1])
        elif cmd == CMD_GET_MESSAGE_INTERVAL:
            name = self._stream_name(p[0])
            if name is None:
                result = ap.RESULT_DENIED
            else:
                iv = link.interval_s.get(name)
                us = -1 if iv is None else int(round(iv * 1e6))
                link.send(link.framer.pack("MESSAGE_INTERVAL", us, MSG[name]))
                result = ap.RESULT_ACCEPTED
        elif cmd == CMD_REQUEST_MESSAGE:
            result = self._request_message(link, p[0])
        elif cmd == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = self._request_message(link, MSG_AUTOPILOT_VERSION)
        self._ack(link, msg, cmd, result)

    def _stream_name(self, msgid: float) -> str | None:
        if not math.isfinite(msgid):
            return None
        for name, mid in MSG.items():
            if mid == int(msgid) and name in STREAMABLE:
                return name
        return None

    def _set_interval(self, link: Link, msgid: float, interval_us: float) -> int:
        name = self._stream_name(msgid)
        if name is None or not math.isfinite(interval_us):
            return ap.RESULT_DENIED
        if interval_us < 0:
            link.interval_s.pop(name, None)
            link.next_due.pop(name, None)
        elif interval_us == 0:
            if name in link.default_interval_s:
                link.interval_s[name] = link.default_interval_s[name]
                link.next_due[name] = self.sim.t_s
            else:
                link.interval_s.pop(name, None)
                link.next_due.pop(name, None)
        else:
            link.interval_s[name] = interval_us / 1e6
            link.next_due[name] = self.sim.t_s
        return ap.RESULT_ACCEPTED

    def _request_message(self, link: Link, msgid: float) -> int:
        if not math.isfinite(msgid):
            return ap.RESULT_DENIED
        mid = int(msgid)
        if mid == MSG_AUTOPILOT_VERSION:
            link.send(self._autopilot_version(link))
            return ap.RESULT_ACCEPTED
        name = self._stream_name(mid)
        if name is None:
            return ap.RESULT_UNSUPPORTED
        link.send(self._encode(link, name))
        return ap.RESULT_ACCEPTED

    # ------------------------------------------------------------------ parameters
    def _send_param(self, link: Link, index: int) -> None:
        spec = SPECS[index]
        value = encode_value(spec, self.sim.params[spec.name])
        link.send(link.framer.pack("PARAM_VALUE", value, len(SPECS), index, spec.name.encode(), spec.type))

    def _param_read(self, link: Link, msg) -> None:
        if msg.param_index >= 0:
            if msg.param_index < len(SPECS):
                self._send_param(link, msg.param_index)
            return
        name = (
            msg.param_id.rstrip("\x00")
            if isinstance(msg.param_id, str)
            else msg.param_id.decode(errors="replace")
        )
        i = INDEX.get(name)
        if i is not None:
            self._send_param(link, i)  # unknown names get no answer at all, as recorded

    def _param_set(self, link: Link, msg) -> None:
        name = (
            msg.param_id.rstrip("\x00")
            if isinstance(msg.param_id, str)
            else msg.param_id.decode(errors="replace")
        )
        i = INDEX.get(name)
        if i is None:
            self.count("PARAM_SET of an unknown parameter")
            return
        v = decode_value(SPECS[i], msg.param_value, msg.param_type)
        if v is None:
            self.count(f"PARAM_SET {name}: value rejected")
        else:
            self.sim.params.values[name] = v
        self._send_param(link, i)
