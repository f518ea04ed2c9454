"""Plant dynamics: the two backends against each other and against analytic solutions."""

from __future__ import annotations

import math

import pytest

from offboard.frames import GRAVITY_M_S2
from sitl.dynamics import make_dynamics
from sitl.vehicle import VehicleModel

DT = 1.0 / 300.0
MODEL = VehicleModel()
HOVER_N = MODEL.mass_kg * GRAVITY_M_S2


def _pulses(t: float, amp: float = 0.01):
    """Torque pulses (N m, FLU): roll doublet at 1 s, pitch doublet at 2 s, yaw pulse at 3 s."""
    return (
        amp if 1.0 <= t < 1.2 else (-amp if 1.2 <= t < 1.4 else 0.0),
        amp if 2.0 <= t < 2.2 else (-amp if 2.2 <= t < 2.4 else 0.0),
        amp if 3.0 <= t < 3.3 else 0.0,
    )


def _fly(name: str):
    d = make_dynamics(name, MODEL, DT)
    d.reset((0.0, 0.0, 10.0), 0.3)
    out = []
    for k in range(int(round(5.0 / DT))):
        d.step(HOVER_N, *_pulses(k * DT), DT)
        out.append(d.state())
    return out


def test_jsbsim_agrees_with_rigid_rk4_within_5_mm():
    """Independent evidence: JSBSim's integrator vs our RK4 of eqs. 2-5, same inputs (hover
    thrust, then roll/pitch/yaw torque pulses of 0.01 N m): position within 5 mm over 5 s
    while the pulses move the vehicle by more than a metre."""
    rigid, jsb = _fly("rigid"), _fly("jsbsim")
    err = max(math.dist(a.p_enu_m, b.p_enu_m) for a, b in zip(rigid, jsb))
    assert err <= 0.005
    assert math.dist(rigid[-1].p_enu_m, (0.0, 0.0, 10.0)) > 1.0
    att = max(max(abs(x - y) for x, y in zip(a.euler_rad, b.euler_rad)) for a, b in zip(rigid, jsb))
    assert att < 1e-3


@pytest.mark.parametrize("backend", ["rigid", "jsbsim"])
def test_constant_thrust_climb_matches_analytic(backend):
    """Analytic: level, thrust 1.2 m g from hover at 10 m -> z(t) = 10 + 0.1 g t^2 (1 s, 2 mm)."""
    d = make_dynamics(backend, MODEL, DT)
    d.reset((0.0, 0.0, 10.0), 0.0)
    for _ in range(300):
        d.step(1.2 * HOVER_N, 0.0, 0.0, 0.0, DT)
    s = d.state()
    assert s.p_enu_m[2] == pytest.approx(10.0 + 0.1 * GRAVITY_M_S2 * 1.0, abs=0.002)
    assert s.v_enu_m_s[2] == pytest.approx(0.2 * GRAVITY_M_S2, abs=1e-3)


@pytest.mark.parametrize("backend", ["rigid", "jsbsim"])
def test_yaw_torque_matches_analytic(backend):
    """Analytic: a yaw torque tau from rest gives r = tau t / Jz and psi = psi0 + tau t^2 / (2 Jz)
    (JSBSim: rate within 2e-4, its kg m^2 -> slug ft^2 constants; angle within 5e-4 rad, its
    rectangular attitude update lags by r dt / 2)."""
    d = make_dynamics(backend, MODEL, DT)
    d.reset((0.0, 0.0, 10.0), 0.0)
    tau = 0.01
    for _ in range(300):
        d.step(HOVER_N, 0.0, 0.0, tau, DT)
    s = d.state()
    jz = MODEL.inertia_kg_m2[2]
    assert s.omega_flu_rad_s[2] == pytest.approx(tau / jz, rel=1e-6 if backend == "rigid" else 2e-4)
    assert s.euler_rad[2] == pytest.approx(tau / (2 * jz), abs=1e-6 if backend == "rigid" else 5e-4)


@pytest.mark.parametrize("backend", ["rigid", "jsbsim"])
def test_starts_landed_and_stays_without_thrust(backend):
    """Ground contact: the vehicle starts landed (z = 0, on_ground) and rests there at zero thrust."""
    d = make_dynamics(backend, MODEL, DT)
    assert d.state().on_ground
    for _ in range(600):
        d.step(0.0, 0.0, 0.0, 0.0, DT)
    s = d.state()
    assert s.on_ground and abs(s.p_enu_m[2]) < 0.003 and abs(s.v_enu_m_s[2]) < 0.01


@pytest.mark.parametrize("backend", ["rigid", "jsbsim"])
def test_takes_off_and_lands_again(backend):
    """Ground contact: thrust above the weight lifts it off; below the weight it comes back
    down (hitting at ~2.4 m/s) and comes to rest on the ground; JSBSim's feet may bounce it
    (< 0.3 m), the rigid model's touchdown is inelastic."""
    d = make_dynamics(backend, MODEL, DT)
    for _ in range(300):
        d.step(1.3 * HOVER_N, 0.0, 0.0, 0.0, DT)
    up = d.state()
    assert not up.on_ground and up.p_enu_m[2] > 1.0
    touched = False
    highest_after = 0.0
    for _ in range(3000):
        d.step(0.9 * HOVER_N, 0.0, 0.0, 0.0, DT)
        s = d.state()
        touched = touched or s.on_ground
        if touched:
            highest_after = max(highest_after, s.p_enu_m[2])
    assert touched and highest_after < (0.3 if backend == "jsbsim" else 1e-9)
    s = d.state()
    assert s.on_ground and abs(s.p_enu_m[2]) < 0.01


def test_unknown_backend_is_a_config_error():
    """Bad input: an unknown backend name is a ConfigError naming the flag and the choices."""
    from offboard.errors import ConfigError

    with pytest.raises(
        ConfigError, match=r"--dynamics: unknown backend 'ode' \(choose one of jsbsim, rigid\)"
    ):
        make_dynamics("ode", MODEL, DT)
