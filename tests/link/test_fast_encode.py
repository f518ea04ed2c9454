"""The transport's fast SET_ATTITUDE_TARGET encoder against pymavlink's own `msg.pack(mav)` /
`MAVLink.send`: the same bytes, the message left in the same state, the same sequence numbers
and counters, mixed with pymavlink-encoded messages in one stream, and pymavlink's own path
(signing, send callbacks) where the fast one does not apply."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import example, given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from offboard.link import messages, px4
from offboard.link import transport as transport_mod
from offboard.link.address import ConnectionSpec
from offboard.link.transport import MavlinkTransport

f32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
F32_MAX = struct.unpack("<f", b"\xff\xff\x7f\x7f")[0]
F32_DENORM = struct.unpack("<f", b"\x01\x00\x00\x00")[0]


class _Capture:
    """A transport endpoint that keeps what is written."""

    dropped_frames = 0

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, data: bytes, dest: object) -> None:
        self.frames.append(bytes(data))

    def flush(self) -> None:
        return

    def close(self) -> None:
        return


def _transport(sysid: int = 254, compid: int = 191) -> tuple[MavlinkTransport, _Capture]:
    t = MavlinkTransport(
        ConnectionSpec("udpout", "127.0.0.1", 9), source_system=sysid, source_component=compid
    )
    t._ep.close()
    t._ep = cap = _Capture()
    return t, cap


class _Sink:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.frames.append(bytes(data))


def _sp(t_ms, q, thrust, target=(1, 1), mask=px4.TYPE_MASK_ATTITUDE_THRUST, rates=(0.0, 0.0, 0.0)):
    return mavlink2.MAVLink_set_attitude_target_message(t_ms, *target, mask, list(q), *rates, thrust)


def _header(m):
    h = m.get_header()
    return (h.msgId, h.incompat_flags, h.compat_flags, h.mlen, h.seq, h.srcSystem, h.srcComponent)


def _assert_same_send(make, seq: int = 0, sysid: int = 254, compid: int = 191) -> None:
    """Send `make()` through the transport and through pymavlink's `MAVLink.send`; compare."""
    t, cap = _transport(sysid, compid)
    ref_sink = _Sink()
    ref = mavlink2.MAVLink(ref_sink, srcSystem=sysid, srcComponent=compid)
    t.mav.seq = ref.seq = seq
    got, want = make(), make()
    t.send(got)
    ref.send(want)
    assert cap.frames == ref_sink.frames
    assert got.get_msgbuf() == want.get_msgbuf() and type(got.get_msgbuf()) is bytearray
    assert got.get_payload() == want.get_payload() and type(got.get_payload()) is bytes
    assert got.get_crc() == want.get_crc()
    assert _header(got) == _header(want)
    assert got._signed is want._signed is False
    assert (t.mav.seq, t.mav.total_packets_sent, t.mav.total_bytes_sent) == (
        ref.seq,
        ref.total_packets_sent,
        ref.total_bytes_sent,
    )
    t.close()


EDGE_SETPOINTS = [
    # (time_boot_ms, q, thrust, (target sys, comp), type_mask, body rates)
    (0, (1.0, 0.0, 0.0, 0.0), 0.5, (1, 1), px4.TYPE_MASK_ATTITUDE_THRUST, (0.0, 0.0, 0.0)),
    (12_345, (0.99, 0.01, -0.02, 0.1), 0.51, (1, 1), px4.TYPE_MASK_ATTITUDE_THRUST, (0.0, 0.0, 0.0)),
    # every field zero: the payload trims to one byte
    (0, (0.0, 0.0, 0.0, 0.0), 0.0, (0, 0), 0, (0.0, 0.0, 0.0)),
    # trailing zeros of the extension-free tail only (thrust, targets, mask zero)
    (2**32 - 1, (-0.0, -1.0, 0.0, 0.0), 0.0, (0, 0), 0, (0.0, 0.0, 0.0)),
    # non-finite and extreme float32 values, every byte field at its maximum
    (
        2**32 - 1,
        (math.nan, math.inf, -math.inf, F32_MAX),
        -F32_MAX,
        (255, 255),
        255,
        (F32_DENORM, -0.0, 1e-30),
    ),
    (7, (0.5, 0.5, 0.5, 0.5), 1.0, (1, 0), 0b1000_0111, (1.5, -2.5, 3.25)),
]


@pytest.mark.parametrize("seq", [0, 1, 254, 255])
@pytest.mark.parametrize("case", EDGE_SETPOINTS)
def test_edge_setpoints_are_byte_identical_to_pymavlink(case, seq):
    t_ms, q, thrust, target, mask, rates = case
    _assert_same_send(lambda: _sp(t_ms, q, thrust, target, mask, rates), seq=seq)


def test_the_daemons_own_builder_is_byte_identical_for_other_source_ids():
    q = (0.7071068, 0.0, 0.0, -0.7071068)
    _assert_same_send(lambda: messages.set_attitude_target(1_000, 1, 1, q, 0.62), sysid=1, compid=0)
    _assert_same_send(lambda: messages.set_attitude_target(65_000, 42, 7, q, 0.0), sysid=255, compid=255)


@given(
    st.integers(0, 2**32 - 1),
    st.tuples(f32, f32, f32, f32),
    f32,
    st.tuples(st.integers(0, 255), st.integers(0, 255)),
    st.integers(0, 255),
    st.tuples(f32, f32, f32),
    st.integers(0, 255),
)
@example(0, (0.0, 0.0, 0.0, 0.0), 0.0, (0, 0), 0, (0.0, 0.0, 0.0), 255)
def test_any_setpoint_is_byte_identical_to_pymavlink(t_ms, q, thrust, target, mask, rates, seq):
    _assert_same_send(lambda: _sp(t_ms, q, thrust, target, mask, rates), seq=seq)


def test_a_value_pymavlink_cannot_pack_fails_the_same_way_and_sends_nothing():
    t, cap = _transport()
    ref = mavlink2.MAVLink(_Sink(), srcSystem=254, srcComponent=191)
    with pytest.raises(struct.error):
        ref.send(_sp(2**32, (1.0, 0.0, 0.0, 0.0), 0.5))  # time_boot_ms out of uint32
    with pytest.raises(struct.error):
        t.send(_sp(2**32, (1.0, 0.0, 0.0, 0.0), 0.5))
    assert cap.frames == [] and t.mav.seq == ref.seq == 0 and t.mav.total_packets_sent == 0
    t.close()


def test_mixed_stream_keeps_one_sequence_counter():
    """Setpoints (fast path) between pymavlink-encoded messages: the same byte stream as
    pymavlink alone, sequence numbers consecutive across the wrap."""
    t, cap = _transport()
    ref_sink = _Sink()
    ref = mavlink2.MAVLink(ref_sink, srcSystem=254, srcComponent=191)
    t.mav.seq = ref.seq = 250

    def stream():
        for i in range(12):
            yield messages.set_attitude_target(10 * i, 1, 1, (1.0, 0.0, 0.0, 0.01 * i), 0.5)
            if i % 3 == 0:
                yield messages.heartbeat()
            if i % 4 == 1:
                yield messages.command_long(1, 1, px4.MAV_CMD_DO_SET_MODE, 0, (1.0, 6.0, 0.0))

    for got, want in zip(stream(), stream(), strict=True):
        t.send(got)
        ref.send(want)
    assert cap.frames == ref_sink.frames
    parser = mavlink2.MAVLink(None)
    decoded = [parser.decode(bytearray(f)) for f in cap.frames]
    seqs = [m.get_seq() for m in decoded]
    assert seqs == [(250 + i) % 256 for i in range(len(seqs))]
    assert [m.get_type() for m in decoded].count("SET_ATTITUDE_TARGET") == 12
    t.close()


def test_signed_link_takes_pymavlink_path_and_signs(monkeypatch):
    calls = []
    monkeypatch.setattr(transport_mod, "encode_set_attitude_target", lambda *a: calls.append(a) or b"")
    t, cap = _transport()
    ref_sink = _Sink()
    ref = mavlink2.MAVLink(ref_sink, srcSystem=254, srcComponent=191)
    for mav in (t.mav, ref):
        mav.signing.secret_key = bytes(range(32))
        mav.signing.link_id = 3
        mav.signing.timestamp = 123_456_789
        mav.signing.sign_outgoing = True
    sp = messages.set_attitude_target(500, 1, 1, (1.0, 0.0, 0.0, 0.0), 0.4)
    t.send(sp)
    ref.send(messages.set_attitude_target(500, 1, 1, (1.0, 0.0, 0.0, 0.0), 0.4))
    assert calls == []
    assert cap.frames == ref_sink.frames and cap.frames[0][2] & 0x01
    assert len(cap.frames[0]) == 12 + cap.frames[0][1] + 13
    t.close()


def test_send_callback_takes_pymavlink_path():
    t, cap = _transport()
    seen = []
    t.mav.set_send_callback(lambda m: seen.append(m.get_type()))
    t.send(messages.set_attitude_target(500, 1, 1, (1.0, 0.0, 0.0, 0.0), 0.4))
    assert seen == ["SET_ATTITUDE_TARGET"] and len(cap.frames) == 1
    t.close()


def test_setpoint_frame_is_recorded_in_the_tlog(tmp_path):
    t = MavlinkTransport(ConnectionSpec("udpout", "127.0.0.1", 9), tlog_path=tmp_path / "x.tlog")
    t._ep.close()
    t._ep = cap = _Capture()
    t.send(messages.set_attitude_target(500, 1, 1, (1.0, 0.0, 0.0, 0.0), 0.4))
    t.close()
    data = (tmp_path / "x.tlog").read_bytes()
    assert data[8:] == cap.frames[0]
