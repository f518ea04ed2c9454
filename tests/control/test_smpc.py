"""The SMPC baseline law (`offboard.control.baselines.smpc`)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm, lstsq

from offboard.control.baselines.smpc import SMPCParams, reaching_reference, smpc_gains, smpc_step
from offboard.errors import ConfigError


def _exact_double_integrator(t):
    """Independent discretisation: matrix exponential of the continuous double integrator."""
    ac = np.array([[0.0, 1.0], [0.0, 0.0]])
    m = np.zeros((3, 3))
    m[:2, :2] = ac
    m[:2, 2] = [0.0, 1.0]
    em = expm(m * t)
    return em[:2, :2], em[:2, 2]


def test_closed_form_equals_independent_least_squares():
    """scipy lstsq on the stacked horizon cost (predictions built from expm powers) gives the
    same w as the closed form, to 1e-9."""
    p = SMPCParams(horizon_steps=15, effort_weight=1e-4, correction_time_constant_s=0.0)
    a, b = _exact_double_integrator(p.period_s)
    c = np.array([p.surface_slope_1_s, 1.0])
    rng = np.random.default_rng(3)
    for _ in range(50):
        x = rng.normal(size=2) * [2.0, 1.0]
        s0 = c @ x
        s_ref = reaching_reference(np.array([s0]), p)[:, 0]
        rows, rhs = [], []
        for j in range(1, p.horizon_steps + 1):
            aj = np.linalg.matrix_power(a, j)
            gj = sum(c @ np.linalg.matrix_power(a, i) @ b for i in range(j))
            rows.append([gj])
            rhs.append(s_ref[j - 1] - c @ aj @ x)
        rows.append([np.sqrt(p.effort_weight)])
        rhs.append(0.0)
        w_ref = lstsq(np.array(rows), np.array(rhs))[0][0]
        u, _, _ = smpc_step(np.array([x[0]]), np.array([x[1]]), np.array([0.0]), None, p)
        assert u[0] == pytest.approx(w_ref, abs=1e-9)


def test_gains_match_matrix_powers():
    """g_j = sum_{i<j} C A^i B against expm-built matrices."""
    p = SMPCParams(horizon_steps=8)
    a, b = _exact_double_integrator(p.period_s)
    c = np.array([p.surface_slope_1_s, 1.0])
    g = smpc_gains(p)
    for j in range(1, 9):
        ref = sum(c @ np.linalg.matrix_power(a, i) @ b for i in range(j))
        assert g.g[j - 1] == pytest.approx(ref, abs=1e-14)
        assert g.free_ed[j - 1] == pytest.approx((c @ np.linalg.matrix_power(a, j))[1], abs=1e-14)


def test_sliding_variable_and_error_converge_on_double_integrator():
    """Closed loop on the exact double integrator from e = 2 m: |s| falls into the quasi-sliding
    band (< 2 eps T) and the error then decays like exp(-c t): |e| < 1e-3 m after 10 s."""
    p = SMPCParams()
    a, b = _exact_double_integrator(p.period_s)
    x = np.array([2.0, 0.0])
    prev = None
    s_hist = []
    for _ in range(1000):
        u, s, prev = smpc_step(x[:1], x[1:], np.zeros(1), prev, p)
        s_hist.append(abs(s[0]))
        x = a @ x + b * u[0]
    assert max(s_hist[-300:]) < 2 * p.switching_gain_m_s2 * p.period_s
    assert abs(x[0]) < 1e-3


def test_feedback_correction_rejects_constant_disturbance():
    """A constant 0.5 m/s^2 unmodelled acceleration: with the correction the error is < 1 mm
    after 20 s (the estimate converges to d); without it the loop keeps an offset > 5 cm."""
    p = SMPCParams()
    a, b = _exact_double_integrator(p.period_s)

    def run(correct):
        x = np.array([0.0, 0.0])
        prev = None
        for _ in range(2000):
            u, _, nxt = smpc_step(x[:1], x[1:], np.zeros(1), prev, p)
            prev = nxt if correct else None
            x = a @ x + b * (u[0] + 0.5)
        return abs(x[0]), (prev.d_hat_m_s2[0] if correct else None)

    (with_corr, d_hat), (without, _) = run(True), run(False)
    assert with_corr < 1e-3
    assert d_hat == pytest.approx(0.5, abs=1e-3)
    assert without > 0.05


def test_bad_params_name_the_field():
    """q T >= 1 makes the reaching law overshoot: refused naming reach_rate_1_s."""
    with pytest.raises(ConfigError, match=r"smpc.reach_rate_1_s: q\*T = 1 must be < 1"):
        SMPCParams(reach_rate_1_s=100.0, period_s=0.01)
    with pytest.raises(ConfigError, match=r"smpc.horizon_steps"):
        SMPCParams(horizon_steps=0)


def test_constrained_command_passes_a_free_demand_through():
    """Far from zones and limits, the constraint stage returns the demand unchanged and the
    thrust vector u + g e3 (analytic)."""
    from offboard.control.baselines.smpc import constrained_command
    from offboard.control.position import PositionParams
    from offboard.control.types import Reference, VehicleState
    from offboard.frames import GRAVITY_M_S2

    st = VehicleState(t_s=0.0, p_enu_m=(1.0, 2.0, 10.0), v_enu_m_s=(0.5, 0.0, 0.0))
    out = constrained_command(
        st, Reference(p_enu_m=(0.0, 0.0, 10.0)), (0.3, -0.2, 0.1), PositionParams(h_s=0.8), ()
    )
    assert out.accel_enu_m_s2 == pytest.approx((0.3, -0.2, 0.1), abs=1e-12)
    assert out.thrust_enu_m_s2 == pytest.approx((0.3, -0.2, 0.1 + GRAVITY_M_S2), abs=1e-12)


def test_constrained_command_respects_a_zone_ahead():
    """Flying at 5 m/s straight at a sphere 1 m ahead, a demand to keep going is bent by the
    zone's barrier row: the projected command has a braking component (u_x < 0) and the active
    set names the zone."""
    from offboard.control.baselines.smpc import constrained_command
    from offboard.control.position import PositionParams
    from offboard.control.types import Reference, VehicleState
    from offboard.geometry import SphereZone

    zone = SphereZone(center_enu_m=(3.0, 0.0, 10.0), radius_m=2.0, name="ball")
    st = VehicleState(t_s=0.0, p_enu_m=(0.0, 0.0, 10.0), v_enu_m_s=(5.0, 0.0, 0.0))
    out = constrained_command(
        st, Reference(p_enu_m=(10.0, 0.0, 10.0)), (2.0, 0.0, 0.0), PositionParams(h_s=0.8), (zone,)
    )
    assert out.accel_enu_m_s2[0] < 0.0
    assert "zone:ball" in out.active


def test_applied_memory_prevents_correction_windup():
    """A constraint stage that holds the command at 0 (vehicle resting against a zone, e = 1 m):
    with the one-step prediction from the applied acceleration the disturbance estimate stays
    0 (nothing unmodelled happened); from the raw demand it winds up to the demand's size."""
    from offboard.control.baselines.smpc import applied_memory

    p = SMPCParams()
    g = smpc_gains(p)
    e, ed = np.array([1.0]), np.array([0.0])
    mem_ok = mem_raw = None
    for _ in range(300):
        u, _, m = smpc_step(e, ed, np.zeros(1), mem_ok, p, g)
        mem_ok = applied_memory(m, e, ed, np.zeros(1), g)
        _, _, mem_raw = smpc_step(e, ed, np.zeros(1), mem_raw, p, g)
    assert abs(mem_ok.d_hat_m_s2[0]) < 1e-12
    assert abs(mem_raw.d_hat_m_s2[0]) > 0.5 * abs(u[0])
