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

Per inner step: six normal draws (from one seeded numpy generator, in blocks) and ~60 flops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from offboard.errors import ConfigError
from offboard.frames import quat_multiply, quat_normalize, quat_to_euler_zyx, quat_to_rotmat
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


class Ekf2Estimator:
    """The wire's view of the plant through the EKF2 error model (module docstring); the same
    interface as `sitl.estimator.Estimator` (reset, push, estimate, set_armed)."""

    _BLOCK = 4096

    def __init__(self, params: Ekf2Params, dt_s: float, seed: int) -> None:
        self.p = params
        self.dt_s = float(dt_s)
        self._rng = np.random.default_rng((seed ^ 0xEEF2) & 0xFFFFFFFF)
        self._buf: list[list[float]] = []
        self._k = 0
        self._kh, self._kb, self._kg = ekf2_gains(params)
        self._armed = False
        self._scales()
        self._now: PlantState | None = None
        self._cache_t: float | None = None
        self._cache: PlantState | None = None
        self._zero()

    def _zero(self) -> None:
        # filter errors: horizontal [p, v, th] per axis (th: the tilt error that drives it),
        # vertical [p, v]; output predictor errors [p, v] per axis (E, N, U)
        self._e = [0.0, 0.0, 0.0]  # pE, vE, thN
        self._n = [0.0, 0.0, 0.0]  # pN, vN, -thE
        self._u = [0.0, 0.0]  # pU, vU
        self._o = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # opE, ovE, opN, ovN, opU, ovU
        self._t_gps = 0.0
        self._t_baro = 0.0

    def _scales(self) -> None:
        p = self.p
        k = math.sqrt(self.dt_s / p.imu_rate_hz)
        acc = p.acc_noise_armed if self._armed else p.acc_noise_disarmed
        gyr = p.gyro_noise_armed if self._armed else p.gyro_noise_disarmed
        self._sa = (acc[0] * k, acc[1] * k, acc[2] * k)  # delta-velocity noise per step (m/s)
        self._sg = (gyr[0] * k, gyr[1] * k, gyr[2] * k)  # delta-angle noise per step (rad)

    def set_armed(self, armed: bool) -> None:
        if bool(armed) != self._armed:
            self._armed = bool(armed)
            self._scales()

    def reset(self, state: PlantState) -> None:
        """The estimate restarts on the truth at `state` (errors zero)."""
        self._zero()
        self._now = state
        self._cache_t = None

    def _normals(self) -> list[float]:
        k = self._k
        if k >= len(self._buf):
            self._buf = self._rng.standard_normal((self._BLOCK, 6)).tolist()
            k = 0
        self._k = k + 1
        return self._buf[k]

    def push(self, state: PlantState) -> None:
        """One inner step of `dt_s` ending at `state`: propagate, and fuse what is due."""
        self._now = state
        dt = self.dt_s
        n = self._normals()
        sa, sg = self._sa, self._sg
        R = quat_to_rotmat(state.q_enu_flu)
        ax, ay, az = sa[0] * n[0], sa[1] * n[1], sa[2] * n[2]
        gx, gy, gz = sg[0] * n[3], sg[1] * n[4], sg[2] * n[5]
        r0, r1, r2 = R
        dvE = r0[0] * ax + r0[1] * ay + r0[2] * az
        dvN = r1[0] * ax + r1[1] * ay + r1[2] * az
        dvU = r2[0] * ax + r2[1] * ay + r2[2] * az
        dthE = r0[0] * gx + r0[1] * gy + r0[2] * gz
        dthN = r1[0] * gx + r1[1] * gy + r1[2] * gz
        e, nn, u, o = self._e, self._n, self._u, self._o
        g = G_M_S2
        # tilt random walk; the tilt error rotates the specific force (~ g up)
        e[2] += dthN
        nn[2] -= dthE
        aE = g * e[2] * dt + dvE
        aN = g * nn[2] * dt + dvN
        e[1] += aE
        e[0] += e[1] * dt
        nn[1] += aN
        nn[0] += nn[1] * dt
        u[1] += dvU
        u[0] += u[1] * dt
        # output predictor: the same inertial errors, corrected towards the filter's states
        kv, kp = dt / self.p.tau_vel_s, dt / self.p.tau_pos_s
        o[1] += aE + (e[1] - o[1]) * kv
        o[0] += o[1] * dt + (e[0] - o[0]) * kp
        o[3] += aN + (nn[1] - o[3]) * kv
        o[2] += o[3] * dt + (nn[0] - o[2]) * kp
        o[5] += dvU + (u[1] - o[5]) * kv
        o[4] += o[5] * dt + (u[0] - o[4]) * kp
        t = state.t_s
        if t >= self._t_gps:
            self._t_gps = t + self.p.gps_period_s
            self._fuse_gps()
        if t >= self._t_baro:
            self._t_baro = t + self.p.baro_period_s
            self._fuse_baro()

    def _fuse_gps(self) -> None:
        p = self.p
        z = self._normals()
        k = self._kh
        for x, zp, zv in (
            (self._e, p.gps_pos_noise_m * z[0], p.gps_vel_noise_m_s[1] * z[1]),
            (self._n, p.gps_pos_noise_m * z[2], p.gps_vel_noise_m_s[0] * z[3]),
        ):
            y0, y1 = x[0] - zp, x[1] - zv  # innovation: estimate error minus measurement error
            x[0] -= k[0] * y0 + k[1] * y1
            x[1] -= k[2] * y0 + k[3] * y1
            x[2] -= k[4] * y0 + k[5] * y1
        u, kg = self._u, self._kg
        y0, y1 = u[0] - p.gps_alt_noise_m * z[4], u[1] - p.gps_vel_noise_m_s[2] * z[5]
        u[0] -= kg[0] * y0 + kg[1] * y1
        u[1] -= kg[2] * y0 + kg[3] * y1

    def _fuse_baro(self) -> None:
        u, kb = self._u, self._kb
        y = u[0] - self.p.baro_noise_m * self._normals()[0]
        u[0] -= kb[0] * y
        u[1] -= kb[1] * y

    @property
    def errors_enu(
        self,
    ) -> tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float]]:
        """(position error, velocity error, tilt error (E, N)) on the wire (ENU; for tests)."""
        o = self._o
        return (o[0], o[2], o[4]), (o[1], o[3], o[5]), (-self._n[2], self._e[2])

    def estimate(self) -> PlantState:
        now = self._now
        assert now is not None, "reset() before estimate()"
        if self._cache_t == now.t_s and self._cache is not None:
            return self._cache
        o = self._o
        p, v = now.p_enu_m, now.v_enu_m_s
        thE, thN = -self._n[2], self._e[2]
        dq = quat_normalize((1.0, 0.5 * thE, 0.5 * thN, 0.0))
        q = quat_multiply(dq, now.q_enu_flu)
        est = PlantState(
            now.t_s,
            (p[0] + o[0], p[1] + o[2], p[2] + o[4]),
            (v[0] + o[1], v[1] + o[3], v[2] + o[5]),
            q,
            quat_to_euler_zyx(q),
            now.omega_flu_rad_s,
            now.on_ground,
        )
        self._cache_t, self._cache = now.t_s, est
        return est
