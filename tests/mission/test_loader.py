"""TOML loader: round trips, frames, and every validation error (exact file/item/problem)."""

from __future__ import annotations

import math

import pytest

from offboard.errors import MissionError
from offboard.geometry import CylinderZone, PolygonZone, SphereZone
from offboard.mission import VehicleLimits, load_mission, loads_mission, mission_to_toml

WP = """
[[waypoints]]
position_m = [0.0, 0.0, 5.0]
[[waypoints]]
position_m = [10.0, 0.0, 5.0]
"""
BASE = 'frame = "enu"\n' + WP


def top(line: str) -> str:
    """BASE with a top-level key (which TOML needs before the first table)."""
    return 'frame = "enu"\n' + line + "\n" + WP


def err(text: str, limits: VehicleLimits | None = None) -> MissionError:
    with pytest.raises(MissionError) as info:
        loads_mission(text, "m.toml", limits)
    assert info.value.source == "m.toml"
    return info.value


def test_round_trip_waypoints_zones_geofence():
    """Loading the TOML that `mission_to_toml` wrote gives back the same waypoints, zones,
    geofence and options (evidence: equality of the two independently loaded missions)."""
    text = """
name = "rt"
frame = "ned"
on_complete = "land"
margin_m = 2.0
corner_cut_m = 0.25
speed_m_s = 4.0
accel_m_s2 = 2.0
[[waypoints]]
position_m = [0.0, 0.0, -5.0]
hold_s = 1.0
[[waypoints]]
position_m = [30.0, 0.0, -6.0]
speed_m_s = 2.5
yaw_deg = 45.0
[[zones]]
name = "s"
kind = "sphere"
center_m = [15.0, 0.0, -5.0]
radius_m = 3.0
[[zones]]
kind = "cylinder"
center_m = [0.0, 20.0]
radius_m = 2.0
z_range_m = [-10.0, 0.0]
[[zones]]
kind = "polygon"
vertices_m = [[-10.0, -10.0], [-10.0, -5.0], [-5.0, -5.0]]
z_range_m = [-8.0, -1.0]
[geofence]
max_distance_m = 100.0
max_altitude_m = 40.0
[[geofence.circles]]
center_m = [0.0, 0.0]
radius_m = 90.0
"""
    m1 = loads_mission(text, "rt.toml")
    m2 = loads_mission(mission_to_toml(m1), "rt2.toml")
    assert m2.waypoints == m1.waypoints
    assert m2.zones == m1.zones
    assert m2.geofence == m1.geofence
    assert (m2.on_complete, m2.margin_m, m2.corner_cut_m, m2.speed_m_s, m2.accel_m_s2, m2.name) == (
        "land",
        2.0,
        0.25,
        4.0,
        2.0,
        "rt",
    )
    assert m2.path_enu_m == m1.path_enu_m
    assert m2.duration_s == m1.duration_s


def test_round_trip_parametric():
    """A parametric mission survives the writer: same trajectory keys and the same reference at
    several times (evidence: equality after a second, independent load)."""
    m1 = load_mission("lemniscate")
    m2 = loads_mission(mission_to_toml(m1), "again.toml")
    assert m2.trajectory_spec == m1.trajectory_spec
    for t in (0.0, 1.3, 17.0, 39.9):
        assert m2.sample(t) == m1.sample(t)


def test_ned_frame_converts_positions_zones_and_yaw():
    """frame = "ned" maps (north, east, down) to ENU (east, north, up), z ranges to their negated
    reversed band, and yaw 0 = north (clockwise) to ENU pi/2 (evidence: hand conversion)."""
    m = loads_mission(
        """
frame = "ned"
[[waypoints]]
position_m = [1.0, 2.0, -3.0]
[[waypoints]]
position_m = [11.0, 2.0, -3.0]
yaw_deg = 0.0
[[zones]]
kind = "cylinder"
center_m = [40.0, 50.0]
radius_m = 1.0
z_range_m = [-20.0, -2.0]
[[zones]]
kind = "polygon"
vertices_m = [[60.0, 0.0], [60.0, 5.0], [65.0, 0.0]]
z_range_m = [-5.0, 0.0]
""",
        "ned.toml",
    )
    assert m.waypoints[0].position_enu_m == (2.0, 1.0, 3.0)
    assert m.waypoints[1].yaw_enu_rad == pytest.approx(math.pi / 2, abs=1e-15)
    assert m.zones[0] == CylinderZone((50.0, 40.0), 1.0, 2.0, 20.0, "zones[0]")
    assert m.zones[1] == PolygonZone(((0.0, 60.0), (5.0, 60.0), (0.0, 65.0)), 0.0, 5.0, "zones[1]")


def test_start_m_is_prepended_as_the_first_waypoint():
    """start_m makes the vehicle start there and fly to waypoints[0] first."""
    m = loads_mission(top("start_m = [0.0, -5.0, 5.0]"), "s.toml")
    assert m.start_enu_m == (0.0, -5.0, 5.0)
    assert [w.position_enu_m for w in m.waypoints] == [(0.0, -5.0, 5.0), (0.0, 0.0, 5.0), (10.0, 0.0, 5.0)]


@pytest.mark.parametrize(
    "text, item, problem",
    [
        ('frame = "enu"\n', "", "empty mission: give [[waypoints]] (at least one) or a [trajectory]"),
        ('frame = "enu"\nwaypoints = []\n', "waypoints", "empty mission: give at least one waypoint"),
        ("[[waypoints]]\nposition_m = [0.0, 0.0, 1.0]\n", "frame", "missing (this key is required)"),
        ('frame = "xyz"\n', "frame", "'xyz' is not one of 'enu', 'ned'"),
        (
            top("colour = 1"),
            "colour",
            "unknown key (allowed here: accel_m_s2, corner_cut_m, frame, geofence, margin_m, name, "
            "on_complete, route, speed_m_s, start_m, trajectory, waypoints, zones)",
        ),
        (
            BASE + "[[waypoints]]\nposition_m = [1.0, 2.0, 3.0]\nhold = 2\n",
            "waypoints[2].hold",
            "unknown key (allowed here: hold_s, position_m, speed_m_s, yaw_deg)",
        ),
        (
            BASE + "[[waypoints]]\nposition_m = [1.0, 2.0]\n",
            "waypoints[2].position_m",
            "has 2 components, expected 3",
        ),
        (
            BASE + "[[waypoints]]\nposition_m = [1.0, nan, 3.0]\n",
            "waypoints[2].position_m[1]",
            "nan is not a finite number (NaN and inf are not allowed)",
        ),
        (
            BASE + '[[waypoints]]\nposition_m = [1.0, 2.0, "3"]\n',
            "waypoints[2].position_m[2]",
            "expected a number, got '3'",
        ),
        (
            BASE + "[[waypoints]]\nposition_m = [1.0, 2.0, 3.0]\nhold_s = -1.0\n",
            "waypoints[2].hold_s",
            "-1 must not be negative",
        ),
        (
            BASE + "[[waypoints]]\nposition_m = [1.0, 2.0, 3.0]\nspeed_m_s = 0.0\n",
            "waypoints[2].speed_m_s",
            "0 must be positive",
        ),
        (
            BASE + "[[waypoints]]\nposition_m = [1.0, 2.0, 3.0]\nspeed_m_s = 15.0\n",
            "waypoints[2].speed_m_s",
            "15 m/s is above the vehicle limit 12 m/s (VehicleLimits.max_speed_m_s)",
        ),
        (
            BASE + "[[waypoints]]\nposition_m = [10.0, 0.0, 5.0]\n",
            "waypoints[2].position_m",
            "repeats the previous waypoint's position: remove it (use hold_s on the previous one to "
            "hover longer)",
        ),
        (
            BASE + '[[zones]]\nkind = "sphere"\ncenter_m = [20.0, 0.0, 5.0]\nradius_m = -1.0\n',
            "zones[0].radius_m",
            "-1 must be positive",
        ),
        (
            BASE + '[[zones]]\nkind = "cube"\n',
            "zones[0].kind",
            "'cube' is not one of 'sphere', 'cylinder', 'polygon'",
        ),
        (
            BASE
            + '[[zones]]\nkind = "sphere"\ncenter_m = [20.0, 0.0, 5.0]\nradius_m = 1.0\nz_range_m = [0.0, 1.0]\n',
            "zones[0].z_range_m",
            "unknown key (allowed here: center_m, kind, name, radius_m)",
        ),
        (
            BASE + '[[zones]]\nkind = "cylinder"\ncenter_m = [20.0, 0.0]\nradius_m = 1.0\n',
            "zones[0].z_range_m",
            "missing (this key is required)",
        ),
        (
            BASE
            + '[[zones]]\nkind = "cylinder"\ncenter_m = [20.0, 0.0]\nradius_m = 1.0\nz_range_m = [5.0, 1.0]\n',
            "zones[0].z_range_m",
            "[5, 1]: the second value must be above the first ([zmin, zmax] in the mission's frame)",
        ),
        (
            BASE
            + '[[zones]]\nkind = "polygon"\nvertices_m = [[0.0, 20.0], [1.0, 20.0]]\nz_range_m = [0.0, 1.0]\n',
            "zones[0].vertices_m",
            "expected at least 3 [x, y] vertices, got [[0.0, 20.0], [1.0, 20.0]]",
        ),
        (
            BASE
            + '[[zones]]\nkind = "polygon"\nvertices_m = [[0.0, 20.0], [4.0, 24.0], [4.0, 20.0], [0.0, 24.0]]\nz_range_m = [0.0, 1.0]\n',
            "zones[0].vertices_m",
            "edge 0-1 crosses edge 2-3 (give a simple (non-self-intersecting) polygon)",
        ),
        (
            BASE + '[[zones]]\nname = "tank"\nkind = "sphere"\ncenter_m = [10.0, 1.0, 5.0]\nradius_m = 2.0\n',
            "waypoints[1].position_m",
            "(10.00, 0.00, 5.00) (ENU) is inside no-fly zone 'tank' (1.00 m deep): move the waypoint out of the zone",
        ),
        (
            BASE + '[[zones]]\nname = "tank"\nkind = "sphere"\ncenter_m = [0.0, 1.0, 5.0]\nradius_m = 2.0\n',
            "waypoints[0].position_m",
            "(0.00, 0.00, 5.00) (ENU) is inside no-fly zone 'tank' (1.00 m deep): move the start out of the zone",
        ),
        (
            BASE + '[[zones]]\nname = "tank"\nkind = "sphere"\ncenter_m = [10.0, 2.5, 5.0]\nradius_m = 2.0\n',
            "waypoints[1].position_m",
            "(10.00, 0.00, 5.00) (ENU) is 0.50 m from no-fly zone 'tank', closer than margin_m = 1 m: move "
            "the waypoint or lower margin_m",
        ),
        (
            BASE + "[geofence]\nmax_distance_m = 8.0\n",
            "waypoints[1].position_m",
            "(10.00, 0.00, 5.00) (ENU) is outside the geofence: 10.0 m from the origin, beyond "
            "geofence.max_distance_m = 8",
        ),
        (
            BASE + "[[waypoints]]\nposition_m = [20000.0, 0.0, 5.0]\n",
            "waypoints[2].position_m",
            "(20000.00, 0.00, 5.00) (ENU) is 20000 m from the origin, beyond VehicleLimits.max_range_m = "
            "10000 m (a typo in a coordinate?)",
        ),
        (
            BASE + "[[waypoints]]\nposition_m = [10.0, 5.0, 5.0]\nhold_s = 3600.0\n",
            "waypoints",
            "the mission lasts 3608 s, longer than VehicleLimits.max_duration_s = 3600 s",
        ),
        (
            BASE + "[geofence]\n",
            "geofence",
            "empty: give max_distance_m, max_altitude_m, circles or polygons",
        ),
        (top('on_complete = "rtl"'), "on_complete", "'rtl' is not one of 'hold', 'land'"),
        (top("route = 1"), "route", "expected true or false, got 1"),
        (
            top("speed_m_s = 13.0"),
            "speed_m_s",
            "13 m/s is above the vehicle limit 12 m/s (VehicleLimits.max_speed_m_s)",
        ),
        (
            top("accel_m_s2 = 10.0"),
            "accel_m_s2",
            "10 m/s^2 is above the tilt-limited 9.81 m/s^2 (g tan 45 deg)",
        ),
        (
            BASE + '[trajectory]\nkind = "line"\n',
            "trajectory",
            "a mission has either [[waypoints]] or a [trajectory], not both",
        ),
    ],
)
def test_validation_error(text, item, problem):
    """Each invalid mission raises MissionError naming the file, the item and the problem
    (evidence: the exact expected message, written by hand)."""
    e = err(text)
    assert (e.item, e.problem) == (item, problem)
    assert str(e) == (f"m.toml: {item}: {problem}" if item else f"m.toml: {problem}")


def test_not_toml_names_the_line():
    """A TOML syntax error is reported with tomllib's line/column, not as a traceback."""
    e = err("frame = \n")
    assert e.item == ""
    assert e.problem.startswith("not valid TOML: ") and "line 1" in e.problem


@pytest.mark.parametrize(
    "traj, item, problem",
    [
        (
            'kind = "spiral"',
            "trajectory.kind",
            "'spiral' is not one of 'helix', 'lemniscate', 'line', 'step'",
        ),
        (
            'kind = "helix"\ncenter_m = [0.0, 0.0, 5.0]\nradius_m = 2.0\nspeed_m_s = 2.0',
            "trajectory.duration_s",
            "missing (this key is required)",
        ),
        (
            'kind = "helix"\ncenter_m = [0.0, 0.0, 5.0]\nradius_m = 0.0\nspeed_m_s = 0.0\nduration_s = 10.0',
            "trajectory.climb_m_s",
            "a helix of radius 0 needs a climb rate (it is a vertical line), else it does not move",
        ),
        (
            'kind = "line"\nstart_m = [0.0, 0.0, 5.0]\nvelocity_m_s = [0.0, 0.0, 0.0]\nduration_s = 10.0',
            "trajectory.velocity_m_s",
            "is zero: the line does not move",
        ),
        (
            'kind = "line"\nstart_m = [0.0, 0.0, 5.0]\nvelocity_m_s = [13.0, 0.0, 0.0]\nduration_s = 10.0',
            "trajectory.velocity_m_s",
            "the reference reaches 13.00 m/s, above the vehicle limit 12 m/s (VehicleLimits.max_speed_m_s)",
        ),
        (
            'kind = "line"\nstart_m = [0.0, 0.0, 5.0]\nvelocity_m_s = [0.0, 0.0, 4.0]\nduration_s = 10.0',
            "trajectory",
            "the reference climbs at 4.00 m/s, above the limit 3 m/s (VehicleLimits.max_climb_m_s)",
        ),
        (
            'kind = "helix"\ncenter_m = [0.0, 0.0, 5.0]\nradius_m = 1.0\nspeed_m_s = 4.0\nduration_s = 10.0',
            "trajectory",
            "the reference asks for 16.00 m/s^2, above the tilt-limited 9.81 m/s^2 (lower "
            "speed_m_s, raise radius_m or lengthen ramp_s)",
        ),
        (
            'kind = "helix"\ncenter_m = [0.0, 0.0, 5.0]\nradius_m = 1.0\nspeed_m_s = 1.0\nduration_s = 10.0\nramp_s = 6.0',
            "trajectory.ramp_s",
            "6 s is more than half of duration_s = 10 s (the ramp is applied at both ends)",
        ),
        (
            'kind = "step"\nstart_m = [0.0, 0.0, 5.0]\nstep_m = [1.0, 0.0, 0.0]\nstep_at_s = 10.0\nduration_s = 10.0',
            "trajectory.step_at_s",
            "10 s is not before duration_s = 10 s",
        ),
        (
            'kind = "lemniscate"\ncenter_m = [0.0, 0.0, 5.0]\nradius_m = 3.0\nspeed_m_s = 1.0\nduration_s = 10.0\nclimb_m_s = 1.0',
            "trajectory.climb_m_s",
            "unknown key (allowed here: center_m, duration_s, kind, radius_m, ramp_s, speed_m_s, yaw_deg)",
        ),
    ],
)
def test_trajectory_validation_error(traj, item, problem):
    """Invalid [trajectory] tables are rejected with the exact item and problem."""
    e = err('frame = "enu"\n[trajectory]\n' + traj + "\n")
    assert (e.item, e.problem) == (item, problem)


def test_parametric_reference_through_zone_needs_route_false():
    """A parametric reference that enters a zone is refused while routing is on, and accepted
    with a warning when route = false (the controller's constraint then keeps the vehicle out)."""
    traj = (
        '[trajectory]\nkind = "line"\nstart_m = [0.0, 0.0, 5.0]\nvelocity_m_s = [2.0, 0.0, 0.0]\n'
        'duration_s = 10.0\n[[zones]]\nname = "z"\nkind = "sphere"\ncenter_m = [10.0, 0.0, 5.0]\n'
        "radius_m = 2.0\n"
    )
    e = err('frame = "enu"\n' + traj)
    assert (e.item, e.problem) == (
        "trajectory",
        "the reference comes -2.00 m from no-fly zone 'z' "
        "(margin_m = 1); parametric references are not re-routed: move the "
        "zone or the trajectory, or set route = false to leave the avoidance "
        "to the controller's constraint",
    )
    m = loads_mission('frame = "enu"\nroute = false\n' + traj, "ok.toml")
    assert m.warnings == (
        "routing is off: the reference passes 2.00 m inside no-fly zone 'z'; the "
        "controller's zone constraint must keep the vehicle out",
    )


def test_parametric_start_inside_zone():
    """A reference that starts inside a zone is refused even with routing off."""
    e = err(
        'frame = "enu"\nroute = false\n[trajectory]\nkind = "line"\nstart_m = [10.0, 0.0, 5.0]\n'
        'velocity_m_s = [2.0, 0.0, 0.0]\nduration_s = 10.0\n[[zones]]\nname = "z"\nkind = "sphere"\n'
        "center_m = [10.0, 0.0, 5.0]\nradius_m = 2.0\n"
    )
    assert (e.item, e.problem) == (
        "trajectory.start_m",
        "the reference starts at (10.00, 0.00, 5.00) "
        "(ENU), inside no-fly zone 'z': move the trajectory or the zone",
    )


def test_zones_that_leave_no_path():
    """A goal ringed by zones cannot be reached: the error names the leg and the zones."""
    ring = "".join(
        f'[[zones]]\nname = "w{k}"\nkind = "cylinder"\ncenter_m = [{30 + 6 * math.cos(k * math.pi / 4):.6f}, '
        f"{6 * math.sin(k * math.pi / 4):.6f}]\nradius_m = 3.0\nz_range_m = [0.0, 100.0]\n"
        for k in range(8)
    )
    e = err(
        'frame = "enu"\n[[waypoints]]\nposition_m = [0.0, 0.0, 5.0]\n[[waypoints]]\n'
        "position_m = [30.0, 0.0, 5.0]\n" + ring
    )
    assert e.item == "waypoints[0] -> waypoints[1]"
    assert e.problem.startswith("no path around no-fly zone(s) 'w")
    assert e.problem.endswith("with margin 1 m: move the waypoints or the zones, or lower margin_m")


def test_missing_file_and_unknown_suffix(tmp_path):
    """A missing file or a file that is neither .toml nor .plan gives a one-line MissionError."""
    with pytest.raises(MissionError) as info:
        load_mission(tmp_path / "nope.toml")
    assert info.value.problem.startswith(
        "no such file (give a .toml or .plan mission, or one of "
        "the bundled names: circle, circle_fast, default, "
    )
    other = tmp_path / "m.yaml"
    other.write_text("frame: enu\n")
    with pytest.raises(MissionError) as info:
        load_mission(other)
    assert info.value.problem == (
        "unknown mission file type '.yaml': give a .toml mission or a QGroundControl .plan"
    )


def test_zone_names_default_to_their_item():
    """A zone without a name is named after its item, so reports can point at it."""
    m = loads_mission(
        BASE + '[[zones]]\nkind = "sphere"\ncenter_m = [5.0, 20.0, 5.0]\nradius_m = 1.0\n', "n.toml"
    )
    assert m.zones == (SphereZone((5.0, 20.0, 5.0), 1.0, "zones[0]"),)
