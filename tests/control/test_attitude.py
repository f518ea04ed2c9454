"""Tests of the inner predictive attitude law (offboard.control.attitude).

Independent evidence used:
* a numpy re-derivation of the prediction (T from eq. 4, Tdot by complex-step differentiation,
  A = (rho^2/2) T J^-1) solved with `numpy.linalg.solve` (unconstrained law);
* scipy.optimize.lsq_linear (BVLS) on the same least-squares problem with bounds (torque box);
* the analytic solution of eq. 39-40, eps(t) = e^{-t/rho} (eps0 cos(t/rho) + (rho eps0' + eps0)
  sin(t/rho)), against an RK4 integration of the rigid body (eq. 2b, 3b) written in the test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from offboard.control.attitude import PITCH_GUARD_RAD, AttitudeParams, attitude_step, box_lsq
from offboard.errors import ConfigError

J = (0.029, 0.029, 0.055)


def T_np(phi, theta):
    """Eq. 4 (works for complex arguments, for the complex-step derivative)."""
    sf, cf = np.sin(phi), np.cos(phi)
    ct, tt = np.cos(theta), np.tan(theta)
    return np.array([[1, sf * tt, cf * tt], [0 * phi, cf, -sf], [0 * phi, sf / ct, cf / ct]])


def prediction(xi, om, xid, xidd, xiddd, rho, inertia):
    """(A, r) of the cost 1/2|A tau - r|^2 = 1/2|eps(t+rho)|^2, derived independently."""
    xi, om = np.asarray(xi, float), np.asarray(om, float)
    Jm = np.diag(inertia)
    T = T_np(xi[0], xi[1]).astype(float)
    xidot = T @ om
    hstep = 1e-30
    Tdot = T_np(xi[0] + 1j * hstep * xidot[0], xi[1] + 1j * hstep * xidot[1]).imag / hstep
    f = -np.linalg.solve(Jm, np.cross(om, Jm @ om))
    eps = xi - np.asarray(xid, float)
    eps[2] = (eps[2] + math.pi) % (2 * math.pi) - math.pi
    w = eps + rho * (xidot - xidd) + 0.5 * rho**2 * (Tdot @ om + T @ f - np.asarray(xiddd, float))
    A = 0.5 * rho**2 * T @ np.linalg.inv(Jm)
    return A, -w


def random_case(rng, max_tilt=1.2):
    xi = rng.uniform([-max_tilt, -max_tilt, -math.pi], [max_tilt, max_tilt, math.pi])
    om = rng.normal(0.0, 2.0, 3)
    xid = xi + rng.normal(0.0, 0.4, 3)
    xidd = rng.normal(0.0, 1.0, 3)
    xiddd = rng.normal(0.0, 3.0, 3)
    return xi, om, xid, xidd, xiddd


def test_unconstrained_matches_numpy_solve():
    """With limits far away, tau equals A^-1 r from the independent numpy derivation (1e-9 rel)."""
    rng = np.random.default_rng(1)
    params = AttitudeParams(0.2, J, (1e6, 1e6, 1e6))
    for _ in range(500):
        case = random_case(rng)
        out = attitude_step(*case, params)
        A, r = prediction(*case, 0.2, J)
        ref = np.linalg.solve(A, r)
        assert not any(out.saturated)
        assert out.torque_flu_nm == pytest.approx(tuple(ref), rel=1e-9, abs=1e-12)
        assert out.torque_flu_nm == out.torque_unconstrained_flu_nm


def test_torque_box_matches_scipy_lsq_linear():
    """On 3000 random states with tight limits (most saturate), tau equals scipy's BVLS
    solution of min 1/2|A tau - r|^2 s.t. the box, to 1e-8 N m."""
    rng = np.random.default_rng(2)
    n_sat = 0
    worst = 0.0
    for _ in range(3000):
        case = random_case(rng)
        tmax = tuple(rng.uniform(0.05, 0.5, 3))
        params = AttitudeParams(float(rng.uniform(0.1, 1.2)), J, tmax)
        out = attitude_step(*case, params)
        A, r = prediction(*case, params.rho_s, J)
        ref = lsq_linear(
            A, r, bounds=(-np.array(tmax), np.array(tmax)), method="bvls", tol=1e-14, lsmr_tol=None
        ).x
        worst = max(worst, float(np.max(np.abs(np.array(out.torque_flu_nm) - ref))))
        n_sat += any(out.saturated)
    assert worst <= 1e-8
    assert n_sat > 2000  # the box was active in most cases


def test_exact_box_solution_is_not_clipping():
    """Hand-checkable case where clipping is not optimal: the exact solution's cost (numpy) is
    lower than the clipped torque's, and one axis is left free off its clip value."""
    rng = np.random.default_rng(3)
    found = False
    for _ in range(200):
        case = random_case(rng)
        params = AttitudeParams(0.3, J, (0.1, 0.1, 0.1))
        out = attitude_step(*case, params)
        clipped = np.clip(out.torque_unconstrained_flu_nm, -0.1, 0.1)
        A, r = prediction(*case, 0.3, J)
        cost = lambda t: 0.5 * float(np.sum((A @ t - r) ** 2))  # noqa: E731, B023 -- used within this iteration
        if np.max(np.abs(clipped - out.torque_flu_nm)) > 1e-3:
            assert cost(np.array(out.torque_flu_nm)) < cost(clipped)
            found = True
            break
    assert found


def test_box_lsq_multipliers_satisfy_kkt():
    """KKT of box_lsq's result checked directly: G(x - tu) + lambda_up - lambda_low = 0."""
    rng = np.random.default_rng(4)
    for _ in range(500):
        M = rng.normal(size=(3, 3))
        G = M.T @ M + 0.1 * np.eye(3)
        tu = rng.normal(0, 3, 3)
        x, lam, pat = box_lsq(tuple(tu), G.tolist(), (-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))
        grad = G @ (np.array(x) - tu)
        signed = np.array([lam[i] * (1 if pat[i] < 0 else -1) for i in range(3)])
        assert np.allclose(grad, signed, atol=1e-9)
        assert min(lam) >= 0.0


def rk4_closed_loop(params, xi0, om0, xid_fn, t_end, dt):
    """RK4 of eq. 2b + 3b with the control law evaluated at every stage (continuous law)."""
    Jm = np.array(params.inertia_kg_m2)

    def deriv(t, x):
        xi, om = x[:3], x[3:]
        xd, xdd, xddd = xid_fn(t)
        tau = np.array(attitude_step(tuple(xi), tuple(om), xd, xdd, xddd, params).torque_flu_nm)
        xidot = T_np(xi[0], xi[1]) @ om
        omdot = (-np.cross(om, Jm * om) + tau) / Jm
        return np.concatenate([xidot, omdot])

    x = np.concatenate([xi0, om0]).astype(float)
    t = 0.0
    out = [(t, x.copy())]
    for _ in range(int(round(t_end / dt))):
        k1 = deriv(t, x)
        k2 = deriv(t + dt / 2, x + dt / 2 * k1)
        k3 = deriv(t + dt / 2, x + dt / 2 * k2)
        k4 = deriv(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += dt
        out.append((t, x.copy()))
    return out


def test_closed_loop_follows_eq_39_40():
    """Unconstrained closed loop on the rigid body tracks a moving reference with
    eps(t) = e^{-t/rho}(eps0 cos(t/rho) + (rho eps0' + eps0) sin(t/rho)) to 1e-6 rad."""
    rho = 0.2
    params = AttitudeParams(rho, J, (1e6, 1e6, 1e6))

    def xid_fn(t):
        return (
            (0.2 * math.sin(t), 0.1 * math.cos(2 * t), 0.5 * t),
            (0.2 * math.cos(t), -0.2 * math.sin(2 * t), 0.5),
            (-0.2 * math.sin(t), -0.4 * math.cos(2 * t), 0.0),
        )

    xi0 = np.array([0.3, -0.2, 0.4])
    om0 = np.array([0.5, -0.3, 0.2])
    d0, dd0, _ = xid_fn(0.0)
    eps0 = xi0 - np.array(d0)
    epsdot0 = T_np(xi0[0], xi0[1]) @ om0 - np.array(dd0)
    worst = 0.0
    for t, x in rk4_closed_loop(params, xi0, om0, xid_fn, 2.0, 1e-3):
        eps = x[:3] - np.array(xid_fn(t)[0])
        ana = np.exp(-t / rho) * (eps0 * np.cos(t / rho) + (rho * epsdot0 + eps0) * np.sin(t / rho))
        worst = max(worst, float(np.max(np.abs(eps - ana))))
    assert worst < 1e-6


def test_pitch_at_90_deg_is_guarded_and_finite():
    """At pitch exactly +90 deg the output is finite and flagged pitch_guarded, and it equals
    the law evaluated at the guard pitch (89 deg) with the same pitch error (T evaluated at the
    guard, the error term unchanged)."""
    params = AttitudeParams(0.2, J, (0.2, 0.2, 0.2))
    om, z = (0.3, 0.1, -0.2), (0.0, 0.0, 0.0)
    out = attitude_step((0.1, math.pi / 2, 0.3), om, (0.0, 0.0, 0.0), z, z, params)
    at_guard = attitude_step(
        (0.1, PITCH_GUARD_RAD, 0.3), om, (0.0, PITCH_GUARD_RAD - math.pi / 2, 0.0), z, z, params
    )
    assert out.pitch_guarded and out.valid
    assert all(math.isfinite(v) for v in out.torque_flu_nm + out.torque_unconstrained_flu_nm)
    assert not at_guard.pitch_guarded
    assert out.torque_unconstrained_flu_nm == pytest.approx(at_guard.torque_unconstrained_flu_nm, rel=1e-12)
    assert out.torque_flu_nm == pytest.approx(at_guard.torque_flu_nm, rel=1e-12)


def test_nonfinite_input_gives_zero_torque_invalid():
    """A NaN in the state gives zero torque and valid=False, no exception."""
    params = AttitudeParams(0.2, J, (0.2, 0.2, 0.2))
    out = attitude_step(
        (float("nan"), 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), params
    )
    assert out.torque_flu_nm == (0.0, 0.0, 0.0)
    assert out.valid is False


def test_yaw_error_is_wrapped():
    """psi = pi - 0.01 against psi_d = -pi + 0.01 is an error of -0.02 rad, not 2 pi - 0.02:
    the torque equals the one for psi = 0, psi_d = 0.02."""
    params = AttitudeParams(0.5, J, (1e6, 1e6, 1e6))
    z = (0.0, 0.0, 0.0)
    a = attitude_step((0.0, 0.0, math.pi - 0.01), z, (0.0, 0.0, -math.pi + 0.01), z, z, params)
    b = attitude_step((0.0, 0.0, 0.0), z, (0.0, 0.0, 0.02), z, z, params)
    assert a.torque_flu_nm == pytest.approx(b.torque_flu_nm, abs=1e-12)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(rho_s=0.0, inertia_kg_m2=J, torque_max_nm=(0.2, 0.2, 0.2)), "rho_s"),
        (dict(rho_s=-1.0, inertia_kg_m2=J, torque_max_nm=(0.2, 0.2, 0.2)), "rho_s"),
        (
            dict(rho_s=0.2, inertia_kg_m2=(0.029, -0.029, 0.055), torque_max_nm=(0.2, 0.2, 0.2)),
            "inertia_kg_m2[1]",
        ),
        (dict(rho_s=0.2, inertia_kg_m2=J, torque_max_nm=(0.2, 0.2, 0.0)), "torque_max_nm[2]"),
        (dict(rho_s=0.2, inertia_kg_m2=(1.0, 2.0), torque_max_nm=(0.2, 0.2, 0.2)), "inertia_kg_m2"),
    ],
)
def test_attitude_params_validation_names_field(kwargs, field):
    """Each invalid parameter raises ConfigError naming the field."""
    with pytest.raises(ConfigError) as info:
        AttitudeParams(**kwargs)
    assert info.value.field == field


def test_attitude_params_from_dict_rejects_unknown_key():
    """from_dict: an unknown key is a ConfigError naming it, with the known keys listed."""
    with pytest.raises(ConfigError) as info:
        AttitudeParams.from_dict(
            {"rho_s": 0.2, "inertia_kg_m2": J, "torque_max_nm": J, "rho": 1}, prefix="attitude."
        )
    assert str(info.value) == ("attitude.rho: unknown key (known keys: inertia_kg_m2, rho_s, torque_max_nm)")
