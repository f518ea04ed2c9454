"""Fuzzing the endpoint's input path (`Sitl.handle_datagram`, the function every UDP datagram goes
through): random bytes and random well-framed messages with arbitrary field values never raise,
never make the plant state non-finite, and never push the torque outside the box."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from sitl.server import Sitl, SitlConfig
from tests.sitl.helpers import quick_sim

ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True, width=32)
SMALL_INT = st.integers(0, 255)


def _sitl() -> Sitl:
    s = Sitl(
        SitlConfig(
            sim=quick_sim(dynamics="rigid"),
            offboard_port=0,
            gcs_port=0,
            offboard_remote_port=9,
            gcs_remote_port=9,
        )
    )
    return s.start()


def _messages():
    enc = mavlink.MAVLink(None, srcSystem=254, srcComponent=191)
    sat = st.builds(
        lambda tm, q, r, th, ts, tc: mavlink.MAVLink_set_attitude_target_message(
            0, ts, tc, tm, q, r[0], r[1], r[2], th
        ),
        SMALL_INT,
        st.lists(ANY_FLOAT, min_size=4, max_size=4),
        st.lists(ANY_FLOAT, min_size=3, max_size=3),
        ANY_FLOAT,
        st.sampled_from([0, 1, 2, 99]),
        st.sampled_from([0, 1, 7]),
    )
    cmd = st.builds(
        lambda c, p, ts, tc: mavlink.MAVLink_command_long_message(ts, tc, c, 0, *p),
        st.sampled_from([176, 400, 510, 511, 512, 520, 21, 22, 20, 31999, 0, 65535]),
        st.lists(ANY_FLOAT, min_size=7, max_size=7),
        st.sampled_from([0, 1, 99]),
        st.sampled_from([0, 1]),
    )
    pset = st.builds(
        lambda n, v, t: mavlink.MAVLink_param_set_message(1, 1, n, v, t),
        st.sampled_from([b"COM_OF_LOSS_T", b"COM_OBL_RC_ACT", b"MPC_THR_HOVER", b"NOPE", b""]),
        ANY_FLOAT,
        st.sampled_from([6, 9, 1, 0]),
    )
    pread = st.builds(
        lambda n, i: mavlink.MAVLink_param_request_read_message(1, 1, n, i),
        st.binary(max_size=16),
        st.integers(-1, 32767),
    )
    return st.one_of(sat, cmd, pset, pread).map(lambda m: m.pack(enc))


DATAGRAMS = st.lists(
    st.one_of(
        st.binary(max_size=300),
        _messages(),
        _messages().flatmap(lambda b: st.integers(0, len(b)).map(lambda k: b[:k])),
    ),
    min_size=1,
    max_size=8,
)


def _check(sitl: Sitl, datagrams) -> None:
    for d in datagrams:
        sitl.handle_datagram(sitl.offboard, d, ("127.0.0.1", 40000))
        sitl.step_period()
    s = sitl.sim.state
    assert all(math.isfinite(x) for x in s.p_enu_m + s.v_enu_m_s + s.q_enu_flu + s.omega_flu_rad_s)
    # plant side: what the actuators applied, within the airframe's box, and the inner law never
    # asked beyond it (the plant clamps and counts whatever it is sent)
    sim = sitl.sim
    assert all(abs(t) <= m for t, m in zip(sim.torque_applied_flu_nm, sim.actuator_limits.torque_max_flu_nm))
    assert sim.saturation.torque_clamped_steps == [0, 0, 0]
    assert sim.saturation.thrust_clamped_steps == 0


@pytest.fixture(scope="module")
def shared_sitl():
    """One SITL for all examples (state carries over between them, which fuzzes more paths)."""
    sitl = _sitl()
    try:
        yield sitl
    finally:
        sitl.stop()


@settings(
    max_examples=100,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(datagrams=DATAGRAMS)
def test_random_input_never_breaks_the_sitl(shared_sitl, datagrams):
    """Property (fuzz, 100 cases): arbitrary datagrams are handled without an exception."""
    _check(shared_sitl, datagrams)


@pytest.mark.fuzz_full
@settings(
    max_examples=5000,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(datagrams=DATAGRAMS)
def test_random_input_never_breaks_the_sitl_full(shared_sitl, datagrams):
    """The same property over 5000 cases (`pytest -m fuzz_full`)."""
    _check(shared_sitl, datagrams)
