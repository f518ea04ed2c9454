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

from offboard.jit import njit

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


#: the gyro kernel's memory (`Gyro.gs`): bias-instability states, constant bias, the
#: Gauss-Markov coefficient and its drive, the per-axis white-noise deviations
G_B, G_C, G_PHI, G_BSIG, G_W = 0, 3, 6, 7, 8
G_N = 11


@njit
def gyro_kernel(gs, nb, k: int, wx: float, wy: float, wz: float) -> tuple[float, float, float]:
    """One gyro sample of the true rates (wx, wy, wz) with the normal draws of row `k` of `nb`
    (the bias-instability drive in columns 0-2, the white noise in 3-5); the bias states in `gs`
    advance. omega_meas = omega + b_const + b_inst + sigma n, in this order."""
    phi, bs = gs[G_PHI], gs[G_BSIG]
    b0 = phi * gs[G_B] + bs * nb[k, 0]
    b1 = phi * gs[G_B + 1] + bs * nb[k, 1]
    b2 = phi * gs[G_B + 2] + bs * nb[k, 2]
    gs[G_B], gs[G_B + 1], gs[G_B + 2] = b0, b1, b2
    return (
        wx + gs[G_C] + b0 + gs[G_W] * nb[k, 3],
        wy + gs[G_C + 1] + b1 + gs[G_W + 1] * nb[k, 4],
        wz + gs[G_C + 2] + b2 + gs[G_W + 2] * nb[k, 5],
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
        #: `gyro_kernel`'s memory (`G_*`)
        self.gs = np.zeros(G_N)
        self.gs[G_B : G_B + 3] = (float(c[3]) * s, float(c[4]) * s, float(c[5]) * s)
        self.gs[G_C : G_C + 3] = self.const_bias
        self._dt = -1.0
        #: the normal draws, one row of six per sample (blocks drawn as they are used up)
        self.nb = np.empty((0, 6))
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
        phi = math.exp(-dt_s / p.bias_corr_time_s)
        wsig = p.arw_rad_s_sqrt_hz / math.sqrt(dt_s)
        white = p.white_rad_s if self._armed else p.white_disarmed_rad_s
        scale = math.sqrt(1.0 / (p.white_ref_hz * dt_s))
        gs = self.gs
        gs[G_PHI] = phi
        gs[G_BSIG] = p.bias_instability_rad_s * math.sqrt(max(1.0 - phi * phi, 0.0))
        gs[G_W : G_W + 3] = tuple(math.hypot(wsig, w * scale) for w in white)

    def next_rows(self, dt_s: float, n: int = 1) -> int:
        """The coefficients for samples `dt_s` apart, and the first of the `n` consecutive rows
        of `nb` the next `n` samples take (what `gyro_kernel` needs). When fewer are left, the
        next block is drawn and appended to the rest: the rows come in the same order whenever
        that happens."""
        if dt_s != self._dt:
            self._coeffs(dt_s)
        k = self._k
        if self.nb.shape[0] - k < n:
            self.nb = np.concatenate((self.nb[k:], self._rng.standard_normal((self._BLOCK, 6))))
            k = 0
        self._k = k + n
        return k

    def measure(self, wx: float, wy: float, wz: float, dt_s: float) -> tuple[float, float, float]:
        """One sample of the true body rates (FLU, rad/s), `dt_s` after the last."""
        k = self.next_rows(dt_s)
        return gyro_kernel(self.gs, self.nb, k, wx, wy, wz)
