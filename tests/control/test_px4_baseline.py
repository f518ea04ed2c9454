"""The PX4-style cascade (`offboard.control.baselines.px4`): limits and geometry against closed
forms, the velocity PI against its defining property."""

from __future__ import annotations

import math

import pytest

from offboard.control.baselines.px4 import (
    Px4PositionParams,
    Px4PositionState,
    attitude_from_thrust_dir,
    px4_position_step,
    thrust_and_attitude,
)
from offboard.control.types import Reference, VehicleState
from offboard.frames import GRAVITY_M_S2, euler_zyx_to_quat, quat_rotate

P = Px4PositionParams()


def test_zero_acceleration_is_hover_thrust_and_level():
    """a = 0 -> normalized thrust = MPC_THR_HOVER, body z vertical."""
    t, q = thrust_and_attitude((0.0, 0.0, 0.0), 0.7, P)
    assert t == pytest.approx((0.0, 0.0, 0.5))
    assert quat_rotate(q, (0.0, 0.0, 1.0)) == pytest.approx((0.0, 0.0, 1.0))


def test_tilt_limited_to_tiltmax():
    """A 30 m/s^2 horizontal demand is cut to MPC_TILTMAX_AIR = 45 deg, vertical part kept."""
    t, _ = thrust_and_attitude((30.0, 0.0, 0.0), 0.0, P)
    assert math.degrees(math.atan2(math.hypot(t[0], t[1]), t[2])) == pytest.approx(45.0)
    assert t[2] == pytest.approx(0.5)


def test_vertical_priority_under_saturation():
    """A demand beyond MPC_THR_MAX keeps vertical authority first, leaving PX4's horizontal
    margin 0.3: t_z = sqrt(1 - 0.3^2), the horizontal part gets the 0.3, |t| = 1."""
    t, _ = thrust_and_attitude((10.0, 0.0, 30.0), 0.0, P)
    assert t[2] == pytest.approx(math.sqrt(1 - 0.09))
    assert math.hypot(t[0], t[1]) == pytest.approx(0.3)
    assert math.sqrt(t[0] ** 2 + t[1] ** 2 + t[2] ** 2) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "u,yaw", [((1.0, 2.0, 0.5), 0.3), ((-3.0, 1.0, -2.0), -2.0), ((0.5, -0.5, 4.0), 2.8)]
)
def test_attitude_matches_paper_eq_22(u, yaw):
    """Independent closed form: the paper's eq. 22, phi = asin((ux s_psi - uy c_psi) / |T|),
    theta = atan((ux c_psi + uy s_psi) / (uz + g)), with T = u + g e3, gives the same attitude."""
    ux, uy, uz = u
    tn = math.sqrt(ux * ux + uy * uy + (uz + GRAVITY_M_S2) ** 2)
    phi = math.asin((ux * math.sin(yaw) - uy * math.cos(yaw)) / tn)
    theta = math.atan((ux * math.cos(yaw) + uy * math.sin(yaw)) / (uz + GRAVITY_M_S2))
    q = attitude_from_thrust_dir((ux, uy, uz + GRAVITY_M_S2), yaw)
    ref = euler_zyx_to_quat(phi, theta, yaw)
    assert min(max(abs(a - b) for a, b in zip(q, ref)), max(abs(a + b) for a, b in zip(q, ref))) < 1e-12


def test_velocity_integrator_removes_constant_disturbance():
    """PI property: on a point mass with a constant extra downward 1 m/s^2 the position loop
    settles on the target with zero steady-state error (the integrator supplies the difference)."""
    dt = 0.01
    p, v = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    s = Px4PositionState()
    ref = Reference(p_enu_m=(1.0, -2.0, 3.0))
    for k in range(3000):
        st = VehicleState(k * dt, tuple(p), tuple(v))
        att, s = px4_position_step(st, ref, P, s, dt)
        body_z = quat_rotate(att.q_enu_flu, (0.0, 0.0, 1.0))
        acc = [att.thrust_norm * GRAVITY_M_S2 / P.thr_hover * body_z[i] for i in range(3)]
        acc[2] -= GRAVITY_M_S2 + 1.0
        for i in range(3):
            v[i] += acc[i] * dt
            p[i] += v[i] * dt
    assert p == pytest.approx([1.0, -2.0, 3.0], abs=0.01)
    assert s.vel_int_enu[2] == pytest.approx(1.0, abs=0.01)
