"""The PX4 position/velocity cascade (`offboard.control.baselines.px4`, first half) against
PX4's PositionControl: numbers worked by hand from PositionControl.cpp / ControlMath.cpp (PX4
main, src/modules/mc_pos_control), two of PX4's own gtest cases (PositionControlTest.cpp), and
one step recomputed from PX4's equations written in NED, PX4's own frame."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from offboard.control.baselines.px4 import (
    Px4PositionParams,
    Px4PositionState,
    px4_position_step,
    thrust_and_attitude,
    velocity_control,
    velocity_setpoint,
)
from offboard.control.types import Reference, VehicleState
from offboard.frames import GRAVITY_M_S2 as G
from offboard.frames import quat_rotate

P = Px4PositionParams()
DT = 0.01


def _step(p_enu, v_enu, ref: Reference, params=P, s=None, dt=DT):
    st = VehicleState(0.0, p_enu, v_enu)
    vel_sp = velocity_setpoint(st, ref, params)
    att, thr, s2 = velocity_control(
        st, vel_sp, ref.a_enu_m_s2, ref.yaw_enu_rad, params, s if s is not None else Px4PositionState(), dt
    )
    return vel_sp, att, thr, s2


def _body_z(att):
    return quat_rotate(att.q_enu_flu, (0.0, 0.0, 1.0))


def test_pmc_defaults_match_px4_params_c():
    """Defaults against PX4 main's multicopter_position_control_{gain,limits,}_params.c:
    MPC_XY_P 0.95, MPC_Z_P 1, MPC_XY_VEL_P/I/D_ACC 1.8/0.4/0.2, MPC_Z_VEL_P/I/D_ACC 4/2/0,
    MPC_XY_VEL_MAX 12, MPC_Z_VEL_MAX_UP/DN 3/1.5, MPC_TILTMAX_AIR 45, MPC_THR_MIN/MAX 0.12/1,
    MPC_THR_HOVER 0.5, MPC_THR_XY_MARG 0.3, MPC_VEL_LP 0, MPC_VELD_LP 5, MPC_ACC_DECOUPLE 1."""
    assert (P.xy_p, P.z_p) == (0.95, 1.0)
    assert (P.xy_vel_p, P.xy_vel_i, P.xy_vel_d) == (1.8, 0.4, 0.2)
    assert (P.z_vel_p, P.z_vel_i, P.z_vel_d) == (4.0, 2.0, 0.0)
    assert (P.xy_vel_max_m_s, P.z_vel_max_up_m_s, P.z_vel_max_dn_m_s) == (12.0, 3.0, 1.5)
    assert P.tilt_max_rad == pytest.approx(math.radians(45.0))
    assert (P.thr_min, P.thr_max, P.thr_hover, P.thr_xy_margin) == (0.12, 1.0, 0.5, 0.3)
    assert (P.vel_lp_hz, P.vel_deriv_lp_hz, P.acc_decouple) == (0.0, 5.0, True)


def test_hover_at_zero_error_is_hover_thrust():
    """_accelerationControl with acc_sp = 0: body z = (0, 0, g)/g, collective = t_h (0 + g)/g
    / 1 = MPC_THR_HOVER (here 0.42, to be distinct from the 0.5 default), level attitude."""
    p = replace(P, thr_hover=0.42)
    ref = Reference((3.0, -1.0, 5.0), yaw_enu_rad=1.1)
    _, att, thr, s = _step((3.0, -1.0, 5.0), (0.0, 0.0, 0.0), ref, params=p)
    assert att.thrust_norm == pytest.approx(0.42, abs=1e-15)
    assert thr == pytest.approx((0.0, 0.0, 0.42), abs=1e-15)
    assert _body_z(att) == pytest.approx((0.0, 0.0, 1.0), abs=1e-12)
    assert s.vel_int_enu == (0.0, 0.0, 0.0)


def test_hand_computed_step_east_offset():
    """1 m east error, at rest, defaults, by hand: vel_sp = 0.95 (1, 0, 0); acc_sp = 1.8 * 0.95 =
    1.71 m/s^2 east; body z = (1.71, 0, g)/|.|, tilt 9.9 deg < 45; collective = 0.5 / cos(tilt);
    thrust = (0.5 * 1.71 / g, 0, 0.5); not saturated, so no tracking anti-windup and
    vel_int = 0.4 * 0.95 * dt east."""
    vel_sp, att, thr, s = _step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), Reference((1.0, 0.0, 0.0)))
    assert vel_sp == pytest.approx((0.95, 0.0, 0.0), abs=1e-15)
    assert s.acc_sp_enu == pytest.approx((1.71, 0.0, 0.0), abs=1e-14)
    assert thr == pytest.approx((0.5 * 1.71 / G, 0.0, 0.5), abs=1e-14)
    assert att.thrust_norm == pytest.approx(0.5 * math.sqrt(1.71**2 + G**2) / G, abs=1e-14)
    n = math.hypot(1.71, G)
    assert _body_z(att) == pytest.approx((1.71 / n, 0.0, G / n), abs=1e-12)
    assert s.vel_int_enu == pytest.approx((0.4 * 0.95 * DT, 0.0, 0.0), abs=1e-15)


def test_feed_forward_at_zero_error_decoupled():
    """Zero position/velocity error, a_ff = (1.2, -0.8, 2.0): acc_sp = a_ff exactly; with
    MPC_ACC_DECOUPLE = 1 the tilt ignores a_z: body z = (1.2, -0.8, g)/|.|, collective =
    t_h (2 + g)/g / (g/|.|), so thrust = t_h/g (a_x (a_z+g)/g, a_y (a_z+g)/g, a_z + g)."""
    ax, ay, az = 1.2, -0.8, 2.0
    ref = Reference((0.0, 0.0, 10.0), v_enu_m_s=(0.5, 0.2, -0.1), a_enu_m_s2=(ax, ay, az))
    _, att, thr, s = _step((0.0, 0.0, 10.0), (0.5, 0.2, -0.1), ref)
    assert s.acc_sp_enu == (ax, ay, az)
    k = (az + G) / G
    expected = (0.5 / G * ax * k, 0.5 / G * ay * k, 0.5 / G * (az + G))
    assert thr == pytest.approx(expected, abs=1e-14)
    n = math.sqrt(ax * ax + ay * ay + G * G)
    assert _body_z(att) == pytest.approx((ax / n, ay / n, G / n), abs=1e-12)
    assert att.thrust_norm == pytest.approx(0.5 * (az + G) / G * n / G, abs=1e-14)


def test_feed_forward_at_zero_error_coupled():
    """With MPC_ACC_DECOUPLE = 0 body z = (a_x, a_y, g + a_z)/|.| and collective = t_h (a_z +
    g)/g / body_z_z, i.e. thrust = (a + g e3) t_h / g exactly."""
    ax, ay, az = 1.2, -0.8, 2.0
    p = replace(P, acc_decouple=False)
    ref = Reference((0.0, 0.0, 10.0), a_enu_m_s2=(ax, ay, az))
    _, att, thr, _ = _step((0.0, 0.0, 10.0), (0.0, 0.0, 0.0), ref, params=p)
    assert thr == pytest.approx((0.5 * ax / G, 0.5 * ay / G, 0.5 * (az + G) / G), abs=1e-14)
    assert att.thrust_norm == pytest.approx(0.5 / G * math.sqrt(ax * ax + ay * ay + (az + G) ** 2), abs=1e-14)


def test_px4_gtest_max_thrust_limit():
    """PX4's PositionControlTest.PositionControlMaxThrustLimit (gains P 1, vel P/I/D 20, vel
    limits 1, thrust 0.1..0.9, margin 0.3, tilt 1 rad, hover 0.5; target (10, 10, -10) NED =
    (10, 10, 10) ENU): |t| = 0.9, t_xy = 0.3/sqrt 2 each, t_z = sqrt(0.9^2 - 0.3^2)."""
    p = Px4PositionParams(
        xy_p=1.0,
        z_p=1.0,
        xy_vel_p=20.0,
        xy_vel_i=20.0,
        xy_vel_d=20.0,
        z_vel_p=20.0,
        z_vel_i=20.0,
        z_vel_d=20.0,
        xy_vel_max_m_s=1.0,
        z_vel_max_up_m_s=1.0,
        z_vel_max_dn_m_s=1.0,
        thr_min=0.1,
        thr_max=0.9,
        thr_xy_margin=0.3,
        tilt_max_rad=1.0,
        thr_hover=0.5,
    )
    ref = Reference((10.0, 10.0, 10.0), yaw_enu_rad=math.pi / 2)
    vel_sp, att, thr, _ = _step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), ref, params=p, dt=0.1)
    assert math.hypot(vel_sp[0], vel_sp[1]) == pytest.approx(1.0) and vel_sp[2] == 1.0
    assert thr == pytest.approx((0.3 / math.sqrt(2), 0.3 / math.sqrt(2), math.sqrt(0.81 - 0.09)), abs=1e-12)
    assert att.thrust_norm == pytest.approx(0.9, abs=1e-12)


def test_px4_gtest_min_thrust_limit():
    """PX4's PositionControlTest.PositionControlMinThrustLimit: target (10, 0, 10) NED (north,
    below) = (0, 10, -10) ENU: |t| = MPC_THR_MIN = 0.1 and the tilt is the 1 rad limit, towards
    north (PX4: pitch -1 rad at yaw 0 in FRD; here body z = (0, sin 1, cos 1) ENU)."""
    p = Px4PositionParams(
        xy_p=1.0,
        z_p=1.0,
        xy_vel_p=20.0,
        xy_vel_i=20.0,
        xy_vel_d=20.0,
        z_vel_p=20.0,
        z_vel_i=20.0,
        z_vel_d=20.0,
        xy_vel_max_m_s=1.0,
        z_vel_max_up_m_s=1.0,
        z_vel_max_dn_m_s=1.0,
        thr_min=0.1,
        thr_max=0.9,
        thr_xy_margin=0.3,
        tilt_max_rad=1.0,
        thr_hover=0.5,
    )
    ref = Reference((0.0, 10.0, -10.0), yaw_enu_rad=math.pi / 2)
    _, att, _, _ = _step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), ref, params=p, dt=0.1)
    assert att.thrust_norm == pytest.approx(0.1, abs=1e-12)
    assert _body_z(att) == pytest.approx((0.0, math.sin(1.0), math.cos(1.0)), abs=1e-12)


def test_tilt_limit_keeps_direction_and_vertical_thrust():
    """limitTilt: a 40 m/s^2 demand along (3, -4)/5 with MPC_TILTMAX_AIR = 20 deg gives a body z
    exactly 20 deg from up, in the demanded azimuth; collective = t_h / cos(20 deg), so the
    vertical thrust stays t_h (decoupled, a_z = 0)."""
    p = replace(P, tilt_max_rad=math.radians(20.0))
    thr, q = thrust_and_attitude((24.0, -32.0, 0.0), 0.3, p)
    bz = quat_rotate(q, (0.0, 0.0, 1.0))
    assert math.acos(bz[2]) == pytest.approx(math.radians(20.0), abs=1e-12)
    assert math.atan2(bz[1], bz[0]) == pytest.approx(math.atan2(-4.0, 3.0), abs=1e-12)
    assert thr[2] == pytest.approx(0.5, abs=1e-14)
    assert math.sqrt(sum(t * t for t in thr)) == pytest.approx(0.5 / math.cos(math.radians(20.0)), abs=1e-14)


def test_horizontal_margin_is_absolute_thrust():
    """MPC_THR_XY_MARG is an absolute normalized thrust (PX4: min(|t_xy|, margin), not margin *
    MPC_THR_MAX): with MPC_THR_MAX 0.8 and a saturating demand, t_z = sqrt(0.64 - 0.09),
    |t_xy| = 0.3."""
    p = replace(P, thr_max=0.8)
    thr, _ = thrust_and_attitude((10.0, 0.0, 30.0), 0.0, p)
    assert thr[2] == pytest.approx(math.sqrt(0.64 - 0.09), abs=1e-14)
    assert math.hypot(thr[0], thr[1]) == pytest.approx(0.3, abs=1e-14)


def test_constrain_xy_keeps_position_part_first():
    """constrainXY: P part v0 = 0.95 * 8 = 7.6 east, feed-forward 12 north, limit 12: the result
    is v0 + s u1 with |.| = 12, i.e. (7.6, sqrt(144 - 7.6^2)), not the scaled sum."""
    vel_sp = velocity_setpoint(
        VehicleState(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        Reference((8.0, 0.0, 0.0), v_enu_m_s=(0.0, 12.0, 0.0)),
        P,
    )
    assert vel_sp == pytest.approx((7.6, math.sqrt(144.0 - 7.6**2), 0.0), abs=1e-12)


def test_vertical_velocity_limits():
    """_positionControl: v_z constrained to [-MPC_Z_VEL_MAX_DN, MPC_Z_VEL_MAX_UP] = [-1.5, 3]."""
    st = VehicleState(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert velocity_setpoint(st, Reference((0.0, 0.0, 50.0)), P)[2] == 3.0
    assert velocity_setpoint(st, Reference((0.0, 0.0, -50.0)), P)[2] == -1.5


def test_vertical_anti_windup_at_max_thrust():
    """Climb at the 3 m/s limit from rest: acc_z = 4 * 3 = 12, unsaturated t_z = 0.5 (12 + g)/g
    = 1.11 >= MPC_THR_MAX with e_z > 0 -> the vertical integrator does not grow (stays 0.5)."""
    s0 = Px4PositionState(vel_int_enu=(0.0, 0.0, 0.5))
    _, _att, thr, s = _step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), Reference((0.0, 0.0, 100.0)), s=s0)
    assert s.acc_sp_enu[2] == pytest.approx(12.5, abs=1e-14)
    assert thr[2] == pytest.approx(1.0, abs=1e-15)
    assert s.vel_int_enu[2] == 0.5


def test_vertical_anti_windup_at_min_thrust():
    """Descend at the 1.5 m/s limit with vel_int_z = -9: acc_z = -6 - 9 = -15 < -g, collective
    clamped to MPC_THR_MIN, t_z = 0.12 <= MPC_THR_MIN with e_z < 0 -> no integration."""
    s0 = Px4PositionState(vel_int_enu=(0.0, 0.0, -9.0))
    _, att, _thr, s = _step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), Reference((0.0, 0.0, -100.0)), s=s0)
    assert att.thrust_norm == pytest.approx(0.12, abs=1e-15)
    assert s.vel_int_enu[2] == -9.0


def test_vertical_integrates_when_not_saturated():
    """Control case of the two above: 0.2 m below target at rest, e_z = 0.2, t_z inside the
    limits, so vel_int_z += MPC_Z_VEL_I_ACC * e_z * dt = 2 * 0.2 * 0.01."""
    _, _, _, s = _step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), Reference((0.0, 0.0, 0.2)))
    assert s.vel_int_enu[2] == pytest.approx(2.0 * 0.2 * DT, abs=1e-15)


def test_vertical_integrator_clamped_to_g_before_use():
    """_velocityControl constrains vel_int_z to +-g before using it: a stored 20 m/s^2 acts as g
    (acc_sp_z = g at zero error) and the new integrator is g (anti-windup: t_z = 1.0 >= max)."""
    s0 = Px4PositionState(vel_int_enu=(0.0, 0.0, 20.0))
    _, att, _, s = _step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), Reference((0.0, 0.0, 0.0)), s=s0)
    assert s.acc_sp_enu[2] == G
    assert att.thrust_norm == pytest.approx(1.0, abs=1e-15)
    assert s.vel_int_enu[2] == G


def test_horizontal_tracking_anti_windup_when_saturated():
    """100 m east: vel_sp 12, acc_sp_x = 1.8 * 12 = 21.6; tilt limited to 45 deg so t_x = 0.5,
    produced a_x = 0.5 g / 0.5 = g < 21.6 -> e_x' = 12 - (2/1.8)(21.6 - g), vel_int_x = 0.4 e_x' dt."""
    _, _, thr, s = _step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), Reference((100.0, 0.0, 0.0)))
    assert thr[0] == pytest.approx(0.5, abs=1e-14)
    e_arw = 12.0 - (2.0 / 1.8) * (21.6 - G)
    assert s.vel_int_enu[0] == pytest.approx(0.4 * e_arw * DT, abs=1e-15)
    assert s.vel_int_enu[0] < 0.0


def test_no_tracking_anti_windup_when_produced_exceeds_demand():
    """PX4 runs the tracking anti-windup only if |acc_sp_xy| > |produced|: with a_ff_z = 5 the
    decoupled collective produces a_x (5 + g)/g > a_x, so vel_int_x = 0.4 * e_x * dt plainly
    (e_x = 0.5 m/s velocity feed-forward error)."""
    ref = Reference((0.0, 0.0, 0.0), v_enu_m_s=(0.5, 0.0, 0.0), a_enu_m_s2=(0.0, 0.0, 5.0))
    _, _, _, s = _step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), ref)
    assert s.vel_int_enu[0] == pytest.approx(0.4 * 0.5 * DT, abs=1e-16)


def test_d_term_uses_low_passed_velocity_derivative():
    """MulticopterPositionControl: vel_dot = AlphaFilter(MPC_VELD_LP = 5 Hz) of (v_k - v_k-1)/dt,
    alpha = dt / (dt + 1/(2 pi 5)). A 0.1 m/s step in v_x over 10 ms: raw 10 m/s^2, vel_dot_x =
    10 alpha, D contribution -0.2 * 10 alpha (e_x = -0.1 adds -1.8 * 0.1)."""
    s1 = Px4PositionState(vel_prev_enu=(0.0, 0.0, 0.0))
    _, _, _, s = _step((0.0, 0.0, 0.0), (0.1, 0.0, 0.0), Reference((0.0, 0.0, 0.0)), s=s1)
    alpha = DT / (DT + 1.0 / (2.0 * math.pi * 5.0))
    assert s.vel_dot_enu[0] == pytest.approx(10.0 * alpha, abs=1e-12)
    assert s.acc_sp_enu[0] == pytest.approx(-1.8 * 0.1 - 0.2 * 10.0 * alpha, abs=1e-12)


def test_dt_constrained_like_px4():
    """MulticopterPositionControl constrains dt to [0.002, 0.04] s: a 1 s step integrates as 0.04."""
    _, _, _, s = _step((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), Reference((0.0, 0.0, 0.2)), dt=1.0)
    assert s.vel_int_enu[2] == pytest.approx(2.0 * 0.2 * 0.04, abs=1e-15)


def _px4_ned_reference(pos, vel, vel_int, pos_sp, vel_ff, acc_ff, p: Px4PositionParams, dt):
    """PositionControl::_positionControl/_velocityControl/_accelerationControl written out in
    NED from PositionControl.cpp (vel_dot = 0): returns (thr_sp_ned, vel_int_ned)."""
    kp = (p.xy_p, p.xy_p, p.z_p)
    vsp = [vel_ff[i] + kp[i] * (pos_sp[i] - pos[i]) for i in range(3)]
    assert math.hypot(vsp[0], vsp[1]) <= p.xy_vel_max_m_s  # constrainXY not active here
    vsp[2] = min(max(vsp[2], -p.z_vel_max_up_m_s), p.z_vel_max_dn_m_s)
    vi = list(vel_int)
    vi[2] = min(max(vi[2], -G), G)
    e = [vsp[i] - vel[i] for i in range(3)]
    kv = (p.xy_vel_p, p.xy_vel_p, p.z_vel_p)
    acc = [acc_ff[i] + kv[i] * e[i] + vi[i] for i in range(3)]
    # _accelerationControl (decoupled): body_z = (-ax, -ay, g)/|.|, limitTilt vs (0, 0, 1)
    bz = [-acc[0], -acc[1], G]
    n = math.sqrt(sum(b * b for b in bz))
    bz = [b / n for b in bz]
    assert math.acos(bz[2]) < p.tilt_max_rad  # tilt limit not active here
    thr_z = acc[2] * (p.thr_hover / G) - p.thr_hover
    coll = min(thr_z / bz[2], -p.thr_min)
    thr = [b * coll for b in bz]
    if (thr[2] >= -p.thr_min and e[2] >= 0.0) or (thr[2] <= -p.thr_max and e[2] <= 0.0):
        e[2] = 0.0
    assert math.sqrt(sum(t * t for t in thr)) < p.thr_max  # saturation not active here
    prod = [thr[0] * G / p.thr_hover, thr[1] * G / p.thr_hover]
    if acc[0] ** 2 + acc[1] ** 2 > prod[0] ** 2 + prod[1] ** 2:
        e[0] -= 2.0 / p.xy_vel_p * (acc[0] - prod[0])
        e[1] -= 2.0 / p.xy_vel_p * (acc[1] - prod[1])
    ki = (p.xy_vel_i, p.xy_vel_i, p.z_vel_i)
    return thr, [vi[i] + e[i] * ki[i] * dt for i in range(3)]


def test_general_step_matches_px4_equations_in_ned():
    """A step with every term active (position, velocity and acceleration feed-forward, an
    integrator, a_z != 0) equals PX4's equations evaluated in NED (PX4's own frame) and then
    converted (x_enu = y_ned, y_enu = x_ned, z_enu = -z_ned): checks every sign conversion."""
    pos_e, vel_e, int_e = (1.0, -0.5, 2.0), (0.3, -0.2, 0.1), (0.1, -0.05, 0.3)
    psp_e, vff_e, aff_e = (2.0, 0.5, 1.5), (0.5, 0.0, 0.2), (0.4, -0.3, 0.5)
    ned = lambda v: (v[1], v[0], -v[2])  # noqa: E731 - ENU <-> NED (an involution)
    thr_n, int_n = _px4_ned_reference(
        ned(pos_e), ned(vel_e), ned(int_e), ned(psp_e), ned(vff_e), ned(aff_e), P, DT
    )
    ref = Reference(psp_e, v_enu_m_s=vff_e, a_enu_m_s2=aff_e, yaw_enu_rad=0.4)
    st = VehicleState(0.0, pos_e, vel_e)
    s0 = Px4PositionState(vel_int_enu=int_e, vel_prev_enu=vel_e)
    _, att, thr, s = _step(pos_e, vel_e, ref, s=s0)
    assert thr == pytest.approx(ned(thr_n), abs=1e-14)  # NED thrust points up: z_enu = -z_ned
    assert s.vel_int_enu == pytest.approx(ned(int_n), abs=1e-15)
    att2, s2 = px4_position_step(st, ref, P, s0, DT)
    assert att2 == att and s2 == s
