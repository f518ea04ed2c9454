"""QGroundControl .plan import: projection against independent spherical formulas, the hand-written
plan in tests/mission/data, and the errors."""

from __future__ import annotations

import json
import math
import random
from pathlib import Path

import pytest

from offboard.errors import MissionError
from offboard.geometry import CylinderZone, PolygonZone
from offboard.mission import load_mission
from offboard.mission.qgc import EARTH_RADIUS_M, project_ne

DATA = Path(__file__).parent / "data"
PLAN = DATA / "survey_site.plan"
HOME = (47.397742, 8.545594)


def haversine_bearing_ne(lat, lon, lat0, lon0):
    """Great-circle distance (haversine) and initial bearing from (lat0, lon0): the azimuthal
    equidistant projection puts the point at distance d along bearing b, i.e. (d cos b, d sin b)."""
    p1, p2 = math.radians(lat0), math.radians(lat)
    dl = math.radians(lon - lon0)
    h = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    d = 2 * EARTH_RADIUS_M * math.asin(math.sqrt(h))
    b = math.atan2(
        math.sin(dl) * math.cos(p2), math.cos(p1) * math.sin(p2) - math.sin(p1) * math.cos(p2) * math.cos(dl)
    )
    return d * math.cos(b), d * math.sin(b)


def test_projection_matches_haversine_and_bearing():
    """PX4's projection equals (d cos b, d sin b) from the haversine distance and initial bearing
    to 1 mm for random points within ~5 km (evidence: independent spherical trigonometry)."""
    rng = random.Random(3)
    for _ in range(500):
        lat0, lon0 = rng.uniform(-70, 70), rng.uniform(-179, 179)
        lat, lon = lat0 + rng.uniform(-0.04, 0.04), lon0 + rng.uniform(-0.04, 0.04)
        assert project_ne(lat, lon, lat0, lon0) == pytest.approx(
            haversine_bearing_ne(lat, lon, lat0, lon0), abs=1e-3
        )


def test_projection_known_value():
    """0.001 deg of latitude is R pi / 180000 = 111.1949 m north, nothing east."""
    n, e = project_ne(HOME[0] + 0.001, HOME[1], *HOME)
    assert n == pytest.approx(EARTH_RADIUS_M * math.pi / 180000.0, abs=1e-6)
    assert e == pytest.approx(0.0, abs=1e-9)


def test_plan_waypoints():
    """Takeoff at home to 10 m is the start; the speed change (4 m/s) applies to the later legs;
    the hold (3 s) and the AMSL item (500 m AMSL - 488 m home = 12 m) come through; yaw 270 deg
    (west, NED) is ENU pi; the land item adds home at the current 12 m and on_complete = land
    (evidence: positions from the haversine/bearing formulas, not from the importer)."""
    m = load_mission(PLAN)

    def enu(lat, lon, z):
        n, e = haversine_bearing_ne(lat, lon, *HOME)
        return (e, n, z)

    expected = [
        enu(*HOME, 10.0),
        enu(47.398102, 8.545594, 10.0),
        enu(47.398102, 8.545994, 12.0),
        enu(47.397742, 8.545994, 12.0),
        (0.0, 0.0, 12.0),
    ]
    assert len(m.waypoints) == 5
    for w, e in zip(m.waypoints, expected):
        assert w.position_enu_m == pytest.approx(e, abs=1e-3)
    assert [w.speed_m_s for w in m.waypoints] == [None, 4.0, 4.0, 4.0, 4.0]
    assert [w.hold_s for w in m.waypoints] == [0.0, 0.0, 3.0, 0.0, 0.0]
    assert abs(m.waypoints[3].yaw_enu_rad) == pytest.approx(math.pi, abs=1e-12)
    assert m.waypoints[1].yaw_enu_rad is None
    assert m.on_complete == "land" and m.start_enu_m == (0.0, 0.0, 10.0)
    assert m.speed_m_s == 5.0  # the plan's hoverSpeed
    assert m.warnings == ("mission.items[4]: command 206 does not move the vehicle; ignored",)


def test_plan_geofence():
    """The exclusion circle becomes a 6 m cylinder at all altitudes and the exclusion polygon a
    prism; the inclusion polygon becomes the geofence; the leg through the circle is detoured."""
    m = load_mission(PLAN)
    circle, poly = m.zones
    assert isinstance(circle, CylinderZone) and circle.radius_m == 6.0
    assert (circle.z_min_m, circle.z_max_m) == (-10000.0, 10000.0)
    n, e = haversine_bearing_ne(47.398102, 8.545794, *HOME)
    assert circle.center_enu_m == pytest.approx((e, n), abs=1e-3)
    assert isinstance(poly, PolygonZone) and len(poly.vertices_enu_m) == 4
    assert m.geofence is not None and len(m.geofence.inclusion) == 1
    assert m.geofence.contains((0.0, 0.0, 10.0)) and not m.geofence.contains((0.0, 100.0, 10.0))
    assert [(d.leg, d.zones) for d in m.detours] == [(1, ("geoFence.circles[0]",))]


def _plan_with(tmp_path, mutate) -> Path:
    doc = json.loads(PLAN.read_text())
    mutate(doc)
    path = tmp_path / "bad.plan"
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize(
    "mutate, item, problem",
    [
        (
            lambda d: d.update(fileType="Mission"),
            "fileType",
            "'Mission' is not \"Plan\" (save the mission from QGroundControl's Plan view)",
        ),
        (
            lambda d: d["mission"]["items"].insert(2, {"type": "ComplexItem", "complexItemType": "survey"}),
            "mission.items[2]",
            "complex item 'survey' is not supported (only simple items: waypoints, "
            "takeoff, land, loiter, speed)",
        ),
        (
            lambda d: d["mission"]["items"][2].update(frame=10),
            "mission.items[2].frame",
            "frame 10 is not supported (use altitude relative to home (3) or AMSL (0); terrain-following "
            "altitudes need terrain data this planner does not have)",
        ),
        (
            lambda d: d["mission"]["items"][2].update(command=82),
            "mission.items[2].command",
            "MAV_CMD 82 is not supported (use waypoint 16, loiter 17/19, land 21, takeoff 22, change speed 178)",
        ),
        (
            lambda d: d["mission"]["items"].append(dict(d["mission"]["items"][2])),
            "mission.items[7]",
            "comes after mission.items[6] (LAND), which ends the mission",
        ),
        (
            lambda d: d["mission"].update(plannedHomePosition=[47.0, 8.0]),
            "mission.plannedHomePosition",
            "expected [latitude_deg, longitude_deg, altitude_amsl_m]",
        ),
        (
            lambda d: d["mission"].update(items=[]),
            "mission.items",
            "empty mission: no waypoint or takeoff item",
        ),
        (
            lambda d: d["geoFence"]["circles"][0]["circle"].update(radius=-3),
            "geoFence.circles[0].circle.radius",
            "-3 m must be positive",
        ),
        (
            lambda d: d["mission"]["items"][3]["params"].__setitem__(0, -1),
            "mission.items[3].params[0]",
            "hold time -1 s is negative",
        ),
        (
            lambda d: d["mission"]["items"][2]["params"].__setitem__(6, "ten"),
            "mission.items[2].params[6]",
            "expected a number or null, got 'ten'",
        ),
        (
            lambda d: d["mission"]["plannedHomePosition"].__setitem__(2, 1e300),
            "mission.plannedHomePosition[2]",
            "1e+300 is implausibly large (|value| <= 1e+07)",
        ),
    ],
)
def test_plan_errors(tmp_path, mutate, item, problem):
    """Broken plans raise MissionError with the exact item and problem."""
    path = _plan_with(tmp_path, mutate)
    with pytest.raises(MissionError) as info:
        load_mission(path)
    assert (info.value.source, info.value.item, info.value.problem) == (str(path), item, problem)


def test_plan_waypoint_inside_exclusion_fence(tmp_path):
    """A waypoint inside a no-fly fence circle is refused like in the TOML format, naming the
    plan item."""

    def move_circle(d):
        d["geoFence"]["circles"][0]["circle"]["center"] = [47.398102, 8.545994]

    path = _plan_with(tmp_path, move_circle)
    with pytest.raises(MissionError) as info:
        load_mission(path)
    assert info.value.item == "mission.items[3]"
    assert info.value.problem.endswith(
        "is inside no-fly zone 'geoFence.circles[0]' (6.00 m deep): move the waypoint out of the zone"
    )


def test_plan_not_json(tmp_path):
    """Invalid JSON is reported with line and column."""
    path = tmp_path / "x.plan"
    path.write_text('{\n  "fileType": "Plan",\n')
    with pytest.raises(MissionError) as info:
        load_mission(path)
    assert info.value.problem.startswith("not valid JSON: ") and "line 3" in info.value.problem
