"""The SITL's state streams framed in one compiled call a link and a period.

ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, ODOMETRY, GLOBAL_POSITION_INT and
ATTITUDE_TARGET are ~90 % of what the SITL sends (100 / 50 Hz each on a link). Framed one at a
time in Python (the payload's values, `struct.pack`, the zero-trimmed MAVLink 2 frame, its
checksum, the datagram's list) each cost ~4.5 us on the 2-core development VM. Here a link's due
state messages of one instant are written, in the link's stream order, into one byte buffer by
one call of `state_frames_kernel`: every payload in its wire layout (pymavlink's generated
`struct` formats, `sitl.wire.FORMATS`), trimmed of trailing zero bytes as MAVLink 2 requires
(one byte stays), behind its header and followed by its CRC-16/MCRF4XX with the message's
CRC_EXTRA. The values come in already computed (`sitl.telemetry`: the wire state's NED/FRD
views, the geodetic position through `offboard.frames`): the kernel converts (float32 with
round-to-nearest, as `struct.pack` does; integers as given) and frames. The frames are
byte-identical to pymavlink's `msg.pack(mav)` (tests/sitl/test_telemetry_kernels.py).
Pure: no sockets, no clocks.
"""

from __future__ import annotations

import sys

import numpy as np

from offboard.jit import njit, warmer

#: message codes, in no particular order (a link's stream order is the order of `codes`)
ATTITUDE = 0
ATTITUDE_QUATERNION = 1
LOCAL_POSITION_NED = 2
ODOMETRY = 3
GLOBAL_POSITION_INT = 4
ATTITUDE_TARGET = 5
#: the code of each message name this module frames
CODES = {
    "ATTITUDE": ATTITUDE,
    "ATTITUDE_QUATERNION": ATTITUDE_QUATERNION,
    "LOCAL_POSITION_NED": LOCAL_POSITION_NED,
    "ODOMETRY": ODOMETRY,
    "GLOBAL_POSITION_INT": GLOBAL_POSITION_INT,
    "ATTITUDE_TARGET": ATTITUDE_TARGET,
}
if sys.byteorder != "little":  # the views below write in the machine's byte order
    raise ImportError(
        "sitl.telemetry_kernels writes MAVLink's little-endian layouts through native views: it "
        "needs a little-endian machine (as numba does: x86-64, aarch64, ppc64le)"
    )
#: bytes of a link's output buffer: every state message once (at most 12 + 233 bytes each)
OUT_BYTES = 2048
#: bytes of the payload scratch (the largest payload, ODOMETRY's 233, rounded up to 8)
SCRATCH_BYTES = 240

_NAN = np.float32(np.nan)


@njit
def _frame_into(out, pos, scratch, size, msgid, crc_extra, seq, sysid, compid, incompat):
    """The MAVLink 2 frame of the `size`-byte payload in `scratch` at `out[pos:]` (no
    signature: `incompat` goes into the header as it is); returns the position after it."""
    n = size
    while n > 1 and scratch[n - 1] == 0:
        n -= 1
    out[pos] = 0xFD
    out[pos + 1] = n
    out[pos + 2] = incompat
    out[pos + 3] = 0
    out[pos + 4] = seq
    out[pos + 5] = sysid
    out[pos + 6] = compid
    out[pos + 7] = msgid & 0xFF
    out[pos + 8] = (msgid >> 8) & 0xFF
    out[pos + 9] = (msgid >> 16) & 0xFF
    for i in range(n):
        out[pos + 10 + i] = scratch[i]
    end = pos + 10 + n
    crc = 0xFFFF
    for i in range(pos + 1, end + 1):
        b = int(out[i]) if i < end else crc_extra
        tmp = (b ^ crc) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    out[end] = crc & 0xFF
    out[end + 1] = crc >> 8
    return end + 2


@njit
def state_frames_kernel(
    out, scratch, codes, n_codes, seq, sysid, compid, incompat,
    ms, t_us, q0, q1, q2, q3, roll, pitch, yaw, pn, pe, pd, vn, ve, vd, w0, w1, w2,
    lat, lon, alt_mm, rel_alt_mm, gvx, gvy, gvz, hdg,
    tq0, tq1, tq2, tq3, tr0, tr1, tr2, thrust,
):  # fmt: skip
    """The frames of `n_codes` messages, in order, with sequence numbers from `seq` on, into
    `out`; returns their length in bytes. `codes` packs the message codes 3 bits each, the first
    in the highest bits (`pack_code`: a Python int built as the link's streams fall due, no
    array written element by element; six codes, each due at most once an instant, fit). The values of one instant: `ms`
    time_boot_ms, `t_us` time_usec, (q0..q3) the attitude NED/FRD, (roll, pitch, yaw) its Euler
    angles NED, (pn, pe, pd) / (vn, ve, vd) position / velocity NED, (w0, w1, w2) body rates FRD;
    GLOBAL_POSITION_INT's integers (lat, lon in 1e-7 deg, alt_mm, rel_alt_mm, gvx..gvz cm/s,
    hdg cdeg) and ATTITUDE_TARGET's quaternion (tq0..tq3), body rates (tr0..tr2) and thrust."""
    f32 = scratch.view(np.float32)
    i32 = scratch.view(np.int32)
    u32 = scratch.view(np.uint32)
    i16 = scratch.view(np.int16)
    u16 = scratch.view(np.uint16)
    u64 = scratch.view(np.uint64)
    pos = 0
    for k in range(n_codes):
        c = (codes >> (3 * (n_codes - 1 - k))) & 7
        if c == ATTITUDE:  # <Iffffff
            u32[0] = ms
            f32[1] = roll
            f32[2] = pitch
            f32[3] = yaw
            f32[4] = w0
            f32[5] = w1
            f32[6] = w2
            size, msgid, crc_extra = 28, 30, 39
        elif c == ATTITUDE_QUATERNION:  # <Ifffffff4f (repr_offset_q zero)
            u32[0] = ms
            f32[1] = q0
            f32[2] = q1
            f32[3] = q2
            f32[4] = q3
            f32[5] = w0
            f32[6] = w1
            f32[7] = w2
            for i in range(8, 12):
                f32[i] = 0.0
            size, msgid, crc_extra = 48, 31, 246
        elif c == LOCAL_POSITION_NED:  # <Iffffff
            u32[0] = ms
            f32[1] = pn
            f32[2] = pe
            f32[3] = pd
            f32[4] = vn
            f32[5] = ve
            f32[6] = vd
            size, msgid, crc_extra = 28, 32, 185
        elif c == ODOMETRY:  # <Qfff4fffffff21f21fBBBBb (covariances unknown: NaN)
            u64[0] = t_us
            f32[2] = pn
            f32[3] = pe
            f32[4] = pd
            f32[5] = q0
            f32[6] = q1
            f32[7] = q2
            f32[8] = q3
            f32[9] = vn
            f32[10] = ve
            f32[11] = vd
            f32[12] = w0
            f32[13] = w1
            f32[14] = w2
            for i in range(15, 57):
                f32[i] = _NAN
            scratch[228] = 1  # frame_id MAV_FRAME_LOCAL_NED
            scratch[229] = 1  # child_frame_id
            scratch[230] = 0  # reset_counter
            scratch[231] = 8  # estimator_type MAV_ESTIMATOR_TYPE_AUTOPILOT
            scratch[232] = 100  # quality
            size, msgid, crc_extra = 233, 331, 91
        elif c == GLOBAL_POSITION_INT:  # <IiiiihhhH
            u32[0] = ms
            i32[1] = lat
            i32[2] = lon
            i32[3] = alt_mm
            i32[4] = rel_alt_mm
            i16[10] = gvx
            i16[11] = gvy
            i16[12] = gvz
            u16[13] = hdg
            size, msgid, crc_extra = 28, 33, 104
        else:  # ATTITUDE_TARGET <I4fffffB (type_mask 0)
            u32[0] = ms
            f32[1] = tq0
            f32[2] = tq1
            f32[3] = tq2
            f32[4] = tq3
            f32[5] = tr0
            f32[6] = tr1
            f32[7] = tr2
            f32[8] = thrust
            scratch[36] = 0
            size, msgid, crc_extra = 37, 83, 22
        pos = _frame_into(
            out, pos, scratch, size, msgid, crc_extra, (seq + k) & 0xFF, sysid, compid, incompat
        )
    return pos


def pack_code(codes: int, code: int) -> int:
    """`codes` with `code` appended (see `state_frames_kernel`)."""
    return (codes << 3) | code


def buffers() -> tuple[np.ndarray, np.ndarray]:
    """(out, scratch): the arrays one link's calls of `state_frames_kernel` write into."""
    return np.zeros(OUT_BYTES, dtype=np.uint8), np.zeros(SCRATCH_BYTES, dtype=np.uint8)


@warmer
def _warm_up() -> None:
    out, scratch = buffers()
    codes = 0
    for c in range(len(CODES)):
        codes = pack_code(codes, c)
    f = 0.0
    state_frames_kernel(
        out, scratch, codes, len(CODES), 0, 1, 1, 0, 0, 0, f, f, f, f, f, f, f, f, f, f, f, f, f,
        f, f, f, 0, 0, 0, 0, 0, 0, 0, 0, f, f, f, f, f, f, f, f,
    )  # fmt: skip
