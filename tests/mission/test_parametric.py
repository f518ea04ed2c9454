"""Parametric references: geometry against closed forms, analytic derivatives against finite
differences, ramps, the step."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.mission import load_mission
from offboard.mission.parametric import HelixTrajectory, LemniscateTrajectory, LineTrajectory, StepTrajectory


def arrays(tr, dt=1e-3, t_end=None):
    ts = np.arange(0.0, tr.duration_s if t_end is None else t_end, dt)
    refs = [tr.sample(float(t)) for t in ts]
    return (
        ts,
        np.array([r.p_enu_m for r in refs]),
        np.array([r.v_enu_m_s for r in refs]),
        np.array([r.a_enu_m_s2 for r in refs]),
        np.unwrap([r.yaw_enu_rad for r in refs]),
        np.array([r.yaw_rate_enu_rad_s for r in refs]),
    )


def test_helix_geometry_matches_closed_form():
    """Without a ramp every helix sample is at radius R from the axis, z = z0 + climb t, the
    horizontal speed is v and the acceleration is the centripetal v^2 / R towards the axis
    (evidence: circular-motion closed form)."""
    tr = HelixTrajectory((1.0, 2.0, 5.0), 3.0, 2.0, 0.2, 20.0)
    ts, p, v, a, _, _ = arrays(tr, 0.01)
    assert np.hypot(p[:, 0] - 1.0, p[:, 1] - 2.0) == pytest.approx(3.0, abs=1e-12)
    assert p[:, 2] == pytest.approx(5.0 + 0.2 * ts, abs=1e-12)
    assert np.hypot(v[:, 0], v[:, 1]) == pytest.approx(2.0, abs=1e-12)
    radial = np.stack([p[:, 0] - 1.0, p[:, 1] - 2.0], axis=1) / 3.0
    assert (a[:, :2] * radial).sum(axis=1) == pytest.approx(-4.0 / 3.0, abs=1e-12)
    assert tr.start_enu_m == (4.0, 2.0, 5.0)


def test_helix_yaw_is_tangent_heading():
    """Along-track yaw of a counter-clockwise helix is the phase + 90 deg, its rate v / R."""
    tr = HelixTrajectory((0.0, 0.0, 5.0), 2.0, 2.0, 0.0, 10.0)
    ref = tr.sample(1.0)  # phase 1 rad
    assert ref.yaw_enu_rad == pytest.approx(1.0 + math.pi / 2, abs=1e-12)
    assert ref.yaw_rate_enu_rad_s == pytest.approx(1.0, abs=1e-12)


def test_helix_radius_zero_is_a_vertical_line():
    """Radius 0 with a climb rate is a straight climb: x, y fixed, z = z0 + w t, yaw fixed."""
    tr = HelixTrajectory((3.0, 4.0, 2.0), 0.0, 0.0, 0.5, 10.0)
    ref = tr.sample(4.0)
    assert ref.p_enu_m == (3.0, 4.0, 4.0) and ref.v_enu_m_s == (0.0, 0.0, 0.5)


def test_lemniscate_is_gerono_with_the_peak_speed_at_the_crossing():
    """Every sample satisfies Gerono's equation y^2 = x^2 (1 - x^2 / A^2) (relative to the
    centre), and the peak speed v is reached at the crossing point (evidence: the curve's
    implicit equation; |p'| = A w sqrt(sin^2 + cos^2 2phi) is largest at phi = pi / 2)."""
    tr = LemniscateTrajectory((1.0, -1.0, 8.0), 6.0, 5.0, 40.0)
    _, p, v, _, _, _ = arrays(tr, 0.005)
    x, y = p[:, 0] - 1.0, p[:, 1] + 1.0
    assert y * y == pytest.approx(x * x * (1.0 - x * x / 36.0), abs=1e-9)
    speed = np.linalg.norm(v, axis=1)
    assert speed.max() == pytest.approx(5.0, abs=1e-6)
    at_peak = p[int(np.argmax(speed))]
    assert at_peak[:2] == pytest.approx((1.0, -1.0), abs=1e-3)
    assert np.all(p[:, 2] == 8.0)


@pytest.mark.parametrize(
    "tr",
    [
        HelixTrajectory((0.0, 0.0, 5.0), 3.0, 2.0, 0.2, 20.0, ramp_s=2.0),
        LemniscateTrajectory((0.0, 0.0, 8.0), 6.0, 5.0, 30.0, ramp_s=3.0),
        LineTrajectory((0.0, 0.0, 2.0), (0.0, 4.0, 1.2), 20.0, ramp_s=1.5),
    ],
    ids=["helix", "lemniscate", "line"],
)
def test_analytic_derivatives_match_finite_differences(tr):
    """v, a and the yaw rate from the chain rule equal central finite differences of p, v and
    yaw (1 ms steps) through the ramps."""
    _, p, v, a, yaw, rate = arrays(tr)
    assert np.abs(np.gradient(p, 1e-3, axis=0) - v)[1:-1].max() < 1e-5
    assert np.abs(np.gradient(v, 1e-3, axis=0) - a)[1:-1].max() < 1e-4
    assert np.abs(np.gradient(yaw, 1e-3) - rate)[1:-1].max() < 1e-4


def test_ramp_starts_and_ends_at_rest():
    """With ramp_s > 0 the reference has zero velocity at t = 0 and at the end, and the path
    time lost to the two half-ramps is exactly ramp_s (tau_end = duration - ramp)."""
    tr = LineTrajectory((0.0, 0.0, 2.0), (1.0, 0.0, 0.0), 10.0, ramp_s=2.0)
    assert tr.sample(0.0).v_enu_m_s == (0.0, 0.0, 0.0)
    assert tr.sample(10.0).v_enu_m_s == (0.0, 0.0, 0.0)
    assert tr.sample(10.0).p_enu_m == pytest.approx((8.0, 0.0, 2.0), abs=1e-12)
    assert tr.sample(5.0).v_enu_m_s == (1.0, 0.0, 0.0)


def test_line_without_ramp_is_the_bare_analytic_curve():
    """No ramp: p = start + v t from t = 0 (the paper's reference), a = 0."""
    tr = LineTrajectory((0.0, 0.0, 2.0), (0.0, 4.0, 1.2), 70.0)
    ref = tr.sample(10.0)
    assert ref.p_enu_m == pytest.approx((0.0, 40.0, 14.0), abs=1e-12)
    assert ref.v_enu_m_s == (0.0, 4.0, 1.2) and ref.a_enu_m_s2 == (0.0, 0.0, 0.0)
    assert ref.yaw_enu_rad == pytest.approx(math.pi / 2, abs=1e-12)


def test_step_jumps_once():
    """The step reference holds the start, then the start + step, with zero derivatives."""
    tr = StepTrajectory((0.0, 0.0, 5.0), (2.0, 0.0, 1.0), 5.0, 15.0)
    assert tr.sample(4.999).p_enu_m == (0.0, 0.0, 5.0)
    assert tr.sample(5.0).p_enu_m == (2.0, 0.0, 6.0)
    assert tr.sample(5.0).v_enu_m_s == (0.0, 0.0, 0.0)
    assert (tr.waypoint_index(1.0), tr.waypoint_index(6.0)) == (1, 2)


def test_bundled_helix_and_lemniscate_speeds():
    """The bundled helix flies 2 m/s along the circle and the lemniscate peaks at 5 m/s."""
    helix = load_mission("helix")
    ref = helix.sample(20.0)
    assert math.hypot(ref.v_enu_m_s[0], ref.v_enu_m_s[1]) == pytest.approx(2.0, abs=1e-12)
    lem = load_mission("lemniscate")
    speeds = [math.dist((0, 0, 0), lem.sample(t).v_enu_m_s) for t in np.arange(0.0, 40.0, 0.01)]
    assert max(speeds) == pytest.approx(5.0, abs=1e-4)
