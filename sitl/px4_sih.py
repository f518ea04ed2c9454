"""PX4's multicopter inner loop as it flies PX4's SIH quad-X, compiled (`offboard.jit`; hot path).

What PX4 (main, `src/modules/...`) does between an attitude setpoint and the four rotors, written
from its source and parameter defaults, body FLU here (PX4 works in FRD: pitch and yaw flip sign;
the loops are symmetric, so only the rotor sign tables change):

* gyro: `vehicle_angular_velocity` low-passes the gyro (IMU_GYRO_CUTOFF 40 Hz, 2-pole Butterworth)
  and differentiates it for the D term, low-passed at IMU_DGYRO_CUTOFF 20 Hz;
* attitude: `offboard.control.baselines.px4.px4_attitude_rate_sp` (AttitudeControl, MC_*_P (roll and
  pitch 4.0 from `Px4InnerParams`),
  MC_YAW_WEIGHT with PX4's yaw-gain compensation, rate limits);
* rate: RateControl (MC_*RATE_P/I/D/FF, i_factor, MC_*R_INT_LIM, the integrator frozen towards a
  saturation the allocator reports, and while landed); the yaw torque is then low-passed by an
  alpha filter at MC_YAW_TQ_CUTOFF 2 Hz. Output: normalized torque (1 = full authority);
* allocation: ControlAllocationSequentialDesaturation with MC_AIRMODE 0 on the pseudo-inverse of
  the quad-X effectiveness (airframe 10040: rotors at (+-1, +-1), KM +-0.05), normalised as PX4
  does: roll/pitch mix entries +-1/sqrt(2), yaw +-1, thrust 1; thrust only reduced to desaturate,
  then roll, pitch, yaw (with the 15 % yaw margin); outputs clipped to [0, 1];
* SIH rotors (`sih.cpp`): first-order lag u += dt / SIH_T_TAU (u_sp - u) per rotor; thrust
  SIH_T_MAX sum u, roll L T_max (-u0 + u1 + u2 - u3), pitch L T_max (u0 - u1 + u2 - u3),
  yaw Q_max (u0 + u1 - u2 - u3) (FRD).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from offboard.control.baselines.px4 import Px4AttitudeParams, attitude_rate_sp_kernel
from offboard.frames import Vec3
from offboard.jit import njit
from sitl.vehicle import VehicleModel

_DEG = math.pi / 180.0
_K_RP = 1.0 / math.sqrt(2.0)  # PX4-normalised quad-X roll/pitch mix entry
#: rotor sign tables, body FLU (PX4 numbering: 0 front-right, 1 rear-left, 2 front-left, 3 rear-right)
ROLL_SIGNS = (-1.0, 1.0, 1.0, -1.0)
PITCH_SIGNS_FLU = (-1.0, 1.0, -1.0, 1.0)  # FRD (+1, -1, +1, -1)
YAW_SIGNS_FLU = (-1.0, -1.0, 1.0, 1.0)  # FRD (+1, +1, -1, -1)
MINIMUM_YAW_MARGIN = 0.15
_SAT_EPS = 1e-6
_I_FACTOR_RATE = 400.0 * _DEG  # RateControl's i_factor: 1 - (e / 400 deg/s)^2


@dataclass(frozen=True, slots=True)
class Px4InnerParams:
    """PX4 parameters of the inner loop with the rotor model, at their defaults in PX4 main
    752ecd3d (the version the record `tests/sitl/data/px4-sih-response.json` was flown on):
    `src/modules/sensors/vehicle_angular_velocity/imu_gyro_parameters.c`,
    `src/modules/mc_att_control/mc_att_control_params.c`, `src/modules/mc_rate_control/...`.

    `roll_p` / `pitch_p` replace `Px4AttitudeParams`' MC_ROLL_P / MC_PITCH_P (6.5 there, an older
    PX4 default; 4.0 in 752ecd3d, and neither rc.mc_defaults nor airframe 10040 sets them) for
    the rotor model only, so the paper plant keeps its numbers."""

    gyro_cutoff_hz: float = 40.0  # IMU_GYRO_CUTOFF
    dgyro_cutoff_hz: float = 20.0  # IMU_DGYRO_CUTOFF
    yaw_torque_cutoff_hz: float = 2.0  # MC_YAW_TQ_CUTOFF
    rate_ff: Vec3 = (0.0, 0.0, 0.0)  # MC_*RATE_FF
    rate_k: Vec3 = (1.0, 1.0, 1.0)  # MC_*RATE_K
    roll_p: float = 4.0  # MC_ROLL_P
    pitch_p: float = 4.0  # MC_PITCH_P


def _biquad_coeffs(fs_hz: float, fc_hz: float) -> tuple[float, float, float, float, float]:
    """PX4 LowPassFilter2p (2-pole Butterworth) coefficients (b0, b1, b2, a1, a2)."""
    ohm = math.tan(math.pi * fc_hz / fs_hz)
    c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
    b0 = ohm * ohm / c
    return (
        b0,
        2.0 * b0,
        b0,
        2.0 * (ohm * ohm - 1.0) / c,
        (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c,
    )


_ROLL_MIX = tuple(_K_RP * s for s in ROLL_SIGNS)
_PITCH_MIX = tuple(_K_RP * s for s in PITCH_SIGNS_FLU)
_YAW_HI = 1.0 + MINIMUM_YAW_MARGIN
# the mix columns as scalars, for the compiled kernels (numba reads module globals as constants)
_R0, _R1, _R2, _R3 = _ROLL_MIX
_P0, _P1, _P2, _P3 = _PITCH_MIX
_Y0, _Y1, _Y2, _Y3 = YAW_SIGNS_FLU
_RS0, _RS1, _RS2, _RS3 = ROLL_SIGNS
_PS0, _PS1, _PS2, _PS3 = PITCH_SIGNS_FLU
_T = -1.0  # PX4's mix column for thrust_body z (= -thrust), every rotor


@njit
def _gain(
    d0: float, d1: float, d2: float, d3: float, a0: float, a1: float, a2: float, a3: float, hi: float
) -> float:
    """PX4 computeDesaturationGain for actuator limits [0, hi]. PX4 skips entries with
    |d_i| < 0.2; every column here has |d_i| >= 1/sqrt(2), so none is skipped."""
    k_min = k_max = 0.0
    if a0 < 0.0 or a0 > hi:
        k = (-a0 if a0 < 0.0 else hi - a0) / d0
        if k < k_min:
            k_min = k
        if k > k_max:
            k_max = k
    if a1 < 0.0 or a1 > hi:
        k = (-a1 if a1 < 0.0 else hi - a1) / d1
        if k < k_min:
            k_min = k
        if k > k_max:
            k_max = k
    if a2 < 0.0 or a2 > hi:
        k = (-a2 if a2 < 0.0 else hi - a2) / d2
        if k < k_min:
            k_min = k
        if k > k_max:
            k_max = k
    if a3 < 0.0 or a3 > hi:
        k = (-a3 if a3 < 0.0 else hi - a3) / d3
        if k < k_min:
            k_min = k
        if k > k_max:
            k_max = k
    return k_min + k_max


@njit
def _desaturate(
    a0: float, a1: float, a2: float, a3: float,
    d0: float, d1: float, d2: float, d3: float,
    increase_only: bool, hi: float,
) -> tuple[float, float, float, float]:  # fmt: skip
    """PX4 desaturateWithGain twice (the second pass with half the gain) along column `d`;
    `increase_only`: a negative gain is not applied (thrust is only ever reduced)."""
    g = _gain(d0, d1, d2, d3, a0, a1, a2, a3, hi)
    if g == 0.0 or (increase_only and g < 0.0):  # within limits: PX4 adds 0 * d
        return a0, a1, a2, a3
    a0 += g * d0
    a1 += g * d1
    a2 += g * d2
    a3 += g * d3
    g = 0.5 * _gain(d0, d1, d2, d3, a0, a1, a2, a3, hi)
    return a0 + g * d0, a1 + g * d1, a2 + g * d2, a3 + g * d3


@njit
def allocate_quad_x(
    thrust: float, roll: float, pitch: float, yaw: float
) -> tuple[float, float, float, float]:
    """Normalized thrust (0..1) and FLU normalized torques -> rotor commands in [0, 1]
    (PX4 sequential desaturation, MC_AIRMODE 0). A command already within its limits skips the
    desaturation passes, whose gain is then exactly 0."""
    a0 = thrust + _R0 * roll + _P0 * pitch
    a1 = thrust + _R1 * roll + _P1 * pitch
    a2 = thrust + _R2 * roll + _P2 * pitch
    a3 = thrust + _R3 * roll + _P3 * pitch
    if not (0.0 <= a0 <= 1.0 and 0.0 <= a1 <= 1.0 and 0.0 <= a2 <= 1.0 and 0.0 <= a3 <= 1.0):
        a0, a1, a2, a3 = _desaturate(a0, a1, a2, a3, _T, _T, _T, _T, True, 1.0)  # only reduce thrust
        a0, a1, a2, a3 = _desaturate(a0, a1, a2, a3, _R0, _R1, _R2, _R3, False, 1.0)
        a0, a1, a2, a3 = _desaturate(a0, a1, a2, a3, _P0, _P1, _P2, _P3, False, 1.0)
    a0 += _Y0 * yaw
    a1 += _Y1 * yaw
    a2 += _Y2 * yaw
    a3 += _Y3 * yaw
    if not (0.0 <= a0 <= 1.0 and 0.0 <= a1 <= 1.0 and 0.0 <= a2 <= 1.0 and 0.0 <= a3 <= 1.0):
        a0, a1, a2, a3 = _desaturate(a0, a1, a2, a3, _Y0, _Y1, _Y2, _Y3, False, _YAW_HI)
        a0, a1, a2, a3 = _desaturate(a0, a1, a2, a3, _T, _T, _T, _T, True, 1.0)
    return (
        0.0 if a0 < 0.0 else (1.0 if a0 > 1.0 else a0),
        0.0 if a1 < 0.0 else (1.0 if a1 > 1.0 else a1),
        0.0 if a2 < 0.0 else (1.0 if a2 > 1.0 else a2),
        0.0 if a3 < 0.0 else (1.0 if a3 > 1.0 else a3),
    )


@njit
def allocated_torque(u0: float, u1: float, u2: float, u3: float) -> tuple[float, float, float]:
    """The normalized FLU torque the rotor commands u achieve (PX4's allocated control)."""
    r = (_RS0 * u0 + _RS1 * u1 + _RS2 * u2 + _RS3 * u3) / (4.0 * _K_RP)
    p = (_PS0 * u0 + _PS1 * u1 + _PS2 * u2 + _PS3 * u3) / (4.0 * _K_RP)
    y = (_Y0 * u0 + _Y1 * u1 + _Y2 * u2 + _Y3 * u3) / 4.0
    return (r, p, y)


@njit
def rotor_wrench(
    u0: float, u1: float, u2: float, u3: float, t_max_n: float, arm_m: float, q_max_nm: float
) -> tuple[float, float, float, float]:
    """SIH: rotor commands -> (collective thrust N, torque FLU N m)."""
    lt = arm_m * t_max_n
    return (
        t_max_n * (u0 + u1 + u2 + u3),
        lt * (-u0 + u1 + u2 - u3),
        -lt * (u0 - u1 + u2 - u3),
        -q_max_nm * (u0 + u1 - u2 - u3),
    )


# --- Px4RateLoop's state and coefficients, flat float64 arrays (the kernels' memory) -----------
#: state: gyro filter delays (d0, d1 per axis), D-term filter delays, previous raw gyro, rate
#: integrators, allocator saturation flags (+ and -, 1.0 = saturated), yaw torque filter output,
#: filters initialised (1.0), filtered rates
S_GD, S_DGD, S_PREV, S_INT, S_SATP, S_SATN, S_YAW, S_INIT, S_FILT = 0, 6, 12, 15, 18, 21, 24, 25, 26
S_N = 29
#: coefficients: gyro biquad (b0, b1, b2, a1, a2), D-term biquad, 1/dt, dt, yaw alpha, P, I, D,
#: FF gains (3 each), integrator limits (3), MC_ROLL_P, MC_PITCH_P, MC_YAW_P, MC_YAW_WEIGHT,
#: rate limits (3)
C_G, C_DG, C_INV_DT, C_DT, C_YAW_A, C_KP, C_KI, C_KD, C_KFF, C_LIM = 0, 5, 10, 11, 12, 13, 16, 19, 22, 25
C_ATT = 28
C_N = 35
#: rotor model, per call (the model may change in flight): T_max, arm L, Q_max, torque per unit
#: normalized torque (3), lag gain k = dt / SIH_T_TAU (1 without lag)
R_TMAX, R_ARM, R_QMAX, R_PER, R_K = 0, 1, 2, 3, 6
R_N = 7


@njit
def filter_gyro_kernel(
    st, c, o0: float, o1: float, o2: float
) -> tuple[float, float, float, float, float, float]:
    """PX4's gyro filtering on one raw sample: (filtered rates, filtered angular acceleration).

    gyro: 2-pole Butterworth (PX4 LowPassFilter2p, direct form II); D term: the raw gyro
    differentiated, then the same filter at IMU_DGYRO_CUTOFF. The first sample sets the filters'
    steady state (delay element d = x / (1 + a1 + a2))."""
    b0, b1, b2, a1, a2 = c[0], c[1], c[2], c[3], c[4]
    if st[S_INIT] == 0.0:
        st[0] = o0 / (1.0 + a1 + a2)
        st[1] = o0 / (1.0 + a1 + a2)
        st[2] = o1 / (1.0 + a1 + a2)
        st[3] = o1 / (1.0 + a1 + a2)
        st[4] = o2 / (1.0 + a1 + a2)
        st[5] = o2 / (1.0 + a1 + a2)
        for i in range(6):
            st[S_DGD + i] = 0.0
        st[S_PREV], st[S_PREV + 1], st[S_PREV + 2] = o0, o1, o2
        st[S_INIT] = 1.0
    c0, c1, c2, e1, e2 = c[5], c[6], c[7], c[8], c[9]
    inv_dt = c[C_INV_DT]
    p0, p1, p2 = st[S_PREV], st[S_PREV + 1], st[S_PREV + 2]
    x0 = o0 - st[0] * a1 - st[1] * a2
    x1 = o1 - st[2] * a1 - st[3] * a2
    x2 = o2 - st[4] * a1 - st[5] * a2
    w0 = x0 * b0 + st[0] * b1 + st[1] * b2
    w1 = x1 * b0 + st[2] * b1 + st[3] * b2
    w2 = x2 * b0 + st[4] * b1 + st[5] * b2
    st[1], st[0], st[3], st[2], st[5], st[4] = st[0], x0, st[2], x1, st[4], x2
    d = S_DGD
    y0 = (o0 - p0) * inv_dt - st[d] * e1 - st[d + 1] * e2
    y1 = (o1 - p1) * inv_dt - st[d + 2] * e1 - st[d + 3] * e2
    y2 = (o2 - p2) * inv_dt - st[d + 4] * e1 - st[d + 5] * e2
    g0 = y0 * c0 + st[d] * c1 + st[d + 1] * c2
    g1 = y1 * c0 + st[d + 2] * c1 + st[d + 3] * c2
    g2 = y2 * c0 + st[d + 4] * c1 + st[d + 5] * c2
    st[d + 1], st[d], st[d + 3], st[d + 2], st[d + 5], st[d + 4] = st[d], y0, st[d + 2], y1, st[d + 4], y2
    st[S_PREV], st[S_PREV + 1], st[S_PREV + 2] = o0, o1, o2
    st[S_FILT], st[S_FILT + 1], st[S_FILT + 2] = w0, w1, w2
    return w0, w1, w2, g0, g1, g2


@njit
def rate_update_kernel(
    st, c, r0: float, r1: float, r2: float, a0: float, a1: float, a2: float,
    s0: float, s1: float, s2: float, landed: bool,
) -> tuple[float, float, float]:  # fmt: skip
    """RateControl::update (filtered rates r, angular acceleration a, rate setpoint s) and the yaw
    torque filter -> normalized FLU torque; the integrators (frozen towards a saturation the
    allocator reported, and while landed) in `st`."""
    dt = c[C_DT]
    out0 = 0.0
    out1 = 0.0
    out2 = 0.0
    for i in range(3):
        sp = s0 if i == 0 else (s1 if i == 1 else s2)
        rate = r0 if i == 0 else (r1 if i == 1 else r2)
        acc = a0 if i == 0 else (a1 if i == 1 else a2)
        e = sp - rate
        integ = st[S_INT + i]
        o = c[C_KP + i] * e + integ - c[C_KD + i] * acc + c[C_KFF + i] * sp
        if i == 0:
            out0 = o
        elif i == 1:
            out1 = o
        else:
            out2 = o
        if not landed:
            if st[S_SATP + i] != 0.0 and e > 0.0:
                e = 0.0
            if st[S_SATN + i] != 0.0 and e < 0.0:
                e = 0.0
            f = e / _I_FACTOR_RATE
            f = 1.0 - f * f
            if f < 0.0:
                f = 0.0
            v = integ + f * c[C_KI + i] * e * dt
            li = c[C_LIM + i]
            st[S_INT + i] = -li if v < -li else (li if v > li else v)
    st[S_YAW] += c[C_YAW_A] * (out2 - st[S_YAW])
    return out0, out1, st[S_YAW]


@njit
def report_allocation_kernel(st, t0: float, t1: float, t2: float, a0: float, a1: float, a2: float) -> None:
    """Allocator feedback: which axes could not get the torque asked for (t), given what the
    rotors achieve (a), and which sign."""
    for i in range(3):
        t = t0 if i == 0 else (t1 if i == 1 else t2)
        a = a0 if i == 0 else (a1 if i == 1 else a2)
        un = t - a
        st[S_SATP + i] = 1.0 if un > _SAT_EPS else 0.0
        st[S_SATN + i] = 1.0 if un < -_SAT_EPS else 0.0


@njit
def rotor_output_kernel(
    st, rc, u, thrust_sp: float, t0: float, t1: float, t2: float, armed: bool, out
) -> None:
    """Normalized torque t (and thrust) -> allocation, allocator feedback, SIH rotor lag
    u += k (u_sp - u) -> out[0:4] (collective thrust N, FLU torque N m), out[4:7] the commanded
    torque N m. Disarmed: the rotors spin down and the rate integrators reset."""
    if not armed:
        u0 = u1 = u2 = u3 = 0.0
        t0 = t1 = t2 = 0.0
        st[S_INT] = st[S_INT + 1] = st[S_INT + 2] = 0.0
    else:
        u0, u1, u2, u3 = allocate_quad_x(thrust_sp, t0, t1, t2)
        g0, g1, g2 = allocated_torque(u0, u1, u2, u3)
        report_allocation_kernel(st, t0, t1, t2, g0, g1, g2)
    out[4] = t0 * rc[R_PER]
    out[5] = t1 * rc[R_PER + 1]
    out[6] = t2 * rc[R_PER + 2]
    k = rc[R_K]
    u[0] += k * (u0 - u[0])
    u[1] += k * (u1 - u[1])
    u[2] += k * (u2 - u[2])
    u[3] += k * (u3 - u[3])
    f, x, y, z = rotor_wrench(u[0], u[1], u[2], u[3], rc[R_TMAX], rc[R_ARM], rc[R_QMAX])
    out[0], out[1], out[2], out[3] = f, x, y, z


@njit
def px4_inner_step_kernel(
    st, c, rc, u, o0: float, o1: float, o2: float,
    qw: float, qx: float, qy: float, qz: float,
    rates_sp: bool, s0: float, s1: float, s2: float,
    dw: float, dx: float, dy: float, dz: float, yaw_rate_sp: float,
    thrust_sp: float, armed: bool, landed: bool, out,
) -> None:  # fmt: skip
    """One 400 Hz step of PX4's inner loop on the rotor model: raw gyro o -> filters ->
    (the body-rate setpoint s if `rates_sp`, else AttitudeControl on attitude q and setpoint d)
    -> RateControl -> allocation -> rotor lag -> `out` (see `rotor_output_kernel`)."""
    w0, w1, w2, g0, g1, g2 = filter_gyro_kernel(st, c, o0, o1, o2)
    t0 = t1 = t2 = 0.0
    if armed:
        if not rates_sp:
            a = C_ATT
            s0, s1, s2 = attitude_rate_sp_kernel(
                qw, qx, qy, qz, dw, dx, dy, dz, yaw_rate_sp,
                c[a], c[a + 1], c[a + 2], c[a + 3], c[a + 4], c[a + 5], c[a + 6],
            )  # fmt: skip
        t0, t1, t2 = rate_update_kernel(st, c, w0, w1, w2, g0, g1, g2, s0, s1, s2, landed)
    rotor_output_kernel(st, rc, u, thrust_sp, t0, t1, t2, armed, out)


def rotor_coefficients(model: VehicleModel, dt_s: float) -> np.ndarray:
    """The rotor model's per-call numbers (`R_*`) for `px4_inner_step_kernel`."""
    per = model.rotor_torque_per_unit_nm
    tau = model.motor_tau_s
    rc = np.zeros(R_N)
    rc[R_TMAX], rc[R_ARM], rc[R_QMAX] = (
        model.rotor_thrust_max_n,
        model.arm_length_m,
        model.rotor_yaw_torque_max_nm,
    )
    rc[R_PER : R_PER + 3] = per
    rc[R_K] = dt_s / tau if tau > dt_s else 1.0  # SIH: u += dt / SIH_T_TAU (u_sp - u)
    return rc


class Px4RateLoop:
    """PX4's gyro filtering, RateControl and yaw-torque filter: the coefficients and the state
    of the compiled kernels above, with per-sample methods for tests and the predictive branch."""

    def __init__(self, att: Px4AttitudeParams, inner: Px4InnerParams, dt_s: float) -> None:
        self.att = att
        self.inner = inner
        self.dt_s = dt_s
        fs = 1.0 / dt_s
        c = np.zeros(C_N)
        c[C_G : C_G + 5] = _biquad_coeffs(fs, inner.gyro_cutoff_hz)
        c[C_DG : C_DG + 5] = _biquad_coeffs(fs, inner.dgyro_cutoff_hz)
        tau = 1.0 / (2.0 * math.pi * inner.yaw_torque_cutoff_hz)
        c[C_YAW_A] = dt_s / (tau + dt_s)
        k = inner.rate_k
        for i in range(3):
            c[C_KP + i] = k[i] * att.rate_p[i]
            c[C_KI + i] = k[i] * att.rate_i[i]
            c[C_KD + i] = k[i] * att.rate_d[i]
            c[C_KFF + i] = k[i] * inner.rate_ff[i]
            c[C_LIM + i] = att.rate_int_lim[i]
        c[C_INV_DT] = 1.0 / dt_s
        c[C_DT] = dt_s
        c[C_ATT : C_ATT + 7] = (
            att.roll_p, att.pitch_p, att.yaw_p, att.yaw_weight,
            att.roll_rate_max, att.pitch_rate_max, att.yaw_rate_max,
        )  # fmt: skip
        self.c = c
        self.st = np.zeros(S_N)
        self.reset()

    def reset(self, omega: Vec3 | None = None) -> None:
        """Integrators, flags and filters cleared; the filters start at the next sample."""
        self.st[:] = 0.0
        if omega is not None:
            self.st[S_FILT : S_FILT + 3] = omega

    @property
    def integral(self) -> Vec3:
        st = self.st
        return (float(st[S_INT]), float(st[S_INT + 1]), float(st[S_INT + 2]))

    @property
    def omega_filt(self) -> Vec3:
        st = self.st
        return (float(st[S_FILT]), float(st[S_FILT + 1]), float(st[S_FILT + 2]))

    @property
    def saturated(self) -> tuple[tuple[bool, bool, bool], tuple[bool, bool, bool]]:
        """(positive, negative) saturation per axis, as the allocator last reported it."""
        st = self.st
        return (
            (bool(st[S_SATP]), bool(st[S_SATP + 1]), bool(st[S_SATP + 2])),
            (bool(st[S_SATN]), bool(st[S_SATN + 1]), bool(st[S_SATN + 2])),
        )

    def filter_gyro(self, om: Vec3) -> tuple[Vec3, Vec3]:
        """(filtered rates, filtered angular acceleration) from a raw gyro sample."""
        w0, w1, w2, a0, a1, a2 = filter_gyro_kernel(self.st, self.c, om[0], om[1], om[2])
        return (w0, w1, w2), (a0, a1, a2)

    def update(self, rate: Vec3, accel: Vec3, rate_sp: Vec3, landed: bool) -> Vec3:
        """RateControl::update + the yaw torque filter -> normalized FLU torque."""
        return rate_update_kernel(
            self.st, self.c, rate[0], rate[1], rate[2], accel[0], accel[1], accel[2],
            rate_sp[0], rate_sp[1], rate_sp[2], landed,
        )  # fmt: skip

    def report_allocation(self, requested: Vec3, achieved: Vec3) -> None:
        """Allocator feedback: which axes could not get the torque asked for (and which sign)."""
        report_allocation_kernel(
            self.st, requested[0], requested[1], requested[2], achieved[0], achieved[1], achieved[2]
        )
