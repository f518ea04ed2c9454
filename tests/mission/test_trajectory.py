"""Waypoint references: closed-form profile values, continuity (analytic derivatives against
finite differences), limits, holds, corner cutting and yaw."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from offboard.mission import VehicleLimits, load_mission, loads_mission
from offboard.mission.trajectory import LegProfile, PathVertex, WaypointTrajectory

DT = 1e-3


def sampled(m, dt=DT):
    ts = np.arange(0.0, m.duration_s, dt)
    refs = [m.sample(float(t)) for t in ts]
    p = np.array([r.p_enu_m for r in refs])
    v = np.array([r.v_enu_m_s for r in refs])
    a = np.array([r.a_enu_m_s2 for r in refs])
    yaw = np.unwrap(np.array([r.yaw_enu_rad for r in refs]))
    yaw_rate = np.array([r.yaw_rate_enu_rad_s for r in refs])
    return ts, p, v, a, yaw, yaw_rate


MIXED = """
frame = "enu"
speed_m_s = 4.0
[[waypoints]]
position_m = [0.0, 0.0, 5.0]
[[waypoints]]
position_m = [20.0, 0.0, 6.0]
[[waypoints]]
position_m = [20.0, 12.0, 9.0]
hold_s = 1.5
[[waypoints]]
position_m = [5.0, 20.0, 9.0]
speed_m_s = 6.0
yaw_deg = -90.0
[[waypoints]]
position_m = [0.0, 0.0, 4.0]
[[zones]]
kind = "cylinder"
center_m = [10.0, 0.0]
radius_m = 2.0
z_range_m = [0.0, 20.0]
"""


def test_leg_profile_closed_form():
    """A 20 m leg at 4 m/s with a = 3 m/s^2, j = 8 m/s^3: T_a = 1.875 v / a = 2.5 s (the
    acceleration bound dominates sqrt(5.7735 v / j) = 1.70 s), duration T_a + L / v = 7.5 s,
    the peak acceleration a is reached at T_a / 2 and the midpoint is passed at T / 2
    (evidence: the quintic smoothstep's closed form)."""
    prof = LegProfile.plan(20.0, 4.0, 3.0, 8.0)
    assert prof.accel_time_s == pytest.approx(2.5, abs=1e-12)
    assert prof.duration_s == pytest.approx(7.5, abs=1e-12)
    assert prof.at(1.25) == pytest.approx((4.0 * 2.5 * (2.5 / 16 - 3 / 32 + 1 / 64), 2.0, 3.0), abs=1e-12)
    assert prof.at(3.75) == pytest.approx((10.0, 4.0, 0.0), abs=1e-12)
    assert prof.at(7.5) == (20.0, 0.0, 0.0)


def test_short_leg_gets_the_largest_speed_that_fits():
    """A 2 m leg cannot reach 5 m/s: the speed is min(sqrt(L a / 1.875), (L^2 j / 5.7735)^(1/3))
    = 1.7693 m/s (jerk-limited), the speed-up and slow-down meet, and the sampled peak jerk stays
    within 8 m/s^3 (evidence: closed form + numerical differentiation)."""
    prof = LegProfile.plan(2.0, 5.0, 3.0, 8.0)
    expected = (4.0 * 8.0 / (10.0 / math.sqrt(3.0))) ** (1.0 / 3.0)
    assert prof.cruise_m_s == pytest.approx(expected, rel=1e-12)
    assert prof.cruise_time_s == pytest.approx(0.0, abs=1e-12)
    ts = np.arange(0.0, prof.duration_s, 1e-4)
    acc = np.array([prof.at(float(t))[2] for t in ts])
    assert np.abs(np.diff(acc) / 1e-4).max() <= 8.0 * (1 + 1e-3)
    assert max(prof.at(float(t))[1] for t in ts) == pytest.approx(expected, rel=1e-6)


def test_waypoint_reference_derivatives_are_consistent():
    """v and a returned by sample() are the time derivatives of p and v (central finite
    differences at 1 ms agree to 1e-5 m/s and 1e-4 m/s^2) across corners, detours and holds."""
    m = loads_mission(MIXED, "mixed.toml")
    _, p, v, a, yaw, yaw_rate = sampled(m)
    assert np.abs(np.gradient(p, DT, axis=0) - v)[1:-1].max() < 1e-5
    assert np.abs(np.gradient(v, DT, axis=0) - a)[1:-1].max() < 1e-4
    assert np.abs(np.gradient(yaw, DT) - yaw_rate)[1:-1].max() < 1e-4


def test_waypoint_reference_acceleration_is_continuous():
    """No acceleration jump anywhere: between 1 ms samples the acceleration changes by at most
    2 j_max dt (two superposed legs each within the jerk bound)."""
    m = loads_mission(MIXED, "mixed.toml")
    _, _, _, a, _, _ = sampled(m)
    assert np.linalg.norm(np.diff(a, axis=0), axis=1).max() <= 2.0 * 8.0 * DT


def test_waypoint_reference_respects_speed_accel_and_yaw_rate_limits():
    """Speed <= the largest leg speed (6 m/s), |a| <= the planning acceleration (3 m/s^2), the
    vertical speed within climb 3 / descent 1.5 m/s, and |yaw rate| <= 45 deg/s."""
    m = loads_mission(MIXED, "mixed.toml")
    _, _, v, a, _, yaw_rate = sampled(m)
    assert np.linalg.norm(v, axis=1).max() <= 6.0 * (1 + 1e-9)
    assert np.linalg.norm(a, axis=1).max() <= 3.0 * (1 + 1e-9)
    assert v[:, 2].max() <= 3.0 + 1e-9 and v[:, 2].min() >= -1.5 - 1e-9
    assert np.abs(yaw_rate).max() <= math.radians(45.0) * (1 + 1e-9)


def test_hold_keeps_the_reference_still_at_the_waypoint():
    """hold_s = 1.5 at waypoints[2]: the reference sits exactly there, at rest, for >= 1.5 s."""
    m = loads_mission(MIXED, "mixed.toml")
    tr = m.trajectory
    k = m.path_enu_m.index((20.0, 12.0, 9.0))  # the leg leaving the hold waypoint
    arrive = tr.leg_start_s[k - 1] + tr.leg_duration_s[k - 1]
    leave = tr.leg_start_s[k]
    assert leave - arrive >= 1.5 - 1e-12
    for t in np.linspace(arrive, leave, 50):
        ref = m.sample(float(t))
        assert ref.p_enu_m == pytest.approx((20.0, 12.0, 9.0), abs=1e-12)
        assert ref.v_enu_m_s == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
        assert ref.a_enu_m_s2 == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_corner_cut_is_bounded_and_zero_cut_stops_at_every_waypoint():
    """With corner_cut_m = 0.5 the reference stays within 0.5 m of the polyline (it rounds the
    corners); with corner_cut_m = 0 it passes exactly through every waypoint at rest."""
    square = (
        "[[waypoints]]\nposition_m = [0.0, 0.0, 5.0]\n[[waypoints]]\nposition_m = [15.0, 0.0, 5.0]\n"
        "[[waypoints]]\nposition_m = [15.0, 15.0, 5.0]\n[[waypoints]]\nposition_m = [30.0, 15.0, 5.0]\n"
    )
    cut = loads_mission('frame = "enu"\ncorner_cut_m = 0.5\n' + square, "cut.toml")
    _, p, _, _, _, _ = sampled(cut, 5e-3)
    poly = np.array(cut.path_enu_m)

    def dist_to_polyline(q):
        best = math.inf
        for a, b in itertools.pairwise(poly):
            t = np.clip(np.dot(q - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
            best = min(best, float(np.linalg.norm(q - (a + t * (b - a)))))
        return best

    devs = [dist_to_polyline(q) for q in p]
    assert max(devs) <= 0.5 + 1e-9
    assert max(devs) > 0.01  # it does round the corners
    stop = loads_mission('frame = "enu"\ncorner_cut_m = 0.0\n' + square, "stop.toml")
    for k, wp in enumerate(stop.waypoints[1:-1], start=1):
        t_arrive = stop.trajectory.leg_start_s[k]
        ref = stop.sample(t_arrive)
        assert ref.p_enu_m == pytest.approx(wp.position_enu_m, abs=1e-12)
        assert ref.v_enu_m_s == (0.0, 0.0, 0.0)


def test_yaw_follows_track_or_the_given_heading():
    """Along-track yaw is the leg's direction (north-east leg: 45 deg); a waypoint's yaw_deg is
    held on the leg to it (ENU -90 deg = south) once the turn is done."""
    m = loads_mission(
        'frame = "enu"\n[[waypoints]]\nposition_m = [0.0, 0.0, 5.0]\n[[waypoints]]\n'
        "position_m = [20.0, 20.0, 5.0]\n[[waypoints]]\nposition_m = [40.0, 20.0, 5.0]\n"
        "yaw_deg = -90.0\n",
        "yaw.toml",
    )
    tr = m.trajectory
    mid0 = tr.leg_start_s[0] + 0.5 * (tr.leg_start_s[1] - tr.leg_start_s[0])
    assert m.sample(mid0).yaw_enu_rad == pytest.approx(math.pi / 4, abs=1e-12)
    assert m.sample(m.duration_s - 0.01).yaw_enu_rad == pytest.approx(-math.pi / 2, abs=1e-12)


def test_vertical_leg_speed_is_capped_by_climb_and_descent_limits():
    """A 12 m climb asked at 5 m/s cruises at max_climb 3 m/s; the descent back at 1.5 m/s."""
    m = loads_mission(
        'frame = "enu"\nspeed_m_s = 5.0\n[[waypoints]]\nposition_m = [0.0, 0.0, 3.0]\n'
        "[[waypoints]]\nposition_m = [0.0, 0.0, 15.0]\n[[waypoints]]\nposition_m = [0.0, 0.0, 3.0]\n",
        "v.toml",
    )
    assert m.trajectory.leg_cruise_m_s == pytest.approx((3.0, 1.5), abs=1e-12)


def test_waypoint_index_counts_the_target_waypoint():
    """waypoint_index(t) is the 1-based waypoint being flown to: 2 at the start, n at the end."""
    m = load_mission("default")
    n = m.waypoint_count
    idx = [m.waypoint_index(t) for t in np.arange(0.0, m.duration_s + 1.0, 0.1)]
    assert idx[0] == 2 and idx[-1] == n == 5
    assert all(b >= a for a, b in itertools.pairwise(idx))
    assert set(idx) == {2, 3, 4, 5}


def test_reference_rests_at_start_before_and_at_end_after():
    """Before t = 0 the reference is the start at rest, after duration_s the end at rest."""
    m = load_mission("default")
    assert m.sample(-1.0).p_enu_m == m.start_enu_m and m.sample(-1.0).v_enu_m_s == (0.0, 0.0, 0.0)
    end = m.sample(m.duration_s + 5.0)
    assert end.p_enu_m == m.end_enu_m and end.v_enu_m_s == (0.0, 0.0, 0.0)


def test_single_waypoint_is_a_hover():
    """One waypoint with a hold is a hover mission of that duration at that point."""
    m = loads_mission('frame = "enu"\n[[waypoints]]\nposition_m = [1.0, 2.0, 5.0]\nhold_s = 10.0\n', "h.toml")
    assert m.duration_s == 10.0
    assert m.sample(5.0).p_enu_m == (1.0, 2.0, 5.0)


def test_trajectory_rejects_mismatched_inputs():
    """The constructor insists on one speed and one waypoint per leg and one cap per vertex."""
    with pytest.raises(ValueError):
        WaypointTrajectory(
            [PathVertex((0, 0, 0)), PathVertex((1, 0, 0))],
            [1.0, 2.0],
            [1],
            [0, 0],
            accel_m_s2=1,
            jerk_m_s3=1,
            max_climb_m_s=1,
            max_descent_m_s=1,
            yaw_rate_rad_s=1,
            waypoint_count=2,
        )


def test_custom_limits_change_the_plan():
    """A lower planning acceleration (1 m/s^2) makes the same mission slower and keeps |a| <= 1."""
    slow = loads_mission(MIXED, "mixed.toml", VehicleLimits(plan_accel_m_s2=1.0))
    fast = loads_mission(MIXED, "mixed.toml")
    assert slow.duration_s > fast.duration_s
    _, _, _, a, _, _ = sampled(slow, 5e-3)
    assert np.linalg.norm(a, axis=1).max() <= 1.0 * (1 + 1e-9)
