"""Tests of the outer position law (offboard.control.position) and the controller interface.

Independent evidence: the analytic solution of eq. 28 for the unconstrained loop on a double
integrator integrated by RK4 in the test; hand-derived values for the zone rows and limits.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from offboard.control.interface import Controller, ControlOutput, PredictiveController
from offboard.control.params import DEFAULT
from offboard.control.position import PositionParams, position_step
from offboard.control.types import Reference, VehicleState
from offboard.errors import ConfigError
from offboard.frames import GRAVITY_M_S2, quat_rotate
from offboard.geometry import CylinderZone, PolygonZone, SphereZone

WIDE = dict(hover_thrust_norm=0.1, thrust_min_norm=0.01, thrust_max_norm=1.0, tilt_max_deg=80.0)


def ref_at(t):
    return Reference(
        (math.sin(t), math.cos(t), 0.5 * t),
        (math.cos(t), -math.sin(t), 0.5),
        (-math.sin(t), -math.cos(t), 0.0),
        0.3,
    )


def test_unconstrained_closed_loop_follows_eq_28():
    """Double integrator p'' = u under eq. 20 tracking a moving reference: the error equals
    e(t) = e^{-t/h}(e0 cos(t/h) + (h e0' + e0) sin(t/h)) (w_n = sqrt 2 / h, zeta = 1/sqrt 2)
    to 1e-6 m over 5 s (RK4, dt = 1 ms, law evaluated at every stage)."""
    h = 0.8
    params = PositionParams(h_s=h, **WIDE)

    def deriv(t, x):
        out = position_step(VehicleState(t, tuple(x[:3]), tuple(x[3:])), ref_at(t), params)
        assert not out.thrust_limited and not out.tilt_limited
        return np.concatenate([x[3:], out.accel_enu_m_s2])

    r0 = ref_at(0.0)
    e0 = np.array([0.5, -0.3, 0.2])
    ed0 = np.array([0.1, 0.2, -0.1])
    x = np.concatenate([np.array(r0.p_enu_m) + e0, np.array(r0.v_enu_m_s) + ed0])
    dt, t, worst = 1e-3, 0.0, 0.0
    for _ in range(5000):
        k1 = deriv(t, x)
        k2 = deriv(t + dt / 2, x + dt / 2 * k1)
        k3 = deriv(t + dt / 2, x + dt / 2 * k2)
        k4 = deriv(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += dt
        e = x[:3] - np.array(ref_at(t).p_enu_m)
        ana = math.exp(-t / h) * (e0 * math.cos(t / h) + (h * ed0 + e0) * math.sin(t / h))
        worst = max(worst, float(np.max(np.abs(e - ana))))
    assert worst < 1e-6


def test_demand_is_eq_20():
    """u* = a_d - (2/h^2) e - (2/h) e' by hand: e = (1, 0, -0.5), e' = (0, 2, 0), a_d = (0, 0, 1),
    h = 0.5 gives u* = (-8, -8, 5)."""
    params = PositionParams(h_s=0.5, **WIDE)
    out = position_step(
        VehicleState(0.0, (1.0, 0.0, 9.5), (0.0, 2.0, 0.0)),
        Reference((0.0, 0.0, 10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
        params,
    )
    assert out.accel_demand_enu_m_s2 == pytest.approx((-8.0, -8.0, 5.0), abs=1e-12)


def test_attitude_setpoint_tilts_body_z_along_thrust():
    """Body z of q_enu_flu is T/|T| and thrust_norm = t_h |T| / g for a plain command."""
    params = PositionParams(h_s=1.0)
    out = position_step(
        VehicleState(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        Reference((0.5, -0.25, 0.1), yaw_enu_rad=1.0),
        params,
    )
    t = np.array(out.thrust_enu_m_s2)
    assert quat_rotate(out.q_enu_flu, (0.0, 0.0, 1.0)) == pytest.approx(
        tuple(t / np.linalg.norm(t)), abs=1e-12
    )
    assert out.thrust_norm == pytest.approx(0.5 * np.linalg.norm(t) / GRAVITY_M_S2, abs=1e-15)
    assert out.thrust_enu_m_s2 == pytest.approx((1.0, -0.5, 0.2 + GRAVITY_M_S2), abs=1e-12)


def test_nonfinite_state_gives_level_hover_invalid():
    """A NaN position gives the level hover command (thrust = hover thrust), valid=False."""
    params = PositionParams(h_s=1.0, hover_thrust_norm=0.4)
    out = position_step(
        VehicleState(0.0, (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0)),
        Reference((0.0, 0.0, 0.0), yaw_enu_rad=0.0),
        params,
    )
    assert out.valid is False
    assert out.thrust_norm == 0.4
    assert out.q_enu_flu == (1.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(h_s=-1.0), "h_s"),
        (dict(h_s=0.0), "h_s"),
        (dict(h_s=1.0, hover_thrust_norm=1.2), "hover_thrust_norm"),
        (dict(h_s=1.0, thrust_min_norm=0.6), "hover_thrust_norm"),
        (dict(h_s=1.0, thrust_max_norm=1.5), "thrust_max_norm"),
        (dict(h_s=1.0, tilt_max_deg=95.0), "tilt_max_deg"),
        (dict(h_s=1.0, zone_mode="cbf"), "zone_mode"),
        (dict(h_s=1.0, zone_margin_m=-1.0), "zone_margin_m"),
        (dict(h_s=1.0, tilt_facets=3), "tilt_facets"),
        (dict(h_s=1.0, barrier_omega_rad_s=0.0), "barrier_omega_rad_s"),
    ],
)
def test_position_params_validation_names_field(kwargs, field):
    """Each invalid outer-loop parameter raises ConfigError naming the field."""
    with pytest.raises(ConfigError) as info:
        PositionParams(**kwargs)
    assert info.value.field == field


def test_predictive_controller_implements_interface():
    """PredictiveController is a Controller; update returns a ControlOutput whose target and
    acceleration are position_step's, and the diagnostics carry the clearance."""
    zones = (SphereZone((10.0, 0.0, 0.0), 2.0, "tower"),)
    params = PositionParams(h_s=0.8)  # the paper's (stateless) law
    ctl = PredictiveController(params, zones)
    assert isinstance(ctl, Controller)
    assert isinstance(PredictiveController(DEFAULT, zones), Controller)
    st = VehicleState(0.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    ref = Reference((1.0, 0.0, 0.0))
    out = ctl.update(st, ref)
    direct = position_step(st, ref, params, zones)
    assert isinstance(out, ControlOutput)
    assert out.target.q_enu_flu == direct.q_enu_flu
    assert out.target.thrust_norm == direct.thrust_norm
    assert out.accel_enu_m_s2 == direct.accel_enu_m_s2
    assert out.diagnostics.clearance_m == pytest.approx(8.0)


def test_predictive_controller_never_raises_on_garbage():
    """update with a malformed state (None position) returns a hover output, valid=False."""
    ctl = PredictiveController(DEFAULT)
    # a None position on purpose: what a broken caller could pass
    out = ctl.update(VehicleState(0.0, None, (0.0, 0.0, 0.0)), Reference((0.0, 0.0, 0.0)))  # type: ignore[arg-type]
    assert out.diagnostics.valid is False
    assert out.target.thrust_norm == DEFAULT.position.hover_thrust_norm


_c = st.floats(-30, 30)


@settings(max_examples=400, deadline=None)
@given(
    st.tuples(_c, _c, _c),
    st.tuples(*[st.floats(-50, 50)] * 3),
    st.tuples(_c, _c, _c),
    st.floats(-10, 10),
    st.sampled_from(["barrier", "one_step"]),
)
# found by a random run: three dependent active normals made the 3-row dual step divide by 0
@example((0.25, -6.0, 26.8125), (-39.0, 0.0, 1.0), (-1.0, -1.0, 0.0), 0.0, "barrier")
def test_outer_step_always_within_limits(p, v, pd, yaw, mode):
    """Whatever the (finite) state, reference and zone crowding, including inside zones and at
    50 m/s: no exception, valid output, finite unit quaternion, 0.12 <= thrust_norm <= 1 (the
    thrust range is physics and never exceeded), and tilt <= 45 deg unless tilt_relaxed."""
    params = PositionParams(h_s=0.8, zone_mode=mode)
    zones = [
        SphereZone((0.0, 0.0, 0.0), 5.0, "s"),
        CylinderZone((10.0, 0.0), 3.0, -5.0, 20.0),
        PolygonZone(((-10.0, -10.0), (-4.0, -10.0), (-4.0, -4.0), (-10.0, -4.0)), -5.0, 15.0),
    ]
    out = position_step(VehicleState(0.0, p, v), Reference(pd, yaw_enu_rad=yaw), params, zones)
    assert out.valid
    assert all(math.isfinite(x) for x in out.q_enu_flu + out.accel_enu_m_s2)
    assert sum(x * x for x in out.q_enu_flu) == pytest.approx(1.0, abs=1e-12)
    assert 0.12 - 1e-9 <= out.thrust_norm <= 1.0 + 1e-9
    t = out.thrust_enu_m_s2
    tilt_deg = math.degrees(math.atan2(math.hypot(t[0], t[1]), t[2]))
    assert out.tilt_relaxed or tilt_deg <= 45.0 + 1e-6


@pytest.mark.parametrize(
    "zone",
    [
        CylinderZone((0.0, 0.0), 4.0, 0.0, 10.0),
        PolygonZone(((-4.0, -4.0), (4.0, -4.0), (4.0, 4.0), (-4.0, 4.0)), 0.0, 10.0),
    ],
)
def test_known_acceleration_shifts_the_top_face_row(zone):
    """Above a cylinder's or prism's top face (n = +z), descending onto it, with a known
    acceleration d acting on the vehicle: the law's row is n.(u + d) >= b with b from
    zones.zone_row (the independent reference row), so u_z = b - d_z exactly when the row binds,
    for d_z = +1 and -1 alike (it once used the height above the face in place of d_z)."""
    from offboard.control.position import _compile_zones, _constrain, _row_labels
    from offboard.control.zones import zone_row

    params = PositionParams(h_s=0.35)
    compiled = _compile_zones([zone], params)
    labels = _row_labels(compiled, params)
    p, v = (0.0, 0.0, 10.5), (0.0, 0.0, -3.0)
    _, _, nz, b, _ = zone_row(zone, p, v, "barrier", params.h_s, params.barrier_omega_rad_s, 0.0)
    assert nz == pytest.approx(1.0)
    for dz in (1.0, -1.0):
        out = _constrain(params, compiled, labels, *p, *v, 0.0, 0.0, -6.0, 0.0, 0.0, 0.0, dz)
        assert out.accel_enu_m_s2[2] == pytest.approx(b - dz, abs=1e-9)
