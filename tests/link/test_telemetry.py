"""Telemetry decoding: NED/FRD messages -> ENU/FLU VehicleState, bad samples counted.

Evidence: expected ENU values are written by hand from the axis definitions (NED x north,
y east, z down; ENU x east, y north, z up) and the yaw convention yaw_enu = pi/2 - yaw_ned."""

import math

import pytest

from offboard import frames
from offboard.link.telemetry import MAV_FRAME_BODY_FRD, MAV_FRAME_LOCAL_NED, TelemetryDecoder

Q_LEVEL_NORTH = (1.0, 0.0, 0.0, 0.0)  # FRD nose north, level


def test_position_and_velocity_become_enu():
    """NED (north 1, east 2, down -3) -> ENU (2, 1, 3); velocity likewise; vehicle time in s."""
    d = TelemetryDecoder()
    d.attitude_quaternion(1000, Q_LEVEL_NORTH, (0.0, 0.0, 0.0))
    s = d.local_position_ned(1010, (1.0, 2.0, -3.0), (0.1, 0.2, -0.3))
    assert s.t_s == 1.01
    assert s.p_enu_m == (2.0, 1.0, 3.0)
    assert s.v_enu_m_s == pytest.approx((0.2, 0.1, 0.3))


def test_attitude_nose_north_is_enu_yaw_pi_over_2():
    """A level vehicle heading north (NED yaw 0) has ENU yaw +pi/2 and no roll/pitch."""
    d = TelemetryDecoder()
    d.attitude_quaternion(0, Q_LEVEL_NORTH, (0.1, 0.2, 0.3))
    s = d.local_position_ned(10, (0, 0, 0), (0, 0, 0))
    roll, pitch, yaw = frames.quat_to_euler_zyx(s.q_enu_flu)
    assert (roll, pitch, yaw) == pytest.approx((0.0, 0.0, math.pi / 2))
    assert s.omega_flu_rad_s == (0.1, -0.2, -0.3)


@pytest.mark.parametrize("pos, vel", [((math.nan, 0, 0), (0, 0, 0)), ((0, 0, 0), (0, math.inf, 0))])
def test_nan_position_rejected(pos, vel):
    """A NaN/inf position or velocity is rejected and counted as 'nan'."""
    d = TelemetryDecoder()
    d.attitude_quaternion(0, Q_LEVEL_NORTH, (0, 0, 0))
    assert d.local_position_ned(10, pos, vel) is None
    assert d.counters.rejected["nan"] == 1 and d.counters.accepted == 0


def test_zero_quaternion_rejected():
    """A zero quaternion cannot be normalised: rejected as 'nan', previous attitude kept."""
    d = TelemetryDecoder()
    assert d.attitude_quaternion(0, (0.0, 0.0, 0.0, 0.0), (0, 0, 0)) is False
    assert d.counters.rejected["nan"] == 1


def test_out_of_order_and_duplicate_rejected():
    """Samples not later than the last accepted one (duplicate or older) count as out_of_order."""
    d = TelemetryDecoder()
    d.attitude_quaternion(100, Q_LEVEL_NORTH, (0, 0, 0))
    assert d.local_position_ned(110, (0, 0, 0), (0, 0, 0)) is not None
    assert d.local_position_ned(110, (0, 0, 0), (0, 0, 0)) is None
    assert d.local_position_ned(105, (0, 0, 0), (0, 0, 0)) is None
    assert d.counters.rejected["out_of_order"] == 2 and d.counters.accepted == 1


def test_stale_attitude_rejected():
    """A position 0.2 s away from the latest attitude (limit 0.1 s) is 'stale'."""
    d = TelemetryDecoder(max_attitude_age_s=0.1)
    d.attitude_quaternion(1000, Q_LEVEL_NORTH, (0, 0, 0))
    assert d.local_position_ned(1200, (0, 0, 0), (0, 0, 0)) is None
    assert d.counters.rejected["stale"] == 1


def test_position_before_attitude_rejected():
    """Without any attitude yet, a position is rejected as 'no_attitude'."""
    d = TelemetryDecoder()
    assert d.local_position_ned(10, (0, 0, 0), (0, 0, 0)) is None
    assert d.counters.rejected["no_attitude"] == 1


def test_odometry_body_velocity_rotated():
    """ODOMETRY with velocity in BODY_FRD: a vehicle yawed 90 deg (nose east) moving forward at
    1 m/s moves east: ENU velocity (1, 0, 0)."""
    d = TelemetryDecoder()
    q_east = frames.euler_zyx_to_quat(0.0, 0.0, math.pi / 2)  # NED yaw +90 = east
    s = d.odometry(
        2_000_000, MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD, (0, 0, -1), q_east, (1.0, 0.0, 0.0), (0, 0, 0)
    )
    assert s.t_s == 2.0
    assert s.v_enu_m_s == pytest.approx((1.0, 0.0, 0.0), abs=1e-12)
    assert s.p_enu_m == (0.0, 0.0, 1.0)
    assert frames.quat_to_euler_zyx(s.q_enu_flu)[2] == pytest.approx(0.0, abs=1e-12)
