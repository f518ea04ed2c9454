"""Fast MAVLink 2 framing, shared by the daemon's setpoint path and the SITL's telemetry.

pymavlink's generated encoders build a header object, a `bytearray` and a Python-level CRC per
send (several microseconds; the SITL sends ~500 messages per simulated second, the daemon one
setpoint per control period). Here a payload is packed with the message's own `struct` format
from pymavlink's generated class (wire order, extensions included), trailing zero bytes are
trimmed as MAVLink 2 requires (at least one byte stays), and the checksum (CRC-16/MCRF4XX with
the message's CRC_EXTRA) is computed with the C `binascii.crc_hqx` on bit-reversed bytes (the
reflected CRC of data = bit-reversed CRC-CCITT of bit-reversed data). The frames are
byte-identical to pymavlink's `msg.pack(mav)` (tests/link/test_fast_encode.py,
tests/sitl/test_wire_identity.py). Below the framing, the daemon's fast codecs of pymavlink
message objects (`FAST_DECODERS` for the state streams, `encode_set_attitude_target` for the
setpoint), used by `offboard.link.transport`. Pure: no sockets, no clocks.
"""

from __future__ import annotations

import binascii
import operator
import struct
from collections.abc import Callable
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
_crc_hqx = binascii.crc_hqx
_HDR = struct.Struct("<BBBBBBBHB")
_HEADER = mavlink.MAVLink_header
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
        mavlink.MAVLink_open_drone_id_location_message,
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


# -- the daemon's fast codecs: pymavlink message objects, built or packed as pymavlink does ----


class FastDecode:
    """pymavlink's `MAVLink.decode` for one message type, unsigned MAVLink 2 frames only, without
    its generic per-call work (header/CRC struct unpacking, the field-order loop, `sum()` over
    the length map for every field, the generated `__init__`'s attribute stores): the state
    streams arrive at 100-250 Hz and their decode was ~12 us each of the daemon's per-sample
    path. The message object is built exactly as pymavlink builds it (same class, same
    attributes in the same order with the same values: the generated `__init__`'s `__dict__`,
    taken once from a real instance, copied and filled with the fields, then `_signed`,
    `_msgbuf`, `_payload`, `_crc`, `_header` as `decode` sets them); a frame whose checksum does
    not match returns None and takes pymavlink's path (which rejects it). Types with char
    fields are not handled here (tests/link/test_fast_decode.py)."""

    __slots__ = ("args", "cls", "crc_extra", "msgid", "names", "new", "plan", "size", "template", "unpack")

    def __init__(self, cls: Any) -> None:  # a pymavlink message class (untyped)
        self.cls = cls
        self.new = object.__new__
        self.msgid = cls.id
        self.size = cls.unpacker.size
        self.unpack = cls.unpacker.unpack
        self.crc_extra = bytes((cls.crc_extra,))
        lens = cls.lengths
        #: per constructor argument: (index in the unpacked wire tuple, array length or 0)
        self.plan = tuple((sum(lens[:o]), 0 if lens[o] == 1 else lens[o]) for o in cls.orders)
        #: constructor argument names (the generated `__init__` stores each under its name)
        self.names: tuple[str, ...] = tuple(cls.fieldnames)
        #: no array fields: the arguments are the wire tuple picked in constructor order
        self.args: Callable[[tuple[Any, ...]], tuple[Any, ...]] | None = (
            operator.itemgetter(*[i for i, _ in self.plan])
            if len(self.plan) > 1 and all(n == 0 for _, n in self.plan)
            else None
        )
        self.template: dict[str, Any] = dict(vars(cls(*[0 if n == 0 else [0] * n for _, n in self.plan])))

    def __call__(self, frame: bytes) -> mavlink.MAVLink_message | None:
        plen = frame[1]
        crc = frame[10 + plen] | (frame[11 + plen] << 8)
        if crc_mcrf4xx(frame[1 : 10 + plen] + self.crc_extra) != crc:
            return None
        size = self.size
        pl = frame[10 : 10 + plen]
        if plen < size:
            pl = pl + bytes(size - plen)
        elif plen > size:
            pl = pl[:size]
        t = self.unpack(pl)
        args = self.args
        d = self.template.copy()
        d.update(
            zip(
                self.names,
                args(t)
                if args is not None
                else [t[i] if n == 0 else list(t[i : i + n]) for i, n in self.plan],
            )
        )
        buf = bytearray(frame)
        d["_signed"] = False
        d["_msgbuf"] = buf
        d["_payload"] = buf[6:-2]
        d["_crc"] = crc
        # the header as `MAVLink_header.__init__` leaves it (its attributes in its order),
        # without its Python frame
        h = self.new(_HEADER)
        h.__dict__ = {
            "mlen": plen,
            "seq": frame[4],
            "srcSystem": frame[5],
            "srcComponent": frame[6],
            "msgId": self.msgid,
            "incompat_flags": frame[2],
            "compat_flags": frame[3],
        }
        d["_header"] = h
        m = self.new(self.cls)
        m.__dict__ = d
        return m


def _fast_decoders() -> dict[int, FastDecode]:
    out = {}
    for cls in (
        mavlink.MAVLink_local_position_ned_message,
        mavlink.MAVLink_attitude_quaternion_message,
        mavlink.MAVLink_odometry_message,
        mavlink.MAVLink_heartbeat_message,
        # traffic (every other vehicle's, 5-50 Hz each, with deconfliction on) and the battery
        mavlink.MAVLink_global_position_int_message,
        mavlink.MAVLink_sys_status_message,
    ):
        if "char" not in cls.fieldtypes and "s" not in cls.unpacker.format:
            out[cls.id] = FastDecode(cls)
    return out


#: message id -> fast decoder, for the messages the daemon reads many times a second (the
#: state streams, HEARTBEAT, the traffic's GLOBAL_POSITION_INT, SYS_STATUS)
FAST_DECODERS: dict[int, FastDecode] = _fast_decoders()


SET_ATTITUDE_TARGET = mavlink.MAVLink_set_attitude_target_message
_SET_ATTITUDE_TARGET_FORMAT = MessageFormat(SET_ATTITUDE_TARGET)


def encode_set_attitude_target(msg: Any, mav: mavlink.MAVLink) -> bytes:
    """pymavlink's `msg.pack(mav)` for an unsigned MAVLink 2 SET_ATTITUDE_TARGET, without its
    generic per-call work (header object packing, `bytearray` appends, the Python CRC loop):
    the daemon sends one per control period and pymavlink's encoder took ~5 us of it. Same
    bytes (the payload packed with the class's own struct in its own field order, trimmed and
    checksummed by `framing.frame_v2`), and the message is left exactly as pymavlink's pack
    leaves it (`_payload`, `_header`, `_msgbuf`, `_crc`); the caller advances `mav.seq` and its
    counters as `MAVLink.send` does (tests/link/test_fast_encode.py)."""
    q = msg.q
    seq, sysid, compid = mav.seq, mav.srcSystem, mav.srcComponent
    frame = frame_v2(
        _SET_ATTITUDE_TARGET_FORMAT,
        _SET_ATTITUDE_TARGET_FORMAT.struct.pack(
            msg.time_boot_ms,
            q[0],
            q[1],
            q[2],
            q[3],
            msg.body_roll_rate,
            msg.body_pitch_rate,
            msg.body_yaw_rate,
            msg.thrust,
            msg.target_system,
            msg.target_component,
            msg.type_mask,
        ),
        seq,
        sysid,
        compid,
    )
    plen = frame[1]
    msg._payload = frame[10 : 10 + plen]
    # (msgId, incompat_flags, compat_flags, mlen, seq, srcSystem, srcComponent), positional:
    # half the cost of the keywords pymavlink passes
    msg._header = mavlink.MAVLink_header(msg._header.msgId, 0, 0, plen, seq, sysid, compid)
    msg._msgbuf = bytearray(frame)
    msg._crc = frame[-2] | (frame[-1] << 8)
    return frame
