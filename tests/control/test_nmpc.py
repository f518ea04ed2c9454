"""The nonlinear MPC baseline (offboard.control.baselines.nmpc), checked independently.

1. Double integrator, no zones, limits far away: the NMPC's first move equals the first move of
   the same finite-horizon LQ problem solved here as a dense least-squares problem in numpy.
2. One sphere ahead: every predicted node of the solved plan keeps the margin.
3. An iteration budget of one: the solver fails to converge, the shifted-plan fallback
   engages, and the vehicle (a point mass with the model's lag, flown here) still keeps out.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("casadi")

from offboard.control.baselines.nmpc import NMPCController, NMPCParams, discretise
from offboard.control.position import PositionParams
from offboard.control.types import Reference, VehicleState
from offboard.geometry import SphereZone, min_clearance

LOOSE = PositionParams(h_s=0.35, tilt_max_deg=80.0, thrust_max_norm=1.0, hover_thrust_norm=0.2)


def _dense_lq_first_move(x0, n, t, q_pos, q_vel, r, w_n):
    """min sum_{j=1..N} w_j x_j' Q x_j + r sum |u_j|^2, x_{j+1} = A x_j + B u_j (double
    integrator, exact ZOH), as one least-squares problem in the stacked inputs."""
    i3 = np.eye(3)
    a = np.block([[i3, t * i3], [np.zeros((3, 3)), i3]])
    b = np.vstack([0.5 * t * t * i3, t * i3])
    # x_j = A^j x0 + sum_{k<j} A^{j-1-k} B u_k
    rows_m, rows_c = [], []
    for j in range(1, n + 1):
        m = np.zeros((6, 3 * n))
        for k in range(j):
            m[:, 3 * k : 3 * k + 3] = np.linalg.matrix_power(a, j - 1 - k) @ b
        w = w_n if j == n else 1.0
        sq = np.sqrt(w * np.array([q_pos] * 3 + [q_vel] * 3))
        rows_m.append(sq[:, None] * m)
        rows_c.append(sq * (np.linalg.matrix_power(a, j) @ x0))
    big_m = np.vstack(rows_m + [math.sqrt(r) * np.eye(3 * n)])
    big_c = np.concatenate(rows_c + [np.zeros(3 * n)])
    u, *_ = np.linalg.lstsq(big_m, -big_c, rcond=None)
    return u[:3]


def test_double_integrator_first_move_equals_dense_lq():
    par = NMPCParams(
        lag_tau_s=0.0,
        delay_s=0.0,
        drag_per_s=0.0,
        observer_bandwidth_rad_s=0.0,
        horizon_steps=15,
        step_s=0.05,
        max_iter=100,
    )
    ctl = NMPCController(par, LOOSE, ())
    p0, v0 = (0.3, -0.2, 0.1), (0.1, 0.2, -0.1)
    out = ctl.update(VehicleState(0.0, p0, v0), Reference((0.0, 0.0, 0.0)))
    assert out.diagnostics.valid
    assert not out.diagnostics.tilt_limited and not out.diagnostics.thrust_limited
    x0 = np.r_[p0, v0]
    want = _dense_lq_first_move(
        x0, par.horizon_steps, par.step_s, par.q_pos, par.q_vel, par.r_accel, par.terminal_weight
    )
    np.testing.assert_allclose(out.accel_enu_m_s2, want, atol=2e-4)


def test_discretisation_is_exact_for_the_lag_model():
    """The lag + drag blocks against a fine Euler integration of the ODE."""
    a, b, e = discretise(0.13, 1.0, 0.05)
    x = np.r_[0.0, 0.0, 0.0, 1.0, -1.0, 0.5, 0.2, 0.0, -0.3]
    u, d = np.array([1.0, -2.0, 0.5]), np.array([0.1, 0.0, -0.2])
    y, h = x.copy(), 1e-5
    for _ in range(5000):
        _p, v, ac = y[:3], y[3:6], y[6:]
        y = y + h * np.r_[v, ac - v + d, (u - ac) / 0.13]
    np.testing.assert_allclose(a @ x + b @ u + e @ d, y, atol=1e-4)


SPHERE = SphereZone((6.0, 0.0, 5.0), 2.0, "ball")


def test_predicted_plan_keeps_the_margin_at_every_node():
    pp = PositionParams(h_s=0.35, zone_margin_m=0.2)
    par = NMPCParams(delay_s=0.0, observer_bandwidth_rad_s=0.0, max_iter=100)
    ctl = NMPCController(par, pp, (SPHERE,))
    # 3 m/s straight at the sphere's centre (slightly off axis), the reference through it
    st = VehicleState(0.0, (1.5, 0.1, 5.0), (3.0, 0.0, 0.0))
    out = ctl.update(st, Reference((1.5, 0.0, 5.0), (3.0, 0.0, 0.0)))
    assert out.diagnostics.valid and not out.diagnostics.infeasible
    plan = ctl.mpc.states(ctl._plan_w)
    d = np.linalg.norm(plan[:, :3] - np.array(SPHERE.center_enu_m), axis=1)
    need = SPHERE.radius_m + pp.zone_margin_m
    assert np.all(d >= need - 1e-3), d.min()
    # the brake points beyond the last node (the fallback's stopping path) keep it too
    stop = [
        plan[-1, :3] + f * (par.brake_time_s + par.lag_tau_s) * plan[-1, 3:6] for f in (0.25, 0.5, 0.75, 1.0)
    ]
    d_stop = np.linalg.norm(np.array(stop) - np.array(SPHERE.center_enu_m), axis=1)
    assert np.all(d_stop >= need - 1e-3), d_stop.min()
    # ... and the zone matters: the constraint is active somewhere
    assert min(d.min(), d_stop.min()) < need + 0.05
    # the unconstrained reference would have gone through the centre
    assert np.all(ctl.mpc.slacks(ctl._plan_w) <= 1e-6)


def _fly(par, steps, zone, pp, cut_at=None):
    """Closed loop on the model (lag, drag) with 10 ms samples: a 4 m/s line through `zone`;
    from step `cut_at` on, the iteration budget is one."""
    ctl = NMPCController(par, pp, (zone,))
    a, b, _e = discretise(0.13, 1.0, 0.01)
    x = np.r_[0.0, 0.15, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    clear, labels = [], []
    for i in range(steps):
        t = i * 0.01
        if i == cut_at:
            ctl.mpc.set_iteration_budget(1)
        out = ctl.update(
            VehicleState(t, tuple(x[:3]), tuple(x[3:6])), Reference((4.0 * t, 0.0, 5.0), (4.0, 0.0, 0.0))
        )
        assert out.diagnostics.valid
        labels.append(out.diagnostics.active_constraints)
        x = a @ x + b @ np.asarray(out.accel_enu_m_s2)
        clear.append(min_clearance((zone,), tuple(x[:3])))
    return ctl, np.array(clear), labels, x


def test_one_iteration_budget_falls_back_and_keeps_out():
    pp = PositionParams(h_s=0.35, zone_margin_m=0.2)
    par = NMPCParams(delay_s=0.0, observer_bandwidth_rad_s=0.0, max_iter=20)
    # converged plans while approaching, then one iteration per step from 0.4 s on (the
    # vehicle 4.4 m from the sphere's surface at 4 m/s)
    ctl, clear, labels, x = _fly(par, 300, SPHERE, pp, cut_at=40)
    after = labels[40:]
    assert all("nmpc:not_converged" in lab for lab in after)
    n_fallback = sum("nmpc:fallback" in lab for lab in after)
    assert n_fallback >= 50  # the last converged plan, shifted, is flown (1 s of it at most)
    assert any("nmpc:brake" in lab for lab in after)  # ... then it runs out: braking
    assert ctl.fallback_steps == n_fallback
    assert clear.min() >= 0.0, clear.min()
    assert np.linalg.norm(x[3:6]) < 0.5  # stopped outside, not in the zone


def test_bad_input_gives_invalid_hover_and_params_are_checked():
    from offboard.errors import ConfigError

    ctl = NMPCController(NMPCParams(), PositionParams(h_s=0.35), ())
    out = ctl.update(VehicleState(0.0, (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0)), Reference((0.0, 0.0, 0.0)))
    assert not out.diagnostics.valid
    assert out.target.thrust_norm == pytest.approx(0.5)
    with pytest.raises(ConfigError) as exc:
        NMPCParams(horizon_steps=0)
    assert exc.value.field == "nmpc.horizon_steps"
    with pytest.raises(ConfigError):
        NMPCParams(solver="snopt")
