"""The offset-free law's prediction across the dead time (`OffsetFreeLaw._pred_weights`): the
weights of the achieved acceleration and of each pending setpoint in the state predicted to now.

Evidence: an independent reference, the plain simulation of the lag a' = (u - a) / tau, v' = a,
p' = v, integrated with a fine explicit step through every segment of the send pattern for each
basis input; and irregular send patterns like PX4's (8 and 16 ms telemetry intervals)."""

import math
import random

import pytest

from offboard.control.offset_free import OffsetFreeLaw
from offboard.control.params import DEFAULT


def simulate_basis(bounds, j, tau, dt=1e-5):
    """(P, V, A) at bounds[-1] for basis j (0: a(t0) = 1; k >= 1: input 1 on segment k - 1)."""
    p = v = 0.0
    a = 1.0 if j == 0 else 0.0
    for k in range(len(bounds) - 1):
        u = 1.0 if j == k + 1 else 0.0
        span = bounds[k + 1] - bounds[k]
        steps = max(1, round(span / dt))
        h = span / steps  # the segment in whole steps
        for _ in range(steps if span > 0.0 else 0):
            # midpoint step of the linear system
            a_mid = a + 0.5 * h * (u - a) / tau
            v_mid = v + 0.5 * h * a
            p += h * v_mid
            v += h * a_mid
            a += h * (u - a_mid) / tau
    return p, v, a


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_weights_match_a_plain_simulation_on_irregular_send_times(seed):
    """Setpoints sent at PX4-like irregular intervals (8 or 16 ms, jittered) over a 115 ms dead
    time: every weight equals the fine simulation's to 1e-6 (the simulation's own error)."""
    rng = random.Random(seed)
    law = OffsetFreeLaw(DEFAULT.position)
    tau, delay = 0.145, 0.115
    law._tau = tau
    t = 10.0
    t_eff = t - delay
    sends = []
    s = t_eff + rng.uniform(0.0, 0.008)
    while s < t:
        sends.append(s)
        s += rng.choice((0.008, 0.016)) + rng.uniform(-0.0005, 0.0005)
    hist = [(-math.inf, 0.0, 0.0, 0.0)] + [(x, 0.0, 0.0, 0.0) for x in sends]
    W = law._pred_weights(hist, t_eff, t)
    bounds = [t_eff] + sends + [t]
    assert len(W) == len(hist) + 1
    for j, w in enumerate(W):
        ref = simulate_basis(bounds, j, tau)
        assert w == pytest.approx(ref, abs=1e-6), j
