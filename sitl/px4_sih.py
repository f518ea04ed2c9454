"""PX4's multicopter inner loop as it flies PX4's SIH quad-X, in plain floats (hot path).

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

from offboard.control.baselines.px4 import Px4AttitudeParams
from offboard.frames import Vec3

_DEG = math.pi / 180.0
_K_RP = 1.0 / math.sqrt(2.0)  # PX4-normalised quad-X roll/pitch mix entry
#: rotor sign tables, body FLU (PX4 numbering: 0 front-right, 1 rear-left, 2 front-left, 3 rear-right)
ROLL_SIGNS = (-1.0, 1.0, 1.0, -1.0)
PITCH_SIGNS_FLU = (-1.0, 1.0, -1.0, 1.0)  # FRD (+1, -1, +1, -1)
YAW_SIGNS_FLU = (-1.0, -1.0, 1.0, 1.0)  # FRD (+1, +1, -1, -1)
MINIMUM_YAW_MARGIN = 0.15
_SAT_EPS = 1e-6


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


def _gain(d, a, hi: float = 1.0) -> float:
    """PX4 computeDesaturationGain for actuator limits [0, hi] (`a` is modified by callers)."""
    k_min = k_max = 0.0
    for i in range(4):
        di = d[i]
        if -0.2 < di < 0.2:
            continue
        ai = a[i]
        if ai < 0.0:
            k = -ai / di
            if k < k_min:
                k_min = k
            if k > k_max:
                k_max = k
        if ai > hi:
            k = (hi - ai) / di
            if k < k_min:
                k_min = k
            if k > k_max:
                k_max = k
    return k_min + k_max


def _desaturate(a: list, d, increase_only: bool = False, hi: float = 1.0) -> None:
    g = _gain(d, a, hi)
    if increase_only and g < 0.0:
        return
    for i in range(4):
        a[i] += g * d[i]
    g = 0.5 * _gain(d, a, hi)
    for i in range(4):
        a[i] += g * d[i]


_THRUST_Z = (-1.0, -1.0, -1.0, -1.0)  # PX4's mix column for thrust_body z (= -thrust)
_ROLL_MIX = tuple(_K_RP * s for s in ROLL_SIGNS)
_PITCH_MIX = tuple(_K_RP * s for s in PITCH_SIGNS_FLU)


def allocate_quad_x(thrust: float, roll: float, pitch: float, yaw: float) -> list[float]:
    """Normalized thrust (0..1) and FLU normalized torques -> rotor commands in [0, 1]
    (PX4 sequential desaturation, MC_AIRMODE 0)."""
    a = [thrust + _ROLL_MIX[i] * roll + _PITCH_MIX[i] * pitch for i in range(4)]
    _desaturate(a, _THRUST_Z, True)  # only reduce thrust
    _desaturate(a, _ROLL_MIX)
    _desaturate(a, _PITCH_MIX)
    for i in range(4):
        a[i] += YAW_SIGNS_FLU[i] * yaw
    _desaturate(a, YAW_SIGNS_FLU, hi=1.0 + MINIMUM_YAW_MARGIN)
    _desaturate(a, _THRUST_Z, True)
    return [0.0 if x < 0.0 else (1.0 if x > 1.0 else x) for x in a]


def allocated_torque(u) -> Vec3:
    """The normalized FLU torque the rotor commands `u` achieve (PX4's allocated control)."""
    r = (ROLL_SIGNS[0] * u[0] + ROLL_SIGNS[1] * u[1] + ROLL_SIGNS[2] * u[2] + ROLL_SIGNS[3] * u[3]) / (
        4.0 * _K_RP
    )
    p = (
        PITCH_SIGNS_FLU[0] * u[0]
        + PITCH_SIGNS_FLU[1] * u[1]
        + PITCH_SIGNS_FLU[2] * u[2]
        + PITCH_SIGNS_FLU[3] * u[3]
    ) / (4.0 * _K_RP)
    y = (
        YAW_SIGNS_FLU[0] * u[0] + YAW_SIGNS_FLU[1] * u[1] + YAW_SIGNS_FLU[2] * u[2] + YAW_SIGNS_FLU[3] * u[3]
    ) / 4.0
    return (r, p, y)


def rotor_wrench(u, t_max_n: float, arm_m: float, q_max_nm: float) -> tuple[float, float, float, float]:
    """SIH: rotor commands -> (collective thrust N, torque FLU N m)."""
    u0, u1, u2, u3 = u
    lt = arm_m * t_max_n
    return (
        t_max_n * (u0 + u1 + u2 + u3),
        lt * (-u0 + u1 + u2 - u3),
        -lt * (u0 - u1 + u2 - u3),
        -q_max_nm * (u0 + u1 - u2 - u3),
    )


class Px4RateLoop:
    """PX4's gyro filtering, RateControl and yaw-torque filter, stateful, plain floats."""

    def __init__(self, att: Px4AttitudeParams, inner: Px4InnerParams, dt_s: float) -> None:
        self.att = att
        self.inner = inner
        self.dt_s = dt_s
        fs = 1.0 / dt_s
        self._g = _biquad_coeffs(fs, inner.gyro_cutoff_hz)
        self._dg = _biquad_coeffs(fs, inner.dgyro_cutoff_hz)
        tau = 1.0 / (2.0 * math.pi * inner.yaw_torque_cutoff_hz)
        self._yaw_alpha = dt_s / (tau + dt_s)
        k = inner.rate_k
        self._kp = tuple(k[i] * att.rate_p[i] for i in range(3))
        self._ki = tuple(k[i] * att.rate_i[i] for i in range(3))
        self._kd = tuple(k[i] * att.rate_d[i] for i in range(3))
        self._kff = tuple(k[i] * inner.rate_ff[i] for i in range(3))
        self._lim = att.rate_int_lim
        self.reset()

    def reset(self, omega: Vec3 | None = None) -> None:
        self.integral = [0.0, 0.0, 0.0]
        self.sat_pos = [False, False, False]
        self.sat_neg = [False, False, False]
        self._yaw_out = 0.0
        self._gd = None  # filter delay elements, set on first sample
        self.omega_filt: Vec3 = (0.0, 0.0, 0.0) if omega is None else tuple(omega)
        self._prev_raw = None

    def _init_filters(self, om) -> None:
        _b0, _b1, _b2, a1, a2 = self._g
        # steady-state delay element for input x: d = x / (1 + a1 + a2)
        self._gd = [[om[i] / (1.0 + a1 + a2)] * 2 for i in range(3)]
        self._dgd = [[0.0, 0.0] for _ in range(3)]
        self._prev_raw = tuple(om)

    def filter_gyro(self, om: Vec3) -> tuple[Vec3, Vec3]:
        """(filtered rates, filtered angular acceleration) from a raw gyro sample."""
        if self._gd is None:
            self._init_filters(om)
        b0, b1, b2, a1, a2 = self._g
        c0, c1, c2, e1, e2 = self._dg
        inv_dt = 1.0 / self.dt_s
        w = [0.0, 0.0, 0.0]
        acc = [0.0, 0.0, 0.0]
        prev = self._prev_raw
        for i in range(3):
            d = self._gd[i]
            x0 = om[i] - d[0] * a1 - d[1] * a2
            w[i] = x0 * b0 + d[0] * b1 + d[1] * b2
            d[1] = d[0]
            d[0] = x0
            dd = self._dgd[i]
            y0 = (om[i] - prev[i]) * inv_dt - dd[0] * e1 - dd[1] * e2
            acc[i] = y0 * c0 + dd[0] * c1 + dd[1] * c2
            dd[1] = dd[0]
            dd[0] = y0
        self._prev_raw = (om[0], om[1], om[2])
        self.omega_filt = (w[0], w[1], w[2])
        return self.omega_filt, (acc[0], acc[1], acc[2])

    def update(self, rate: Vec3, accel: Vec3, rate_sp: Vec3, landed: bool) -> Vec3:
        """RateControl::update + the yaw torque filter -> normalized FLU torque."""
        kp, ki, kd, kff, lim = self._kp, self._ki, self._kd, self._kff, self._lim
        dt = self.dt_s
        integ = self.integral
        out = [0.0, 0.0, 0.0]
        for i in range(3):
            e = rate_sp[i] - rate[i]
            out[i] = kp[i] * e + integ[i] - kd[i] * accel[i] + kff[i] * rate_sp[i]
            if not landed:
                if self.sat_pos[i] and e > 0.0:
                    e = 0.0
                if self.sat_neg[i] and e < 0.0:
                    e = 0.0
                f = e / (400.0 * _DEG)
                f = 1.0 - f * f
                if f < 0.0:
                    f = 0.0
                v = integ[i] + f * ki[i] * e * dt
                integ[i] = -lim[i] if v < -lim[i] else (lim[i] if v > lim[i] else v)
        self._yaw_out += self._yaw_alpha * (out[2] - self._yaw_out)
        return (out[0], out[1], self._yaw_out)

    def report_allocation(self, requested: Vec3, achieved: Vec3) -> None:
        """Allocator feedback: which axes could not get the torque asked for (and which sign)."""
        for i in range(3):
            un = requested[i] - achieved[i]
            self.sat_pos[i] = un > _SAT_EPS
            self.sat_neg[i] = un < -_SAT_EPS
