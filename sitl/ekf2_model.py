"""EKF2 on the wire, as PX4 SITL with SIH gives it: the estimate's errors from a linear model of
EKF2 fusing SIH's noisy sensors, not white noise on the truth.

Measured on the real PX4 (PX4 main 752ecd3d, SIH, ground truth on MAVLink; docs: README
"Calibration against the real PX4"): EKF2's LOCAL_POSITION_NED is decimetres from the truth in
hover and in flight alike (position 0.05-0.2 m, velocity 0.1-0.3 m/s, per axis, mostly below
0.3 Hz), its velocity drifts from its own position's derivative by 0.1-0.3 m/s, and its tilt
error (1.0 deg roll, 0.5 deg pitch) explains its velocity error (correlation 0.9 with the
leaky integral of g times the tilt error). That is a GPS-aided INS driven by noisy inertial
sensors, and this module is one, with PX4's own numbers:

* sensors (SIH, sih.cpp; sensor_gps_sim; sensor_baro_sim): accelerometer white noise 0.5 / 1.7 /
  1.4 m/s^2 per body axis and 250 Hz sample armed (0.1 disarmed), gyro 0.14 / 0.07 / 0.03 rad/s
  (0.01 disarmed); GPS at 8 Hz with 0.2 m horizontal and 0.5 m vertical position noise and
  0.06 / 0.077 / 0.158 m/s velocity noise (N/E/D), reporting eph 0.9 m, epv 1.78 m and speed
  accuracy 0.4 m/s; barometer at 20 Hz with ~1 Pa (0.085 m) noise;
* EKF2's gains, from its default noise settings as its fusion uses them (EKF2_ACC_NOISE 0.35,
  EKF2_GYR_NOISE 0.015; GPS position noise max(eph, EKF2_GPS_P_NOISE 0.5) = 0.9 m, velocity
  max(s_acc, EKF2_GPS_V_NOISE 0.3) = 0.4 m/s, height max(epv, 1.5 EKF2_GPS_P_NOISE) = 1.78 m;
  EKF2_BARO_NOISE 3.5 m): the steady-state Kalman gains of the error model below at EKF2's
  100 Hz prediction rate, computed once per parameter set;
* EKF2's output predictor (what LOCAL_POSITION_NED carries): the inertial solution corrected
  towards the filter's states with EKF2_TAU_VEL = EKF2_TAU_POS = 0.25 s. Its position and
  velocity corrections are separate, which is why the wire's velocity is not its position's
  derivative.

The error model (small angles, ENU): per horizontal axis the position, velocity and tilt errors
(dv_E/dt = g th_N, dv_N/dt = -g th_E: a tilt error rotates the specific force), the tilt a
random walk of the gyro noise; vertically position and velocity driven by the accelerometer.
The inertial noise is rotated from the body with the true attitude. Each GPS and barometer
sample corrects the errors with the gains and its own measurement noise. The wire's state is the
truth plus the output predictor's errors; the attitude carries the tilt error.

Per inner step: six normal draws (from one seeded numpy generator, in blocks) and ~60 flops, in
one compiled call (`ekf2_push_kernel`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from offboard.errors import ConfigError
from offboard.frames import quat_multiply, quat_normalize, quat_to_euler_zyx
from offboard.jit import njit, warmer
from sitl.dynamics.base import PlantState

G_M_S2 = 9.80665


@dataclass(frozen=True, slots=True)
class Ekf2Params:
    """The sensors' true noise and EKF2's assumed noise (see the module docstring)."""

    acc_noise_armed: tuple[float, float, float] = (0.5, 1.7, 1.4)  # m/s^2 per 250 Hz sample, FLU
    acc_noise_disarmed: tuple[float, float, float] = (0.1, 0.1, 0.1)
    gyro_noise_armed: tuple[float, float, float] = (0.14, 0.07, 0.03)  # rad/s per 250 Hz sample
    gyro_noise_disarmed: tuple[float, float, float] = (0.01, 0.01, 0.01)
    imu_rate_hz: float = 250.0
    gps_period_s: float = 0.125
    gps_pos_noise_m: float = 0.2
    gps_alt_noise_m: float = 0.5
    gps_vel_noise_m_s: tuple[float, float, float] = (0.06, 0.077, 0.158)  # N, E, D
    baro_period_s: float = 0.05
    baro_noise_m: float = 0.085
    # EKF2's assumptions
    ekf_dt_s: float = 0.01
    ekf_acc_noise: float = 0.35
    ekf_gyr_noise: float = 0.015
    ekf_gps_pos_noise_m: float = 0.9
    ekf_gps_vel_noise_m_s: float = 0.4
    ekf_gps_hgt_noise_m: float = 1.78
    ekf_baro_noise_m: float = 3.5
    tau_vel_s: float = 0.25
    tau_pos_s: float = 0.25

    def __post_init__(self) -> None:
        for name in (
            "imu_rate_hz",
            "gps_period_s",
            "baro_period_s",
            "ekf_dt_s",
            "ekf_acc_noise",
            "ekf_gyr_noise",
            "ekf_gps_pos_noise_m",
            "ekf_gps_vel_noise_m_s",
            "ekf_gps_hgt_noise_m",
            "ekf_baro_noise_m",
            "tau_vel_s",
            "tau_pos_s",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0.0:
                raise ConfigError(
                    f"estimator {name}", f"must be a number > 0, got {v!r}", "see sitl.ekf2_model"
                )


def _lumped(F: np.ndarray, Q: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n prediction steps as one: (F^n, sum_k F^k Q F^k^T)."""
    Fn = np.eye(F.shape[0])
    Qn = np.zeros_like(Q)
    for _ in range(n):
        Qn = F @ Qn @ F.T + Q
        Fn = F @ Fn
    return Fn, Qn


@lru_cache(maxsize=16)
def ekf2_gains(p: Ekf2Params) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """Steady-state gains: horizontal (3 x 2 for [position, velocity, tilt] from a GPS
    [position, velocity] sample, row-major), barometer (2 for [height, climb rate]) and GPS
    vertical (2 x 2 for [height, climb rate] from [height, climb rate]): EKF2's covariance
    prediction at `ekf_dt_s` and the fusions at their rates, cycled until the gains settle
    (changes below 1e-12; the predictions between two fusions lumped into one step)."""
    dt = p.ekf_dt_s
    g = G_M_S2
    n_gps = max(1, round(p.gps_period_s / dt))
    n_baro = max(1, round(p.baro_period_s / dt))
    F = np.array([[1.0, dt, 0.5 * g * dt * dt], [0.0, 1.0, g * dt], [0.0, 0.0, 1.0]])
    Q = np.diag([0.0, (p.ekf_acc_noise * dt) ** 2, (p.ekf_gyr_noise * dt) ** 2])
    Fg, Qg = _lumped(F, Q, n_gps)
    H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    R = np.diag([p.ekf_gps_pos_noise_m**2, p.ekf_gps_vel_noise_m_s**2])
    P = np.diag([1.0, 1.0, 1e-2])
    K = np.zeros((3, 2))
    for _ in range(100000):
        P = Fg @ P @ Fg.T + Qg
        K_new = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        P = (np.eye(3) - K_new @ H) @ P
        done = np.max(np.abs(K_new - K)) < 1e-12
        K = K_new
        if done:
            break
    # vertical: barometer every n_baro steps, GPS height and climb rate every n_gps steps, one
    # cycle = their least common multiple of steps, the predictions between fusions lumped
    Fz = np.array([[1.0, dt], [0.0, 1.0]])
    Qz = np.diag([0.0, (p.ekf_acc_noise * dt) ** 2])
    cycle = n_baro * n_gps // math.gcd(n_baro, n_gps)
    events = sorted(set(range(0, cycle, n_baro)) | set(range(0, cycle, n_gps)))
    gaps = [(b - a) for a, b in zip(events, events[1:] + [cycle])]
    lumps = {n: _lumped(Fz, Qz, n) for n in set(gaps)}
    Hb = np.array([[1.0, 0.0]])
    Rg = np.diag([p.ekf_gps_hgt_noise_m**2, p.ekf_gps_vel_noise_m_s**2])
    Pz = np.eye(2)
    Kb = np.zeros((2, 1))
    Kg = np.zeros((2, 2))
    for _ in range(100000):
        Kb_old, Kg_old = Kb, Kg
        for k, gap in zip(events, gaps):
            if k % n_baro == 0:
                Kb = Pz @ Hb.T / float((Hb @ Pz @ Hb.T)[0, 0] + p.ekf_baro_noise_m**2)
                Pz = (np.eye(2) - Kb @ Hb) @ Pz
            if k % n_gps == 0:
                Kg = Pz @ np.linalg.inv(Pz + Rg)
                Pz = (np.eye(2) - Kg) @ Pz
            Fn, Qn = lumps[gap]
            Pz = Fn @ Pz @ Fn.T + Qn
        if max(np.max(np.abs(Kb - Kb_old)), np.max(np.abs(Kg - Kg_old))) < 1e-12:
            break
    return (
        tuple(float(x) for x in K.ravel()),
        tuple(float(x) for x in Kb.ravel()),
        tuple(float(x) for x in Kg.ravel()),
    )


#: the error state `Ekf2Estimator` keeps (one float64 array, `ekf2_push_kernel`'s `s`): the
#: horizontal filter errors [p, v, th] per axis (E: pE, vE, thN; N: pN, vN, -thE), the vertical
#: [p, v], the output predictor's [p, v] per axis (E, N, U), the next GPS and barometer times
S_E, S_N, S_U, S_O, S_T_GPS, S_T_BARO, S_LEN = 0, 3, 6, 8, 14, 15, 16
#: its coefficients (`ekf2_push_kernel`'s `c`): delta-velocity and delta-angle noise per step
#: (FLU), dt, the output predictor's time constants, the GPS and barometer periods and noises,
#: the gains (horizontal 3 x 2 row-major, GPS vertical 2 x 2, barometer 2)
C_SA, C_SG, C_DT, C_TAU_V, C_TAU_P, C_GPS_T, C_BARO_T = 0, 3, 6, 7, 8, 9, 10
C_GPS_P, C_GPS_V, C_GPS_H, C_BARO_N, C_KH, C_KG, C_KB, C_LEN = 11, 12, 15, 16, 17, 23, 27, 29
#: normal draws one push can take (its own, a GPS fusion's, a barometer fusion's)
_DRAWS_PER_PUSH = 3


@njit
def ekf2_push_kernel(s, c, nb, k, qw, qx, qy, qz, t):
    """One inner step of the error model (`Ekf2Estimator.push`) ending at time `t` with the
    true attitude q_enu_flu = (qw, qx, qy, qz): propagate `s` with the normal draws of row `k`
    of `nb`, then fuse a GPS and a barometer sample where due (one row each); returns the next
    row. The arithmetic of the module docstring's model, in this order."""
    # the rotation matrix of q (offboard.frames.quat_to_rotmat's arithmetic)
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    r00, r01, r02 = 1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)
    r10, r11, r12 = 2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)
    r20, r21, r22 = 2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)
    dt = c[C_DT]
    ax, ay, az = c[C_SA] * nb[k, 0], c[C_SA + 1] * nb[k, 1], c[C_SA + 2] * nb[k, 2]
    gx, gy, gz = c[C_SG] * nb[k, 3], c[C_SG + 1] * nb[k, 4], c[C_SG + 2] * nb[k, 5]
    k += 1
    dvE = r00 * ax + r01 * ay + r02 * az
    dvN = r10 * ax + r11 * ay + r12 * az
    dvU = r20 * ax + r21 * ay + r22 * az
    dthE = r00 * gx + r01 * gy + r02 * gz
    dthN = r10 * gx + r11 * gy + r12 * gz
    e, n, u, o = S_E, S_N, S_U, S_O
    g = G_M_S2
    # tilt random walk; the tilt error rotates the specific force (~ g up)
    s[e + 2] = s[e + 2] + dthN
    s[n + 2] = s[n + 2] - dthE
    aE = g * s[e + 2] * dt + dvE
    aN = g * s[n + 2] * dt + dvN
    s[e + 1] = s[e + 1] + aE
    s[e] = s[e] + s[e + 1] * dt
    s[n + 1] = s[n + 1] + aN
    s[n] = s[n] + s[n + 1] * dt
    s[u + 1] = s[u + 1] + dvU
    s[u] = s[u] + s[u + 1] * dt
    # output predictor: the same inertial errors, corrected towards the filter's states
    kv, kp = dt / c[C_TAU_V], dt / c[C_TAU_P]
    s[o + 1] = s[o + 1] + (aE + (s[e + 1] - s[o + 1]) * kv)
    s[o] = s[o] + (s[o + 1] * dt + (s[e] - s[o]) * kp)
    s[o + 3] = s[o + 3] + (aN + (s[n + 1] - s[o + 3]) * kv)
    s[o + 2] = s[o + 2] + (s[o + 3] * dt + (s[n] - s[o + 2]) * kp)
    s[o + 5] = s[o + 5] + (dvU + (s[u + 1] - s[o + 5]) * kv)
    s[o + 4] = s[o + 4] + (s[o + 5] * dt + (s[u] - s[o + 4]) * kp)
    if t >= s[S_T_GPS]:
        s[S_T_GPS] = t + c[C_GPS_T]
        # innovation: the estimate's error minus the measurement's error
        for x, zp, zv in (
            (e, c[C_GPS_P] * nb[k, 0], c[C_GPS_V + 1] * nb[k, 1]),
            (n, c[C_GPS_P] * nb[k, 2], c[C_GPS_V] * nb[k, 3]),
        ):
            y0, y1 = s[x] - zp, s[x + 1] - zv
            s[x] = s[x] - (c[C_KH] * y0 + c[C_KH + 1] * y1)
            s[x + 1] = s[x + 1] - (c[C_KH + 2] * y0 + c[C_KH + 3] * y1)
            s[x + 2] = s[x + 2] - (c[C_KH + 4] * y0 + c[C_KH + 5] * y1)
        y0, y1 = s[u] - c[C_GPS_H] * nb[k, 4], s[u + 1] - c[C_GPS_V + 2] * nb[k, 5]
        s[u] = s[u] - (c[C_KG] * y0 + c[C_KG + 1] * y1)
        s[u + 1] = s[u + 1] - (c[C_KG + 2] * y0 + c[C_KG + 3] * y1)
        k += 1
    if t >= s[S_T_BARO]:
        s[S_T_BARO] = t + c[C_BARO_T]
        y = s[u] - c[C_BARO_N] * nb[k, 0]
        s[u] = s[u] - c[C_KB] * y
        s[u + 1] = s[u + 1] - c[C_KB + 1] * y
        k += 1
    return k


class Ekf2Estimator:
    """The wire's view of the plant through the EKF2 error model (module docstring); the same
    interface as `sitl.estimator.Estimator` (reset, push, estimate, set_armed). Each push is one
    call of the compiled `ekf2_push_kernel`; the normal draws come from one seeded numpy
    generator in blocks of `_BLOCK` rows of six, taken in order (a block is drawn before the
    current one runs out, the rest of it carried over: the same sequence of draws)."""

    _BLOCK = 4096

    def __init__(self, params: Ekf2Params, dt_s: float, seed: int) -> None:
        self.p = params
        self.dt_s = float(dt_s)
        self._rng = np.random.default_rng((seed ^ 0xEEF2) & 0xFFFFFFFF)
        self._nb = np.empty((0, 6))
        self._k = 0
        self._kh, self._kb, self._kg = ekf2_gains(params)
        self._s = np.zeros(S_LEN)
        c = np.zeros(C_LEN)
        c[C_DT] = self.dt_s
        c[C_TAU_V], c[C_TAU_P] = params.tau_vel_s, params.tau_pos_s
        c[C_GPS_T], c[C_BARO_T] = params.gps_period_s, params.baro_period_s
        c[C_GPS_P], c[C_GPS_H], c[C_BARO_N] = (
            params.gps_pos_noise_m,
            params.gps_alt_noise_m,
            params.baro_noise_m,
        )
        c[C_GPS_V : C_GPS_V + 3] = params.gps_vel_noise_m_s
        c[C_KH : C_KH + 6], c[C_KG : C_KG + 4], c[C_KB : C_KB + 2] = self._kh, self._kg, self._kb
        self._c = c
        self._armed = False
        self._scales()
        self._now: PlantState | None = None
        self._cache_t: float | None = None
        self._cache: PlantState | None = None
        self._zero()

    def _zero(self) -> None:
        self._s[:] = 0.0

    def _scales(self) -> None:
        p = self.p
        k = math.sqrt(self.dt_s / p.imu_rate_hz)
        acc = p.acc_noise_armed if self._armed else p.acc_noise_disarmed
        gyr = p.gyro_noise_armed if self._armed else p.gyro_noise_disarmed
        c = self._c
        c[C_SA : C_SA + 3] = (acc[0] * k, acc[1] * k, acc[2] * k)  # delta-velocity noise per step (m/s)
        c[C_SG : C_SG + 3] = (gyr[0] * k, gyr[1] * k, gyr[2] * k)  # delta-angle noise per step (rad)

    def set_armed(self, armed: bool) -> None:
        if bool(armed) != self._armed:
            self._armed = bool(armed)
            self._scales()

    def reset(self, state: PlantState) -> None:
        """The estimate restarts on the truth at `state` (errors zero)."""
        self._zero()
        self._now = state
        self._cache_t = None

    def kernel_memory(self, pushes: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """What the next `pushes` `ekf2_push_kernel` calls work on: the state, the coefficients,
        the normal draws and the row the first starts at (a block appended when fewer than their
        draws are left: the same sequence whenever that happens). A caller that pushes itself
        hands back the next row (`pushed`)."""
        k, nb = self._k, self._nb
        if k + pushes * _DRAWS_PER_PUSH > nb.shape[0]:
            nb = self._nb = np.concatenate((nb[k:], self._rng.standard_normal((self._BLOCK, 6))))
            k = self._k = 0
        return self._s, self._c, nb, k

    def pushed(self, k_next: int) -> None:
        """A push ran elsewhere (`sitl.plant_kernels.rotor_rigid_step_kernel`) and left the draws
        at row `k_next`; the truth at its end comes with the next `estimate`."""
        self._k = k_next
        self._now = None

    def push(self, state: PlantState) -> None:
        """One inner step of `dt_s` ending at `state`: propagate, and fuse what is due."""
        self._now = state
        s, c, nb, k = self.kernel_memory()
        q = state.q_enu_flu
        self._k = ekf2_push_kernel(s, c, nb, k, q[0], q[1], q[2], q[3], state.t_s)

    @property
    def errors_enu(
        self,
    ) -> tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float]]:
        """(position error, velocity error, tilt error (E, N)) on the wire (ENU; for tests)."""
        s, o = self._s.tolist(), S_O
        return (s[o], s[o + 2], s[o + 4]), (s[o + 1], s[o + 3], s[o + 5]), (-s[S_N + 2], s[S_E + 2])

    def estimate(self, now: PlantState | None = None) -> PlantState:
        """The state on the wire; `now`: the plant's true state at this instant (the last
        pushed one when not given)."""
        if now is None:
            now = self._now
        else:
            self._now = now
        assert now is not None, "reset() before estimate()"
        if self._cache_t == now.t_s and self._cache is not None:
            return self._cache
        s, o = self._s.tolist(), S_O  # Python floats at once (numpy's scalars are slow to index)
        p, v = now.p_enu_m, now.v_enu_m_s
        thE, thN = -s[S_N + 2], s[S_E + 2]
        dq = quat_normalize((1.0, 0.5 * thE, 0.5 * thN, 0.0))
        q = quat_multiply(dq, now.q_enu_flu)
        est = PlantState(
            now.t_s,
            (p[0] + s[o], p[1] + s[o + 2], p[2] + s[o + 4]),
            (v[0] + s[o + 1], v[1] + s[o + 3], v[2] + s[o + 5]),
            q,
            quat_to_euler_zyx(q),
            now.omega_flu_rad_s,
            now.on_ground,
        )
        self._cache_t, self._cache = now.t_s, est
        return est


@warmer
def _warm_up_ekf2() -> None:
    """The error model's push with the argument types flight passes (`offboard.jit.warm_up`)."""
    est = Ekf2Estimator(Ekf2Params(), 0.0025, 0)
    state = PlantState(
        0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True
    )
    est.reset(state)
    est.push(state)
