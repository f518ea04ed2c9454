"""The SITL's state streams framed by one compiled call (`sitl.telemetry_kernels`).

Evidence: pymavlink's own encoder (`msg.pack(mav)`) of the same field values, frame by frame;
the kernel's source run by the interpreter (``NUMBA_DISABLE_JIT=1``) on a scripted flight's
datagrams; and `sitl.link.Link.send` of each frame in turn for the datagram boundaries.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from sitl import telemetry_kernels as tk
from sitl.link import MAX_DATAGRAM, Link

#: finite doubles whose float32 rounding `struct.pack` accepts (the state's values)
F = st.one_of(st.sampled_from((0.0, -0.0, 1.0)), st.floats(-3e38, 3e38, allow_nan=False))
I32 = st.one_of(st.sampled_from((0, -(2**31), 2**31 - 1)), st.integers(-(2**31), 2**31 - 1))
I16 = st.one_of(st.sampled_from((0, -(2**15), 2**15 - 1)), st.integers(-(2**15), 2**15 - 1))
MS = st.one_of(st.just(0), st.integers(0, 2**32 - 1))
US = st.one_of(st.just(0), st.integers(0, 2**63 - 1))

NAN21 = [math.nan] * 21


def _pymavlink(code: int, v: dict):
    """The pymavlink message of `code` with the fields `state_frames_kernel` writes."""
    m = mavlink2
    if code == tk.ATTITUDE:
        return m.MAVLink_attitude_message(v["ms"], v["roll"], v["pitch"], v["yaw"], *v["w"])
    if code == tk.ATTITUDE_QUATERNION:
        return m.MAVLink_attitude_quaternion_message(v["ms"], *v["q"], *v["w"], [0.0] * 4)
    if code == tk.LOCAL_POSITION_NED:
        return m.MAVLink_local_position_ned_message(v["ms"], *v["p"], *v["v"])
    if code == tk.ODOMETRY:
        return m.MAVLink_odometry_message(
            v["us"], 1, 1, *v["p"], v["q"], *v["v"], *v["w"], NAN21, NAN21, 0, 8, 100
        )
    if code == tk.GLOBAL_POSITION_INT:
        g = v["gpi"]
        return m.MAVLink_global_position_int_message(v["ms"], *g)
    t = v["target"]
    return m.MAVLink_attitude_target_message(v["ms"], 0, t[:4], *t[4:])


def _kernel(codes: list[int], v: dict, seq: int, sysid: int, compid: int) -> bytes:
    out, scratch = tk.buffers()
    packed = 0
    for c in codes:
        packed = tk.pack_code(packed, c)
    n = tk.state_frames_kernel(
        out, scratch, packed, len(codes), seq, sysid, compid, 0, v["ms"], v["us"], *v["q"],
        v["roll"], v["pitch"], v["yaw"], *v["p"], *v["v"], *v["w"], *v["gpi"], *v["target"],
    )  # fmt: skip
    return out[:n].tobytes()


VALUES = st.fixed_dictionaries(
    {
        "ms": MS,
        "us": US,
        "q": st.tuples(F, F, F, F),
        "roll": F,
        "pitch": F,
        "yaw": F,
        "p": st.tuples(F, F, F),
        "v": st.tuples(F, F, F),
        "w": st.tuples(F, F, F),
        "gpi": st.tuples(I32, I32, I32, I32, I16, I16, I16, st.integers(0, 2**16 - 1)),
        "target": st.tuples(F, F, F, F, F, F, F, F),
    }
)
ZERO = {
    "ms": 0,
    "us": 0,
    "q": (0.0,) * 4,
    "roll": 0.0,
    "pitch": 0.0,
    "yaw": 0.0,
    "p": (0.0,) * 3,
    "v": (0.0,) * 3,
    "w": (0.0,) * 3,
    "gpi": (0,) * 8,
    "target": (0.0,) * 8,
}


@settings(max_examples=150, deadline=None)
@example(v=ZERO, codes=list(tk.CODES.values()), seq=255, sysid=1, compid=1)
@given(
    v=VALUES,
    codes=st.lists(st.sampled_from(sorted(tk.CODES.values())), min_size=1, max_size=6, unique=True),
    seq=st.integers(0, 255),
    sysid=st.integers(1, 255),
    compid=st.integers(0, 255),
)
def test_state_frames_are_pymavlinks_frames_in_order(v, codes, seq, sysid, compid):
    """A batch of state messages is pymavlink's frames of the same fields, in the order asked,
    with consecutive sequence numbers wrapping at 256 (an all-zero payload keeps one byte)."""
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    want = b""
    for c in codes:
        want += bytes(_pymavlink(c, v).pack(mav))
        mav.seq = (mav.seq + 1) & 0xFF
    assert _kernel(codes, v, seq, sysid, compid) == want


def test_every_state_message_the_kernel_frames_is_a_sitl_stream():
    """The kernel's names are streams the SITL sends, with pymavlink's ids."""
    from sitl.telemetry import STREAMABLE

    assert set(tk.CODES) <= STREAMABLE
    by_name = {cls.msgname: cls.id for cls in mavlink2.mavlink_map.values()}
    assert {by_name[n] for n in tk.CODES} == {30, 31, 32, 331, 33, 83}


def _frames(n: int) -> list[bytes]:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    return [bytes(mavlink2.MAVLink_statustext_message(6, b"frame %d " % i * 5).pack(mav)) for i in range(n)]


@pytest.mark.parametrize("already", [0, 1000, MAX_DATAGRAM - 130, MAX_DATAGRAM - 10])
def test_send_frames_cuts_datagrams_where_sending_each_frame_does(already):
    """Several frames queued at once end up in the same datagrams as the same frames queued one
    by one (a datagram never exceeds MAX_DATAGRAM bytes, never splits a frame)."""
    sent_a: list[bytes] = []
    sent_b: list[bytes] = []

    class _Sock:
        def __init__(self, into):
            self.into = into

        def getsockname(self):
            return ("127.0.0.1", 1)

        def sendto(self, data, addr):
            self.into.append(bytes(data))

    a = Link("a", _Sock(sent_a), ("127.0.0.1", 9), 1, {})
    b = Link("b", _Sock(sent_b), ("127.0.0.1", 9), 1, {})
    frames = _frames(4)
    for link in (a, b):
        if already:
            link.send(b"x" * already)  # what the period queued before
    for f in frames:
        a.send(f)
    b.send_frames(b"".join(frames), len(frames))
    a.flush()
    b.flush()
    assert sent_a == sent_b
    assert a.tx_count == b.tx_count
    assert all(len(d) <= MAX_DATAGRAM for d in sent_b)


#: a scripted px4-sih flight's datagrams, both links, every period, hashed
FLIGHT = r"""
import hashlib, math
from sitl import link as L
from sitl.server import Sitl, SitlConfig
from sitl.profiles import sim_config
from offboard.frames import euler_zyx_to_quat, q_ned_frd_from_q_enu_flu
from offboard.jit import compiled
rec = []
L.Link._sendto = lambda self, data: rec.append((self.name, bytes(data)))
sitl = Sitl(SitlConfig(sim=sim_config("px4-sih", dynamics="rigid", boot_s=0.2), offboard_port=0, gcs_port=0,
                       offboard_remote_port=9, gcs_remote_port=9))
sitl.start()
sitl.offboard.interval_s["LOCAL_POSITION_NED"] = 0.01
sim = sitl.sim
for k in range(160):
    if k == 30:
        sim.set_mode(1, 6, 0)
    if k == 40:
        sim.arm_disarm(True, False)
    if k >= 25:
        q = q_ned_frd_from_q_enu_flu(euler_zyx_to_quat(0.1 * math.sin(0.1 * k), 0.05, 0.3))
        sim.setpoint(q, 0.6, 7, None)
        sitl._pl_t = sitl._cache_t = None
    sitl.step_period()
sitl.stop()
h = hashlib.sha256()
for name, d in rec:
    h.update(name.encode()); h.update(d)
print(compiled(), len(rec), h.hexdigest())
"""


def test_compiled_and_interpreted_framing_send_the_same_datagrams():
    """The same scripted flight sends byte-identical datagrams with the kernels compiled and
    run by the interpreter (``NUMBA_DISABLE_JIT=1``): one source, both executions."""
    outs = {}
    for jit in ("0", "1"):
        env = dict(os.environ, NUMBA_DISABLE_JIT=jit)
        r = subprocess.run(
            [sys.executable, "-c", FLIGHT], capture_output=True, text=True, env=env, timeout=300, check=True
        )
        outs[jit] = r.stdout.split()
    assert outs["0"][0] == "True" and outs["1"][0] == "False"
    assert outs["0"][1:] == outs["1"][1:]
    assert int(outs["0"][1]) > 200  # both links, every period, the boot's included
