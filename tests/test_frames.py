"""frames.py: known values (hand-derived) and round trips (random, seeded)."""

import math
import random

import pytest

from offboard import frames as F

RNG = random.Random(1234)


def _rand_quat():
    q = [RNG.gauss(0, 1) for _ in range(4)]
    return F.quat_normalize(q)


def _close(a, b, tol=1e-12):
    return all(abs(x - y) <= tol for x, y in zip(a, b, strict=True))


def _same_rotation(qa, qb, tol=1e-12):
    """q and -q are the same rotation."""
    return _close(qa, qb, tol) or _close(qa, [-x for x in qb], tol)


def test_enu_ned_vector_known_value():
    """ENU (east 1, north 2, up 3) is NED (north 2, east 1, down -3)."""
    assert F.enu_to_ned((1.0, 2.0, 3.0)) == (2.0, 1.0, -3.0)
    assert F.ned_to_enu((2.0, 1.0, -3.0)) == (1.0, 2.0, 3.0)


def test_flu_frd_vector_known_value():
    """FLU (fwd 1, left 2, up 3) is FRD (fwd 1, right -2, down -3)."""
    assert F.flu_to_frd((1.0, 2.0, 3.0)) == (1.0, -2.0, -3.0)
    assert F.frd_to_flu((1.0, -2.0, -3.0)) == (1.0, 2.0, 3.0)


def test_level_facing_north_px4_is_identity():
    """Level, nose north: PX4 q_ned_frd is identity; in ENU/FLU that is yaw +90 deg."""
    q_enu_flu = F.euler_zyx_to_quat(0.0, 0.0, math.pi / 2)
    assert _same_rotation(F.q_ned_frd_from_q_enu_flu(q_enu_flu), (1.0, 0.0, 0.0, 0.0))


def test_level_facing_east_known_value():
    """Level, nose east: ENU yaw 0 (identity) is PX4 yaw +90 deg (clockwise from north)."""
    q = F.q_ned_frd_from_q_enu_flu((1.0, 0.0, 0.0, 0.0))
    roll, pitch, yaw = F.quat_to_euler_zyx(q)
    assert abs(roll) < 1e-12 and abs(pitch) < 1e-12 and abs(yaw - math.pi / 2) < 1e-12


def test_attitude_conversion_maps_body_axes():
    """Body forward in NED computed through q_ned_frd equals ENU forward converted to NED."""
    for _ in range(200):
        q_enu_flu = _rand_quat()
        q_ned_frd = F.q_ned_frd_from_q_enu_flu(q_enu_flu)
        for v_flu in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.3, -0.2, 0.9)):
            via_enu = F.enu_to_ned(F.quat_rotate(q_enu_flu, v_flu))
            via_ned = F.quat_rotate(q_ned_frd, F.flu_to_frd(v_flu))
            assert _close(via_enu, via_ned, 1e-12)


def test_attitude_conversion_round_trip():
    """ENU/FLU -> NED/FRD -> ENU/FLU is the identity."""
    for _ in range(500):
        q = _rand_quat()
        assert _same_rotation(F.q_enu_flu_from_q_ned_frd(F.q_ned_frd_from_q_enu_flu(q)), q)


def test_euler_quat_rotmat_round_trip():
    """Euler -> quaternion -> Euler and quaternion -> matrix -> quaternion are identities."""
    for _ in range(500):
        roll = RNG.uniform(-math.pi, math.pi)
        pitch = RNG.uniform(-1.5, 1.5)
        yaw = RNG.uniform(-math.pi, math.pi)
        q = F.euler_zyx_to_quat(roll, pitch, yaw)
        assert _close(F.quat_to_euler_zyx(q), (roll, pitch, yaw), 1e-9)
        assert _same_rotation(F.rotmat_to_quat(F.quat_to_rotmat(q)), q, 1e-12)
        r_paper = F.euler_zyx_to_rotmat(roll, pitch, yaw)
        r_quat = F.quat_to_rotmat(q)
        assert all(_close(a, b, 1e-12) for a, b in zip(r_paper, r_quat))
        assert _close(F.rotmat_to_euler_zyx(r_paper), (roll, pitch, yaw), 1e-9)


def test_rotmat_to_quat_all_branches():
    """Shepperd's branches (trace <= 0 cases): 180-degree turns about each axis."""
    for axis in range(3):
        q = [0.0, 0.0, 0.0, 0.0]
        q[axis + 1] = 1.0
        assert _same_rotation(F.rotmat_to_quat(F.quat_to_rotmat(q)), q)


def test_euler_pitch_known_value():
    """Positive pitch about FLU y tilts the nose down: forward axis gets negative z (ENU)."""
    q = F.euler_zyx_to_quat(0.0, 0.3, 0.0)
    fwd = F.quat_rotate(q, (1.0, 0.0, 0.0))
    assert _close(fwd, (math.cos(0.3), 0.0, -math.sin(0.3)), 1e-12)


def test_yaw_conventions_known_values():
    """ENU yaw 0 (east) = PX4 90 deg; ENU 90 (north) = PX4 0; ENU 180 (west) = PX4 -90."""
    assert abs(F.yaw_ned_from_enu(0.0) - math.pi / 2) < 1e-12
    assert abs(F.yaw_ned_from_enu(math.pi / 2)) < 1e-12
    assert abs(F.yaw_ned_from_enu(math.pi) + math.pi / 2) < 1e-12
    for _ in range(200):
        y = RNG.uniform(-math.pi, math.pi)
        assert abs(F.wrap_pi(F.yaw_enu_from_ned(F.yaw_ned_from_enu(y)) - y)) < 1e-12


def test_yaw_convention_matches_attitude_conversion():
    """The yaw of the converted quaternion equals yaw_ned_from_enu of the ENU yaw."""
    for _ in range(200):
        y = RNG.uniform(-math.pi, math.pi)
        q_ned = F.q_ned_frd_from_q_enu_flu(F.euler_zyx_to_quat(0.0, 0.0, y))
        assert abs(F.wrap_pi(F.quat_to_euler_zyx(q_ned)[2] - F.yaw_ned_from_enu(y))) < 1e-12


def test_wrap_pi_range():
    """wrap_pi maps into [-pi, pi)."""
    for a in (-10.0, -math.pi, 0.0, math.pi, 7.0, 100.0):
        w = F.wrap_pi(a)
        assert -math.pi <= w < math.pi
        assert abs(math.sin(w) - math.sin(a)) < 1e-12 and abs(math.cos(w) - math.cos(a)) < 1e-12


def test_quat_normalize_rejects_zero_and_nan():
    """A zero or NaN quaternion cannot be normalised: ValueError, not a silent NaN."""
    with pytest.raises(ValueError):
        F.quat_normalize((0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        F.quat_normalize((float("nan"), 0.0, 0.0, 1.0))


def test_quat_multiply_composes_rotations():
    """Rotating by a*b equals rotating by b, then by a."""
    for _ in range(100):
        a, b = _rand_quat(), _rand_quat()
        v = (RNG.gauss(0, 1), RNG.gauss(0, 1), RNG.gauss(0, 1))
        assert _close(F.quat_rotate(F.quat_multiply(a, b), v), F.quat_rotate(a, F.quat_rotate(b, v)), 1e-12)
