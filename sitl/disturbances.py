"""The paper's disturbances (section 5) and an optional seeded wind, as pure functions of time.

* thrust: delta(t) = 0.06 sin(2 pi t) + 0.06 sin(pi t)  [N], added to the collective thrust;
* torque: tau_d(t) = 0.002 [sin t + sin 0.5t, cos 0.5t - cos 0.8t, sin t cos 0.8t]  [N m], body;
* wind (off unless asked): a mean wind (ENU, m/s) plus a seeded first-order Gauss-Markov gust per
  axis; it acts as linear drag F = c (w - v) with `drag_n_per_m_s` (N per m/s of airspeed).

t is the simulation time since boot. On by default in the SITL (`--no-disturbances` turns them
off), because they are part of the paper's scenario the product is judged on.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from offboard.frames import Vec3

_TWO_PI = 2.0 * math.pi


def thrust_disturbance_n(t_s: float) -> float:
    return 0.06 * math.sin(_TWO_PI * t_s) + 0.06 * math.sin(math.pi * t_s)


def torque_disturbance_nm(t_s: float) -> Vec3:
    return (
        0.002 * (math.sin(t_s) + math.sin(0.5 * t_s)),
        0.002 * (math.cos(0.5 * t_s) - math.cos(0.8 * t_s)),
        0.002 * (math.sin(t_s) * math.cos(0.8 * t_s)),
    )


@dataclass(frozen=True, slots=True)
class WindParams:
    mean_enu_m_s: Vec3 = (0.0, 0.0, 0.0)
    gust_sigma_m_s: float = 0.0
    gust_corr_time_s: float = 2.0
    drag_n_per_m_s: float = 0.25


class Wind:
    def __init__(self, params: WindParams, seed: int) -> None:
        self.p = params
        self._rng = random.Random(seed ^ 0x5A5A5A)
        self._g = [0.0, 0.0, 0.0]

    def velocity_enu_m_s(self, dt_s: float) -> Vec3:
        """Advance the gusts by `dt_s` and return the wind velocity (m/s, ENU)."""
        p = self.p
        if p.gust_sigma_m_s > 0.0:
            phi = math.exp(-dt_s / p.gust_corr_time_s)
            s = p.gust_sigma_m_s * math.sqrt(1.0 - phi * phi)
            for i in range(3):
                self._g[i] = phi * self._g[i] + self._rng.gauss(0.0, s)
        return (
            p.mean_enu_m_s[0] + self._g[0],
            p.mean_enu_m_s[1] + self._g[1],
            p.mean_enu_m_s[2] + self._g[2],
        )

    def force_enu_n(self, v_enu: Vec3, dt_s: float) -> Vec3:
        """Linear drag on airspeed with this wind's own coefficient `drag_n_per_m_s` (N, ENU)."""
        w = self.velocity_enu_m_s(dt_s)
        c = self.p.drag_n_per_m_s
        return (c * (w[0] - v_enu[0]), c * (w[1] - v_enu[1]), c * (w[2] - v_enu[2]))
