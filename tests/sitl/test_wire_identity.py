"""Byte identity of the SITL's fast MAVLink framing (`sitl.wire`) with pymavlink, for every format.

`sitl.wire.FORMATS` (23 message types) packs payloads with the struct format taken from
pymavlink's generated classes and frames them itself (zero trimming, CRC-16/MCRF4XX with the CRC
extra, sequence numbers, MAVLink 2 signing); `sitl.missions` packs the mission protocol's 7 types
with its own layouts (3 with extension fields newer than pymavlink 2.4). The SITL's setpoint fast
path (`sitl.server.Sitl._fast_setpoint`) unpacks SET_ATTITUDE_TARGET with `FORMATS`' struct, and
the lockstep clock reads time_boot_ms from LOCAL_POSITION_NED / SET_ATTITUDE_TARGET headers
(`sitl.link`). Independent evidence throughout: pymavlink's own `msg.pack(mav)` (encode, signing
included) and `MAVLink.decode` / `parse_buffer` (decode) of the same fields.
"""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from offboard.link.signing import SIGNING_EPOCH_UNIX_S, Signer, SigningKey
from sitl import link as sitl_link
from sitl import missions
from sitl.wire import FORMATS, Framer, MessageFormat, crc_mcrf4xx

KEY = bytes(range(1, 33))
T0_UNIX_S = SIGNING_EPOCH_UNIX_S + 123_456.789

_INT_RANGES = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
}


def _cls(name: str):
    return mavlink2.mavlink_map[FORMATS[name].msgid]


def _element(fieldtype: str) -> st.SearchStrategy:
    if fieldtype == "float":
        return st.floats(width=32, allow_nan=True, allow_infinity=True)
    if fieldtype == "double":
        return st.floats(allow_nan=True, allow_infinity=True)
    lo, hi = _INT_RANGES[fieldtype]
    # the extremes and zero often: they are where trimming and sign handling go wrong
    return st.one_of(st.sampled_from((lo, hi, 0)), st.integers(lo, hi))


def _field(fieldtype: str, length: int) -> st.SearchStrategy:
    if fieldtype == "char":
        return st.binary(max_size=length)
    if length:
        return st.lists(_element(fieldtype), min_size=length, max_size=length)
    return _element(fieldtype)


def _typed(cls) -> list[tuple[str, str, int]]:
    """(name, C type, array length or 0) per field of pymavlink class `cls`, constructor order
    (pymavlink keeps `fieldtypes` in that order but `array_lengths` in wire order)."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    return [(f, t, lengths[f]) for f, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)]


def _fields(cls) -> st.SearchStrategy:
    """Constructor arguments of pymavlink class `cls`, as a dict."""
    return st.fixed_dictionaries({name: _field(t, n) for name, t, n in _typed(cls)})


def _wire_values(cls, fields: dict) -> list:
    """The same fields in wire order, arrays flattened: what `Framer.pack` takes."""
    out: list = []
    for name in cls.ordered_fieldnames:
        v = fields[name]
        out.extend(v) if isinstance(v, list) else out.append(v)
    return out


def _zero_fields(cls) -> dict:
    out = {}
    for name, t, n in _typed(cls):
        zero = 0.0 if t in ("float", "double") else 0
        out[name] = b"" if t == "char" else ([zero] * n if n else zero)
    return out


def _pymavlink_frames(cls, fields: dict, n: int, seq: int, sysid: int, compid: int, signed: bool):
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    if signed:
        mav.signing.secret_key = KEY
        mav.signing.link_id = 7
        mav.signing.timestamp = int((T0_UNIX_S - SIGNING_EPOCH_UNIX_S) * 100_000)
        mav.signing.sign_outgoing = True
    out = []
    for _ in range(n):
        out.append(bytes(cls(**fields).pack(mav)))
        mav.seq = (mav.seq + 1) & 0xFF
    return out


def _framer(seq: int, sysid: int, compid: int, signed: bool) -> Framer:
    signer = Signer(SigningKey(KEY), link_id=7, clock=lambda: T0_UNIX_S) if signed else None
    fr = Framer(sysid, compid, signer)
    fr.seq = seq
    return fr


def _same_value(a, b, fieldtype: str) -> bool:
    if fieldtype == "float":
        return struct.pack("<f", a) == struct.pack("<f", b) or (math.isnan(a) and math.isnan(b))
    if fieldtype == "double":
        return struct.pack("<d", a) == struct.pack("<d", b) or (math.isnan(a) and math.isnan(b))
    return a == b


def _assert_decodes_to(cls, decoded, fields: dict) -> None:
    """pymavlink's decoded message `decoded` carries `fields` (char fields as pymavlink reads
    them: up to the first NUL, ASCII)."""
    for name, t, n in _typed(cls):
        got, want = getattr(decoded, name), fields[name]
        if t == "char":
            assert got == want.split(b"\x00", 1)[0].decode("ascii", errors="replace"), name
        elif n:
            assert len(got) == n and all(_same_value(g, w, t) for g, w in zip(got, want)), name
        else:
            assert _same_value(got, want, t), name


names = pytest.mark.parametrize("name", sorted(FORMATS))


def test_every_format_is_covered():
    """The 24 formats the SITL frames, and each is pymavlink's own struct layout."""
    assert len(FORMATS) == 24
    for name, fmt in FORMATS.items():
        cls = _cls(name)
        assert (cls.msgname, cls.crc_extra, fmt.struct.format) == (name, fmt.crc_extra, cls.unpacker.format)


@names
@settings(max_examples=25, deadline=None)
@given(data=st.data(), seq=st.integers(0, 255), sysid=st.integers(0, 255), compid=st.integers(0, 255))
def test_framer_matches_pymavlink_pack(name, data, seq, sysid, compid):
    """Two consecutive frames of `name` from `Framer.pack` equal pymavlink's `msg.pack(mav)`
    byte for byte (header, sequence numbers, trimmed payload, CRC) for random fields,
    MAVLink 2 unsigned."""
    cls = _cls(name)
    fields = data.draw(_fields(cls))
    fr = _framer(seq, sysid, compid, signed=False)
    got = [fr.pack(name, *_wire_values(cls, fields)) for _ in range(2)]
    assert got == _pymavlink_frames(cls, fields, 2, seq, sysid, compid, signed=False)


@names
@settings(max_examples=15, deadline=None)
@given(data=st.data(), seq=st.integers(0, 255), sysid=st.integers(0, 255))
def test_signed_framer_matches_pymavlink_signing(name, data, seq, sysid):
    """MAVLink 2 signed: `Framer` + `offboard.link.signing.Signer` give pymavlink's bytes
    (signed flag, link id, 48-bit timestamp advancing by one per frame, signature)."""
    cls = _cls(name)
    fields = data.draw(_fields(cls))
    fr = _framer(seq, sysid, 1, signed=True)
    got = [fr.pack(name, *_wire_values(cls, fields)) for _ in range(2)]
    assert got == _pymavlink_frames(cls, fields, 2, seq, sysid, 1, signed=True)


@names
@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_framer_frames_decode_in_pymavlink_to_the_same_fields(name, data):
    """Decode direction: pymavlink's decoder reads back from `Framer`'s frame exactly the fields
    it was given, and `FORMATS`' struct (zero-padded as the SITL's fast setpoint path pads a
    trimmed payload) unpacks pymavlink's own frame to the same wire values."""
    cls = _cls(name)
    fields = data.draw(_fields(cls))
    frame = _framer(0, 1, 1, signed=False).pack(name, *_wire_values(cls, fields))
    decoded = mavlink2.MAVLink(None).decode(bytearray(frame))
    assert type(decoded) is cls
    _assert_decodes_to(cls, decoded, fields)
    ref = _pymavlink_frames(cls, fields, 1, 0, 1, 1, signed=False)[0]
    fmt = FORMATS[name]
    plen = ref[1]
    values = fmt.struct.unpack(ref[10 : 10 + plen] + bytes(fmt.struct.size - plen))
    want = _wire_values(cls, fields)
    for i, (v, w, t) in enumerate(zip(values, want, _wire_types(cls), strict=True)):
        if t == "char":
            assert v == w.ljust(len(v), b"\x00"), (name, i)
        else:
            assert _same_value(v, w, t), (name, i)


def _wire_types(cls) -> list[str]:
    """Per struct value in wire order: the field's C type (a char array is one value)."""
    by_name = {f: (t, n) for f, t, n in _typed(cls)}
    out = []
    for name in cls.ordered_fieldnames:
        t, n = by_name[name]
        out.extend([t] if t == "char" or not n else [t] * n)
    return out


@names
@pytest.mark.parametrize("signed", [False, True])
def test_all_zero_payload_keeps_one_byte_as_pymavlink_does(name, signed):
    """All fields zero: MAVLink 2 trims the payload to one zero byte, not to nothing."""
    cls = _cls(name)
    fields = _zero_fields(cls)
    got = _framer(200, 1, 1, signed).pack(name, *_wire_values(cls, fields))
    assert got[1] == 1
    assert [got] == _pymavlink_frames(cls, fields, 1, 200, 1, 1, signed)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_crc_matches_pymavlink_x25(data):
    """`crc_mcrf4xx` (binascii on bit-reversed bytes) equals pymavlink's x25crc."""
    assert crc_mcrf4xx(data) == mavlink2.x25crc(data).crc


# --------------------------------------------------------------------------- mission protocol

#: extension fields sitl.missions packs that pymavlink 2.4 does not know (wire order, appended)
_MISSION_EXTENSIONS = {"MISSION_COUNT": 1, "MISSION_ACK": 1, "MISSION_CURRENT": 3}


@pytest.mark.parametrize("name", sorted(missions._LAYOUT))
@settings(max_examples=25, deadline=None)
@given(data=st.data(), seq=st.integers(0, 255))
def test_mission_layouts_match_pymavlink(name, data, seq):
    """`sitl.missions` replies (its own struct layouts + `Framer.frame`) equal pymavlink's bytes
    when the extensions pymavlink 2.4 lacks are zero, and pymavlink decodes the fields it knows
    from a reply whose extensions are set."""
    fmt = missions._FMT[name]
    cls = mavlink2.mavlink_map[fmt.msgid]
    layout = missions._LAYOUT[name]
    assert isinstance(fmt, MessageFormat) and fmt.crc_extra == cls.crc_extra
    fields = data.draw(_fields(cls))
    values = _wire_values(cls, fields)
    extra = _MISSION_EXTENSIONS.get(name, 0)
    assert layout.format == cls.unpacker.format + "I" * extra
    got = Framer(1, 1)
    got.seq = seq
    frame = got.frame(fmt, layout.pack(*values, *[0] * extra))
    assert [frame] == _pymavlink_frames(cls, fields, 1, seq, 1, 1, signed=False)
    if extra:
        ext = data.draw(st.lists(st.integers(1, 2**32 - 1), min_size=extra, max_size=extra))
        frame = Framer(1, 1).frame(fmt, layout.pack(*values, *ext))
        decoded = mavlink2.MAVLink(None).decode(bytearray(frame))
        _assert_decodes_to(cls, decoded, fields)
        plen = frame[1]
        unpacked = layout.unpack(frame[10 : 10 + plen] + bytes(layout.size - plen))
        assert unpacked[len(values) :] == tuple(ext)


# --------------------------------------------------------------------------- header scans

_frames_st = st.lists(
    st.tuples(
        st.sampled_from(("LOCAL_POSITION_NED", "SET_ATTITUDE_TARGET", "ATTITUDE", "HEARTBEAT")),
        st.integers(0, 2**32 - 1),
        st.booleans(),
    ),
    max_size=8,
)


@settings(max_examples=200, deadline=None)
@given(_frames_st)
@example([("LOCAL_POSITION_NED", 0, False)])  # a 1-byte payload: the scan once read the CRC
@example([("SET_ATTITUDE_TARGET", 256, True), ("LOCAL_POSITION_NED", 70000, False)])
def test_header_scans_read_time_boot_ms_as_pymavlink_does(spec):
    """The lockstep clock's scans (`sitl.link`) over a datagram of signed and unsigned frames:
    the largest LOCAL_POSITION_NED time_boot_ms and the first SET_ATTITUDE_TARGET's, as
    pymavlink's parser reads them (trimmed payloads included: time_boot_ms 0 or 256 with every
    other field zero leaves 1 or 2 payload bytes)."""
    frames = []
    for kind, ms, signed in spec:
        fr = _framer(0, 1, 1, signed)
        if kind == "LOCAL_POSITION_NED":
            frames.append(fr.pack(kind, ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        elif kind == "SET_ATTITUDE_TARGET":
            frames.append(fr.pack(kind, ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0))
        elif kind == "ATTITUDE":
            frames.append(fr.pack(kind, ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        else:
            frames.append(fr.pack(kind, ms, 0, 0, 0, 0, 3))
    data = b"".join(frames)
    parsed = mavlink2.MAVLink(None).parse_buffer(data) or []
    assert len(parsed) == len(spec)
    lpn = [m.time_boot_ms for m in parsed if m.get_type() == "LOCAL_POSITION_NED"]
    sat = [m.time_boot_ms for m in parsed if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert sitl_link._lpn_time_ms(data) == (max(lpn) if lpn else None)
    assert sitl_link._setpoint_time_ms(data) == (sat[0] if sat else None)
