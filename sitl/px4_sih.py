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


_THRUST_Z = (-1.0, -1.0, -1.0, -1.0)  # PX4's mix column for thrust_body z (= -thrust)
_ROLL_MIX = tuple(_K_RP * s for s in ROLL_SIGNS)
_PITCH_MIX = tuple(_K_RP * s for s in PITCH_SIGNS_FLU)
_YAW_HI = 1.0 + MINIMUM_YAW_MARGIN


def _gain(d, a0: float, a1: float, a2: float, a3: float, hi: float) -> float:
    """PX4 computeDesaturationGain for actuator limits [0, hi]. PX4 skips entries with
    |d_i| < 0.2; every column here has |d_i| >= 1/sqrt(2), so none is skipped. Unrolled over
    the four rotors (the allocator runs at 400 Hz; see `allocate_quad_x` for the measured cost)."""
    k_min = k_max = 0.0
    if a0 < 0.0 or a0 > hi:
        k = (-a0 if a0 < 0.0 else hi - a0) / d[0]
        if k < k_min:
            k_min = k
        if k > k_max:
            k_max = k
    if a1 < 0.0 or a1 > hi:
        k = (-a1 if a1 < 0.0 else hi - a1) / d[1]
        if k < k_min:
            k_min = k
        if k > k_max:
            k_max = k
    if a2 < 0.0 or a2 > hi:
        k = (-a2 if a2 < 0.0 else hi - a2) / d[2]
        if k < k_min:
            k_min = k
        if k > k_max:
            k_max = k
    if a3 < 0.0 or a3 > hi:
        k = (-a3 if a3 < 0.0 else hi - a3) / d[3]
        if k < k_min:
            k_min = k
        if k > k_max:
            k_max = k
    return k_min + k_max


def _desaturate(
    a0: float, a1: float, a2: float, a3: float, d, increase_only: bool = False, hi: float = 1.0
) -> tuple[float, float, float, float]:
    """PX4 desaturateWithGain twice (the second pass with half the gain) along column `d`;
    `increase_only`: a negative gain is not applied (thrust is only ever reduced)."""
    g = _gain(d, a0, a1, a2, a3, hi)
    if g == 0.0 or (increase_only and g < 0.0):  # within limits: PX4 adds 0 * d
        return a0, a1, a2, a3
    a0 += g * d[0]
    a1 += g * d[1]
    a2 += g * d[2]
    a3 += g * d[3]
    g = 0.5 * _gain(d, a0, a1, a2, a3, hi)
    return a0 + g * d[0], a1 + g * d[1], a2 + g * d[2], a3 + g * d[3]


def allocate_quad_x(thrust: float, roll: float, pitch: float, yaw: float) -> list[float]:
    """Normalized thrust (0..1) and FLU normalized torques -> rotor commands in [0, 1]
    (PX4 sequential desaturation, MC_AIRMODE 0).

    Hot path (4 calls per 10 ms period): the mix is unrolled, and a command already within its
    limits skips the desaturation passes, whose gain is then exactly 0 (measured against the
    loops over lists: 11.0 us -> 0.8 us per call in hover, 11.1 us -> 3.0 us saturated)."""
    rm, pm = _ROLL_MIX, _PITCH_MIX
    a0 = thrust + rm[0] * roll + pm[0] * pitch
    a1 = thrust + rm[1] * roll + pm[1] * pitch
    a2 = thrust + rm[2] * roll + pm[2] * pitch
    a3 = thrust + rm[3] * roll + pm[3] * pitch
    if not (0.0 <= a0 <= 1.0 and 0.0 <= a1 <= 1.0 and 0.0 <= a2 <= 1.0 and 0.0 <= a3 <= 1.0):
        a0, a1, a2, a3 = _desaturate(a0, a1, a2, a3, _THRUST_Z, True)  # only reduce thrust
        a0, a1, a2, a3 = _desaturate(a0, a1, a2, a3, rm)
        a0, a1, a2, a3 = _desaturate(a0, a1, a2, a3, pm)
    ys = YAW_SIGNS_FLU
    a0 += ys[0] * yaw
    a1 += ys[1] * yaw
    a2 += ys[2] * yaw
    a3 += ys[3] * yaw
    if not (0.0 <= a0 <= 1.0 and 0.0 <= a1 <= 1.0 and 0.0 <= a2 <= 1.0 and 0.0 <= a3 <= 1.0):
        a0, a1, a2, a3 = _desaturate(a0, a1, a2, a3, ys, hi=_YAW_HI)
        a0, a1, a2, a3 = _desaturate(a0, a1, a2, a3, _THRUST_Z, True)
    return [
        0.0 if a0 < 0.0 else (1.0 if a0 > 1.0 else a0),
        0.0 if a1 < 0.0 else (1.0 if a1 > 1.0 else a1),
        0.0 if a2 < 0.0 else (1.0 if a2 > 1.0 else a2),
        0.0 if a3 < 0.0 else (1.0 if a3 > 1.0 else a3),
    ]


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
        self._inv_dt = 1.0 / dt_s
        self.reset()

    def reset(self, omega: Vec3 | None = None) -> None:
        self.integral = [0.0, 0.0, 0.0]
        self.sat_pos = [False, False, False]
        self.sat_neg = [False, False, False]
        self._yaw_out = 0.0
        self._gd: list[float] | None = None  # filter delay elements, set on first sample
        self._dgd = [0.0] * 6
        self.omega_filt: Vec3 = (0.0, 0.0, 0.0) if omega is None else (omega[0], omega[1], omega[2])
        self._prev_raw: Vec3 = (0.0, 0.0, 0.0)

    def _init_filters(self, om: Vec3) -> None:
        _b0, _b1, _b2, a1, a2 = self._g
        # steady-state delay element for input x: d = x / (1 + a1 + a2)
        self._gd = [om[i // 2] / (1.0 + a1 + a2) for i in range(6)]  # (d0, d1) per axis
        self._dgd = [0.0] * 6
        self._prev_raw = (om[0], om[1], om[2])

    def filter_gyro(self, om: Vec3) -> tuple[Vec3, Vec3]:
        """(filtered rates, filtered angular acceleration) from a raw gyro sample.

        Hot path (400 Hz): the three axes are unrolled over flat lists of delay elements
        (measured: 1.9 us -> 1.4 us per call against the loop over per-axis lists)."""
        gd = self._gd
        if gd is None:
            self._init_filters(om)
            gd = self._gd
            assert gd is not None
        b0, b1, b2, a1, a2 = self._g
        c0, c1, c2, e1, e2 = self._dg
        inv_dt = self._inv_dt
        dd = self._dgd
        o0, o1, o2 = om
        p0, p1, p2 = self._prev_raw
        # gyro: 2-pole Butterworth (PX4 LowPassFilter2p, direct form II)
        x0 = o0 - gd[0] * a1 - gd[1] * a2
        x1 = o1 - gd[2] * a1 - gd[3] * a2
        x2 = o2 - gd[4] * a1 - gd[5] * a2
        w = (
            x0 * b0 + gd[0] * b1 + gd[1] * b2,
            x1 * b0 + gd[2] * b1 + gd[3] * b2,
            x2 * b0 + gd[4] * b1 + gd[5] * b2,
        )
        gd[1], gd[0], gd[3], gd[2], gd[5], gd[4] = gd[0], x0, gd[2], x1, gd[4], x2
        # D term: the raw gyro differentiated, then the same filter at IMU_DGYRO_CUTOFF
        y0 = (o0 - p0) * inv_dt - dd[0] * e1 - dd[1] * e2
        y1 = (o1 - p1) * inv_dt - dd[2] * e1 - dd[3] * e2
        y2 = (o2 - p2) * inv_dt - dd[4] * e1 - dd[5] * e2
        acc = (
            y0 * c0 + dd[0] * c1 + dd[1] * c2,
            y1 * c0 + dd[2] * c1 + dd[3] * c2,
            y2 * c0 + dd[4] * c1 + dd[5] * c2,
        )
        dd[1], dd[0], dd[3], dd[2], dd[5], dd[4] = dd[0], y0, dd[2], y1, dd[4], y2
        self._prev_raw = (o0, o1, o2)
        self.omega_filt = w
        return w, acc

    def update(self, rate: Vec3, accel: Vec3, rate_sp: Vec3, landed: bool) -> Vec3:
        """RateControl::update + the yaw torque filter -> normalized FLU torque."""
        kp, ki, kd, kff, lim = self._kp, self._ki, self._kd, self._kff, self._lim
        dt = self.dt_s
        integ = self.integral
        sat_pos, sat_neg = self.sat_pos, self.sat_neg
        out = [0.0, 0.0, 0.0]
        for i in range(3):
            e = rate_sp[i] - rate[i]
            out[i] = kp[i] * e + integ[i] - kd[i] * accel[i] + kff[i] * rate_sp[i]
            if not landed:
                if sat_pos[i] and e > 0.0:
                    e = 0.0
                if sat_neg[i] and e < 0.0:
                    e = 0.0
                f = e / _I_FACTOR_RATE
                f = 1.0 - f * f
                if f < 0.0:
                    f = 0.0
                v = integ[i] + f * ki[i] * e * dt
                li = lim[i]
                integ[i] = -li if v < -li else (li if v > li else v)
        self._yaw_out += self._yaw_alpha * (out[2] - self._yaw_out)
        return (out[0], out[1], self._yaw_out)

    def report_allocation(self, requested: Vec3, achieved: Vec3) -> None:
        """Allocator feedback: which axes could not get the torque asked for (and which sign)."""
        for i in range(3):
            un = requested[i] - achieved[i]
            self.sat_pos[i] = un > _SAT_EPS
            self.sat_neg[i] = un < -_SAT_EPS
