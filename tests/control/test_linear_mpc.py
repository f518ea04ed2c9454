"""The OSQP linear MPC baseline against an independent solve of the same QP."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("osqp", reason="linear MPC needs the optional extra `mpc` (osqp)")

from scipy.optimize import minimize

from offboard.control.baselines.linear_mpc import LinearMPC, LinearMPCParams
from offboard.geometry import SphereZone, signed_distance


def _condensed(params, x0):
    """Independent condensed form: x_j = A^j x0 + sum A^(j-1-i) B w_i (numpy matrix powers)."""
    n, t = params.horizon_steps, params.step_s
    i3 = np.eye(3)
    a = np.block([[i3, t * i3], [np.zeros((3, 3)), i3]])
    b = np.vstack([0.5 * t * t * i3, t * i3])
    sx = np.vstack([np.linalg.matrix_power(a, j) for j in range(1, n + 1)])
    su = np.zeros((6 * n, 3 * n))
    for j in range(1, n + 1):
        for i in range(j):
            su[6 * (j - 1) : 6 * j, 3 * i : 3 * i + 3] = np.linalg.matrix_power(a, j - 1 - i) @ b
    q = np.diag([params.q_pos] * 3 + [params.q_vel] * 3)
    qbar = np.kron(np.eye(n), q)
    qbar[-6:, -6:] = params.terminal_weight * q
    return sx, su, qbar


def test_unconstrained_solution_equals_normal_equations():
    """Far from zones and inside the box, w_0 equals the analytic least-squares optimum
    (normal equations of the condensed QP) to 1e-3 m/s^2 (OSQP tolerance 1e-5)."""
    p = LinearMPCParams()
    mpc = LinearMPC(p)
    e, ed = np.array([0.3, -0.2, 0.1]), np.array([0.0, 0.1, -0.05])
    u, diag = mpc.solve(e, ed, np.zeros(3), e, np.zeros(3), np.zeros(3))
    sx, su, qbar = _condensed(p, np.r_[e, ed])
    h = su.T @ qbar @ su + p.r_accel * np.eye(3 * p.horizon_steps)
    w = np.linalg.solve(h, -su.T @ qbar @ sx @ np.r_[e, ed])
    assert diag["status"] == "solved"
    assert u == pytest.approx(w[:3], abs=1e-3)


def test_zone_constraint_matches_independent_slsqp():
    """A sphere between the vehicle and its reference: OSQP's w_0 equals scipy SLSQP's on the
    same linearised-zone QP (to 2e-2 m/s^2), and the zone row is active (the predicted path
    touches the tangent plane)."""
    p = LinearMPCParams(horizon_steps=10, step_s=0.1)
    zone = SphereZone(center_enu_m=(2.0, 0.0, 5.0), radius_m=1.0)
    mpc = LinearMPC(p, [zone])
    pos = np.array([0.0, 0.0, 5.0])
    ref = np.array([4.0, 0.0, 5.0])
    e, ed = pos - ref, np.zeros(3)
    u, _ = mpc.solve(e, ed, np.zeros(3), pos, ref, np.zeros(3))
    sx, su, qbar = _condensed(p, np.r_[e, ed])
    x0 = np.r_[e, ed]
    h = su.T @ qbar @ su + p.r_accel * np.eye(3 * p.horizon_steps)
    f = su.T @ qbar @ sx @ x0
    d0, g = signed_distance(zone, pos)
    g = np.asarray(g)
    cons = []
    for j in range(p.horizon_steps):
        rows = su[6 * j : 6 * j + 3]
        free = (sx @ x0)[6 * j : 6 * j + 3]
        cons.append(
            {"type": "ineq", "fun": (lambda w, rows=rows, free=free: d0 + g @ (ref + free + rows @ w - pos))}
        )
    lo, hi = mpc.accel_bounds()
    bounds = list(zip(np.tile(lo, p.horizon_steps), np.tile(hi, p.horizon_steps)))
    sol = minimize(
        lambda w: 0.5 * w @ h @ w + f @ w,
        np.zeros(3 * p.horizon_steps),
        jac=lambda w: h @ w + f,
        constraints=cons,
        bounds=bounds,
        method="SLSQP",
        options={"maxiter": 500, "ftol": 1e-12},
    )
    assert sol.success
    assert u == pytest.approx(sol.x[:3], abs=2e-2)
    last = (sx @ x0)[-6:-3] + su[-6:-3] @ sol.x
    assert d0 + g @ (ref + last - pos) == pytest.approx(0.0, abs=1e-4)


def test_box_limits_hold():
    """A 50 m error saturates the acceleration box: |u| within the tilt/thrust box."""
    p = LinearMPCParams()
    mpc = LinearMPC(p)
    u, _ = mpc.solve([50.0, -50.0, 50.0], [0, 0, 0], [0, 0, 0], [50.0, -50.0, 50.0], [0, 0, 0], [0, 0, 0])
    lo, hi = mpc.accel_bounds()
    assert np.all(u >= lo - 1e-4) and np.all(u <= hi + 1e-4)
    assert u[0] == pytest.approx(lo[0], abs=1e-3)
