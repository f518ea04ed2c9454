"""Tests of the closed-loop simulation (offboard.evaluation.closed_loop) and of the measured facts the
default parameters rest on.

Evidence: analytic rigid-body motions for the plant, the project's one RK4 of eqs. 2-5
(`sitl.dynamics.rigid.rk4_step`, which the study steps with: constant thrust: z = 1/2 a t^2;
constant yaw torque from rest: psi = tau t^2 / (2 J)); for the closed loop, the figures of the
parameter study (README "Control core") as regression bounds, and the paper's section-5
disturbances by hand.
"""

from __future__ import annotations

import math

import pytest

from offboard.control.params import IDEALISED, PAPER
from offboard.control.position import PositionParams
from offboard.evaluation.closed_loop import SetpointDerivatives, helix, simulate, straight_line
from offboard.frames import GRAVITY_M_S2
from offboard.geometry import SphereZone
from sitl.disturbances import thrust_disturbance_n, torque_disturbance_nm
from sitl.dynamics.rigid import rk4_step

M, J = 1.5, (0.029, 0.029, 0.055)
REST = [0.0] * 12  # p, v, xi = (phi, theta, psi), Omega


def test_plant_constant_thrust_is_uniform_acceleration():
    """Level attitude, f = 2 m g for 1 s: z = 1/2 g t^2 = 4.903325 m, v_z = g (1e-9)."""
    s = REST
    for _ in range(500):
        s = rk4_step(s, 0.002, 2 * M * GRAVITY_M_S2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, M, J)
    assert s[2] == pytest.approx(0.5 * GRAVITY_M_S2, abs=1e-9)
    assert s[5] == pytest.approx(GRAVITY_M_S2, abs=1e-9)


def test_plant_constant_yaw_torque():
    """Hover thrust, tau_z = 0.011 N m from rest for 1 s: r = tau/J t = 0.2 rad/s,
    psi = tau t^2 / (2 J) = 0.1 rad (1e-9)."""
    s = REST
    for _ in range(500):
        s = rk4_step(s, 0.002, M * GRAVITY_M_S2, 0.0, 0.0, 0.011, 0.0, 0.0, 0.0, M, J)
    assert s[11] == pytest.approx(0.2, abs=1e-12)
    assert s[8] == pytest.approx(0.1, abs=1e-9)
    assert s[2] == pytest.approx(0.0, abs=1e-12)  # hover thrust, level: no climb


def test_paper_disturbances_by_hand():
    """Section 5: delta(t) = 0.06 (sin 2 pi t + sin pi t) N, tau_d(t) = 0.002 (sin t + sin t/2,
    cos t/2 - cos 0.8 t, sin t cos 0.8 t) N m. At t = 0.5 s: delta = 0.06 (0 + 1) = 0.06 N; at
    t = 0.25 s: delta = 0.06 (1 + sin(pi/4)) = 0.1024264 N; at t = pi s: tau_d =
    0.002 (0 + 1, 0 - cos 0.8 pi, 0) = (0.002, 0.0016180, 0)."""
    assert thrust_disturbance_n(0.5) == pytest.approx(0.06, abs=1e-12)
    assert thrust_disturbance_n(0.25) == pytest.approx(0.06 * (1.0 + math.sqrt(0.5)), abs=1e-12)
    assert torque_disturbance_nm(math.pi) == pytest.approx((0.002, 0.0016180340, 0.0), abs=1e-10)


def test_disturbances_act_on_the_study():
    """The same helix without the paper's disturbances tracks better (study: 7.4 mm with them),
    so the study does apply them."""
    on = simulate(helix(2.0), IDEALISED.position, IDEALISED.attitude, t_end_s=8.0)
    off = simulate(helix(2.0), IDEALISED.position, IDEALISED.attitude, t_end_s=8.0, disturbances=False)
    assert off.rmse_m(5.0) < 0.8 * on.rmse_m(5.0)


def test_setpoint_derivatives_of_a_parabola():
    """Samples of xi = (t^2, 0, 0.5 t) every 0.01 s up to t_k = 0.04: backward differences give
    xi'' = 2 and xi' = 2 t_k - 0.01 = 0.07 (by hand), and 5 ms later the extrapolation is
    0.0016 + 0.07 * 0.005 + 0.5 * 2 * 0.005^2 = 0.001975; the linear yaw is extrapolated exactly."""
    sd = SetpointDerivatives()
    for k in range(5):
        t = 0.01 * k
        sd.update(t, (t * t, 0.0, 0.5 * t))
    xi, d1, d2 = sd.at(0.045)
    assert d2[0] == pytest.approx(2.0, abs=1e-9)
    assert d1[0] == pytest.approx(0.07 + 2.0 * 0.005, abs=1e-9)
    assert xi[0] == pytest.approx(0.001975, abs=1e-12)
    assert xi[2] == pytest.approx(0.0225, abs=1e-12)


def test_default_tracks_helix():
    """The idealised preset (the law tuned on this study's plant), helix at 2 m/s with the paper's disturbances: no divergence and
    steady-state 3-D RMSE below 1 cm (study: 0.0071 m)."""
    r = simulate(helix(2.0), IDEALISED.position, IDEALISED.attitude, t_end_s=15.0)
    assert not r.diverged
    assert r.rmse_m(5.0) < 0.01


def test_paper_pairing_diverges():
    """The paper's h = 0.1 s / rho = 1.1 s (inner loop 11x slower than the outer one) diverges on
    the same flight (error > 50 m within 10 s)."""
    r = simulate(helix(2.0), PAPER.position, PAPER.attitude, t_end_s=10.0)
    assert r.diverged


@pytest.mark.parametrize("speed", [3.0, 10.0])
def test_barrier_keeps_clearance(speed):
    """Straight line 1 m off the centre of a 5 m sphere: the default exponential barrier keeps
    the clearance above 5 cm with the idealised preset (study: +0.109 m at 3 m/s, +1.35 m at 10 m/s)."""
    zone = (SphereZone((0.0, 1.0, 10.0), 5.0),)
    r = simulate(
        straight_line(speed), IDEALISED.position, IDEALISED.attitude, zone, t_end_s=60.0 / speed + 4.0
    )
    assert not r.diverged
    assert r.min_clearance_m() >= 0.05


def test_one_step_form_violates_zone_at_3_m_s():
    """The paper's one-step form on the same flight at 3 m/s enters the zone (study: -0.63 m),
    which is why it is not the default."""
    zone = (SphereZone((0.0, 1.0, 10.0), 5.0),)
    r = simulate(
        straight_line(3.0),
        PositionParams(h_s=0.8, zone_mode="one_step"),
        IDEALISED.attitude,
        zone,
        t_end_s=24.0,
    )
    assert r.min_clearance_m() < -0.3
    assert math.isfinite(r.rmse_m())
