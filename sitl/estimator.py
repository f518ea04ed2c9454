"""The state the SITL reports on the wire: an estimate, as PX4's EKF2 gives, not the truth.

PX4 sends EKF2's output (fused IMU/GPS/baro/mag), which lags the true motion a little and carries
small noise. This model delays the true plant state by a whole number of inner steps (position
and velocity by `pos_vel_delay_s`, attitude by `att_delay_s`) and adds seeded white Gaussian
noise (`pos_noise_m`, `vel_noise_m_s` per axis, `att_noise_rad` per Euler angle). The body rates
on the wire stay the gyro's (already noisy). The plant, the inner loop and every truth counter
keep using the true state; only what LOCAL_POSITION_NED / ODOMETRY / ATTITUDE* (and the velocity
of GLOBAL_POSITION_INT) carry goes through here. Per-step cost: one list append; the noise is
drawn once per simulated instant, when the wire asks.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass

from offboard.errors import ConfigError
from offboard.frames import euler_zyx_to_quat, wrap_pi
from sitl.dynamics.base import PlantState


@dataclass(frozen=True, slots=True)
class EstimatorParams:
    pos_vel_delay_s: float = 0.0  # position/velocity estimate delay, s
    att_delay_s: float = 0.0  # attitude estimate delay, s
    pos_noise_m: float = 0.0  # position noise, m (1 sigma per axis)
    vel_noise_m_s: float = 0.0  # velocity noise, m/s (1 sigma per axis)
    att_noise_rad: float = 0.0  # attitude noise, rad (1 sigma per Euler angle)

    def __post_init__(self) -> None:
        for name in ("pos_vel_delay_s", "att_delay_s", "pos_noise_m", "vel_noise_m_s", "att_noise_rad"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0.0:
                raise ConfigError(f"--estimator {name}", f"must be a number >= 0, got {v!r}", "0 disables it")
        if self.pos_vel_delay_s > 1.0 or self.att_delay_s > 1.0:
            raise ConfigError("--estimator", "delays above 1 s are not an estimator", "PX4's EKF2 lags by ms")


class Estimator:
    """Delayed, noisy view of the plant state (see the module docstring)."""

    def __init__(self, params: EstimatorParams, dt_s: float, seed: int) -> None:
        self.p = params
        self._n_pv = int(round(params.pos_vel_delay_s / dt_s))
        self._n_att = int(round(params.att_delay_s / dt_s))
        self._buf: deque[PlantState] = deque(maxlen=max(self._n_pv, self._n_att) + 1)
        self._rng = random.Random(seed ^ 0xE5E5E5)
        self._noisy = params.pos_noise_m > 0.0 or params.vel_noise_m_s > 0.0 or params.att_noise_rad > 0.0
        self._cache_t: float | None = None
        self._cache: PlantState | None = None

    def set_armed(self, armed: bool) -> None:
        """The white-noise model does not depend on the arming state."""

    def reset(self, state: PlantState) -> None:
        """Forget the history: the estimate restarts at `state` (after the plant was set)."""
        self._buf.clear()
        self._buf.append(state)
        self._cache_t = None

    def push(self, state: PlantState) -> None:
        self._buf.append(state)

    def estimate(self, now: PlantState | None = None) -> PlantState:
        """The state on the wire (`now`, the truth at this instant, is the last pushed one)."""
        buf = self._buf
        now = buf[-1]
        if self._cache_t == now.t_s and self._cache is not None:
            return self._cache
        n = len(buf)
        pv = buf[max(n - 1 - self._n_pv, 0)]
        at = buf[max(n - 1 - self._n_att, 0)]
        p, v, eul, q = pv.p_enu_m, pv.v_enu_m_s, at.euler_rad, at.q_enu_flu
        if self._noisy:
            sp, sv, sa = self.p.pos_noise_m, self.p.vel_noise_m_s, self.p.att_noise_rad
            g = self._rng.gauss
            p = (p[0] + g(0.0, sp), p[1] + g(0.0, sp), p[2] + g(0.0, sp))
            v = (v[0] + g(0.0, sv), v[1] + g(0.0, sv), v[2] + g(0.0, sv))
            if sa > 0.0:
                eul = (eul[0] + g(0.0, sa), eul[1] + g(0.0, sa), wrap_pi(eul[2] + g(0.0, sa)))
                q = euler_zyx_to_quat(*eul)
        est = PlantState(now.t_s, p, v, q, eul, at.omega_flu_rad_s, now.on_ground)
        self._cache_t, self._cache = now.t_s, est
        return est
