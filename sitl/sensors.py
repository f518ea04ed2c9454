"""Seeded gyro noise model (per axis, discrete time, rad/s).

    omega_meas = omega_true + b_const + b_inst(t) + n_arw

Documented values, typical of a consumer MEMS IMU after PX4's gyro calibration (e.g. ICM-42688 /
BMI088 data sheets):

* angle random walk N = 0.3 deg/sqrt(h) (= 0.005 deg/s/sqrt(Hz)): white noise with per-sample
  standard deviation N / sqrt(dt);
* bias instability B = 10 deg/h, a first-order Gauss-Markov process with correlation time
  100 s and stationary standard deviation B;
* constant (turn-on) bias: per axis drawn once from N(0, 0.1 deg/s).

Every draw comes from one seeded `numpy.random.Generator` (standard normals drawn in blocks of
4096 x 6 and consumed in order), so the same seed gives the same noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_DEG = math.pi / 180.0


@dataclass(frozen=True, slots=True)
class GyroNoiseParams:
    arw_rad_s_sqrt_hz: float = 0.3 * _DEG / 60.0  # 0.3 deg/sqrt(h)
    bias_instability_rad_s: float = 10.0 * _DEG / 3600.0
    bias_corr_time_s: float = 100.0
    const_bias_sigma_rad_s: float = 0.1 * _DEG
    #: extra white noise per FLU axis, as a per-sample standard deviation at `white_ref_hz`
    #: (PX4 SIH's convention: sih.cpp draws it per 250 Hz IMU sample), armed and disarmed; the
    #: per-sample deviation at another step keeps the noise density: sigma sqrt(f / white_ref_hz)
    white_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    white_disarmed_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    white_ref_hz: float = 250.0


NO_NOISE = GyroNoiseParams(0.0, 0.0, 100.0, 0.0)

#: PX4 SIH's gyro (src/modules/simulation/simulator_sih/sih.cpp, reconstruct_sensors_signals):
#: the true rate plus white noise of 0.14 / 0.07 / 0.03 rad/s per axis and 250 Hz sample when
#: armed, 0.01 rad/s when not; no bias
SIH_GYRO = GyroNoiseParams(
    arw_rad_s_sqrt_hz=0.0,
    bias_instability_rad_s=0.0,
    bias_corr_time_s=100.0,
    const_bias_sigma_rad_s=0.0,
    white_rad_s=(0.14, 0.07, 0.03),
    white_disarmed_rad_s=(0.01, 0.01, 0.01),
    white_ref_hz=250.0,
)


class Gyro:
    _BLOCK = 4096

    def __init__(self, params: GyroNoiseParams, seed: int) -> None:
        self.params = params
        self._rng = np.random.default_rng(seed)
        c = self._rng.standard_normal(6)
        s0 = params.const_bias_sigma_rad_s
        s = params.bias_instability_rad_s
        self.const_bias = (float(c[0]) * s0, float(c[1]) * s0, float(c[2]) * s0)
        self._b = [float(c[3]) * s, float(c[4]) * s, float(c[5]) * s]
        self._dt = -1.0
        self._buf: list = []
        self._k = 0
        self._armed = False

    def set_armed(self, armed: bool) -> None:
        """The white noise switches level with the arming state (as SIH's does)."""
        if bool(armed) != self._armed:
            self._armed = bool(armed)
            self._dt = -1.0  # recompute the coefficients at the next sample

    def _coeffs(self, dt_s: float) -> None:
        p = self.params
        self._dt = dt_s
        self._phi = math.exp(-dt_s / p.bias_corr_time_s)
        self._bsig = p.bias_instability_rad_s * math.sqrt(max(1.0 - self._phi * self._phi, 0.0))
        self._wsig = p.arw_rad_s_sqrt_hz / math.sqrt(dt_s)
        white = p.white_rad_s if self._armed else p.white_disarmed_rad_s
        scale = math.sqrt(1.0 / (p.white_ref_hz * dt_s))
        self._wsig3 = tuple(math.hypot(self._wsig, w * scale) for w in white)

    def measure(self, wx: float, wy: float, wz: float, dt_s: float) -> tuple[float, float, float]:
        if dt_s != self._dt:
            self._coeffs(dt_s)
        k = self._k
        if k >= len(self._buf):
            self._buf = self._rng.standard_normal((self._BLOCK, 6)).tolist()
            k = 0
        n = self._buf[k]
        self._k = k + 1
        b = self._b
        phi, bs = self._phi, self._bsig
        w0, w1, w2 = self._wsig3
        c = self.const_bias
        b0 = b[0] = phi * b[0] + bs * n[0]
        b1 = b[1] = phi * b[1] + bs * n[1]
        b2 = b[2] = phi * b[2] + bs * n[2]
        return (wx + c[0] + b0 + w0 * n[3], wy + c[1] + b1 + w1 * n[4], wz + c[2] + b2 + w2 * n[5])
