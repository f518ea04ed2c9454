"""The transport's fast decode of the state streams (LOCAL_POSITION_NED, ATTITUDE_QUATERNION,
ODOMETRY, HEARTBEAT, GLOBAL_POSITION_INT, SYS_STATUS) against pymavlink's own `MAVLink.decode` of the same bytes."""

from __future__ import annotations

import math
import struct

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from offboard.link.address import parse_connection
from offboard.link.framing import FAST_DECODERS
from offboard.link.transport import MavlinkTransport

floats = st.floats(width=32, allow_nan=True, allow_infinity=True)
u8 = st.integers(0, 255)
u32 = st.integers(0, 2**32 - 1)


def _frame(msg, seq: int, sysid: int, compid: int) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    return bytes(msg.pack(mav))


def _same(a, b) -> bool:
    """Field values equal, NaN equal to NaN (compared as float32 bit patterns)."""
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return struct.pack("<f", a) == struct.pack("<f", b) or (math.isnan(a) and math.isnan(b))
    return a == b


def _assert_identical(frame: bytes) -> None:
    ref = mavlink2.MAVLink(None).decode(bytearray(frame))
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    got = FAST_DECODERS[msgid](frame)
    assert got is not None
    assert type(got) is type(ref)
    for name in ref.fieldnames:
        assert _same(getattr(got, name), getattr(ref, name)), name
    assert got.get_msgbuf() == ref.get_msgbuf()
    assert got.get_payload() == ref.get_payload()
    assert got.get_crc() == ref.get_crc()
    assert got._signed is ref._signed is False
    h, r = got.get_header(), ref.get_header()
    assert (h.msgId, h.incompat_flags, h.compat_flags, h.mlen, h.seq, h.srcSystem, h.srcComponent) == (
        r.msgId,
        r.incompat_flags,
        r.compat_flags,
        r.mlen,
        r.seq,
        r.srcSystem,
        r.srcComponent,
    )
    assert type(h) is type(r) and list(vars(h).items()) == list(vars(r).items())
    assert got.get_type() == ref.get_type() and got.get_srcSystem() == ref.get_srcSystem()
    # the whole object state: the same attributes, in the same order, with the same values
    gv, rv = vars(got), vars(ref)
    assert list(gv) == list(rv)
    for k in rv:
        if k != "_header":
            assert type(gv[k]) is type(rv[k]), k
            assert _same(gv[k], rv[k]), k


@settings(max_examples=150, deadline=None)
@given(u32, st.lists(floats, min_size=6, max_size=6), u8, u8, u8)
def test_local_position_ned_decodes_as_pymavlink_does(ms, v, seq, sysid, compid):
    """Independent evidence: pymavlink's generic decoder on the same frame (all fields,
    buffers, checksum and header equal; zero-trimmed payloads included)."""
    _assert_identical(_frame(mavlink2.MAVLink_local_position_ned_message(ms, *v), seq, sysid, compid))


@settings(max_examples=150, deadline=None)
@given(u32, st.lists(floats, min_size=7, max_size=7), st.lists(floats, min_size=4, max_size=4), u8, u8)
def test_attitude_quaternion_with_its_array_extension_decodes_as_pymavlink_does(ms, v, off, seq, sysid):
    """Independent evidence: pymavlink's decoder; repr_offset_q is a float[4] extension field
    (an array, rebuilt as a list as pymavlink does)."""
    _assert_identical(_frame(mavlink2.MAVLink_attitude_quaternion_message(ms, *v, off), seq, sysid, 1))


@settings(max_examples=100, deadline=None)
@given(
    st.integers(0, 2**63 - 1),
    st.lists(floats, min_size=13, max_size=13),
    st.lists(floats, min_size=21, max_size=21),
    u8,
    u8,
    u8,
    st.integers(-128, 127),
)
def test_odometry_decodes_as_pymavlink_does(us, v, cov, frame_id, child, reset, quality):
    """Independent evidence: pymavlink's decoder (two float[21] covariance arrays, q float[4])."""
    p, q, vel, rates = v[0:3], v[3:7], v[7:10], v[10:13]
    msg = mavlink2.MAVLink_odometry_message(
        us, frame_id, child, *p, q, *vel, *rates, cov, cov[::-1], reset, 1, quality
    )
    _assert_identical(_frame(msg, 7, 1, 1))


@given(u8, u8, u8, u32, u8)
def test_heartbeat_decodes_as_pymavlink_does(typ, ap, base, custom, status):
    """Independent evidence: pymavlink's decoder."""
    _assert_identical(_frame(mavlink2.MAVLink_heartbeat_message(typ, ap, base, custom, status, 3), 1, 1, 1))


i32 = st.integers(-(2**31), 2**31 - 1)
i16 = st.integers(-(2**15), 2**15 - 1)
u16 = st.integers(0, 2**16 - 1)


@given(u32, i32, i32, i32, i32, i16, i16, i16, u16, u8, u8)
def test_global_position_int_decodes_as_pymavlink_does(ms, lat, lon, alt, rel, vx, vy, vz, hdg, seq, sysid):
    """Independent evidence: pymavlink's decoder (the traffic of other vehicles: signed
    integers, any system id)."""
    msg = mavlink2.MAVLink_global_position_int_message(ms, lat, lon, alt, rel, vx, vy, vz, hdg)
    _assert_identical(_frame(msg, seq, sysid, 1))


@given(u32, u32, u32, u16, u16, i16, st.integers(-128, 127), u16, u32, u32, u32)
def test_sys_status_decodes_as_pymavlink_does(p, e, h, load, mv, ca, rem, drop, e2, e3, e4):
    """Independent evidence: pymavlink's decoder (SYS_STATUS with its extension fields)."""
    msg = mavlink2.MAVLink_sys_status_message(p, e, h, load, mv, ca, rem, drop, 0, 0, 0, 0, 0, e2, e3, e4)
    _assert_identical(_frame(msg, 3, 1, 1))


def test_bad_checksum_is_a_bad_packet_not_a_message():
    """A flipped payload bit: the fast path declines, pymavlink's path rejects it, the transport
    counts one bad packet and returns nothing (as before the fast path existed)."""
    frame = bytearray(_frame(mavlink2.MAVLink_local_position_ned_message(5, 1.0, 2.0, 3.0, 0, 0, 0), 0, 1, 1))
    frame[12] ^= 0x01
    assert FAST_DECODERS[32](bytes(frame)) is None
    t = MavlinkTransport(parse_connection("udpin://127.0.0.1:0"))
    try:
        out = []
        t._parse_datagram(bytes(frame), ("127.0.0.1", 9), 0.0, out)
        assert out == [] and t.bad_packets == 1
    finally:
        t.close()


def test_datagram_of_fast_and_other_frames_keeps_order():
    """Fast-decoded and pymavlink-decoded frames of one datagram come out in wire order with
    the same values pymavlink gives. Independent evidence: pymavlink's parse_buffer."""
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    data = b"".join(
        bytes(m.pack(enc))
        for m in (
            mavlink2.MAVLink_attitude_quaternion_message(10, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3),
            mavlink2.MAVLink_sys_status_message(1, 2, 3, 4, 12000, 100, 50, 0, 0, 0, 0, 0, 0),
            mavlink2.MAVLink_local_position_ned_message(10, 1.0, 2.0, -3.0, 0.5, 0.0, -0.25),
        )
    )
    t = MavlinkTransport(parse_connection("udpin://127.0.0.1:0"))
    try:
        out = []
        t._parse_datagram(data, ("127.0.0.1", 9), 0.0, out)
    finally:
        t.close()
    ref = mavlink2.MAVLink(None).parse_buffer(data)
    assert (
        [m.get_type() for m, _ in out]
        == [m.get_type() for m in ref]
        == ["ATTITUDE_QUATERNION", "SYS_STATUS", "LOCAL_POSITION_NED"]
    )
    assert [m.to_dict() for m, _ in out] == [m.to_dict() for m in ref]


def test_fast_decoders_cover_the_state_streams():
    """The types the daemon reads many times a second are fast-decoded (the tests above
    check each against pymavlink)."""
    assert sorted(FAST_DECODERS) == sorted(
        c.id
        for c in (
            mavlink2.MAVLink_heartbeat_message,
            mavlink2.MAVLink_local_position_ned_message,
            mavlink2.MAVLink_attitude_quaternion_message,
            mavlink2.MAVLink_odometry_message,
            mavlink2.MAVLink_global_position_int_message,
            mavlink2.MAVLink_sys_status_message,
        )
    )


def _parsed_by_transport(data: bytes) -> list:
    t = MavlinkTransport(parse_connection("udpin://127.0.0.1:0"))
    try:
        out: list = []
        t._parse_datagram(data, ("127.0.0.1", 9), 0.0, out)
        assert t.bad_packets == 0
        return [m for m, _ in out]
    finally:
        t.close()


def _assert_same_messages(got: list, ref: list) -> None:
    assert len(got) == len(ref)
    for g, r in zip(got, ref, strict=True):
        assert type(g) is type(r)
        assert g.to_dict() == r.to_dict()
        assert bytes(g.get_msgbuf()) == bytes(r.get_msgbuf())
        assert g.get_payload() == r.get_payload() and g._signed == r._signed


@settings(max_examples=40, deadline=None)
@given(u32, st.lists(st.floats(width=32, allow_nan=False), min_size=6, max_size=6), st.integers(0, 2**40))
def test_signed_frames_take_pymavlink_path_and_decode_as_pymavlink_does(ms, v, ts):
    """MAVLink 2 signed frames of the fast-decoded types (the fast path handles unsigned ones
    only): the transport's messages equal pymavlink's decode of the same bytes, signature and
    signed flag included."""
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    enc.signing.secret_key = bytes(range(32))
    enc.signing.link_id = 2
    enc.signing.timestamp = ts
    enc.signing.sign_outgoing = True
    data = b"".join(
        bytes(m.pack(enc))
        for m in (
            mavlink2.MAVLink_local_position_ned_message(ms, *v),
            mavlink2.MAVLink_attitude_quaternion_message(ms, 1.0, 0.0, 0.0, 0.0, *v[:3]),
            mavlink2.MAVLink_heartbeat_message(2, 12, 1, ms, 3, 3),
        )
    )
    assert data[2] & 0x01  # the signed flag
    _assert_same_messages(_parsed_by_transport(data), mavlink2.MAVLink(None).parse_buffer(data))


def test_mavlink1_frames_take_pymavlink_path_and_decode_as_pymavlink_does():
    """MAVLink 1 frames of the fast-decoded types (message ids < 256 fit v1): the transport's
    messages equal pymavlink's decode."""
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    data = b"".join(
        bytes(m.pack(enc, force_mavlink1=True))
        for m in (
            mavlink2.MAVLink_local_position_ned_message(77, 1.0, 2.0, -3.0, 0.5, 0.0, -0.25),
            mavlink2.MAVLink_attitude_quaternion_message(77, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3),
            mavlink2.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3),
        )
    )
    assert data[0] == 0xFE
    ref = mavlink2.MAVLink(None).parse_buffer(data)
    assert [m.get_type() for m in ref] == ["LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "HEARTBEAT"]
    _assert_same_messages(_parsed_by_transport(data), ref)
