"""Fast MAVLink 2 framing for the telemetry hot path.

pymavlink's generated encoders build a message object per send (tens of microseconds); at
~500 messages per simulated second that dominates the plant's cost in lockstep. Here a payload is
packed with the message's own `struct` format from pymavlink's generated class (wire order,
extensions included), trailing zero bytes are trimmed as MAVLink 2 requires, and the checksum
(CRC-16/MCRF4XX with the message's CRC_EXTRA) is computed with the C `binascii.crc_hqx` on
bit-reversed bytes (the reflected CRC of data = bit-reversed CRC-CCITT of bit-reversed data).
The frames are byte-identical to pymavlink's (tests check that).
"""

from __future__ import annotations

import binascii
import struct
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
_crc_hqx = binascii.crc_hqx
_HDR = struct.Struct("<BBBBBBBHB")


def crc_mcrf4xx(data: bytes) -> int:
    """MAVLink's X.25 checksum (CRC-16/MCRF4XX) of `data`."""
    c = binascii.crc_hqx(data.translate(_REV8), 0xFFFF)
    return (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]


class MessageFormat:
    """Packing data of one message type, taken from pymavlink's generated class."""

    __slots__ = ("crc_extra", "crc_extra_byte", "msgid", "name", "struct")

    def __init__(self, cls: Any) -> None:  # a pymavlink message class (untyped)
        self.msgid: int = cls.id
        self.crc_extra: int = cls.crc_extra
        self.crc_extra_byte = bytes((cls.crc_extra,))
        self.struct = struct.Struct(cls.unpacker.format)
        self.name: str = cls.msgname


FORMATS = {
    cls.msgname: MessageFormat(cls)
    for cls in (
        mavlink.MAVLink_heartbeat_message,
        mavlink.MAVLink_attitude_message,
        mavlink.MAVLink_attitude_quaternion_message,
        mavlink.MAVLink_local_position_ned_message,
        mavlink.MAVLink_odometry_message,
        mavlink.MAVLink_global_position_int_message,
        mavlink.MAVLink_sys_status_message,
        mavlink.MAVLink_extended_sys_state_message,
        mavlink.MAVLink_battery_status_message,
        mavlink.MAVLink_vfr_hud_message,
        mavlink.MAVLink_gps_raw_int_message,
        mavlink.MAVLink_home_position_message,
        mavlink.MAVLink_attitude_target_message,
        mavlink.MAVLink_statustext_message,
        mavlink.MAVLink_command_ack_message,
        mavlink.MAVLink_param_value_message,
        mavlink.MAVLink_autopilot_version_message,
        mavlink.MAVLink_message_interval_message,
        mavlink.MAVLink_mission_count_message,
        mavlink.MAVLink_command_long_message,
        mavlink.MAVLink_set_attitude_target_message,
        mavlink.MAVLink_ping_message,
        mavlink.MAVLink_timesync_message,
    )
}


class FrameSigner(Protocol):
    """What `Framer` needs of `offboard.link.signing.Signer`."""

    def sign(self, frame: bytes) -> bytes: ...


class Framer:
    """MAVLink 2 frames from one system/component with its own sequence counter (one per link)."""

    __slots__ = ("compid", "seq", "signer", "sysid")

    def __init__(self, sysid: int, compid: int, signer: FrameSigner | None = None) -> None:
        self.sysid = sysid
        self.compid = compid
        self.seq = 0
        #: `offboard.link.signing.Signer` (None: unsigned frames)
        self.signer = signer

    def frame(self, fmt: MessageFormat, payload: bytes) -> bytes:
        payload = payload.rstrip(b"\x00") or b"\x00"
        msgid = fmt.msgid
        signer = self.signer
        frame = (
            _HDR.pack(
                0xFD,
                len(payload),
                1 if signer is not None else 0,
                0,
                self.seq,
                self.sysid,
                self.compid,
                msgid & 0xFFFF,
                msgid >> 16,
            )
            + payload
        )
        self.seq = (self.seq + 1) & 0xFF
        c = _crc_hqx((frame[1:] + fmt.crc_extra_byte).translate(_REV8), 0xFFFF)
        frame = frame + bytes((_REV8[c >> 8], _REV8[c & 0xFF]))
        return frame if signer is None else signer.sign(frame)

    def pack(self, name: str, *values: object) -> bytes:
        fmt = FORMATS[name]
        return self.frame(fmt, fmt.struct.pack(*values))
