"""PX4-style cascaded multicopter controller, in the control frame (ENU world, FLU body).

Structure and defaults follow PX4's `PositionControl` / `AttitudeControl` / `RateControl`
(PX4 v1.14+ parameter defaults, noted per field):

* position / velocity / acceleration: exactly `PositionControl::update` (see "Position loop"
  below);
* attitude: PX4's quaternion law with reduced (tilt-first) attitude and yaw weight MC_YAW_WEIGHT,
  rate setpoint = 2 sgn(q_e,w) q_e,xyz * (MC_ROLL_P, MC_PITCH_P, MC_YAW_P / MC_YAW_WEIGHT) (PX4's
  setProportionalGain compensates the weight), yaw-rate feed-forward, rate limits MC_*RATE_MAX;
* rate PID with PX4's integrator shaping (i_factor) and limit MC_*R_INT_LIM.

Position loop (checked against PX4 main, src/modules/mc_pos_control: PositionControl.cpp,
ControlMath.cpp, MulticopterPositionControl.cpp and the *_params.c defaults). PX4 works in NED
with the FRD body z; here the same equations in ENU with the FLU body z (z_enu = -z_ned, the
thrust's upward part t_z = -thr_sp_ned(2), body z FLU = -body z FRD):

* `_positionControl`: vel_sp = v_ff + K_p (p_sp - p), a NaN setpoint part has no influence
  (addIfNotNan); horizontal norm <= MPC_XY_VEL_MAX with the position part kept first and the
  feed-forward shortened (constrainXY); v_z in [-MPC_Z_VEL_MAX_DN, MPC_Z_VEL_MAX_UP].
* `_velocityControl`: the vertical integrator is clamped to +-g *before* use; acc_sp = a_ff +
  (K_p e + vel_int - K_d vel_dot) (feed-forward added unfiltered, a NaN part means "PID only");
  `_accelerationControl`; vertical anti-windup on the *unsaturated* thrust (no integration when
  t_z <= MPC_THR_MIN and e_z <= 0, or t_z >= MPC_THR_MAX and e_z >= 0); the vertical-priority
  saturation (t_z <= sqrt(MPC_THR_MAX^2 - min(|t_xy|, MPC_THR_XY_MARG)^2), MPC_THR_XY_MARG an
  absolute thrust, then |t_xy| <= sqrt(MPC_THR_MAX^2 - t_z^2)); horizontal tracking anti-windup
  e_xy -= (2 / MPC_XY_VEL_P_ACC) (acc_sp_xy - t_xy g / t_h) only while |acc_sp_xy| exceeds the
  produced horizontal acceleration; vel_int += K_i e dt.
* `_accelerationControl`: body z = normalize(a_x, a_y, g) (MPC_ACC_DECOUPLE = 1, the default:
  the vertical acceleration does not change the tilt; 0 uses g + a_z), then `limitTilt` to
  MPC_TILTMAX_AIR; collective = max(t_h (a_z + g) / g / body_z_z, MPC_THR_MIN); thrust =
  collective * body z. So a feed-forward a_ff at zero error gives the thrust t_h/g *
  (a_x (a_z+g)/g, a_y (a_z+g)/g, a_z + g), not (a + g e3) t_h / g, unless a_z = 0.
* thrustToAttitude / bodyzToAttitude: body z along the thrust, body x from the heading (with
  PX4's zero-vector, inverted and horizontal-thrust cases); collective = |thrust|.
* PositionControl's own clamps: t_h (MPC_THR_HOVER) to [0.05, 0.9], MPC_THR_MIN to >= 0.001.
* From MulticopterPositionControl: dt constrained to [0.002, 0.04] s; the D term's vel_dot is
  its low-passed velocity derivative, AlphaFilter with MPC_VELD_LP = 5 Hz on (v_k - v_k-1)/dt of
  the (MPC_VEL_LP = 0, unfiltered) velocity, alpha = dt / (dt + 1 / (2 pi f_c)); a cutoff at or
  above Nyquist leaves PX4's alpha at its last value (here: 0, the boot value).

Deviations: float64, not float32 (and acos clamped to [-1, 1], where float32 PX4 could see NaN);
the filters' alpha uses this step's dt (PX4: the running mean sample interval); on the first
update (`vel_prev_enu` None) the filters are taken as settled on the current velocity (PX4's
run continuously across modes; they start at zero only at boot), so vel_dot = 0; not modelled
here: the velocity notch filter (MPC_VEL_NF_FRQ, off by default), updateHoverThrust's
integrator transfer (the hover thrust estimator), the takeoff ramp / landed integrator reset,
the tilt-limit slew rate and the failsafe setpoint of the input-validity check (those belong
to MulticopterPositionControl and are the SITL's modes' business), and a NaN yaw setpoint.

The rate loop's output in PX4 is a normalized actuator command (1 = full authority of the
airframe it was tuned for). Here it is an angular acceleration: torque = J * k_accel * u, with
`rate_accel_scale_rad_s2` (default 100 rad/s^2) standing for "full authority" of a typical
PX4 quadrotor, then clipped to the vehicle's torque box. PX4's normalized default gains applied
to the paper's very low authority airframe (0.2 N m / 0.029 kg m^2 = 6.9 rad/s^2) would give a
1 rad/s rate loop under a 6.5 rad/s attitude loop, which is unstable: say so when comparing.

All functions are pure: controller memory (integrators, previous rates) is an explicit frozen
state passed in and returned. Time steps are passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from offboard.control.types import AttitudeTarget, Reference, VehicleState
from offboard.frames import (
    GRAVITY_M_S2,
    Quat,
    Vec3,
    rotmat_to_quat,
)
from offboard.jit import njit

_DEG = math.pi / 180.0


# ---------------------------------------------------------------------------------------------
# Position / velocity loop
# ---------------------------------------------------------------------------------------------

#: PositionControl::HOVER_THRUST_MIN / HOVER_THRUST_MAX (setHoverThrust clamps to them).
_HOVER_THRUST_MIN = 0.05
_HOVER_THRUST_MAX = 0.9
#: MulticopterPositionControl::Run constrains the loop's dt to [2 ms, 40 ms].
_DT_MIN_S = 0.002
_DT_MAX_S = 0.04
#: FLT_EPSILON, the corner-case thresholds of ControlMath (single precision in PX4).
_FLT_EPS = 1.1920929e-07


@dataclass(frozen=True, slots=True)
class Px4PositionParams:
    xy_p: float = 0.95  # MPC_XY_P
    z_p: float = 1.0  # MPC_Z_P
    xy_vel_p: float = 1.8  # MPC_XY_VEL_P_ACC
    xy_vel_i: float = 0.4  # MPC_XY_VEL_I_ACC
    xy_vel_d: float = 0.2  # MPC_XY_VEL_D_ACC
    z_vel_p: float = 4.0  # MPC_Z_VEL_P_ACC
    z_vel_i: float = 2.0  # MPC_Z_VEL_I_ACC
    z_vel_d: float = 0.0  # MPC_Z_VEL_D_ACC
    xy_vel_max_m_s: float = 12.0  # MPC_XY_VEL_MAX
    z_vel_max_up_m_s: float = 3.0  # MPC_Z_VEL_MAX_UP
    z_vel_max_dn_m_s: float = 1.5  # MPC_Z_VEL_MAX_DN
    tilt_max_rad: float = 45.0 * _DEG  # MPC_TILTMAX_AIR
    thr_min: float = 0.12  # MPC_THR_MIN
    thr_max: float = 1.0  # MPC_THR_MAX
    thr_hover: float = 0.5  # MPC_THR_HOVER
    thr_xy_margin: float = 0.3  # MPC_THR_XY_MARG (absolute, normalized thrust units)
    vel_lp_hz: float = 0.0  # MPC_VEL_LP (0: velocity low pass off)
    vel_deriv_lp_hz: float = 5.0  # MPC_VELD_LP (low pass on the velocity derivative, D term)
    acc_decouple: bool = True  # MPC_ACC_DECOUPLE (tilt ignores the vertical acceleration)


@dataclass(frozen=True, slots=True)
class Px4PositionState:
    """PositionControl's memory plus the velocity filters of MulticopterPositionControl.

    `vel_int_enu` is PX4's `_vel_int` as left by the last update (the vertical clamp to +-g is
    applied at the start of the next update, as PX4 does); `vel_prev_enu` the (low-passed)
    velocity of the last update, None before the first; `vel_dot_enu` the low-passed velocity
    derivative (the D term's input); `acc_sp_enu` / `thr_sp_enu` the last acceleration and
    thrust setpoints (PX4 publishes them in vehicle_local_position_setpoint)."""

    vel_int_enu: Vec3 = (0.0, 0.0, 0.0)  # velocity integrator (m/s^2)
    vel_prev_enu: Vec3 | None = None  # filtered velocity of the previous update
    vel_dot_enu: Vec3 = (0.0, 0.0, 0.0)  # filtered velocity derivative (m/s^2)
    acc_sp_enu: Vec3 = (0.0, 0.0, 0.0)  # last acceleration setpoint (m/s^2)
    thr_sp_enu: Vec3 = (0.0, 0.0, 0.0)  # last thrust setpoint (normalized)


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


def _finite(x: float) -> bool:
    return math.isfinite(x)


def _add_if_not_nan(sp: float, add: float) -> float:
    """ControlMath::addIfNotNan: a NaN setpoint takes the addition, a NaN addition is ignored."""
    if _finite(sp) and _finite(add):
        return sp + add
    if not _finite(sp):
        return add
    return sp


def _hover_thrust(p: Px4PositionParams) -> float:
    return _clip(p.thr_hover, _HOVER_THRUST_MIN, _HOVER_THRUST_MAX)


def _thrust_min(p: Px4PositionParams) -> float:
    # setThrustLimits: keep a thrust vector long enough to infer the attitude
    return max(p.thr_min, 10e-4)


def _constrain_xy(v0: tuple[float, float], v1: tuple[float, float], vmax: float) -> tuple[float, float]:
    """ControlMath::constrainXY: |v0 + v1| <= vmax, v0 (the position P part) has priority."""
    sx, sy = v0[0] + v1[0], v0[1] + v1[1]
    if math.hypot(sx, sy) <= vmax:
        return (sx, sy)
    n0 = math.hypot(v0[0], v0[1])
    if n0 >= vmax:
        return (v0[0] / n0 * vmax, v0[1] / n0 * vmax)
    if math.hypot(v1[0] - v0[0], v1[1] - v0[1]) < 0.001:
        return (v0[0] / n0 * vmax, v0[1] / n0 * vmax)
    n1 = math.hypot(v1[0], v1[1])
    if n0 < 0.001:
        return (v1[0] / n1 * vmax, v1[1] / n1 * vmax)
    u = (v1[0] / n1, v1[1] / n1)
    m = u[0] * v0[0] + u[1] * v0[1]
    c = v0[0] * v0[0] + v0[1] * v0[1] - vmax * vmax
    s = -m + math.sqrt(m * m - c)
    return (v0[0] + u[0] * s, v0[1] + u[1] * s)


def velocity_setpoint(state: VehicleState, ref: Reference, p: Px4PositionParams) -> Vec3:
    """PositionControl::_positionControl: vel_sp = v_ff + K_p (p_sp - p) (NaN parts have no
    influence), horizontal norm limited with the position part first (constrainXY), vertical
    limited to [-MPC_Z_VEL_MAX_DN, MPC_Z_VEL_MAX_UP] (ENU up positive)."""
    gains = (p.xy_p, p.xy_p, p.z_p)
    vel_pos = tuple(gains[i] * (ref.p_enu_m[i] - state.p_enu_m[i]) for i in range(3))
    vel = [_add_if_not_nan(ref.v_enu_m_s[i], vel_pos[i]) for i in range(3)]
    vel_pos = tuple(x if _finite(x) else 0.0 for x in vel_pos)
    vx, vy = _constrain_xy(
        (vel_pos[0], vel_pos[1]), (vel[0] - vel_pos[0], vel[1] - vel_pos[1]), p.xy_vel_max_m_s
    )
    vz = _clip(vel[2], -p.z_vel_max_dn_m_s, p.z_vel_max_up_m_s)
    return (vx, vy, vz)


def _limit_tilt(bz: Vec3, max_angle_rad: float) -> Vec3:
    """ControlMath::limitTilt of the unit vector `bz` against world up (ENU; in PX4's NED the
    body z and world down, the same angle)."""
    dot = _clip(bz[2], -1.0, 1.0)
    angle = min(math.acos(dot), max_angle_rad)
    rx, ry, rz = bz[0], bz[1], bz[2] - dot
    nsq = rx * rx + ry * ry + rz * rz
    if nsq < _FLT_EPS:
        # exactly parallel: PX4 sets the NED x (north) of the rejection to 1; for the FRD z
        # pointing up (FLU z down, ENU) that tilts the FLU z towards south
        rx, ry, rz = 0.0, -1.0, 0.0
        nsq = rx * rx + ry * ry + rz * rz
        if nsq < _FLT_EPS:  # pragma: no cover - unreachable
            return (0.0, 0.0, 1.0)
    n = math.sqrt(nsq)
    ca, sa = math.cos(angle), math.sin(angle)
    return (sa * rx / n, sa * ry / n, ca + sa * rz / n)


def _acceleration_control(acc_sp_enu: Vec3, p: Px4PositionParams) -> Vec3:
    """PositionControl::_accelerationControl: the unsaturated thrust setpoint (ENU, normalized).

    body z (FLU, up) = normalize(a_x, a_y, g [+ a_z unless MPC_ACC_DECOUPLE]), tilt-limited;
    collective = max(t_h (a_z + g) / g / bz_z, MPC_THR_MIN); thrust = collective * body z."""
    ax, ay, az = acc_sp_enu
    h = _hover_thrust(p)
    z_sf = GRAVITY_M_S2 if p.acc_decouple else GRAVITY_M_S2 + az
    n = math.sqrt(ax * ax + ay * ay + z_sf * z_sf)
    if not n > 0.0:
        return (math.nan, math.nan, math.nan)  # PX4: normalized() of 0 -> NaN -> update invalid
    bz = (ax / n, ay / n, z_sf / n)
    bz = _limit_tilt(bz, p.tilt_max_rad)
    thrust_up = (az + GRAVITY_M_S2) * (h / GRAVITY_M_S2)  # = -thrust_ned_z
    collective = max(thrust_up / bz[2], _thrust_min(p))  # PX4: min(thrust_ned_z / cos, -min)
    return (bz[0] * collective, bz[1] * collective, bz[2] * collective)


def _saturate_thrust(thr: Vec3, p: Px4PositionParams) -> Vec3:
    """The vertical-priority saturation of PositionControl::_velocityControl: the vertical part
    may use all of MPC_THR_MAX but min(|t_xy|, MPC_THR_XY_MARG), the horizontal part the rest."""
    tx, ty, tz = thr
    txy = math.hypot(tx, ty)
    tmax_sq = p.thr_max * p.thr_max
    allocated_xy = min(txy, p.thr_xy_margin)
    tz = min(tz, math.sqrt(max(tmax_sq - allocated_xy * allocated_xy, 0.0)))
    xy_sq = tmax_sq - tz * tz
    xy_max = math.sqrt(xy_sq) if xy_sq > 0.0 else 0.0
    if txy > xy_max:
        tx, ty = tx / txy * xy_max, ty / txy * xy_max
    return (tx, ty, tz)


def thrust_and_attitude(acc_sp_enu: Vec3, yaw_enu_rad: float, p: Px4PositionParams) -> tuple[Vec3, Quat]:
    """Acceleration setpoint -> normalized thrust vector (PX4's _accelerationControl, then its
    vertical-priority saturation) and the attitude with body z along it and heading
    `yaw_enu_rad` (thrustToAttitude). Thrust magnitude = |thrust vector|."""
    thr = _saturate_thrust(_acceleration_control(acc_sp_enu, p), p)
    return thr, attitude_from_thrust_dir(thr, yaw_enu_rad)


def _lp_alpha(cutoff_hz: float, dt_s: float, alpha_invalid: float) -> float:
    """AlphaFilter::setCutoffFreq(1/dt, f_c): alpha = dt / (dt + 1 / (2 pi f_c)); 0 disables the
    filter (alpha 1); an invalid cutoff (>= Nyquist) leaves PX4's alpha unchanged, here
    `alpha_invalid`."""
    if cutoff_hz <= 0.0:
        return 1.0
    if cutoff_hz >= 0.5 / dt_s:
        return alpha_invalid
    return dt_s / (dt_s + 1.0 / (2.0 * math.pi * cutoff_hz))


def velocity_control(
    state: VehicleState,
    vel_sp: Vec3,
    acc_ff: Vec3,
    yaw_enu_rad: float,
    p: Px4PositionParams,
    s: Px4PositionState,
    dt_s: float,
) -> tuple[AttitudeTarget, Vec3, Px4PositionState]:
    """PositionControl::_velocityControl (+ _accelerationControl, thrustToAttitude) with the
    velocity filters of MulticopterPositionControl::set_vehicle_states.

    Returns (attitude target, normalized thrust vector ENU, new state)."""
    dt = dt_s if _finite(dt_s) else _DT_MIN_S
    dt = _clip(dt, _DT_MIN_S, _DT_MAX_S)
    # velocity low pass (MPC_VEL_LP) and the low-passed derivative (MPC_VELD_LP) for the D term
    v_raw = (float(state.v_enu_m_s[0]), float(state.v_enu_m_s[1]), float(state.v_enu_m_s[2]))
    if s.vel_prev_enu is None:
        # first update: the filters taken as settled on the current velocity (PX4 runs them
        # continuously, whatever the mode), so no derivative spike
        v = v_raw
        vel_dot = (0.0, 0.0, 0.0)
    else:
        a_v = _lp_alpha(p.vel_lp_hz, dt, 1.0)
        vp, vd = s.vel_prev_enu, s.vel_dot_enu
        v = (
            vp[0] + a_v * (v_raw[0] - vp[0]),
            vp[1] + a_v * (v_raw[1] - vp[1]),
            vp[2] + a_v * (v_raw[2] - vp[2]),
        )
        a_d = _lp_alpha(p.vel_deriv_lp_hz, dt, 0.0)
        vel_dot = (
            vd[0] + a_d * ((v[0] - vp[0]) / dt - vd[0]),
            vd[1] + a_d * ((v[1] - vp[1]) / dt - vd[1]),
            vd[2] + a_d * ((v[2] - vp[2]) / dt - vd[2]),
        )
    kp = (p.xy_vel_p, p.xy_vel_p, p.z_vel_p)
    ki = (p.xy_vel_i, p.xy_vel_i, p.z_vel_i)
    kd = (p.xy_vel_d, p.xy_vel_d, p.z_vel_d)
    # vertical integrator constrained to +-g before use
    vi = (s.vel_int_enu[0], s.vel_int_enu[1], _clip(s.vel_int_enu[2], -GRAVITY_M_S2, GRAVITY_M_S2))
    err = [vel_sp[i] - v[i] for i in range(3)]
    acc_pid = [kp[i] * err[i] + vi[i] - kd[i] * vel_dot[i] for i in range(3)]
    acc_sp = (
        _add_if_not_nan(acc_ff[0], acc_pid[0]),
        _add_if_not_nan(acc_ff[1], acc_pid[1]),
        _add_if_not_nan(acc_ff[2], acc_pid[2]),
    )
    thr = _acceleration_control(acc_sp, p)
    # vertical anti-windup (before the saturation): no integration further into a thrust limit
    if (thr[2] <= _thrust_min(p) and err[2] <= 0.0) or (thr[2] >= p.thr_max and err[2] >= 0.0):
        err[2] = 0.0
    thr = _saturate_thrust(thr, p)
    # horizontal tracking anti-windup (Rundqwist), only while the output is saturated
    g_over_h = GRAVITY_M_S2 / _hover_thrust(p)
    prod_x, prod_y = thr[0] * g_over_h, thr[1] * g_over_h
    if acc_sp[0] * acc_sp[0] + acc_sp[1] * acc_sp[1] > prod_x * prod_x + prod_y * prod_y:
        arw = 2.0 / p.xy_vel_p
        err[0] -= arw * (acc_sp[0] - prod_x)
        err[1] -= arw * (acc_sp[1] - prod_y)
    err = [e if _finite(e) else 0.0 for e in err]
    new_int = (vi[0] + err[0] * ki[0] * dt, vi[1] + err[1] * ki[1] * dt, vi[2] + err[2] * ki[2] * dt)
    q = attitude_from_thrust_dir(thr, yaw_enu_rad)
    thrust = math.sqrt(thr[0] ** 2 + thr[1] ** 2 + thr[2] ** 2)
    return (AttitudeTarget(q, thrust), thr, Px4PositionState(new_int, v, vel_dot, acc_sp, thr))


def attitude_from_thrust_dir(t_enu: Vec3, yaw_enu_rad: float) -> Quat:
    """q_enu_flu with body z along `t_enu` and body x's horizontal heading `yaw_enu_rad`
    (PX4's bodyzToAttitude, with its zero-vector, inverted and horizontal-thrust cases)."""
    nsq = t_enu[0] ** 2 + t_enu[1] ** 2 + t_enu[2] ** 2
    if nsq < _FLT_EPS:
        # PX4 sets the NED z of body z (FRD) to 1, i.e. the ENU z of the FLU z axis to 1
        t_enu = (t_enu[0], t_enu[1], 1.0)
        nsq = t_enu[0] ** 2 + t_enu[1] ** 2 + 1.0
    n = math.sqrt(nsq)
    bz = (t_enu[0] / n, t_enu[1] / n, t_enu[2] / n)
    # y_C = heading's left vector in the horizontal plane
    yc = (-math.sin(yaw_enu_rad), math.cos(yaw_enu_rad), 0.0)
    bx = (yc[1] * bz[2] - yc[2] * bz[1], yc[2] * bz[0] - yc[0] * bz[2], yc[0] * bz[1] - yc[1] * bz[0])
    if bz[2] < 0.0:
        bx = (-bx[0], -bx[1], -bx[2])  # keep the nose to the front while inverted
    if abs(bz[2]) < 0.000001:
        bx = (0.0, 0.0, -1.0)  # thrust horizontal: PX4 sets body x down (NED z = 1)
    nx = math.sqrt(bx[0] ** 2 + bx[1] ** 2 + bx[2] ** 2)
    bx = (bx[0] / nx, bx[1] / nx, bx[2] / nx)
    by = (bz[1] * bx[2] - bz[2] * bx[1], bz[2] * bx[0] - bz[0] * bx[2], bz[0] * bx[1] - bz[1] * bx[0])
    return rotmat_to_quat(((bx[0], by[0], bz[0]), (bx[1], by[1], bz[1]), (bx[2], by[2], bz[2])))


def px4_position_step(
    state: VehicleState, ref: Reference, p: Px4PositionParams, s: Px4PositionState, dt_s: float
) -> tuple[AttitudeTarget, Px4PositionState]:
    """One PositionControl::update: position P (+ velocity feed-forward) -> velocity PID (+
    acceleration feed-forward) -> thrust/attitude with PX4's limits."""
    vel_sp = velocity_setpoint(state, ref, p)
    att, _, s2 = velocity_control(state, vel_sp, ref.a_enu_m_s2, ref.yaw_enu_rad, p, s, dt_s)
    return att, s2


# ---------------------------------------------------------------------------------------------
# Attitude and rate loops
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Px4AttitudeParams:
    roll_p: float = 6.5  # MC_ROLL_P
    pitch_p: float = 6.5  # MC_PITCH_P
    yaw_p: float = 2.8  # MC_YAW_P
    yaw_weight: float = 0.4  # MC_YAW_WEIGHT
    roll_rate_max: float = 220.0 * _DEG  # MC_ROLLRATE_MAX
    pitch_rate_max: float = 220.0 * _DEG  # MC_PITCHRATE_MAX
    yaw_rate_max: float = 200.0 * _DEG  # MC_YAWRATE_MAX
    rate_p: Vec3 = (0.15, 0.15, 0.2)  # MC_ROLLRATE_P, MC_PITCHRATE_P, MC_YAWRATE_P
    rate_i: Vec3 = (0.2, 0.2, 0.1)  # MC_*RATE_I
    rate_d: Vec3 = (0.003, 0.003, 0.0)  # MC_*RATE_D
    rate_int_lim: Vec3 = (0.3, 0.3, 0.3)  # MC_*R_INT_LIM
    rate_accel_scale_rad_s2: float = 100.0  # normalized output 1 -> this angular acceleration


@dataclass(frozen=True, slots=True)
class Px4RateState:
    integral: Vec3 = (0.0, 0.0, 0.0)
    omega_prev: Vec3 | None = None


def px4_attitude_rate_sp(
    q_enu_flu: Quat, q_sp_enu_flu: Quat, yaw_rate_sp_rad_s: float, p: Px4AttitudeParams
) -> Vec3:
    """PX4 AttitudeControl::update: body-rate setpoint (FLU) from attitude and setpoint
    (`attitude_rate_sp_kernel` with the parameters unpacked)."""
    return attitude_rate_sp_kernel(
        q_enu_flu[0], q_enu_flu[1], q_enu_flu[2], q_enu_flu[3],
        q_sp_enu_flu[0], q_sp_enu_flu[1], q_sp_enu_flu[2], q_sp_enu_flu[3],
        yaw_rate_sp_rad_s, p.roll_p, p.pitch_p, p.yaw_p, p.yaw_weight,
        p.roll_rate_max, p.pitch_rate_max, p.yaw_rate_max,
    )  # fmt: skip


@njit
def attitude_rate_sp_kernel(
    qw: float, qx: float, qy: float, qz: float,
    dw: float, dx: float, dy: float, dz: float,
    yaw_rate_sp_rad_s: float, roll_p: float, pitch_p: float, yaw_p: float, yaw_weight: float,
    roll_rate_max: float, pitch_rate_max: float, yaw_rate_max: float,
) -> tuple[float, float, float]:  # fmt: skip
    """PX4 AttitudeControl::update on scalars (compiled, `offboard.jit`): attitude q and setpoint
    qd (ENU/FLU quaternions), the yaw-rate feed-forward and MC_ROLL_P, MC_PITCH_P, MC_YAW_P,
    MC_YAW_WEIGHT and the rate limits -> the FLU body-rate setpoint.

    The SITL's px4-sih inner loop runs it at 400 Hz: the quaternion rotations and products
    (`quat_rotate` of e3, `quat_multiply`, `quat_conjugate`) are written out in their own
    operation order."""
    # e_z = R(q) e3 and e_z_d = R(qd) e3: quat_rotate(q, (0, 0, 1)) with t = 2 q_vec x e3
    tx, ty = 2.0 * qy, -2.0 * qx
    ez0, ez1, ez2 = qw * tx - qz * ty, qw * ty + qz * tx, 1.0 + (qx * ty - qy * tx)
    tx, ty = 2.0 * dy, -2.0 * dx
    ed0, ed1, ed2 = dw * tx - dz * ty, dw * ty + dz * tx, 1.0 + (dx * ty - dy * tx)
    # shortest rotation from e_z to e_z_d (world frame)
    cx = ez1 * ed2 - ez2 * ed1
    cy = ez2 * ed0 - ez0 * ed2
    cz = ez0 * ed1 - ez1 * ed0
    w = ez0 * ed0 + ez1 * ed1 + ez2 * ed2 + 1.0
    if w < 1e-6:
        rw, rx, ry, rz = dw, dx, dy, dz
    else:
        n = math.sqrt(w * w + cx * cx + cy * cy + cz * cz)
        aw, ax, ay, az = w / n, cx / n, cy / n, cz / n  # qd_red = (w, c) / n * q
        rw = aw * qw - ax * qx - ay * qy - az * qz
        rx = aw * qx + ax * qw + ay * qz - az * qy
        ry = aw * qy - ax * qz + ay * qw + az * qx
        rz = aw * qz + ax * qy - ay * qx + az * qw
    # q_mix = conj(qd_red) * qd
    mw = rw * dw + rx * dx + ry * dy + rz * dz
    mz = rw * dz - rx * dy + ry * dx - rz * dw
    if mw < 0.0:
        mw, mz = -mw, -mz
    mw = -1.0 if mw < -1.0 else (1.0 if mw > 1.0 else mw)
    mz = -1.0 if mz < -1.0 else (1.0 if mz > 1.0 else mz)
    yw = yaw_weight
    yw = 0.0 if yw < 0.0 else (1.0 if yw > 1.0 else yw)
    # qd = qd_red * (cos(yw acos mw), 0, 0, sin(yw asin mz)); qe = conj(q) * qd
    bw, bz = math.cos(yw * math.acos(mw)), math.sin(yw * math.asin(mz))
    sw = rw * bw - rz * bz
    sx = rx * bw + ry * bz
    sy = ry * bw - rx * bz
    sz = rw * bz + rz * bw
    ew = qw * sw + qx * sx + qy * sy + qz * sz
    ex = qw * sx - qx * sw - qy * sz + qz * sy
    ey = qw * sy + qx * sz - qy * sw - qz * sx
    ez = qw * sz - qx * sy + qy * sx - qz * sw
    sgn = 2.0 if ew >= 0.0 else -2.0
    out_x = sgn * ex * roll_p
    out_y = sgn * ey * pitch_p
    # PX4 setProportionalGain: the yaw gain is divided by the yaw weight, which compensates the
    # weight's rescaling of the yaw error (so MC_YAW_P is the small-error yaw gain)
    out_z = sgn * ez * (yaw_p / yw if yw > 1e-4 else yaw_p)
    if yaw_rate_sp_rad_s != 0.0:
        # zb = quat_rotate(quat_conjugate(q), e3), written out in quat_rotate's order
        cwx, cwy, cwz = -qx, -qy, -qz
        t0 = 2.0 * (cwy * 1.0 - cwz * 0.0)
        t1 = 2.0 * (cwz * 0.0 - cwx * 1.0)
        t2 = 2.0 * (cwx * 0.0 - cwy * 0.0)
        zb0 = 0.0 + qw * t0 + (cwy * t2 - cwz * t1)
        zb1 = 0.0 + qw * t1 + (cwz * t0 - cwx * t2)
        zb2 = 1.0 + qw * t2 + (cwx * t1 - cwy * t0)
        out_x += zb0 * yaw_rate_sp_rad_s
        out_y += zb1 * yaw_rate_sp_rad_s
        out_z += zb2 * yaw_rate_sp_rad_s
    return (
        -roll_rate_max if out_x < -roll_rate_max else (roll_rate_max if out_x > roll_rate_max else out_x),
        -pitch_rate_max if out_y < -pitch_rate_max else (pitch_rate_max if out_y > pitch_rate_max else out_y),
        -yaw_rate_max if out_z < -yaw_rate_max else (yaw_rate_max if out_z > yaw_rate_max else out_z),
    )


def px4_rate_control(
    omega_flu_rad_s: Vec3,
    rate_sp_flu_rad_s: Vec3,
    inertia_kg_m2: Vec3,
    torque_max_nm: Vec3,
    p: Px4AttitudeParams,
    s: Px4RateState,
    dt_s: float,
) -> tuple[Vec3, Px4RateState]:
    """PX4 RateControl::update -> body torque (FLU, N m, clipped to the box), new state."""
    out = [0.0, 0.0, 0.0]
    integ = list(s.integral)
    for i in range(3):
        e = rate_sp_flu_rad_s[i] - omega_flu_rad_s[i]
        d = 0.0 if (s.omega_prev is None or dt_s <= 0.0) else (omega_flu_rad_s[i] - s.omega_prev[i]) / dt_s
        u = p.rate_p[i] * e + integ[i] - p.rate_d[i] * d
        tau = inertia_kg_m2[i] * p.rate_accel_scale_rad_s2 * u
        tmax = torque_max_nm[i]
        sat = tau > tmax or tau < -tmax
        out[i] = _clip(tau, -tmax, tmax)
        if not (sat and (e > 0.0) == (tau > 0.0)):
            i_factor = e / (400.0 * _DEG)
            i_factor = max(0.0, 1.0 - i_factor * i_factor)
            integ[i] = _clip(
                integ[i] + i_factor * p.rate_i[i] * e * dt_s, -p.rate_int_lim[i], p.rate_int_lim[i]
            )
    return (out[0], out[1], out[2]), Px4RateState(
        (integ[0], integ[1], integ[2]),
        (float(omega_flu_rad_s[0]), float(omega_flu_rad_s[1]), float(omega_flu_rad_s[2])),
    )
