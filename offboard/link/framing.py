"""Fast MAVLink 2 framing, shared by the daemon's setpoint path and the SITL's telemetry.

pymavlink's generated encoders build a header object, a `bytearray` and a Python-level CRC per
send (several microseconds; the SITL sends ~500 messages per simulated second, the daemon one
setpoint per control period). Here a payload is packed with the message's own `struct` format
from pymavlink's generated class (wire order, extensions included), trailing zero bytes are
trimmed as MAVLink 2 requires (at least one byte stays), and the checksum (CRC-16/MCRF4XX with
the message's CRC_EXTRA) is computed with the C `binascii.crc_hqx` on bit-reversed bytes (the
reflected CRC of data = bit-reversed CRC-CCITT of bit-reversed data). The frames are
byte-identical to pymavlink's `msg.pack(mav)` (tests/link/test_fast_encode.py,
tests/sitl/test_wire_identity.py). Pure: no sockets, no clocks.
"""

from __future__ import annotations

import binascii
import struct
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
_crc_hqx = binascii.crc_hqx
_HDR = struct.Struct("<BBBBBBBHB")
#: MAVLink 2 incompat_flags bit: the frame carries a signature
IFLAG_SIGNED = 0x01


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


def frame_v2(
    fmt: MessageFormat, payload: bytes, seq: int, sysid: int, compid: int, incompat_flags: int = 0
) -> bytes:
    """The MAVLink 2 frame (header, zero-trimmed payload, checksum; no signature) of `payload`.
    `incompat_flags` goes into the header as it is (IFLAG_SIGNED when a signature follows)."""
    payload = payload.rstrip(b"\x00") or b"\x00"
    msgid = fmt.msgid
    frame = (
        _HDR.pack(0xFD, len(payload), incompat_flags, 0, seq, sysid, compid, msgid & 0xFFFF, msgid >> 16)
        + payload
    )
    c = _crc_hqx((frame[1:] + fmt.crc_extra_byte).translate(_REV8), 0xFFFF)
    return frame + bytes((_REV8[c >> 8], _REV8[c & 0xFF]))


#: the formats the SITL sends and the daemon's setpoint, by MAVLink message name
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
        signer = self.signer
        frame = frame_v2(
            fmt, payload, self.seq, self.sysid, self.compid, 0 if signer is None else IFLAG_SIGNED
        )
        self.seq = (self.seq + 1) & 0xFF
        return frame if signer is None else signer.sign(frame)

    def pack(self, name: str, *values: object) -> bytes:
        """The frame of message `name` (a key of `FORMATS`) with field `values` in wire order."""
        fmt = FORMATS[name]
        return self.frame(fmt, fmt.struct.pack(*values))
