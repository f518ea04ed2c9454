"""The offset-free, lag-aware predictive law (offboard.control.offset_free).

Independent evidence: the analytic closed loop of the relative-degree-3 law (the cubic
s^3 + (3/h) s^2 + (6/h^2) s + 6/h^3, integrated here with scipy's matrix exponential), a
translational plant written here (first-order lag, dead time, drag, constant disturbance) that
the law does not share code with, and the constraint rows recomputed by hand.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from offboard.control.interface import PredictiveController
from offboard.control.position import PositionParams
from offboard.control.types import Reference, VehicleState
from offboard.frames import GRAVITY_M_S2 as G
from offboard.geometry import SphereZone

DT = 0.001


def _accel_of(out) -> tuple[float, float, float]:
    return out.accel_enu_m_s2


def fly(
    params: PositionParams,
    ref_fn,
    t_end: float,
    *,
    tau: float,
    dead: float = 0.0,
    drag: float = 0.0,
    dist=(0.0, 0.0, 0.0),
    p0=(0.0, 0.0, 5.0),
    v0=(0.0, 0.0, 0.0),
    dt_c: float = DT,
    zones=(),
):
    """A translational plant independent of the law: v' = a + dist - drag v, a' = (u(t - dead)
    - a) / tau (exact exponential over each 1 ms step), the law called every `dt_c`.
    Returns (times, positions, velocities, controller)."""
    ctl = PredictiveController(params, zones)
    p, v, a = np.array(p0, float), np.array(v0, float), np.zeros(3)
    queue: list[tuple[float, np.ndarray]] = []
    u_now = np.zeros(3)
    ts, ps, vs = [], [], []
    n_c = max(1, int(round(dt_c / DT)))
    dist_v = np.array(dist, float)
    for k in range(int(round(t_end / DT))):
        t = k * DT
        if k % n_c == 0:
            out = ctl.update(VehicleState(t, tuple(p), tuple(v)), ref_fn(t))
            queue.append((t + dead, np.array(_accel_of(out))))
            ts.append(t)
            ps.append(p.copy())
            vs.append(v.copy())
        while queue and queue[0][0] <= t + 1e-12:
            u_now = queue.pop(0)[1]
        # exact over the step: a -> u_now with time constant tau; v, p by the exact integrals
        f = math.exp(-DT / tau)
        i1 = tau * (1 - f)
        i2 = tau * (DT - i1)
        acc_lin = u_now + dist_v - drag * v
        p = p + v * DT + acc_lin * DT * DT / 2 + (a - u_now) * i2
        v = v + acc_lin * DT + (a - u_now) * i1
        a = u_now + (a - u_now) * f
    return np.array(ts), np.array(ps), np.array(vs), ctl


def test_lag_aware_law_matches_the_analytic_cubic_closed_loop():
    """With the plant exactly the law's model (lag tau, no drag, no delay, no observer), the error
    from a 0.3 m offset (small enough that no limit is reached) follows e''' + (3/h) e'' + (6/h^2) e' + (6/h^3) e = 0 from e = 1, e' = 0,
    e'' = 0 (the achieved acceleration starts at 0): the solution by matrix exponential matches
    to 1 mm over 3 s (1 ms steps; the zero-order hold accounts for 0.4 mm)."""
    h, tau = 0.4, 0.15
    params = PositionParams(h_s=h, lag_tau_s=tau)
    ts, ps, _, _ = fly(params, lambda t: Reference((0.0, 0.0, 5.0)), 3.0, tau=tau, p0=(0.3, 0.0, 5.0))
    A = np.array([[0, 1, 0], [0, 0, 1], [-6 / h**3, -6 / h**2, -3 / h]])
    expected = np.array([(expm(A * t) @ np.array([0.3, 0.0, 0.0]))[0] for t in ts])
    err = ps[:, 0] - expected
    assert np.max(np.abs(err)) < 1e-3  # 0.3 % of the step: the 1 ms zero-order hold
    assert abs(ps[-1, 0]) < 0.006  # it converges (a check that the comparison is not vacuous)


def test_cubic_closed_loop_is_stable_for_every_horizon():
    """Routh on s^3 + (3/h) s^2 + (6/h^2) s + 6/h^3: (3/h)(6/h^2) = 18/h^3 > 6/h^3 for all h > 0;
    the roots computed numerically all have negative real parts for h from 0.05 to 5 s."""
    for h in np.geomspace(0.05, 5.0, 25):
        roots = np.roots([1.0, 3 / h, 6 / h**2, 6 / h**3])
        assert np.all(roots.real < 0)


def _circle(r=3.0, speed=2.0, z=5.0):
    w = speed / r

    def ref(t):
        c, s = math.cos(w * t), math.sin(w * t)
        return Reference(
            (r * c, r * s, z), (-r * w * s, r * w * c, 0.0), (-r * w * w * c, -r * w * w * s, 0.0)
        )

    return ref


def _steady_rmse(ts, ps, ref_fn, t0):
    m = ts >= t0
    e = [np.linalg.norm(p - np.array(ref_fn(t).p_enu_m)) for t, p in zip(ts[m], ps[m])]
    return float(np.sqrt(np.mean(np.square(e))))


def test_observer_removes_a_constant_disturbance_offset():
    """A constant 0.8 m/s^2 push (wind, a hover-thrust error) on a hover: with the observer off
    the law settles where its prediction balances, e = d h^2 / 2 (at rest the achieved
    acceleration is -d, which the law takes for its own: 0.064 m at h = 0.4 s); with the
    observer on (4 rad/s) the offset goes below 0.5 mm."""
    h, tau = 0.4, 0.15
    d = (0.8, 0.0, 0.0)

    def ref(t: float) -> Reference:
        return Reference((0.0, 0.0, 5.0))

    off = PositionParams(h_s=h, lag_tau_s=tau)
    on = PositionParams(h_s=h, lag_tau_s=tau, observer_bandwidth_rad_s=4.0)
    _, ps_off, _, _ = fly(off, ref, 8.0, tau=tau, dist=d, dt_c=0.01)
    _, ps_on, _, ctl = fly(on, ref, 8.0, tau=tau, dist=d, dt_c=0.01)
    assert ps_off[-1, 0] == pytest.approx(0.8 * h**2 / 2, rel=0.02)
    assert abs(ps_on[-1, 0]) < 5e-4
    assert ctl.observer.d_hat[0] == pytest.approx(0.8, abs=0.01)


def test_drag_estimate_converges_and_removes_the_lag_on_a_circle():
    """On a circle (r 3 m, 2 m/s) with drag 1/s, lag 0.13 s and 45 ms dead time (the real PX4's
    figures, docs/DESIGN.md 3b), the paper's law (h 0.8) lags by ~0.5 m; the offset-free law with
    the online drag estimate ends within 10 % of the true coefficient and tracks to < 20 mm."""
    ref = _circle()
    plant = dict(tau=0.13, dead=0.045, drag=1.0, dt_c=0.01, p0=(3.0, 0.0, 5.0), v0=(0.0, 2.0, 0.0))
    ts, ps, _, _ = fly(PositionParams(h_s=0.8), ref, 20.0, **plant)
    assert _steady_rmse(ts, ps, ref, 10.0) > 0.4
    params = PositionParams(
        h_s=0.35, lag_tau_s=0.13, delay_s=0.045, observer_bandwidth_rad_s=4.0, drag_adapt=20.0
    )
    ts, ps, _, ctl = fly(params, ref, 30.0, **plant)
    assert ctl.observer.drag == pytest.approx(1.0, rel=0.1)
    assert _steady_rmse(ts, ps, ref, 20.0) < 0.02


def test_zone_rows_hold_with_the_disturbance_in_them():
    """The command returned with an active zone row meets n^T (u + D) >= b exactly, with D the
    law's disturbance estimate and (n, b) the barrier row recomputed here for the sphere at the
    predicted state (no delay, so the state is the measured one)."""
    params = PositionParams(h_s=0.4, lag_tau_s=0.15, observer_bandwidth_rad_s=4.0, drag_per_s=0.5)
    zone = SphereZone((6.0, 0.0, 5.0), 2.0, "s")
    ctl = PredictiveController(params, [zone])
    p, v = (2.5, 0.0, 5.0), (1.5, 0.0, 0.0)
    out = ctl.update(VehicleState(0.0, p, v), Reference((10.0, 0.0, 5.0)))
    assert out.diagnostics.active_constraints == ("zone:s",)
    D = out.diagnostics.disturbance_enu_m_s2
    assert pytest.approx((-0.75, 0.0, 0.0)) == D  # -c v, no d_hat yet
    r = np.array(p) - np.array(zone.center_enu_m)
    n = r / np.linalg.norm(r)
    w = params.barrier_omega_rad_s
    H = r @ r - zone.radius_m**2
    b = -(np.dot(v, v) + 2 * w * (r @ v) + 0.5 * w * w * H) / np.linalg.norm(r)
    u = np.array(out.accel_enu_m_s2)
    assert n @ (u + np.array(D)) == pytest.approx(b, abs=1e-9)


def test_reset_clears_the_estimates():
    """After reset the disturbance estimate is 0 and the drag estimate is back at its prior."""
    params = PositionParams(
        h_s=0.4, lag_tau_s=0.15, observer_bandwidth_rad_s=4.0, drag_per_s=0.3, drag_adapt=5.0
    )
    _, _, _, ctl = fly(
        params, lambda t: Reference((0.0, 0.0, 5.0)), 2.0, tau=0.15, dist=(0.5, 0.0, 0.0), dt_c=0.01
    )
    assert abs(ctl.observer.d_hat[0]) > 0.1
    ctl.reset()
    assert ctl.observer.d_hat == (0.0, 0.0, 0.0)
    assert ctl.observer.drag == 0.3


def test_observer_holds_on_the_ground():
    """Resting on the ground (position pinned, velocity 0) under a climb command, the observer
    learns nothing: the ground reaction is not a disturbance to cancel after lift-off."""
    params = PositionParams(h_s=0.4, lag_tau_s=0.15, observer_bandwidth_rad_s=4.0)
    ctl = PredictiveController(params)
    ctl.reset(on_ground=True)
    for k in range(200):
        ctl.update(VehicleState(k * 0.01, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), Reference((0.0, 0.0, 0.1)))
    assert ctl.observer.d_hat == (0.0, 0.0, 0.0)


def test_paper_law_unchanged_when_the_additions_are_off():
    """With lag, delay, observer and drag all 0 the controller is the stateless paper law: the
    same output as the plain law for the same input, and no observer."""
    from offboard.control.position import position_step

    params = PositionParams(h_s=0.8)
    ctl = PredictiveController(params)
    assert ctl.observer is None
    s, r = VehicleState(1.0, (1.0, 2.0, 3.0), (0.5, -0.2, 0.1)), Reference((0.0, 0.0, 5.0))
    assert ctl.update(s, r).accel_enu_m_s2 == position_step(s, r, params).accel_enu_m_s2


def test_bad_input_gives_the_hover_command_without_raising():
    """A NaN position gives a level hover command flagged invalid (the control loop never sees
    an exception), and the observer is not corrupted by it."""
    params = PositionParams(h_s=0.4, lag_tau_s=0.15, observer_bandwidth_rad_s=4.0)
    ctl = PredictiveController(params)
    out = ctl.update(VehicleState(0.0, (math.nan, 0.0, 1.0), (0.0, 0.0, 0.0)), Reference((0.0, 0.0, 1.0)))
    assert out.diagnostics.valid is False
    assert out.target.thrust_norm == params.hover_thrust_norm
    assert all(math.isfinite(x) for x in ctl.observer.d_hat)


def test_hover_thrust_at_rest_on_target():
    """At rest on the reference with no disturbance, the command is hover: u = 0, thrust =
    hover_thrust_norm (the g e3 map is the same as the paper's law)."""
    params = PositionParams(h_s=0.4, lag_tau_s=0.15, delay_s=0.05, observer_bandwidth_rad_s=4.0)
    ctl = PredictiveController(params)
    out = ctl.update(VehicleState(0.0, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0)), Reference((0.0, 0.0, 5.0)))
    assert out.accel_enu_m_s2 == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert out.target.thrust_norm == pytest.approx(params.hover_thrust_norm)
    assert G > 0


@pytest.mark.parametrize(
    "speed, omega, x", [(0.5, 4.0, 6.8), (3.0, math.e * 4.0 / 3.0, 5.0), (12.0, 1.0, 5.0)]
)
def test_speed_aware_barrier_rate(speed, omega, x):
    """The speed-aware barrier's row for a sphere approached at `speed` equals the exponential
    barrier written out here with w = clamp(e a_b / s, w_min, w_max) (a_b 4 m/s^2, w 1..4):
    the fast rate for a slow approach, e a_b / s in between, the base rate for a fast one."""
    from offboard.control.position import position_step

    params = PositionParams(
        h_s=0.8, barrier_braking_m_s2=4.0, barrier_omega_rad_s=1.0, barrier_omega_max_rad_s=4.0
    )
    zone = SphereZone((10.0, 0.0, 5.0), 3.0, "s")
    p, v = (x, 0.0, 5.0), (speed, 0.0, 0.0)
    out = position_step(
        VehicleState(0.0, p, v), Reference((30.0, 0.0, 5.0), (speed, 0.0, 0.0)), params, [zone]
    )
    assert out.active == ("zone:s",)
    r = np.array(p) - np.array(zone.center_enu_m)
    H = r @ r - zone.radius_m**2
    b = -(speed**2 + 2 * omega * (r @ np.array(v)) + 0.5 * omega**2 * H) / np.linalg.norm(r)
    n = r / np.linalg.norm(r)
    assert n @ np.array(out.accel_enu_m_s2) == pytest.approx(b, abs=1e-9)


def test_clock_going_back_does_not_keep_the_old_setpoints():
    """After the state's clock jumps back 10 s (an autopilot reboot), the next steps behave as
    on the new clock: the output 1 s later equals that of a controller that only ever saw the
    new clock from the same last command on (the old clock's setpoints no longer count), and
    the pending-setpoint history stays as short as at a steady 100 Hz (5 setpoints over the
    45 ms dead time), not the 1,000 of the 10 s."""
    params = PositionParams(h_s=0.35, lag_tau_s=0.13, delay_s=0.045, observer_bandwidth_rad_s=0.0)
    ref = Reference((1.0, 0.0, 5.0))
    jumped = PredictiveController(params)
    for k in range(1000):
        jumped.update(VehicleState(10.0 + k * 0.01, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0)), ref)
    outs = [
        jumped.update(VehicleState(1.0 + k * 0.01, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0)), ref) for k in range(100)
    ]
    fresh = PredictiveController(params)
    for k in range(1000):
        fresh.update(VehicleState(-9.0 + k * 0.01, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0)), ref)
    fresh_outs = [
        fresh.update(VehicleState(1.0 + k * 0.01, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0)), ref) for k in range(100)
    ]
    assert outs[-1].target.q_enu_flu == pytest.approx(fresh_outs[-1].target.q_enu_flu, abs=1e-9)
    assert outs[-1].target.thrust_norm == pytest.approx(fresh_outs[-1].target.thrust_norm, abs=1e-9)
    assert len(jumped._of._hist) <= 6
