"""The estimator's noise is what successive `random.Random.gauss` calls on its seeded generator
give, value for value: the SITL's telemetry and every report figure depend on it."""

from __future__ import annotations

import random

from offboard.frames import euler_zyx_to_quat, wrap_pi
from sitl.dynamics.base import PlantState
from sitl.estimator import Estimator, EstimatorParams


def test_estimate_noise_is_what_gauss_gives() -> None:
    params = EstimatorParams(pos_noise_m=0.02, vel_noise_m_s=0.05, att_noise_rad=0.003)
    est = Estimator(params, 0.0025, seed=11)
    ref = random.Random(11 ^ 0xE5E5E5)
    g = ref.gauss
    for k in range(5):
        s = PlantState(
            0.0025 * k,
            (1.0, 2.0, 3.0 + k),
            (0.1, -0.2, 0.3),
            euler_zyx_to_quat(0.01, -0.02, 3.14),
            (0.01, -0.02, 3.14),
            (0.0, 0.0, 0.0),
            False,
        )
        est.push(s)
        out = est.estimate()
        p = tuple(x + g(0.0, 0.02) for x in s.p_enu_m)
        v = tuple(x + g(0.0, 0.05) for x in s.v_enu_m_s)
        e = s.euler_rad
        eul = (e[0] + g(0.0, 0.003), e[1] + g(0.0, 0.003), wrap_pi(e[2] + g(0.0, 0.003)))
        assert out.p_enu_m == p
        assert out.v_enu_m_s == v
        assert out.euler_rad == eul
        assert out.q_enu_flu == euler_zyx_to_quat(*eul)
